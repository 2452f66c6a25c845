#!/usr/bin/env bash
# Synth-v2 training attempts of session 4 (NOT shipped: both made real-scene depth worse on kitti-object-val; see
# weights/README.md, "Synth v2 training attempts"). Kept runnable so the result can be reproduced or continued
# (`dlnet train --resume $DATA/runs/v2_stage1`) on a faster machine.
#
#   bash scripts/train_weights_v2.sh                 # data, stage1 (supervised), stageB (mixed), evaluation
#   STEPS="stage1 eval" bash scripts/train_weights_v2.sh
#
# Never train or tune on kitti-raw-seq or on synthetic seeds >= 1000. Validation: kitti-object-val (real scenes),
# synthetic seeds 900-903 (mixed).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${DATA:-/work/traindata}"
SHARED="${SHARED:-$REPO/../shared}"
PY="${PY:-$REPO/.venv/bin/python}"
DLNET=("$PY" -m dlnet_cli)
STEPS="${STEPS:-data stage1 stageB eval}"
mkdir -p "$DATA/logs" "$DATA/runs" "$DATA/textures"
has() { [[ " $STEPS " == *" $1 "* ]]; }

if has data; then
  # 36 v2 drives (mixed scene types, traffic, camera / lens / light / sensor randomisation; odd seeds textured with
  # crops of the two real Udacity clips), 8 v1 street drives, 60 frames each at 10 fps, 6-18 m/s
  ln -sf "$SHARED/data/udacity-lanelines/solidWhiteRight.mp4" "$SHARED/data/udacity-calibration/test_video.mp4" \
    "$DATA/textures/"
  for i in $(seq 1 44); do
    speed=$(awk -v i="$i" 'BEGIN{printf "%.1f", 6 + (i*37 % 13)}')
    if (( i <= 36 )); then
      tex=(); (( i % 2 == 1 )) && tex=(--textures "$DATA/textures")
      "${DLNET[@]}" synth "$DATA/v2_$(printf %03d "$i")" --frames 60 --seed "$i" --size 416x128 --speed "$speed" \
        --scene mixed "${tex[@]}"
    else
      "${DLNET[@]}" synth "$DATA/street_$(printf %03d "$i")" --frames 60 --seed "$i" --size 416x128 \
        --speed "$speed" --scene street
    fi
  done
  for s in 900 901 902 903; do
    "${DLNET[@]}" synth "$DATA/val_$s" --frames 40 --seed "$s" --size 416x128 --speed 10 --scene mixed
  done
  # the two real clips as image folders with their K.txt (calibrated, or a 60 degree FOV guess for solidWhiteRight)
  R="$DATA/real"; mkdir -p "$R"
  "${DLNET[@]}" calibrate "$SHARED/data/udacity-calibration/chessboards" -o "$DATA/udacity_K.txt"
  "$PY" - "$SHARED" "$R" "$DATA/udacity_K.txt" <<'PYEOF'
import os, shutil, sys, warnings
import cv2
from dlnet_cli.geometry.camera import Intrinsics, intrinsics_from_fov
from dlnet_cli.io.intrinsics import write_intrinsics
shared, R, uk = sys.argv[1:4]
warnings.simplefilter("ignore")
clips = {"solidWhiteRight": f"{shared}/data/udacity-lanelines/solidWhiteRight.mp4",
         "udacity_test_video": f"{shared}/data/udacity-calibration/test_video.mp4"}
for name, video in clips.items():
    out = f"{R}/{name}_frames"
    os.makedirs(out, exist_ok=True)
    cap, i = cv2.VideoCapture(video), 0
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        cv2.imwrite(f"{out}/{i:06d}.png", bgr)
        i += 1
    if name == "solidWhiteRight":
        k = intrinsics_from_fov(960, 540, 60.0)
        write_intrinsics(f"{out}/K.txt", Intrinsics(fx=k.fx, fy=k.fy, cx=479.5, cy=269.5, width=960, height=540))
    else:
        shutil.copy(uk, f"{out}/K.txt")
PYEOF
fi

# stage 1: depth net only, supervised (scale-invariant log loss + sky to the max depth), from the bundled weights
if has stage1; then
  OMP_WAIT_POLICY=PASSIVE "${DLNET[@]}" train "$DATA"/v2_0?? "$DATA"/street_0?? \
    --init "$REPO/weights/dlnet-ll-416x128.safetensors" --out "$DATA/runs/v2_stage1" --size 416x128 --variant LL \
    --batch 8 --lr 2e-4 --seed 0 --depth-supervision 1.0 --sky-supervision 0.2 --no-photometric \
    --val "$DATA/val_900" "$DATA/val_901" --val-every 100 --checkpoint-every 50 --time-budget 32 --workers 1 --quiet
fi

# stage B: self-supervised on the v2 drives + the real Udacity clips (x4 / x3), 0.3 depth supervision on synth
if has stageB; then
  R="$DATA/real"
  OMP_WAIT_POLICY=PASSIVE "${DLNET[@]}" train "$DATA"/v2_0?? \
    "$R/solidWhiteRight_frames" "$R/solidWhiteRight_frames" "$R/solidWhiteRight_frames" "$R/solidWhiteRight_frames" \
    "$R/udacity_test_video_frames" "$R/udacity_test_video_frames" "$R/udacity_test_video_frames" \
    --init "$REPO/weights/dlnet-ll-416x128.safetensors" --out "$DATA/runs/v2_stageB" --batch 4 --lr 1e-4 --seed 1 \
    --depth-supervision 0.3 --sky-supervision 0.05 --val "$DATA/val_900" --val-every 100 --checkpoint-every 25 \
    --time-budget 15 --workers 0 --quiet
fi

if has eval; then
  for run in v2_stage1 v2_stageB; do
    [[ -f "$DATA/runs/$run/weights.safetensors" ]] || continue
    echo "== $run"
    SETS=real bash "$REPO/scripts/eval_depth_targets.sh" "$DATA/runs/$run/weights.safetensors"
  done
fi

#!/usr/bin/env bash
# Recipe of the bundled default weights weights/dlnet-ll-416x128.safetensors (LL, 416x128), as it was run on a
# 2-core CPU (no GPU): 72 minutes of training (stage 1 50 min, stage 2 22 min: STAGE1_MIN, STAGE2_MIN) plus a few
# minutes of rendering, export and evaluation. See weights/README.md (the model card) and docs/training.md.
#
#   bash scripts/train_default_weights.sh            # everything: data, stage 1, stage 2, fp16 export, evaluation
#   STEPS="stage2 export" bash scripts/train_default_weights.sh   # only some steps
#
# Data and runs go to $DATA (default /work/traindata, outside the repository). Seeds >= 1000 are never trained or
# tuned on: seed 500 is the validation drive, seed 1001 is generated only by the `eval` step.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${DATA:-/work/traindata}"
SHARED="${SHARED:-$REPO/../shared}"
PY="${PY:-$REPO/.venv/bin/python}"
DLNET=("$PY" -m dlnet_cli)
STEPS="${STEPS:-data stage1 stage2 export eval}"
STAGE1_MIN="${STAGE1_MIN:-50}"   # --time-budget of stage 1 (minutes)
STAGE2_MIN="${STAGE2_MIN:-22}"   # --time-budget of stage 2 (minutes)
mkdir -p "$DATA/logs" "$DATA/runs"
has() { [[ " $STEPS " == *" $1 "* ]]; }

# ---------------------------------------------------------------------------------------------------- data
if has data; then
  # 24 training drives (seeds 1-24), 80 frames each at 10 fps, speeds 6-15 m/s, camera heights 1.40-1.80 m
  for i in $(seq 1 24); do
    speed=$(awk -v i="$i" 'BEGIN{printf "%.1f", 6 + (i*37 % 10)}')
    height=$(awk -v i="$i" 'BEGIN{printf "%.2f", 1.40 + (i*7 % 9)*0.05}')
    "${DLNET[@]}" synth "$DATA/synth_$(printf %03d "$i")" --frames 80 --seed "$i" --size 416x128 \
      --speed "$speed" --height "$height" --fps 10 --scene street
  done
  # validation drive (not trained on)
  "${DLNET[@]}" synth "$DATA/synth_500" --frames 60 --seed 500 --size 416x128 --speed 10 --height 1.65 --fps 10 --scene street
  # real clips, each in a folder with its K.txt beside it
  mkdir -p "$DATA/real/solidWhiteRight" "$DATA/real/udacity_test_video"
  ln -sf "$SHARED/data/udacity-lanelines/solidWhiteRight.mp4" "$DATA/real/solidWhiteRight/solidWhiteRight.mp4"
  ln -sf "$SHARED/data/udacity-calibration/test_video.mp4" "$DATA/real/udacity_test_video/test_video.mp4"
  "${DLNET[@]}" calibrate "$SHARED/data/udacity-calibration/chessboards" -o "$DATA/udacity_K.txt"
  cp "$DATA/udacity_K.txt" "$DATA/real/udacity_test_video/K.txt"
  # solidWhiteRight: no calibration known; a 60 degree horizontal field of view (fx = fy = 831.4 px at 960x540)
  "$PY" - "$DATA/real/solidWhiteRight/K.txt" <<'PYEOF'
import sys, warnings
from dlnet_cli.geometry.camera import Intrinsics, intrinsics_from_fov
from dlnet_cli.io.intrinsics import write_intrinsics
warnings.simplefilter("ignore")
k = intrinsics_from_fov(960, 540, 60.0)
write_intrinsics(sys.argv[1], Intrinsics(fx=k.fx, fy=k.fy, cx=479.5, cy=269.5, width=960, height=540))
PYEOF
fi

# ---------------------------------------------------------------------------------------------------- stage 1
# Supervised (+ the paper's self-supervised terms, which also train the pose net) on the 24 synthetic drives:
# W = 1 x scale-invariant log loss on the GT depth. batch 4, Adam 2e-4, fp32 (bf16 autocast measured 2x slower
# per sample on this CPU, no AVX-512 BF16).
if has stage1; then
  "${DLNET[@]}" train "$DATA"/synth_0?? \
    --out "$DATA/runs/stage1" --size 416x128 --variant LL --batch 4 --lr 2e-4 --seed 0 \
    --depth-supervision 1.0 --val "$DATA/synth_500" --val-every 100 --checkpoint-every 50 \
    --time-budget "$STAGE1_MIN" --workers 1 --quiet 2>&1 | tee -a "$DATA/logs/stage1.log"
fi

# ---------------------------------------------------------------------------------------------------- stage 2
# A new run initialised from stage 1 (`--init`: its networks, a fresh Adam and schedule): self-supervised on the
# synthetic drives + the two real clips (their frames as image folders with K.txt, each listed 3 times so that ~29%
# of the snippets are real), keeping W = 0.3 depth supervision on the synthetic samples; Adam 1e-4, batch 4. (The
# bundled weights' stage 2 was started from Python with the same Trainer before `--init` existed; the two give
# bit-identical weights: checked on a short run.)
if has stage2; then
  R="$DATA/real"
  for name in solidWhiteRight:solidWhiteRight/solidWhiteRight.mp4 udacity_test_video:udacity_test_video/test_video.mp4; do
    "$PY" - "$R/${name#*:}" "$R/${name%%:*}_frames" <<'PYEOF'
import os, shutil, sys
import cv2
video, out = sys.argv[1], sys.argv[2]
os.makedirs(out, exist_ok=True)
cap, i = cv2.VideoCapture(video), 0
while True:
    ok, bgr = cap.read()
    if not ok:
        break
    cv2.imwrite(f"{out}/{i:06d}.png", bgr)
    i += 1
shutil.copy(os.path.join(os.path.dirname(video), "K.txt"), os.path.join(out, "K.txt"))
PYEOF
  done
  OMP_WAIT_POLICY=PASSIVE "${DLNET[@]}" train "$DATA"/synth_0?? \
    "$R/solidWhiteRight_frames" "$R/solidWhiteRight_frames" "$R/solidWhiteRight_frames" \
    "$R/udacity_test_video_frames" "$R/udacity_test_video_frames" "$R/udacity_test_video_frames" \
    --init "$DATA/runs/stage1/weights.safetensors" --out "$DATA/runs/stage2" --batch 4 --lr 1e-4 --seed 1 \
    --depth-supervision 0.3 --val "$DATA/synth_500" --val-every 100 --checkpoint-every 50 \
    --time-budget "$STAGE2_MIN" --workers 0 --quiet 2>&1 | tee -a "$DATA/logs/stage2.log"
fi

# ---------------------------------------------------------------------------------------------------- export
# The bundled file: stage-2 weights stored as float16 (kept only if AbsRel moves by < 0.001 vs float32; see eval).
if has export; then
  for dt in float32 float16; do
    "$PY" "$REPO/scripts/cast_weights.py" "$DATA/runs/stage2/weights.safetensors" "$DATA/export_$dt.safetensors" \
      "$dt" "scripts/train_default_weights.sh (stage 1 supervised synth, stage 2 self-supervised synth + udacity clips)"
  done
  cp "$DATA/export_float16.safetensors" "$REPO/weights/dlnet-ll-416x128.safetensors"
  chmod 644 "$REPO/weights/dlnet-ll-416x128.safetensors"
fi

# ---------------------------------------------------------------------------------------------------- eval
# Seed 1001 (>= 1000: never trained or tuned on), generated only here.
if has eval; then
  W="${WEIGHTS:-$REPO/weights/dlnet-ll-416x128.safetensors}"
  E="$DATA/eval"; mkdir -p "$E"
  "${DLNET[@]}" synth "$DATA/eval_1001" --frames 60 --seed 1001 --size 416x128 --scene street
  "${DLNET[@]}" eval depth --weights "$W" --images "$DATA/eval_1001/frames" --gt "$DATA/eval_1001/gt/depth" \
    --protocol none --json > "$E/depth_1001.json"
  # KITTI object frame 000000: Velodyne projected through Tr_velo_to_cam, R0_rect, P2 (sparse GT, 16-bit PNG)
  mkdir -p "$DATA/kitti_eval/gt"
  "$PY" - "$SHARED/data/kitti-object-lidar" "$DATA/kitti_eval/gt/000000.png" <<'PYEOF'
import sys
import cv2
from dlnet_cli.io.kitti import load_velodyne, object_calibration, project_velodyne
from dlnet_cli.io.depthmaps import write_depth_png16
r, out = sys.argv[1], sys.argv[2]
h, w = cv2.imread(f"{r}/image_2/000000.png").shape[:2]
d = project_velodyne(load_velodyne(f"{r}/velodyne/000000.bin"), object_calibration(f"{r}/calib/000000.txt"), (w, h))
write_depth_png16(out, d)
PYEOF
  "${DLNET[@]}" eval depth --weights "$W" --images "$SHARED/data/kitti-object-lidar/image_2" \
    --gt "$DATA/kitti_eval/gt" --protocol eigen --json > "$E/depth_kitti_object_000000.json"
  # trajectory with metric scale from the GPS speed
  "${DLNET[@]}" reconstruct "$DATA/eval_1001/video.mp4" -K "$DATA/eval_1001/K.txt" --gps "$DATA/eval_1001/gps.csv" \
    --gt-poses "$DATA/eval_1001/gt/poses_tum.txt" --weights "$W" -o "$E/recon_1001"
  for align in se3 sim3; do
    "${DLNET[@]}" eval trajectory "$E/recon_1001/trajectory_tum.txt" "$DATA/eval_1001/gt/poses_tum.txt" \
      --align "$align" --json > "$E/trajectory_1001_$align.json"
  done
  # real clips, qualitatively
  "${DLNET[@]}" depth "$SHARED/data/udacity-lanelines/solidWhiteRight.mp4" --fov 60 --weights "$W" \
    -o "$E/depth_solidWhiteRight" --format png,mp4
  "${DLNET[@]}" depth "$SHARED/data/udacity-calibration/test_video.mp4" -K "$DATA/udacity_K.txt" --weights "$W" \
    -o "$E/depth_udacity_test_video" --format png,mp4
fi

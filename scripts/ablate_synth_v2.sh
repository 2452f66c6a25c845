#!/usr/bin/env bash
# Synth-v2 ablations of the model card (issue "real-scene depth", item 3): what traffic, photo textures, camera
# randomisation (FOV, height, tilt, principal point, lens distortion) and the sky term each do to real-frame depth.
# Every run starts from the bundled weights and gets the same budget (--max-steps x --batch samples, the supervised
# stage-1 recipe of scripts/train_weights_v2.sh); only the training drives (or the sky weight) differ.
#
#   bash scripts/ablate_synth_v2.sh                  # render, train the five runs, print one table
#   STEPS=300 DRIVES=16 bash scripts/ablate_synth_v2.sh
#   RUNS="full no_traffic" bash scripts/ablate_synth_v2.sh
#
# Chosen on kitti-object-val (real scenes) and the synthetic validation drives 900 / 901; kitti-raw-seq is printed
# beside them as the zero-shot measurement and never chosen by. Never train or tune on seeds >= 1000.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DATA="${DATA:-/work/traindata}"
SHARED="${SHARED:-$REPO/../shared}"
PY="${PY:-$REPO/.venv/bin/python}"
DLNET=("$PY" -m dlnet_cli)
STEPS="${STEPS:-150}"
BATCH="${BATCH:-8}"
DRIVES="${DRIVES:-16}"
RUNS="${RUNS:-full no_traffic no_textures no_camera no_sky}"
SEED="${SEED:-0}"   # training seed (data order, augmentation); runs of another seed are named RUN_sSEED
ABL="$DATA/ablation"
mkdir -p "$ABL" "$DATA/textures"
ln -sf "$SHARED/data/udacity-lanelines/solidWhiteRight.mp4" "$SHARED/data/udacity-calibration/test_video.mp4" \
  "$DATA/textures/"

flags() {  # the dlnet synth options of a variant's drive $2 (odd seeds textured, except without textures)
  case "$1" in
    full | no_sky) (( $2 % 2 == 1 )) && echo "--textures $DATA/textures" ;;
    no_traffic) echo "--no-traffic"; (( $2 % 2 == 1 )) && echo "--textures $DATA/textures" ;;
    no_textures) ;;
    no_camera) echo "--no-camera-randomisation --no-distortion"; (( $2 % 2 == 1 )) && echo "--textures $DATA/textures" ;;
  esac
}
drives_of() {  # the variant whose drives a run trains on (no_sky trains on full's drives)
  [[ "$1" == no_sky ]] && echo full || echo "$1"
}

for s in 900 901; do
  [[ -f "$DATA/val_$s/meta.json" ]] || "${DLNET[@]}" synth "$DATA/val_$s" --frames 40 --seed "$s" --size 416x128 \
    --speed 10 --scene mixed >/dev/null
done
for run in $RUNS; do
  v="$(drives_of "$run")"
  for i in $(seq 1 "$DRIVES"); do
    d="$ABL/${v}_$(printf %03d "$i")"
    [[ -f "$d/meta.json" ]] && continue
    speed=$(awk -v i="$i" 'BEGIN{printf "%.1f", 6 + (i*37 % 13)}')
    # shellcheck disable=SC2046
    "${DLNET[@]}" synth "$d" --frames 60 --seed "$i" --size 416x128 --speed "$speed" --scene mixed \
      $(flags "$v" "$i") >/dev/null
  done
done

name() { [[ "$SEED" == 0 ]] && echo "$1" || echo "${1}_s$SEED"; }
for run in $RUNS; do
  out="$ABL/runs/$(name "$run")"
  [[ -f "$out/weights.safetensors" ]] && continue
  sky=0.2
  [[ "$run" == no_sky ]] && sky=0
  v="$(drives_of "$run")"
  OMP_WAIT_POLICY=PASSIVE "${DLNET[@]}" train "$ABL/${v}"_??? --init "$REPO/weights/dlnet-ll-416x128.safetensors" \
    --out "$out" --batch "$BATCH" --lr 2e-4 --seed "$SEED" --depth-supervision 1.0 --sky-supervision "$sky" \
    --no-photometric --max-steps "$STEPS" --checkpoint-every "$STEPS" --workers 1 --quiet
done

ev() {  # weights name images gt protocol [options]
  "${DLNET[@]}" eval depth --weights "$1" --images "$3" --gt "$4" --gt-scale 256 --protocol "$5" "${@:6}" --json \
    > "$ABL/eval_$2.json"
}
printf '| run | steps x batch | kitti-object-val AbsRel / d1 | synthetic val 900 / 901 AbsRel | kitti-raw-seq AbsRel / d1 (zero-shot) |\n'
printf '|---|---|---|---|---|\n'
for r in bundled $RUNS; do
  run="$r"; [[ "$r" == bundled ]] || run="$(name "$r")"
  w="$ABL/runs/$run/weights.safetensors"
  [[ "$run" == bundled ]] && w="$REPO/weights/dlnet-ll-416x128.safetensors"
  [[ -f "$w" ]] || continue
  ev "$w" "${run}_objval" "$SHARED/data/kitti-object-val/image_2" "$SHARED/data/kitti-object-val/gt_depth" eigen
  ev "$w" "${run}_rawseq" "$SHARED/data/kitti-raw-seq/image_02" "$SHARED/data/kitti-raw-seq/gt_depth" eigen
  for s in 900 901; do
    ev "$w" "${run}_val$s" "$DATA/val_$s/frames" "$DATA/val_$s/gt/depth" none -K "$DATA/val_$s/K.txt"
  done
  "$PY" - "$ABL" "$run" "$([[ "$run" == bundled ]] && echo - || echo "$STEPS x $BATCH")" <<'PYEOF'
import json, sys
abl, run, budget = sys.argv[1:4]
m = {k: json.load(open(f"{abl}/eval_{run}_{k}.json")) for k in ("objval", "rawseq", "val900", "val901")}
print(f"| {run} | {budget} | {m['objval']['abs_rel']:.3f} / {m['objval']['a1']:.3f} | "
      f"{m['val900']['abs_rel']:.3f} / {m['val901']['abs_rel']:.3f} | "
      f"{m['rawseq']['abs_rel']:.3f} / {m['rawseq']['a1']:.3f} |")
PYEOF
done

#!/usr/bin/env bash
# The depth targets of the model card, measured with `dlnet eval depth` (median-scaled; Eigen crop and 80 m cap for
# KITTI, `--protocol none` for the synthetic drives). Prints one markdown table. A few minutes on 2 CPU cores (three
# KITTI sets and 20 synthetic drives of 40 frames, rendered into $DATA/eval on first use).
#
#   bash scripts/eval_depth_targets.sh [WEIGHTS]        # default: the bundled weights
#   SETS="real" bash scripts/eval_depth_targets.sh      # only the real KITTI sets (real | synth | all)
#
# kitti-raw-seq is a zero-shot measurement: never train or tune on it. Synthetic seeds 1000-1009 are evaluation
# drives (rendered here, 40 frames at 416x128, `--scene street` and `--scene mixed`): never train on them.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
SHARED="${SHARED:-$REPO/../shared}"
PY="${PY:-$REPO/.venv/bin/python}"
DATA="${DATA:-/work/traindata}"
SETS="${SETS:-all}"
W="${1:-}"
WOPT=()
[[ -n "$W" ]] && WOPT=(--weights "$W")
OUT="$(mktemp -d)"
trap 'rm -rf "$OUT"' EXIT
ev() {  # name images gt protocol [eval options, e.g. -K K.txt]
  "$PY" -m dlnet_cli eval depth "${WOPT[@]}" --images "$2" --gt "$3" --gt-scale 256 --protocol "$4" "${@:5}" --json \
    > "$OUT/$1.json"
}
if [[ "$SETS" == all || "$SETS" == real ]]; then
  ev kitti-raw-seq "$SHARED/data/kitti-raw-seq/image_02" "$SHARED/data/kitti-raw-seq/gt_depth" eigen
  ev kitti-object-val "$SHARED/data/kitti-object-val/image_2" "$SHARED/data/kitti-object-val/gt_depth" eigen
  ev kitti-object-lidar-000000 "$SHARED/data/kitti-object-lidar/image_2" "$SHARED/data/kitti-object-lidar/gt_depth" eigen
fi
if [[ "$SETS" == all || "$SETS" == synth ]]; then
  for scene in street mixed; do
    for seed in $(seq 1000 1009); do
      d="$DATA/eval/${scene}_$seed"
      [[ -f "$d/meta.json" ]] || "$PY" -m dlnet_cli synth "$d" --frames 40 --seed "$seed" --size 416x128 \
        --scene "$scene" >/dev/null 2>&1
      ev "synth-${scene}-$seed" "$d/frames" "$d/gt/depth" none -K "$d/K.txt"  # v2 frames carry lens distortion
    done
  done
fi
"$PY" - "$OUT" <<'PYEOF'
import json, pathlib, sys
rows = {}
for f in sorted(pathlib.Path(sys.argv[1]).glob("*.json")):
    d = json.loads(f.read_text())
    rows[f.stem] = d.get("metrics", d)
print("| set | AbsRel | SqRel | RMSE (m) | delta<1.25 |")
print("|---|---|---|---|---|")
for scene in ("street", "mixed"):
    keys = [k for k in rows if k.startswith(f"synth-{scene}-")]
    if keys:
        drives = [rows.pop(k) for k in keys]
        m = {c: sum(d[c] for d in drives) / len(drives) for c in ("abs_rel", "sq_rel", "rmse", "a1")}
        rows[f"synth {scene} seeds 1000-1009 (mean of {len(keys)})"] = m
for k, m in rows.items():
    print(f"| {k} | {m['abs_rel']:.3f} | {m['sq_rel']:.3f} | {m['rmse']:.3f} | {m['a1']:.3f} |")
PYEOF

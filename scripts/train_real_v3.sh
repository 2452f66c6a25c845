#!/usr/bin/env bash
# Bundled weights on real drives: `dlnet train` from the bundled file on the three real KITTI drives of
# ../shared/data/kitti-drives and the two real Udacity clips (frozen auto-mask, triangulated sparse depth), with
# synthetic v2 mixed and v1 street drives with GT depth as replay, in chunks. A chunk of 150 min: 150 min.
#
#   bash scripts/train_real_v3.sh data           # about 3 min: synthetic drives, Udacity clips with their K.txt
#   bash scripts/train_real_v3.sh chunk [MIN]    # one chunk of MIN minutes (default 150): sub-chunks of SUB minutes
#                                                # (default 30), each resumed exactly, each scored on kitti-object-val
#                                                # and the synthetic validation drives; one that beats the candidate on
#                                                # the first and keeps the second within 0.02 of the bundled file
#                                                # becomes the candidate (fp16, CANDIDATE)
#   bash scripts/train_real_v3.sh score [W]      # the ship rule's numbers for W (default: the candidate)
#
# On the same machine `chunk` resumes the run exactly (`--resume`); on a fresh machine (no run folder) it warm-starts
# a new run from $CANDIDATE (or the bundled file) with a fresh optimizer. CPU: one training thread (THREADS=1) so the
# other core stays free; a GPU box: DEVICE=cuda BATCH=12 THREADS=8 (the CPU path does not depend on it).
# Validation (chooses): kitti-object-val and synthetic seeds 900-909 (street and mixed). Reported after the choice,
# never chosen by: kitti-raw-seq, synthetic seeds 1000-1009. Never train on kitti-raw-seq or kitti-odometry-turn.
set -euo pipefail
REPO="${REPO:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}"  # a copy run elsewhere: REPO=...
SHARED="${SHARED:-$REPO/../shared}"
PY="${PY:-$REPO/.venv/bin/python}"
DATA="${DATA:-/work/traindata}"
RUN="${RUN:-$DATA/runs/real_v3}"
CANDIDATE="${CANDIDATE:-$DATA/real_v3_candidate.safetensors}"
BUNDLED="$REPO/weights/dlnet-ll-416x128.safetensors"
THREADS="${THREADS:-1}"
BATCH="${BATCH:-4}"
DEVICE="${DEVICE:-cpu}"
SUB="${SUB:-30}"
DLNET=("$PY" -m dlnet_cli)
MODE="${1:-}"
export OMP_NUM_THREADS="$THREADS" OMP_WAIT_POLICY=PASSIVE
K_DRIVES="$SHARED/data/kitti-drives"
OBJVAL="$SHARED/data/kitti-object-val"

objval() {  # weights -> kitti-object-val "abs_rel a1"
  "${DLNET[@]}" eval depth --weights "$1" --images "$OBJVAL/image_2" --gt "$OBJVAL/gt_depth" --gt-scale 256 \
    --protocol eigen --json | "$PY" -c 'import json,sys; m=json.load(sys.stdin); m=m.get("metrics", m); print("%.4f %.4f" % (m["abs_rel"], m["a1"]))'
}

synth_val() {  # weights -> "street_absrel mixed_absrel": means over the validation drives 900-909 of each scene
  "$PY" - "$1" "$DATA/val" <<'PYEOF'
import sys, warnings
from dlnet_cli.evaluate.depth import evaluate_depth, folder_samples, network_predictor
from dlnet_cli.io.intrinsics import load_intrinsics
warnings.simplefilter("ignore")
w, root = sys.argv[1:3]
means = []
for scene in ("street", "mixed"):
    vals = []
    for s in range(900, 910):
        d = f"{root}/{scene}_{s}"
        pred, _ = network_predictor(w, intrinsics=load_intrinsics(f"{d}/K.txt"))  # v2 frames carry distortion
        rep = evaluate_depth(folder_samples(f"{d}/frames", f"{d}/gt/depth"), pred, protocol="none")
        vals.append(rep.summary["abs_rel"])
    means.append(sum(vals) / len(vals))
print(" ".join(f"{m:.4f}" for m in means))
PYEOF
}

if [[ "$MODE" == data ]]; then
  mkdir -p "$DATA/real"
  # 16 synthetic v2 drives (training seeds 101-116: mixed scenes with traffic, 6-15 m/s), 60 frames each
  for i in $(seq 101 116); do
    d="$DATA/v3_synth_$i"
    [[ -f "$d/meta.json" ]] || "${DLNET[@]}" synth "$d" --frames 60 --seed "$i" --size 416x128 \
      --speed "$(awk -v i="$i" 'BEGIN{printf "%.1f", 6 + (i*37 % 10)}')" --scene mixed >/dev/null
  done
  # 8 synthetic v1 street drives (training seeds 1-8, the bundled file's world: 6-15 m/s, camera 1.40-1.80 m), so
  # that the real clips do not cost the synthetic street depth the ship rule guards
  for i in $(seq 1 8); do
    d="$DATA/v3_street_00$i"
    [[ -f "$d/meta.json" ]] || "${DLNET[@]}" synth "$d" --frames 60 --seed "$i" --size 416x128 --scene street \
      --speed "$(awk -v i="$i" 'BEGIN{printf "%.1f", 6 + (i*37 % 10)}')" \
      --height "$(awk -v i="$i" 'BEGIN{printf "%.2f", 1.40 + (i*7 % 9) * 0.05}')" >/dev/null
  done
  for s in $(seq 900 909); do  # validation drives (never trained on)
    for scene in street mixed; do
      d="$DATA/val/${scene}_$s"
      [[ -f "$d/meta.json" ]] || "${DLNET[@]}" synth "$d" --frames 40 --seed "$s" --size 416x128 --scene "$scene" \
        >/dev/null
    done
  done
  # the Udacity clips with a K.txt beside them (chessboard calibration; a 60 degree FOV guess for solidWhiteRight)
  mkdir -p "$DATA/real/solidWhiteRight" "$DATA/real/test_video"
  ln -sf "$SHARED/data/udacity-lanelines/solidWhiteRight.mp4" "$DATA/real/solidWhiteRight/video.mp4"
  ln -sf "$SHARED/data/udacity-calibration/test_video.mp4" "$DATA/real/test_video/video.mp4"
  [[ -f "$DATA/real/test_video/K.txt" ]] || "${DLNET[@]}" calibrate "$SHARED/data/udacity-calibration/chessboards" \
    -o "$DATA/real/test_video/K.txt"
  "$PY" - "$DATA/real/solidWhiteRight/K.txt" <<'PYEOF'
import sys, warnings
from dlnet_cli.geometry.camera import intrinsics_from_fov
from dlnet_cli.io.intrinsics import write_intrinsics
warnings.simplefilter("ignore")  # the guess's warning: the clip's known lack of calibration
write_intrinsics(sys.argv[1], intrinsics_from_fov(960, 540, 60.0))
PYEOF
  exit 0
fi

if [[ "$MODE" == chunk ]]; then
  MIN="${2:-150}"
  START=$SECONDS
  mkdir -p "$DATA/logs"
  TABLE="$DATA/logs/real_v3_chunks.tsv"
  [[ -f "$TABLE" ]] || printf 'time\trun\tstep\tsamples\twall_s\tcpu\tobjval_absrel\tobjval_a1\tsynth_street\tsynth_mixed\tcandidate\n' > "$TABLE"
  CPU="$(lscpu | sed -n 's/^Model name: *//p' | head -1)"
  # x2 on the short clips so that each real drive weighs about the same
  DATA_ARGS=("$K_DRIVES/residential/video.mp4" "$K_DRIVES/rural/video.mp4" "$K_DRIVES/city/video.mp4"
    "$K_DRIVES/city/video.mp4" "$DATA/real/solidWhiteRight/video.mp4" "$DATA/real/test_video/video.mp4"
    "$DATA/real/test_video/video.mp4" "$DATA"/v3_synth_1?? "$DATA"/v3_street_00?)
  best="$(cat "$CANDIDATE.score" 2>/dev/null || objval "$BUNDLED" | cut -d' ' -f1)"
  # the ship rule's synthetic side: the bundled file's validation means (computed once)
  if [[ ! -s "$DATA/logs/bundled_synth_val.txt" ]]; then
    synth_val "$BUNDLED" > "$DATA/logs/bundled_synth_val.tmp" && mv "$DATA/logs/bundled_synth_val.tmp" \
      "$DATA/logs/bundled_synth_val.txt"
  fi
  read -r ref_street ref_mixed < "$DATA/logs/bundled_synth_val.txt"
  while (( SECONDS - START < MIN * 60 - 60 )); do
    left=$(( (MIN * 60 - (SECONDS - START)) / 60 ))
    budget=$(( left < SUB ? left : SUB ))
    t0=$SECONDS
    if [[ -f "$RUN/run.json" || -d "$RUN/checkpoints" ]]; then
      "${DLNET[@]}" train "${DATA_ARGS[@]}" --resume "$RUN" --time-budget "$budget" --workers 0 --device "$DEVICE" \
        --quiet
    else
      init="${INIT:-$BUNDLED}"; [[ -z "${INIT:-}" && -f "$CANDIDATE" ]] && init="$CANDIDATE"  # INIT=W: start there
      "${DLNET[@]}" train "${DATA_ARGS[@]}" \
        --init "$init" --out "$RUN" --batch "$BATCH" --lr 1e-4 --seed 3 --depth-supervision 0.3 \
        --sky-supervision 0.05 --outlier-mask 3 --skip-static 0.01 --frozen-mask --sparse-depth 0.05 \
        --val "$DATA/val/mixed_900" --val-every 250 \
        --checkpoint-every 100 --time-budget "$budget" --workers 0 --device "$DEVICE" --quiet
    fi
    step="$("$PY" -c 'import json,sys; r=[json.loads(l) for l in open(sys.argv[1]) if "\"loss\"" in l]; print(r[-1]["step"] if r else 0)' "$RUN/log.jsonl")"
    read -r ar a1 < <(objval "$RUN/weights.safetensors")
    read -r street mixed < <(synth_val "$RUN/weights.safetensors")
    took=""
    # a candidate beats the last one on kitti-object-val and keeps the synthetic validation within 0.02 of the
    # bundled file (the ship rule's second half), so a committed candidate is always shippable on that side
    if "$PY" -c "import sys; sys.exit(0 if $ar < $best and $street <= $ref_street + 0.02 and \
        $mixed <= $ref_mixed + 0.02 else 1)"; then
      "$PY" "$REPO/scripts/cast_weights.py" "$RUN/weights.safetensors" "$CANDIDATE.tmp" float16 \
        scripts/train_real_v3.sh && mv "$CANDIDATE.tmp" "$CANDIDATE"
      echo "$ar" > "$CANDIDATE.score"; best="$ar"; took="yes"
    fi
    printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$(date -u +%FT%TZ)" "$(basename "$RUN")" "$step" \
      "$((step * BATCH))" "$((SECONDS - t0))" "$CPU" "$ar" "$a1" "$street" "$mixed" "$took" | tee -a "$TABLE"
  done
  exit 0
fi

if [[ "$MODE" == score ]]; then
  W="${2:-$CANDIDATE}"
  echo "kitti-object-val (AbsRel delta1): $(objval "$W")"
  echo "synthetic 900-909 street, mixed (AbsRel means): $(synth_val "$W")"
  exit 0
fi
echo "usage: train_real_v3.sh data | chunk [MINUTES] | score [WEIGHTS]" >&2
exit 2

"""A/B of the final refit's step lengths on one adaptation: A = the network's own lengths (session 8), B = the
lengths the video proves (:mod:`dlnet_cli.adapt.step_lengths`, the default).

One ``dlnet adapt`` run; at its final refit the pose network is snapshotted, refit with A and saved to
``OUT/A.safetensors``, put back, refit with B, and the run goes on to write ``OUT/adapt`` (its weights are B).
Score both with ``dlnet reconstruct ... --weights OUT/A.safetensors`` / ``OUT/adapt/weights.safetensors`` and
``dlnet eval trajectory``.

    python scripts/refit_lengths_ab.py DRIVE/frames DRIVE/K.txt OUT [--minutes 5] [--fps 10]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import dlnet_cli.adapt.pose_refit as pose_refit
import dlnet_cli.adapt.run as run
from dlnet_cli.adapt.guard import pose_state
from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.models.weights import save_weights


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("frames", type=Path)
    ap.add_argument("intrinsics", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--fps", type=float, default=10.0)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    refit, proven = pose_refit.refit_pose_head, pose_refit.proven_lengths

    def both(trainer, video, gps, *a, **k):
        saved = pose_state(trainer)
        pose_refit.proven_lengths = lambda tr, v, sn, *a: (np.full((len(sn), 2), np.nan), None)
        rec_a = refit(trainer, video, gps, *a, **k)
        save_weights(args.out / "A.safetensors", trainer.model_cfg, trainer.depth_net, trainer.pose_net,
                     {"note": "refit with the network's own step lengths"})
        trainer.pose_net.load_state_dict(saved)
        pose_refit.proven_lengths = proven
        rec_b = refit(trainer, video, gps, *a, **k)
        (args.out / "refits.json").write_text(json.dumps({"A": rec_a, "B": rec_b}, indent=1, default=str))
        print("A:", rec_a.get("fitted"), rec_a.get("kept"), rec_a.get("reason", ""))
        print("B:", rec_b.get("fitted"), rec_b.get("kept"), rec_b.get("reason", ""), rec_b.get("step_lengths"))
        return rec_b

    run.refit_pose_head = both
    req = run.AdaptRequest(input=args.frames, out=args.out / "adapt", intrinsics=load_intrinsics(args.intrinsics),
                           fps=args.fps, options=AdaptOptions(minutes=args.minutes), progress=False)
    s = run.run_adaptation(req).summary
    print("guard:", s["guard"]["decision"], "| pose network:", s["pose_network"]["pose_network"])


if __name__ == "__main__":
    main()

"""Refit the pose head of saved adapted weights with this version's final refit (``dlnet_cli.adapt.pose_refit``).

The refit is a weakly pulled ridge fit of the last layer on the video's own snippets, so refitting weights that
``dlnet adapt`` already refit gives what this version's refit would have made of the same adapted networks: an A/B of
the refit alone, without a new 5-minute adaptation. Writes OUT (weights) and prints the refit's record.

    python scripts/refit_again.py RUN/weights.safetensors DRIVE/frames DRIVE/K.txt OUT.safetensors [--fps 10]
        [--tolerance 0]

``--tolerance inf`` keeps the refit even where the photometric check would undo it (the check compares with the
weights given, which were refit once already).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.adapt.pose_refit import refit_pose_head
from dlnet_cli.adapt.snippets import plan_snippets
from dlnet_cli.adapt.video import load_video, open_video
from dlnet_cli.config import TrainConfig
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.models.weights import load_weights, save_weights
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.trainer import Trainer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", type=Path)
    ap.add_argument("frames", type=Path)
    ap.add_argument("intrinsics", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--tolerance", type=float, default=0.0)
    args = ap.parse_args()
    model = load_weights(args.weights)
    src = open_video(args.frames, args.fps)
    pre = Preprocessor((src.width, src.height), (model.cfg.width, model.cfg.height), load_intrinsics(args.intrinsics))
    opts = AdaptOptions()
    video = load_video(src, pre, opts.max_stride, opts.max_snippets)
    train = SnippetDataset([video.sequence], plan_snippets(video, opts, None).train,
                           (model.cfg.width, model.cfg.height), augment=False)
    trainer = Trainer(model.cfg, TrainConfig(batch=2), train, args.out.with_suffix(".run"), workers=0)
    trainer.load_networks(model)
    rec = refit_pose_head(trainer, video, None, tolerance=args.tolerance)
    keys = ("fitted", "kept", "reason", "vehicle_motion", "step_lengths", "check")
    print(json.dumps({k: rec.get(k) for k in keys}, default=str))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_weights(args.out, trainer.model_cfg, trainer.depth_net, trainer.pose_net,
                 {"note": f"pose head refit again from {args.weights}"})


if __name__ == "__main__":
    main()

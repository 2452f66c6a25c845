"""The ``run.json`` of an adaptation run (:func:`adapt_summary`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dlnet_cli.adapt.guard import GuardDecision, HeldOut
from dlnet_cli.adapt.loop import LoopResult
from dlnet_cli.adapt.replay import Replay
from dlnet_cli.adapt.snippets import SnippetPlan
from dlnet_cli.adapt.video import VideoFrames
from dlnet_cli.inference.preprocess import Preprocessor

if TYPE_CHECKING:
    from dlnet_cli.adapt.run import AdaptRequest


def holdout_steps(plan: SnippetPlan) -> np.ndarray:
    """GPS meters (N, 2) of the held-out snippets' two steps (NaN without GPS)."""
    return np.array([plan.steps_m.get(s.target, (math.nan, math.nan)) for s in plan.holdout], dtype=np.float64).reshape(
        -1, 2
    )


def _held(h: HeldOut | None, steps: np.ndarray) -> dict | None:
    if h is None:
        return None
    d = {"photometric_error": h.error, "per_snippet": [round(e, 6) for e in h.per_snippet]}
    if len(h.norms):
        d["translation_norm_median"] = float(np.median(h.norms))
        d["translation_scale_error_median"] = h.scale_error(steps) if len(steps) == len(h.norms) else None
    return d


def adapt_summary(
    req: AdaptRequest,
    model,
    weights: Path,
    video: VideoFrames,
    plan: SnippetPlan,
    replay: Replay | None,
    loop: LoopResult | None,
    held: tuple[HeldOut | None, HeldOut | None],
    steps: np.ndarray,
    decision: GuardDecision,
    pre: Preprocessor,
) -> dict:
    """Everything a reader needs to judge the run (see :mod:`dlnet_cli.adapt.run`)."""
    from dlnet_cli import __version__

    before, after = held
    return {
        "tool": "dlnet",
        "version": __version__,
        "command": "adapt",
        "input": {
            "path": str(req.input),
            "frames": video.count,
            "fps": video.fps,
            "base_stride": video.base_stride,
            "frames_kept": len(video.sequence.frames),
        },
        "start_weights": {"path": str(model.path), "sha256": model.sha256},
        "weights": str(weights),
        "model_config": model.cfg.to_dict(),
        "preprocessing": pre.to_dict(),
        "intrinsics_model": pre.K.to_dict() if pre.K is not None else None,
        "gps": None if req.gps is None else {"path": req.gps.path, "format": req.gps.fmt},
        "options": req.options.to_dict(),
        "device": req.device,
        "snippets": plan.summary(),
        "replay": replay.summary() if replay is not None else None,
        "loop": loop.to_dict() if loop is not None else None,
        "loss": {
            "train_first_10": loop.to_dict()["train_loss_first_10"] if loop else None,
            "train_last_10": loop.to_dict()["train_loss_last_10"] if loop else None,
            "holdout_before": before.error if before else None,
            "holdout_after": after.error if after else None,
        },
        "holdout": {"before": _held(before, steps), "after": _held(after, steps)},
        "guard": decision.to_dict(),
        "interrupted": loop is not None and loop.reason == "interrupted",
    }

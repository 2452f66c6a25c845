"""The guard: the photometric error of held-out snippets of the video (never trained on), before and after, and the
decision to keep the adapted weights or revert to the starting ones.

The error is the trainer's own loss without anything the adaptation adds: :meth:`Trainer.compute_loss
<dlnet_cli.train.trainer.Trainer.compute_loss>` on un-augmented snippets with the networks in eval mode, the
auto-mask on (its tie-break noise of step 0), no depth supervision, no outlier mask (a worse model must not hide its
errors as outliers), no extra loss; the reported number is its ``recons`` term (the minimum-reprojection photometric
error, 0.85 SSIM + 0.15 L1, summed over the output scales), averaged over the held-out snippets. With GPS the
held-out snippets also give the translation scale error ``median |‖t‖ / d - 1|`` (d: GPS meters of the step).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import default_collate

from dlnet_cli.adapt.extra import translation_norms
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.sources import TrainSequence
from dlnet_cli.train.trainer import Trainer


@contextmanager
def plain_loss(trainer: Trainer, record: list[Tensor] | None = None) -> Iterator[None]:
    """Within: the trainer's loss as the guard measures it (see the module doc), networks in eval mode; ``record``
    collects the translation norms (B, 2) of each forward pass."""
    saved = (trainer.weights, trainer.extra_loss, trainer.step)
    changes = {"depth_supervision": 0.0}
    for name in ("outlier_mask", "sky_supervision"):
        if hasattr(trainer.weights, name):
            changes[name] = 0.0
    trainer.weights = dataclasses.replace(trainer.weights, **changes)

    def recorder(batch, disps, poses):
        if record is not None:
            record.append(translation_norms(poses).detach().cpu())
        return poses[0].new_zeros(()), {}

    trainer.extra_loss = recorder
    trainer.step = 0
    trainer.depth_net.eval()
    trainer.pose_net.eval()
    try:
        yield
    finally:
        trainer.weights, trainer.extra_loss, trainer.step = saved


@dataclass
class HeldOut:
    """The guard's measurement: mean photometric error, per-snippet errors, translation norms (N, 2)."""

    error: float
    per_snippet: list[float]
    norms: np.ndarray

    def scale_error(self, steps_m: np.ndarray) -> float | None:
        """``median |‖t‖ / d - 1|`` over the known GPS steps ``steps_m`` (N, 2) (NaN = unknown); None if none."""
        ok = np.isfinite(steps_m) & (steps_m > 1e-3)
        if not ok.any():
            return None
        return float(np.median(np.abs(self.norms[ok] / steps_m[ok] - 1.0)))


@torch.no_grad()
def measure_holdout(trainer: Trainer, dataset: SnippetDataset) -> HeldOut:
    """The guard's error of every snippet of ``dataset`` (no augmentation), one at a time, under
    :func:`plain_loss`."""
    errors: list[float] = []
    norms: list[Tensor] = []
    with plain_loss(trainer, norms):
        for i in range(len(dataset)):
            _, terms = trainer.compute_loss(default_collate([dataset[i]]))
            errors.append(float(terms["recons"]))
    mean = float(np.mean(errors)) if errors else math.nan
    return HeldOut(mean, errors, torch.cat(norms).numpy() if norms else np.zeros((0, 2)))


def pose_state(trainer: Trainer) -> dict[str, Tensor]:
    """A copy of the trainer's pose network state (to put back with ``load_state_dict``)."""
    return {k: v.detach().clone() for k, v in trainer.pose_net.state_dict().items()}


@torch.no_grad()
def pick_pose_network(
    trainer: Trainer, dataset: SnippetDataset, start_pose: dict[str, Tensor], adapted: HeldOut
) -> tuple[HeldOut, dict]:
    """Of the adapted pose network (held-out error ``adapted``) and ``start_pose`` (its state before the
    optimisation), each with the adapted depth network, keep the one with the lower held-out photometric error in
    ``trainer``; returns that one's measurement and a record for run.json.

    The two networks are judged apart: on a hand-held indoor video (7-Scenes) the adapted depth network was far
    better while the adapted pose network turned a few steps by up to 14 degrees, and the held-out snippet beside
    one of them showed it (photometric error 0.100 against 0.067 with the starting pose network).
    """
    adapted_state = pose_state(trainer)
    trainer.pose_net.load_state_dict(start_pose)
    start = measure_holdout(trainer, dataset)
    keep = not start.error < adapted.error
    if keep:
        trainer.pose_net.load_state_dict(adapted_state)
    rec = {"adapted_error": adapted.error, "start_error": start.error,
           "pose_network": "adapted" if keep else "start",
           "reason": ("the adapted pose network warps the held-out snippets better" if keep else
                      "the starting pose network warps the held-out snippets better with the adapted depth "
                      "network: it is put back")}
    return (adapted if keep else start), rec


@torch.no_grad()
def synthetic_abs_rel(trainer: Trainer, seq: TrainSequence) -> float:
    """Mean median-scaled AbsRel (no crop, 80 m cap) of the trainer's depth network on every frame of a sequence
    with GT depth (the guard's held-out synthetic drive)."""
    from dlnet_cli.evaluate.depth_metrics import evaluate_depth_frame
    from dlnet_cli.inference.predictor import predict_depth

    trainer.depth_net.eval()
    scores = []
    for i in range(len(seq)):
        x = torch.from_numpy(seq.frame(i)).permute(2, 0, 1)[None].float().div(255.0).to(trainer.device)
        pred = predict_depth(trainer.depth_net, trainer.model_cfg, x)[0, 0].cpu().numpy()
        gt = seq.depth(i)
        if gt is not None and (gt > 0).any():
            scores.append(evaluate_depth_frame(gt, pred, protocol="none").metrics["abs_rel"])
    return float(np.mean(scores)) if scores else math.nan


@dataclass
class GuardDecision:
    """``kept``: the adapted weights are kept; ``reason``: one line saying why (also on stderr); ``before`` /
    ``after``: the held-out photometric error; ``synthetic``: (before, after) AbsRel on the guard's synthetic drive,
    or None when not measured."""

    before: float
    after: float
    kept: bool
    reason: str
    synthetic: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        change = (self.after / self.before - 1.0) if self.before > 0 and math.isfinite(self.after) else None
        return {
            "holdout_error_before": self.before,
            "holdout_error_after": self.after,
            "relative_change": change,
            "synthetic_abs_rel_before": None if self.synthetic is None else self.synthetic[0],
            "synthetic_abs_rel_after": None if self.synthetic is None else self.synthetic[1],
            "kept": self.kept,
            "decision": "kept adapted weights" if self.kept else "reverted to the starting weights",
            "reason": self.reason,
        }


def _pct(a: float, b: float) -> str:
    return f"{a:.4f} -> {b:.4f} ({(b / a - 1) * 100:+.1f} %)"


def decide(
    before: float,
    after: float,
    margin: float = 0.0,
    failure: str | None = None,
    synthetic: tuple[float, float] | None = None,
    tolerance: float = math.inf,
) -> GuardDecision:
    """Keep only if nothing failed (a non-finite loss, ...), the held-out photometric error fell below ``before *
    (1 - margin)``, and the synthetic AbsRel (``synthetic`` = (before, after)) rose by at most ``tolerance``."""

    def verdict(kept: bool, reason: str) -> GuardDecision:
        return GuardDecision(before, after, kept, reason, synthetic)

    if failure is not None:
        return verdict(False, f"adaptation failed ({failure})")
    if not math.isfinite(after):
        return verdict(False, "the held-out photometric error is not finite after adapting")
    if not after < before * (1.0 - margin):
        return verdict(False, f"held-out photometric error did not fall: {_pct(before, after)}")
    if synthetic is not None:
        s0, s1 = synthetic
        if not math.isfinite(s1) or s1 > s0 * (1.0 + tolerance):
            return verdict(
                False,
                f"held-out photometric error fell {_pct(before, after)}, but the AbsRel on the "
                f"held-out synthetic drive rose {_pct(s0, s1)} (more than {tolerance * 100:g} %: "
                "the networks forgot what they knew)",
            )
        return verdict(True, f"held-out photometric error fell {_pct(before, after)}; synthetic AbsRel {_pct(s0, s1)}")
    return verdict(True, f"held-out photometric error fell {_pct(before, after)}")

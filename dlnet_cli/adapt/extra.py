"""Extra adaptation losses, in the form of ``Trainer.extra_loss``: ``callable(batch, disps, poses) -> (loss, terms)``.

* :class:`VelocityLoss` (PackNet-SfM's velocity supervision): ``w * mean |‖t‖ - d|`` over the snippet's two relative
  poses, ``t`` the predicted translation of T(t -> t+-k) and ``d`` the meters driven between the two frames
  (GPS speed integrated over the step; replay drives: speed x dt). ``batch["step_m"]`` (B, 2) holds d, NaN where
  unknown. With it the pose network, and through the photometric loss the depth network, become metric for the camera.
* the sparse-depth loss lives with the trainer: :class:`dlnet_cli.train.sparse_loss.SparseDepthLoss`.
* :class:`TwoViewPoseLoss`: the pose network's relative poses against the two-view geometry of the video's tracks
  (:mod:`~dlnet_cli.adapt.track_poses`, ``batch["two_view_pose"]`` (B, 2, 13): ``[ok, R, t]`` per side):
  ``w * mean (‖R_pred - R‖_F / sqrt 2 + ‖t_pred / ‖t_pred‖ - t‖)`` over the kept sides (both chordal distances,
  about the rotation error and the translation direction error in radians); the translation's length stays free.
* :class:`L2SP` (Li et al. 2018): ``w * sum (theta - theta_0)^2`` over the parameters, a pull towards the starting
  weights.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

import torch
from torch import Tensor, nn

ExtraLoss = Callable[[dict[str, Tensor], dict[int, Tensor], list[Tensor]], tuple[Tensor, dict[str, Tensor]]]


def translation_norms(poses: Sequence[Tensor]) -> Tensor:
    """``‖t‖`` (B, S) of S relative poses (B, 4, 4): the distance between the two camera centres."""
    return torch.stack([T[:, :3, 3].norm(dim=1) for T in poses], dim=1)


class VelocityLoss:
    """``weight * mean |‖t‖ - step_m|`` over the known (finite) ``batch["step_m"]`` entries; 0 when none."""

    def __init__(self, weight: float):
        self.weight = float(weight)

    def __call__(
        self, batch: dict[str, Tensor], disps: dict[int, Tensor], poses: list[Tensor]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        norms = translation_norms(poses)
        target = batch["step_m"].to(norms.device, norms.dtype)
        valid = torch.isfinite(target)
        if not bool(valid.any()):
            return norms.sum() * 0, {}
        err = (norms[valid] - target[valid]).abs().mean()
        return self.weight * err, {"velocity": err.detach()}


def chordal(a: Tensor, b: Tensor, eps: float = 1e-12) -> Tensor:
    """``‖a - b‖`` over the last dims after flattening them from dim 1 (N, ...) -> (N,), with a gradient at 0."""
    return ((a - b).flatten(1).pow(2).sum(1) + eps).sqrt()


def two_view_pose_error(poses: Sequence[Tensor], record: Tensor) -> tuple[Tensor, Tensor] | None:
    """(rotation, direction) chordal errors (M,) of the kept sides of ``record`` (B, 2, 13) against the relative
    poses ``poses`` [prev, next] (B, 4, 4); None when no side is kept."""
    T = torch.stack(list(poses), dim=1)  # (B, 2, 4, 4)
    rec = record.to(T.device, T.dtype)
    ok = rec[..., 0] > 0.5
    if not bool(ok.any()):
        return None
    R_pred, t_pred = T[..., :3, :3][ok], T[..., :3, 3][ok]
    R_ref, t_ref = rec[..., 1:10][ok].reshape(-1, 3, 3), rec[..., 10:13][ok]
    t_dir = t_pred / (t_pred.norm(dim=1, keepdim=True) + 1e-9)
    return chordal(R_pred, R_ref) / math.sqrt(2.0), chordal(t_dir, t_ref)


class TwoViewPoseLoss:
    """``weight * mean(rotation + direction error)`` over the kept sides of ``batch["two_view_pose"]`` (see the
    module doc); 0 when the batch has none."""

    def __init__(self, weight: float):
        self.weight = float(weight)

    def __call__(
        self, batch: dict[str, Tensor], disps: dict[int, Tensor], poses: list[Tensor]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        rec = batch.get("two_view_pose")
        err = None if rec is None else two_view_pose_error(poses, rec)
        if err is None:
            return poses[0].sum() * 0, {}
        rot, direction = err
        loss = (rot + direction).mean()
        return self.weight * loss, {"pose_rot": rot.mean().detach(), "pose_dir": direction.mean().detach()}


class L2SP:
    """``weight * sum_i ‖theta_i - theta_i(start)‖^2`` over ``params`` (the starting values are copied now)."""

    def __init__(self, params: Iterable[nn.Parameter], weight: float):
        self.params = [p for p in params if p.requires_grad]
        self.anchor = [p.detach().clone() for p in self.params]
        self.weight = float(weight)

    def __call__(
        self, batch: dict[str, Tensor], disps: dict[int, Tensor], poses: list[Tensor]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        sq = sum(((p - a) ** 2).sum() for p, a in zip(self.params, self.anchor, strict=True))
        sq = torch.as_tensor(sq)
        return self.weight * sq, {"l2sp": sq.detach()}


class ExtraLosses:
    """The sum of several extra losses (their terms merged); an empty one adds 0."""

    def __init__(self, losses: list[ExtraLoss]):
        self.losses = losses

    def __call__(
        self, batch: dict[str, Tensor], disps: dict[int, Tensor], poses: list[Tensor]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        total = poses[0].new_zeros(())
        terms: dict[str, Tensor] = {}
        for fn in self.losses:
            loss, t = fn(batch, disps, poses)
            total = total + loss
            terms.update(t)
        return total, terms

"""The depth network against the sparse depth a video's feature tracks prove (:mod:`~dlnet_cli.train.tracks`), in
the form of ``Trainer.extra_loss`` (``callable(batch, disps, poses) -> (loss, terms)``).

:class:`SparseDepthLoss`: ``batch["sparse_depth"]`` (B, 1, H, W), 0 = none, one unknown scale per image:
``w * mean min(|r|, log 2)``, ``r = g - median(g)``, ``g = log D_pred - log D_sparse`` over the image's points
(median alignment makes it scale invariant; a point off by more than 2x after it is an outlier without gradient),
summed over the scales (each upsampled to the input resolution, as the trainer's depth supervision).

>>> import torch
>>> pred = torch.full((1, 1, 4, 4), 2.0)
>>> sparse = torch.zeros(1, 1, 4, 4); sparse[0, 0, :2] = 1.0   # 8 points, all off by the same factor 2
>>> float(sparse_log_loss(pred, sparse))                      # one scale explains them: no loss
0.0
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from dlnet_cli.models.build import disp_to_depth


def sparse_log_loss(pred: Tensor, sparse: Tensor, cap: float = math.log(2.0), min_points: int = 5) -> Tensor:
    """Robust scale-invariant loss of ``pred`` (B,1,H,W) depth against ``sparse`` (B,1,H,W), 0 = no point:
    per image with >= ``min_points`` points ``mean min(|g - median g|, cap)``, ``g = log pred - log sparse``; the
    mean over those images (0 with gradient when none)."""
    per = []
    for p, s in zip(pred, sparse, strict=True):
        valid = s > 0
        if int(valid.sum()) < min_points:
            continue
        g = torch.log(p[valid].clamp_min(1e-6)) - torch.log(s[valid])
        per.append((g - g.median()).abs().clamp_max(cap).mean())
    return torch.stack(per).mean() if per else pred.sum() * 0


class SparseDepthLoss:
    """``weight * sum_s sparse_log_loss(depth_s, batch["sparse_depth"])`` over the disparity scales (see the
    module doc); ``min_depth`` / ``max_depth``: the model config's sigmoid disparity mapping."""

    def __init__(self, weight: float, min_depth: float, max_depth: float):
        self.weight, self.min_depth, self.max_depth = float(weight), float(min_depth), float(max_depth)

    def __call__(
        self, batch: dict[str, Tensor], disps: dict[int, Tensor], poses: list[Tensor]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        ref = disps[min(disps)]
        sparse = batch.get("sparse_depth")
        if sparse is None or not bool((sparse > 0).any()):
            return ref.sum() * 0, {}
        sparse = sparse.to(ref.device, ref.dtype)
        H, W = sparse.shape[-2:]
        total = ref.new_zeros(())
        for disp in disps.values():
            if disp.shape[-2:] != (H, W):
                disp = F.interpolate(disp, (H, W), mode="bilinear", align_corners=False)
            total = total + sparse_log_loss(disp_to_depth(disp, self.min_depth, self.max_depth)[1], sparse)
        return self.weight * total, {"sparse_depth": total.detach()}

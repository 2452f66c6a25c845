"""Depth metrics (Eigen / Make3D protocols): Monodepth2's errors, crops, median scaling and the mean over images.

Pure numpy; no I/O. Depth maps are ``(H, W)`` float arrays in meters; ground truth ``0`` (or anything <=
``min_depth``) = no measurement; prediction ``<= 0`` = no prediction (e.g. outside the crop of ``dlnet depth``).
Both are left out of the scores.

The metrics follow Monodepth2's ``evaluate_depth.py`` exactly (per-image metrics, then the mean over images;
per-image median scaling; predictions clipped to ``[min_depth, max_depth]``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from dlnet_cli.errors import DlnetError

DepthProtocol = Literal["eigen", "make3d", "none"]
DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3")
DEFAULT_MAX_DEPTH = {"eigen": 80.0, "make3d": 70.0, "none": 80.0}
MIN_DEPTH = 1e-3


def compute_depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Monodepth2's ``compute_errors`` on matched valid samples.

    Args:
        gt: ``(M,)`` ground-truth depths, all > 0.
        pred: ``(M,)`` predicted depths, all > 0 (already scaled and clipped).

    Returns:
        ``abs_rel``, ``sq_rel``, ``rmse`` (m), ``rmse_log``, ``log10`` (mean |log10 gt - log10 pred|, the Make3D
        column), ``a1``/``a2``/``a3`` (fraction with max(gt/pred, pred/gt) < 1.25, 1.25^2, 1.25^3).
    """
    gt = np.asarray(gt, dtype=np.float64).ravel()
    pred = np.asarray(pred, dtype=np.float64).ravel()
    if gt.shape != pred.shape or gt.size == 0:
        raise DlnetError(f"depth metrics need equal, non-empty sample sets (got {gt.size} and {pred.size})")
    thresh = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "log10": float(np.mean(np.abs(np.log10(gt) - np.log10(pred)))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


def garg_crop_mask(height: int, width: int) -> np.ndarray:
    """The Garg / Eigen crop as Monodepth2 computes it for a ``(height, width)`` map -> bool ``(H, W)``."""
    crop = np.array(
        [0.40810811 * height, 0.99189189 * height, 0.03594771 * width, 0.96405229 * width]
    ).astype(np.int32)
    mask = np.zeros((height, width), dtype=bool)
    mask[crop[0] : crop[1], crop[2] : crop[3]] = True
    return mask


def make3d_crop_mask(height: int, width: int) -> np.ndarray:
    """Centre crop to a 2:1 (width:height) window, the Make3D protocol -> bool ``(H, W)``."""
    mask = np.zeros((height, width), dtype=bool)
    if width >= 2 * height:
        w = 2 * height
        x0 = (width - w) // 2
        mask[:, x0 : x0 + w] = True
    else:
        h = width // 2
        y0 = (height - h) // 2
        mask[y0 : y0 + h, :] = True
    return mask


def evaluation_mask(
    gt: np.ndarray,
    protocol: DepthProtocol = "eigen",
    max_depth: float | None = None,
    min_depth: float = MIN_DEPTH,
    pred: np.ndarray | None = None,
) -> np.ndarray:
    """Pixels that count: ``min_depth < gt < max_depth`` inside the protocol's crop, and, given ``pred``, not
    ``pred <= 0`` (no prediction; non-finite predictions count, as the cap) -> bool ``(H, W)``.

    ``eigen``: Garg crop, cap 80 m; ``make3d``: centre 2:1 crop, cap 70 m (the C1 error: GT < 70 m);
    ``none``: no crop, cap 80 m. ``max_depth`` overrides the cap.
    """
    if protocol not in DEFAULT_MAX_DEPTH:
        raise DlnetError(f"unknown depth protocol {protocol!r} (choose eigen, make3d or none)")
    cap = DEFAULT_MAX_DEPTH[protocol] if max_depth is None else float(max_depth)
    h, w = gt.shape
    mask = (gt > min_depth) & (gt < cap)
    if protocol == "eigen":
        mask &= garg_crop_mask(h, w)
    elif protocol == "make3d":
        mask &= make3d_crop_mask(h, w)
    if pred is not None:
        mask &= ~(np.asarray(pred) <= 0)
    return mask


@dataclass
class FrameDepthResult:
    """Metrics of one image: ``metrics`` (see :func:`compute_depth_errors`), median ``ratio`` (1.0 when median
    scaling is off), number of scored pixels ``n_valid`` (valid ground truth with a prediction)."""

    metrics: dict[str, float]
    ratio: float
    n_valid: int


def evaluate_depth_frame(
    gt: np.ndarray,
    pred: np.ndarray,
    protocol: DepthProtocol = "eigen",
    max_depth: float | None = None,
    min_depth: float = MIN_DEPTH,
    median_scaling: bool = True,
    pred_scale: float = 1.0,
) -> FrameDepthResult:
    """Evaluate one predicted depth map against its ground truth (Monodepth2 semantics).

    Args:
        gt: ``(H, W)`` ground-truth depth in meters, ``0`` = invalid.
        pred: ``(H, W)`` predicted depth (same size as ``gt``; resize before calling), any positive units when
            ``median_scaling`` is on, meters otherwise; ``<= 0`` = no prediction (left out).
        protocol / max_depth / min_depth: see :func:`evaluation_mask`.
        median_scaling: multiply the prediction by ``median(gt) / median(pred)`` over the valid pixels.
        pred_scale: a fixed factor applied before median scaling (Monodepth2's ``pred_depth_scale_factor``).
    """
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if gt.shape != pred.shape:
        raise DlnetError(f"prediction {pred.shape} and ground truth {gt.shape} differ in size")
    cap = DEFAULT_MAX_DEPTH.get(protocol, 80.0) if max_depth is None else float(max_depth)
    mask = evaluation_mask(gt, protocol, cap, min_depth)
    if not mask.any():
        raise DlnetError("a ground-truth depth map has no valid pixels inside the evaluation crop and depth range")
    mask &= ~(pred <= 0)
    n_valid = int(mask.sum())
    if n_valid == 0:
        raise DlnetError("the prediction has no depth (> 0) at any valid ground-truth pixel")
    g = gt[mask]
    p = pred[mask] * pred_scale
    p = np.where(np.isfinite(p), p, cap)
    ratio = 1.0
    if median_scaling:
        med_p = float(np.median(p))
        if med_p <= 0:
            raise DlnetError("the prediction's median depth is not positive: cannot median-scale")
        ratio = float(np.median(g)) / med_p
        p = p * ratio
    p = np.clip(p, min_depth, cap)
    return FrameDepthResult(compute_depth_errors(g, p), ratio, n_valid)


@dataclass
class DepthAccumulator:
    """Accumulates per-image results; :meth:`summary` gives the mean over images (as Monodepth2 reports)."""

    median_scaling: bool = True
    names: list[str] = field(default_factory=list)
    results: list[FrameDepthResult] = field(default_factory=list)

    def add(self, name: str, result: FrameDepthResult) -> None:
        self.names.append(name)
        self.results.append(result)

    def __len__(self) -> int:
        return len(self.results)

    def summary(self) -> dict[str, float | int | bool | None]:
        """Mean metrics over images, ``frames``, and the ratio statistics: ``ratio_median`` and ``ratio_std``
        (``std(ratios / median)``, Monodepth2's scale-consistency figure; ``None`` without median scaling)."""
        if not self.results:
            raise DlnetError("no frames were evaluated")
        out: dict[str, float | int | bool | None] = {
            k: float(np.mean([r.metrics[k] for r in self.results])) for k in DEPTH_METRICS
        }
        out["frames"] = len(self.results)
        out["median_scaling"] = self.median_scaling
        if self.median_scaling:
            ratios = np.array([r.ratio for r in self.results])
            med = float(np.median(ratios))
            out["ratio_median"] = med
            out["ratio_std"] = float(np.std(ratios / med))
        else:
            out["ratio_median"] = None
            out["ratio_std"] = None
        return out

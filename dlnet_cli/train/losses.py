"""The paper's training losses (Sec. "Losses"), as plain batched torch functions.

Shapes: images (B,3,H,W) in [0,1]; disparity (B,1,h,w) = the depth net's sigmoid output; depth (B,1,H,W) in the
network's relative units; K (B,3,3) in pixels of the image it is used with.

Composition (the paper's Eq. "final loss", with Monodepth2's conventions where the paper follows it)::

    L_final = sum_{s in scales} ( L_recons(s) + (beta * L_normal(s) + smooth_weight * L_C0(s)) / 2^s )

* ``L_recons(s)``: the scale-``s`` disparity is upsampled (bilinear) to the full input resolution, turned into depth,
  the two source frames are warped onto the target with the predicted poses, and the per-pixel photometric error
  ``0.15 * |I - I'| + 0.85 * (1 - SSIM) / 2`` (channel mean) is minimised over the sources (minimum reprojection).
  Auto-masking follows Monodepth2's implementation: the errors of the *unwarped* sources (plus 1e-5 * N(0,1) to break
  ties) join the minimum, so a pixel whose best unwarped error is lower than its best warped error contributes a
  constant without gradient, i.e. it is masked (``mu_i = L_i < L_io``). The paper's ``min(mu_i L_i)`` written
  literally would give such pixels zero loss even when another source explains them; Monodepth2's form is used.
* ``L_3DGS = L_normal + L_C0`` (the paper's Eq. "3DGS"): ``L_normal`` back-projects the scale-``s`` depth with K
  scaled to that resolution, estimates 8-neighbour normals (``surface_normals``) and averages the sine
  distance ``1 - cos^2`` between horizontally and vertically neighbouring normals, each weighted by
  ``exp(-|dI|)`` (image gradient, channel mean, of the target image resized to the scale); ``L_C0`` is Monodepth2's
  edge-aware smoothness of the mean-normalised disparity. The paper puts both inside L_3DGS, weighted by
  beta = 0.001; ``TrainConfig`` keeps the two weights separate (``beta_3dgs``, ``smooth_weight``), both 0.001 by
  default, which is exactly the paper's composition. Smoothness terms use the native scale-``s`` maps (Monodepth2).
* Optional depth supervision: ``depth_supervision * scale_invariant_log_loss`` on each scale's upsampled depth,
  masked to valid ground truth (> 0).
* Optional sky supervision (synth v2 ``gt/sky``): ``sky_supervision * mean(disp over sky pixels)`` of each scale's
  upsampled sigmoid disparity (:func:`sky_loss`), pushing sky to disparity 0, i.e. depth ``max_depth``. Sky has GT
  depth 0, so it is already outside the depth supervision.

Masks of the photometric term (``L_recons``; the min-reprojection error per pixel ``e``), combined by product into a
per-pixel weight ``w`` in [0, 1] (0 = ignored): ``photo_mask`` (the trainer passes ``1 - moving`` of the target
frame, synth v2's ``gt/moving``: moving vehicles violate the static-scene assumption, times the optional
``batch["loss_mask"]``, see :func:`photometric_weight`) and, with ``outlier_mask`` K > 0, the self-discovered mask
``e <= K * median(e)`` per image (:func:`outlier_inliers`; moving objects without GT). With any mask,
``L_recons = sum(w e) / sum(w)`` over the batch (a weighted mean); without, ``mean(e)`` (unchanged).
With ``photometric=False`` only the supervised terms (depth, sky) are computed: no warps, no auto-mask, no
smoothness, and the poses are not used (the trainer does not run the pose net).

SSIM choice: Monodepth2's 3x3 box-window SSIM with reflection padding (C1 = 0.01^2, C2 = 0.03^2), implemented with
``avg_pool2d``. The paper says it follows Godard et al., whose code uses exactly this; kornia's ``ssim`` uses a
Gaussian window (sigma 1.5) and other padding, so it would not match Monodepth2 numerically, and the box filter is
cheaper per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from dlnet_cli.geometry.camera import scale_intrinsics
from dlnet_cli.geometry.normals import surface_normals
from dlnet_cli.geometry.projection import backproject
from dlnet_cli.geometry.warp import warp
from dlnet_cli.models.build import disp_to_depth

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


# --------------------------------------------------------------------------------------------- photometric terms
def ssim_dissimilarity(x: Tensor, y: Tensor) -> Tensor:
    """Monodepth2's per-pixel ``(1 - SSIM) / 2`` clamped to [0, 1]: 3x3 box window, reflection padding.

    x, y: (B,C,H,W) (H, W >= 2) -> (B,C,H,W).
    """
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return torch.clamp((1 - num / den) / 2, 0, 1)


def photometric_error(pred: Tensor, target: Tensor, ssim_weight: float = 0.85) -> Tensor:
    """Per-pixel ``(1 - a) * L1 + a * (1 - SSIM) / 2`` with a = ``ssim_weight`` (0.85), channel mean.

    pred, target: (B,C,H,W) -> (B,1,H,W).
    """
    l1 = (pred - target).abs().mean(1, keepdim=True)
    if ssim_weight == 0:
        return l1
    ssim = ssim_dissimilarity(pred, target).mean(1, keepdim=True)
    return ssim_weight * ssim + (1 - ssim_weight) * l1


def min_reprojection(
    reprojection: Tensor, identity: Tensor | None = None, noise: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Minimum reprojection with Monodepth2's auto-mask.

    reprojection: (B,S,H,W) errors of the S warped sources; identity: (B,S,H,W) errors of the unwarped sources or None
    (no auto-mask); noise: tensor broadcastable to identity added to it to break ties (Monodepth2: 1e-5 * randn).
    Returns (per-pixel loss (B,1,H,W), mask (B,1,H,W) bool: True where a warped source won, i.e. the pixel is used).
    """
    if identity is None:
        loss, _ = reprojection.min(1, keepdim=True)
        return loss, torch.ones_like(loss, dtype=torch.bool)
    if noise is not None:
        identity = identity + noise
    combined = torch.cat([identity, reprojection], dim=1)
    loss, idx = combined.min(1, keepdim=True)
    return loss, idx >= identity.shape[1]


def stacked_errors(target: Tensor, images: list[Tensor], ssim_weight: float = 0.85) -> Tensor:
    """Photometric errors of S images against the target, stacked: (B,S,H,W)."""
    return torch.cat([photometric_error(x, target, ssim_weight) for x in images], dim=1)


def outlier_inliers(per_pixel: Tensor, k: float) -> Tensor:
    """Self-discovered outlier mask: (B,1,H,W) float, 1 where ``e <= k * median(e)`` of the image, else 0.

    per_pixel: (B,1,H,W) min-reprojection errors ``e`` (detached here: the mask carries no gradient). The median is
    ``torch.median`` over the image's H*W pixels (the lower middle value for an even count).
    """
    e = per_pixel.detach()
    med = e.flatten(1).median(dim=1).values.view(-1, 1, 1, 1)
    return (e <= k * med).to(per_pixel.dtype)


def photometric_weight(moving: Tensor | None = None, loss_mask: Tensor | None = None) -> Tensor | None:
    """Per-pixel weight of the photometric term: ``(1 - moving) * loss_mask``, (B,1,H,W) float; None when neither.

    moving: (B,1,H,W) bool/float, pixels of moving objects in the target frame (excluded); loss_mask: (B,1,H,W) in
    [0, 1] (0 = ignore), e.g. from the adaptation code.
    """
    w = None if moving is None else 1.0 - moving.float()
    if loss_mask is not None:
        w = loss_mask.float() if w is None else w * loss_mask.float()
    return w


def reconstruction_loss(
    target: Tensor,
    warped: list[Tensor],
    identity: Tensor | None,
    ssim_weight: float = 0.85,
    noise: Tensor | None = None,
    weight: Tensor | None = None,
    outlier: float = 0.0,
) -> tuple[Tensor, Tensor]:
    """Scalar L_recons and its auto-mask.

    target: (B,3,H,W); warped: S tensors (B,3,H,W), the sources warped onto the target; identity: (B,S,H,W) errors
    of the unwarped sources (``stacked_errors(target, sources)``; the same at every scale, so computed once) or None
    (no auto-mask); noise: (B,S,H,W) tie-break added to the identity errors; weight: (B,1,H,W) in [0,1] per-pixel
    weight (:func:`photometric_weight`) or None; outlier: K of :func:`outlier_inliers` (0 = off).
    Returns (scalar: mean over pixels and batch, or ``sum(w e) / sum(w)`` with a weight or outlier mask (0 when
    every weight is 0), auto-mask (B,1,H,W) bool).
    """
    per_pixel, mask = min_reprojection(stacked_errors(target, warped, ssim_weight), identity, noise)
    if outlier > 0:
        inl = outlier_inliers(per_pixel, outlier)
        weight = inl if weight is None else weight * inl
    if weight is None:
        return per_pixel.mean(), mask
    return (per_pixel * weight).sum() / weight.sum().clamp_min(1e-7), mask


# --------------------------------------------------------------------------------------------- smoothness terms
def edge_weights(image: Tensor) -> tuple[Tensor, Tensor]:
    """``exp(-|dI|)`` along x and y, |dI| averaged over channels.

    image: (B,C,H,W) -> (wx (B,1,H,W-1), wy (B,1,H-1,W)).
    """
    gx = (image[:, :, :, :-1] - image[:, :, :, 1:]).abs().mean(1, keepdim=True)
    gy = (image[:, :, :-1, :] - image[:, :, 1:, :]).abs().mean(1, keepdim=True)
    return torch.exp(-gx), torch.exp(-gy)


def disparity_smoothness(disp: Tensor, image: Tensor) -> Tensor:
    """C0 edge-aware smoothness of the mean-normalised disparity (Monodepth2's ``get_smooth_loss``).

    disp: (B,1,H,W); image: (B,C,H,W) at the same resolution -> scalar
    ``mean(|dx d*| exp(-|dx I|)) + mean(|dy d*| exp(-|dy I|))`` with ``d* = disp / (mean(disp) + 1e-7)``.
    """
    norm = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
    wx, wy = edge_weights(image)
    dx = (norm[:, :, :, :-1] - norm[:, :, :, 1:]).abs()
    dy = (norm[:, :, :-1, :] - norm[:, :, 1:, :]).abs()
    return (dx * wx).mean() + (dy * wy).mean()


def sine_distance(n1: Tensor, n2: Tensor, eps: float = 1e-12) -> Tensor:
    """``1 - cos^2`` of the angle between normal fields. n1, n2: (B,3,H,W) -> (B,1,H,W)."""
    dot = (n1 * n2).sum(1, keepdim=True)
    norm2 = (n1 * n1).sum(1, keepdim=True) * (n2 * n2).sum(1, keepdim=True)
    return 1 - dot * dot / (norm2 + eps)


def normal_smoothness(depth: Tensor, K: Tensor, image: Tensor) -> Tensor:
    """The C1/C2 part of 3DGS: edge-aware sine distance between neighbouring 8-neighbour surface normals.

    depth: (B,1,H,W); K: (B,3,3) for this resolution; image: (B,C,H,W) at the same resolution -> scalar
    ``mean(exp(-|dx I|) S_x) + mean(exp(-|dy I|) S_y)``.
    """
    points = backproject(depth, torch.linalg.inv(K))
    normals = surface_normals(points)
    wx, wy = edge_weights(image)
    sx = sine_distance(normals[:, :, :, :-1], normals[:, :, :, 1:])
    sy = sine_distance(normals[:, :, :-1, :], normals[:, :, 1:, :])
    return (sx * wx).mean() + (sy * wy).mean()


def scale_invariant_log_loss(pred: Tensor, gt: Tensor, lam: float = 1.0, eps: float = 1e-6) -> Tensor:
    """Eigen et al.'s scale-invariant log loss ``mean(g^2) - lam * mean(g)^2``, g = log pred - log gt, on gt > 0.

    pred, gt: (B,1,H,W) -> scalar (per image, then batch mean over images that have valid pixels; 0 if none).
    lam = 1 (default) is fully scale invariant: the network predicts relative depth (the 0.1..100 sigmoid mapping),
    and pulling it to metric GT depths of 10-80 m would push the sigmoid into saturation; lam < 1 (BTS: 0.85) adds
    that pull.
    """
    valid = (gt > 0).to(pred.dtype)
    g = (torch.log(pred.clamp_min(eps)) - torch.log(gt.clamp_min(eps))) * valid
    n = valid.sum(dim=(1, 2, 3))
    has = n > 0
    if not bool(has.any()):
        return pred.sum() * 0
    n = n.clamp_min(1)
    m1 = g.sum(dim=(1, 2, 3)) / n
    m2 = (g * g).sum(dim=(1, 2, 3)) / n
    per = m2 - lam * m1 * m1
    return per[has].mean()


def sky_loss(disp: Tensor, sky: Tensor) -> Tensor:
    """Mean sigmoid disparity over sky pixels (0 = depth at ``max_depth``): ``sum(disp * sky) / sum(sky)``.

    disp: (B,1,H,W) the sigmoid disparity; sky: (B,1,H,W) bool/float (True = sky) -> scalar (0 without sky pixels).
    """
    m = sky.to(disp.dtype)
    return (disp * m).sum() / m.sum().clamp_min(1.0)


# --------------------------------------------------------------------------------------------- the total
@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms (defaults = the paper)."""

    ssim_weight: float = 0.85
    beta_3dgs: float = 1e-3
    smooth_weight: float = 1e-3
    automask: bool = True
    depth_supervision: float = 0.0
    silog_lambda: float = 1.0
    sky_supervision: float = 0.0  # weight of sky_loss on samples with a sky mask (0 = off)
    outlier_mask: float = 0.0  # K: drop pixels whose min-reprojection error > K x the image's median (0 = off)
    photometric: bool = True  # False: the supervised terms only (no pose net, warps or smoothness)

    @classmethod
    def from_train_config(cls, cfg) -> LossWeights:  # cfg: dlnet_cli.config.TrainConfig
        return cls(
            ssim_weight=cfg.ssim_weight,
            beta_3dgs=cfg.beta_3dgs,
            smooth_weight=cfg.smooth_weight,
            automask=cfg.automask,
            depth_supervision=cfg.depth_supervision,
            silog_lambda=getattr(cfg, "silog_lambda", 1.0),
            sky_supervision=getattr(cfg, "sky_supervision", 0.0),
            outlier_mask=getattr(cfg, "outlier_mask", 0.0),
            photometric=getattr(cfg, "photometric", True),
        )

    def active_terms(self) -> list[str]:
        """Names of the terms that contribute (recorded in checkpoints)."""
        terms = []
        if self.photometric:
            terms.append("photometric_l1")
            if self.ssim_weight > 0:
                terms.append("ssim")
            terms.append("min_reprojection")
            if self.automask:
                terms.append("automask")
            if self.outlier_mask > 0:
                terms.append("outlier_mask")
            if self.beta_3dgs > 0:
                terms.append("3dgs_normal")
            if self.smooth_weight > 0:
                terms.append("3dgs_c0_smoothness")
        if self.depth_supervision > 0:
            terms.append("depth_supervision_silog")
        if self.sky_supervision > 0:
            terms.append("sky_supervision")
        return terms


class _Sum:
    """The running total and the detached per-term sums of :func:`total_loss`."""

    def __init__(self, like: Tensor):
        self.total = like.new_zeros(())
        self.terms: dict[str, Tensor] = {}

    def add(self, name: str, value: Tensor, weight: float = 1.0) -> None:
        self.total = self.total + weight * value
        self.terms[name] = self.terms.get(name, value.new_zeros(())) + value.detach()


def _photometric_scale(
    acc: _Sum, s: int, disp: Tensor, depth_full: Tensor, frames: Tensor, poses: list[Tensor], K: Tensor,
    weights: LossWeights, depth_range: tuple[float, float], identity: Tensor | None, noise: Tensor | None,
    photo_mask: Tensor | None, first: bool,
) -> None:  # fmt: skip
    """L_recons, L_normal and L_C0 of one scale (see the module docstring) into ``acc``."""
    _, _, _, H, W = frames.shape
    target = frames[:, 1]
    warped = [warp(src, depth_full, T, K)[0] for src, T in zip((frames[:, 0], frames[:, 2]), poses, strict=True)]
    recons, mask = reconstruction_loss(
        target, warped, identity, weights.ssim_weight, noise, photo_mask, weights.outlier_mask
    )
    acc.add("recons", recons)
    if first:
        acc.terms["automask_frac"] = mask.float().mean().detach()
    h, w = disp.shape[-2:]
    img_s = target if (h, w) == (H, W) else F.interpolate(target, (h, w), mode="area")
    if weights.beta_3dgs > 0:
        depth_s = depth_full if (h, w) == (H, W) else disp_to_depth(disp, *depth_range)[1]
        normal = normal_smoothness(depth_s, scale_intrinsics(K, w / W, h / H), img_s)
        acc.add("normal", normal, weights.beta_3dgs / 2**s)
    if weights.smooth_weight > 0:
        acc.add("c0", disparity_smoothness(disp, img_s), weights.smooth_weight / 2**s)


def total_loss(
    disps: dict[int, Tensor],
    poses: list[Tensor],
    frames: Tensor,
    K: Tensor,
    weights: LossWeights,
    min_depth: float,
    max_depth: float,
    gt_depth: Tensor | None = None,
    has_gt: Tensor | None = None,
    noise: Tensor | None = None,
    sky: Tensor | None = None,
    photo_mask: Tensor | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """The paper's final loss, plus the optional supervised terms and masks of the module docstring.

    disps: scale s -> disparity (B,1,H/2^s,W/2^s) for the target frame; poses: the S relative poses T_src_tgt
    (B,4,4) of the source frames (order of ``frames[:, i]`` for i != 1; unused, may be empty, without photometric
    terms); frames: (B,3,3,H,W) the *unaugmented* snippet (t-1, t, t+1); K: (B,3,3) at (H,W); gt_depth: (B,1,H,W) or
    None; has_gt: (B,) bool, which samples carry GT; noise: (B,S,H,W) auto-mask tie-break (None = no tie-break);
    sky: (B,1,H,W) bool/float sky mask (all False on samples without one) or None; photo_mask: (B,1,H,W) in [0,1]
    per-pixel weight of L_recons (:func:`photometric_weight`) or None.
    Returns (scalar total, dict of detached per-term scalars summed over scales, plus ``automask_frac``).
    """
    B, _, _, H, W = frames.shape
    acc = _Sum(frames)
    identity = None
    if weights.photometric and weights.automask:
        identity = stacked_errors(frames[:, 1], [frames[:, 0], frames[:, 2]], weights.ssim_weight)
    for s, disp in sorted(disps.items()):
        disp_full = disp
        if disp.shape[-2:] != (H, W):
            disp_full = F.interpolate(disp, (H, W), mode="bilinear", align_corners=False)
        depth_full = disp_to_depth(disp_full, min_depth, max_depth)[1]
        if weights.photometric:
            _photometric_scale(
                acc, s, disp, depth_full, frames, poses, K, weights, (min_depth, max_depth), identity, noise,
                photo_mask, s == min(disps),
            )  # fmt: skip
        if weights.depth_supervision > 0 and gt_depth is not None:
            if has_gt is None or bool(has_gt.any()):
                idx = slice(None) if has_gt is None else has_gt
                sil = scale_invariant_log_loss(depth_full[idx], gt_depth[idx], weights.silog_lambda)
                acc.add("silog", sil, weights.depth_supervision)
        if weights.sky_supervision > 0 and sky is not None:
            acc.add("sky", sky_loss(disp_full, sky), weights.sky_supervision)
    acc.terms["total"] = acc.total.detach()
    return acc.total, acc.terms

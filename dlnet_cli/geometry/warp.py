"""View synthesis: reconstruct the target image by sampling a source image where the target's back-projected
pixels land in the source camera (``T_src_tgt`` maps target-camera points into the source camera), with the validity
mask of pixels that land in front of the source camera and inside its image. Batched and differentiable with respect
to depth, pose and intrinsics (the photometric losses of training use it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from dlnet_cli.geometry.projection import _check, _check_batch, backproject, project
from dlnet_cli.geometry.se3 import transform_points


def _warp_pixels(depth: Tensor, T_src_tgt: Tensor, K: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    _check(depth, "depth", 4, {1: 1})
    _check(T_src_tgt, "T_src_tgt", 3, {1: 4, 2: 4})
    _check(K, "K", 3, {1: 3, 2: 3})
    B = depth.shape[0]
    _check_batch("T_src_tgt", T_src_tgt, B)
    _check_batch("K", K, B)
    K = K.to(depth.dtype)
    pts = backproject(depth, torch.linalg.inv(K))
    pts_src = transform_points(T_src_tgt, pts)
    return project(pts_src, K, eps=eps)


def _normalise(pix: Tensor, H: int, W: int) -> Tensor:
    """Pixel coordinates (pixel centers at integers) -> grid_sample coordinates for ``align_corners=False``."""
    scale = torch.tensor([2.0 / W, 2.0 / H], dtype=pix.dtype, device=pix.device)
    return (pix + 0.5) * scale - 1.0


def warp_grid(depth: Tensor, T_src_tgt: Tensor, K: Tensor, eps: float = 1e-7) -> Tensor:
    """Sampling grid that reconstructs the target view from the source image.

    Back-projects every target pixel with its depth, moves it into the source camera with ``T_src_tgt`` and
    projects it with ``K``; the result is normalised for ``grid_sample(..., align_corners=False)``:
    ``x = (u + 0.5) / W * 2 - 1`` (so the source image must have the same size as the depth map).

    Args:
        depth: ``(B, 1, H, W)`` target depth.
        T_src_tgt: ``(B, 4, 4)`` target -> source transform (same units as depth).
        K: ``(B, 3, 3)`` intrinsics shared by both views.

    Returns:
        ``(B, H, W, 2)`` grid in ``[-1, 1]`` for points inside the source image.
    """
    pix, _ = _warp_pixels(depth, T_src_tgt, K, eps)
    return _normalise(pix, depth.shape[2], depth.shape[3])


def warp(src: Tensor, depth: Tensor, T_src_tgt: Tensor, K: Tensor, eps: float = 1e-7) -> tuple[Tensor, Tensor]:
    """Warp the source image onto the target view (inverse warping, bilinear, border padding).

    Args:
        src: ``(B, C, H, W)`` source image.
        depth: ``(B, 1, H, W)`` target depth (0 = invalid).
        T_src_tgt: ``(B, 4, 4)`` target -> source transform.
        K: ``(B, 3, 3)`` intrinsics.

    Returns:
        ``(warped, valid)``: ``(B, C, H, W)`` the reconstructed target image and ``(B, 1, H, W)`` float mask, 1
        where the target depth is positive, the point lies in front of the source camera (``z > eps``) and
        projects inside the source image.

    >>> from dlnet_cli.geometry.se3 import pose_from_axis_angle
    >>> K = torch.tensor([[[10.0, 0.0, 4.0], [0.0, 10.0, 4.0], [0.0, 0.0, 1.0]]])
    >>> src = torch.arange(64.0).reshape(1, 1, 8, 8)
    >>> T = pose_from_axis_angle(torch.zeros(1, 3), torch.tensor([[0.2, 0.0, 0.0]]))  # src = tgt shifted 1 px
    >>> out, valid = warp(src, torch.full((1, 1, 8, 8), 2.0), T, K)
    >>> out[0, 0, 0, :3].round(decimals=3), valid[0, 0, 0]
    (tensor([1., 2., 3.]), tensor([1., 1., 1., 1., 1., 1., 1., 0.]))
    """
    if not isinstance(src, Tensor) or src.dim() != 4:
        raise ValueError(f"src must have shape (B,C,H,W), got {tuple(getattr(src, 'shape', ()))}")
    _check(depth, "depth", 4, {1: 1})
    if src.shape[0] != depth.shape[0] or src.shape[2:] != depth.shape[2:]:
        raise ValueError(f"src {tuple(src.shape)} and depth {tuple(depth.shape)} must share batch and size")
    H, W = depth.shape[2:]
    pix, z = _warp_pixels(depth, T_src_tgt, K, eps)
    grid = _normalise(pix, H, W)
    warped = F.grid_sample(src, grid.to(src.dtype), mode="bilinear", padding_mode="border", align_corners=False)
    inside = (grid.abs() <= 1.0).all(dim=-1).unsqueeze(1)
    valid = inside & (z > eps) & (depth > 0)
    return warped, valid.to(src.dtype)

"""Batched, differentiable camera geometry in torch.

Conventions (see ``ARCHITECTURE.md``):

- camera frame: x right, y down, z forward; depth is the z coordinate in meters (0 = invalid);
- pixel centers sit at integer coordinates: pixel ``(u, v)`` covers ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]``,
  ``u = 0 .. W-1`` (column), ``v = 0 .. H-1`` (row);
- poses are 4x4 homogeneous matrices; ``T_a_b`` maps points in frame b to frame a (``p_a = T_a_b p_b``);
- for view synthesis, ``T_src_tgt`` maps target-camera points into the source camera, the target image is
  reconstructed by sampling the source image.

Every function takes batched tensors, checks shapes (``ValueError`` on mismatch) and is differentiable with respect
to depth, poses and intrinsics.

>>> import torch
>>> K = torch.tensor([[[100.0, 0.0, 32.0], [0.0, 100.0, 16.0], [0.0, 0.0, 1.0]]])
>>> depth = torch.full((1, 1, 32, 64), 5.0)
>>> pts = backproject(depth, torch.linalg.inv(K))
>>> pix, z = project(pts, K)
>>> bool(torch.allclose(pix[0, 3, 7], torch.tensor([7.0, 3.0]), atol=1e-4)), float(z[0, 0, 3, 7])
(True, 5.0)
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def _check(t: Tensor, name: str, ndim: int, sizes: dict[int, int]) -> None:
    """Raise ``ValueError`` unless ``t`` is a tensor with ``ndim`` dims and the given sizes at the given dims."""
    if not isinstance(t, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.dim() != ndim or any(t.shape[d] != s for d, s in sizes.items()):
        want = ["*"] * ndim
        for d, s in sizes.items():
            want[d] = str(s)
        raise ValueError(f"{name} must have shape ({','.join(want)}), got {tuple(t.shape)}")


def _check_batch(name: str, t: Tensor, batch: int) -> None:
    if t.shape[0] != batch:
        raise ValueError(f"{name} has batch size {t.shape[0]}, expected {batch}")


def pixel_grid(
    B: int, H: int, W: int, device: torch.device | str | None = None, dtype: torch.dtype | None = None
) -> Tensor:
    """Homogeneous pixel coordinates ``(u, v, 1)`` of every pixel, row-major.

    Returns ``(B, 3, H*W)``; pixel centers at integer coordinates, so entry ``v*W + u`` is ``(u, v, 1)``.

    >>> pixel_grid(1, 2, 3)[0]
    tensor([[0., 1., 2., 0., 1., 2.],
            [0., 0., 0., 1., 1., 1.],
            [1., 1., 1., 1., 1., 1.]])
    """
    if B < 1 or H < 1 or W < 1:
        raise ValueError(f"pixel_grid needs positive sizes, got B={B}, H={H}, W={W}")
    dtype = dtype or torch.get_default_dtype()
    v, u = torch.meshgrid(
        torch.arange(H, device=device, dtype=dtype), torch.arange(W, device=device, dtype=dtype), indexing="ij"
    )
    grid = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(H * W, device=device, dtype=dtype)], 0)
    return grid.unsqueeze(0).expand(B, 3, H * W)


def backproject(depth: Tensor, K_inv: Tensor) -> Tensor:
    """Back-project a depth map to 3D points in the camera frame: ``P = D * K^-1 (u, v, 1)``.

    Args:
        depth: ``(B, 1, H, W)`` depth (z) in meters (or relative units).
        K_inv: ``(B, 3, 3)`` inverse intrinsics (pixels -> normalized coordinates).

    Returns:
        ``(B, 3, H, W)`` points (x, y, z) in the units of ``depth``; ``z == depth``.

    >>> K = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]]])
    >>> backproject(torch.ones(1, 1, 1, 2), torch.linalg.inv(K))[0, :, 0, :]
    tensor([[-0.5000,  0.0000],
            [-0.5000, -0.5000],
            [ 1.0000,  1.0000]])
    """
    _check(depth, "depth", 4, {1: 1})
    _check(K_inv, "K_inv", 3, {1: 3, 2: 3})
    B, _, H, W = depth.shape
    _check_batch("K_inv", K_inv, B)
    pix = pixel_grid(B, H, W, device=depth.device, dtype=depth.dtype)
    rays = torch.matmul(K_inv.to(depth.dtype), pix)  # (B, 3, H*W)
    return (rays * depth.reshape(B, 1, H * W)).reshape(B, 3, H, W)


def project(points: Tensor, K: Tensor, eps: float = 1e-7) -> tuple[Tensor, Tensor]:
    """Project camera-frame points to pixels.

    Args:
        points: ``(B, 3, H, W)`` points (x, y, z) in the camera frame.
        K: ``(B, 3, 3)`` intrinsics in pixels.
        eps: the divisor is ``z`` clamped to at least ``eps`` (points behind the camera project garbage: check
            ``z > eps`` where it matters, as :func:`warp` does).

    Returns:
        ``(pix, z)``: pixel coordinates ``(B, H, W, 2)`` as (u, v) with pixel centers at integers, and the depth
        ``(B, 1, H, W)`` of every point.

    >>> K = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]]])
    >>> pix, z = project(torch.tensor([[[[1.0]], [[0.0]], [[2.0]]]]), K)
    >>> pix[0, 0, 0], z.flatten()
    (tensor([2., 1.]), tensor([2.]))
    """
    _check(points, "points", 4, {1: 3})
    _check(K, "K", 3, {1: 3, 2: 3})
    B, _, H, W = points.shape
    _check_batch("K", K, B)
    cam = torch.matmul(K.to(points.dtype), points.reshape(B, 3, H * W))  # (B, 3, N)
    z = points[:, 2:3].reshape(B, 1, H * W)
    uv = cam[:, :2] / z.clamp(min=eps)
    return uv.reshape(B, 2, H, W).permute(0, 2, 3, 1), points[:, 2:3]


def backproject_np(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Back-project ``depth`` (h, w) with ``K`` (3, 3): points (N, 3) float32 in the camera frame and the flat pixel
    indices (N,) they came from (``mask`` selects pixels; default depth > 0)."""
    h, w = depth.shape
    if mask is None:
        mask = depth > 0
    idx = np.flatnonzero(mask)
    v, u = np.divmod(idx, w)
    z = depth.reshape(-1)[idx].astype(np.float32)
    x = (u.astype(np.float32) - np.float32(K[0, 2])) / np.float32(K[0, 0]) * z
    y = (v.astype(np.float32) - np.float32(K[1, 2])) / np.float32(K[1, 1]) * z
    return np.stack([x, y, z], axis=1), idx

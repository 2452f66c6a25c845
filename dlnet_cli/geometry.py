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

import torch
import torch.nn.functional as F
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from torch import Tensor

__all__ = [
    "pixel_grid",
    "backproject",
    "project",
    "pose_from_axis_angle",
    "invert_pose",
    "compose",
    "transform_points",
    "warp_grid",
    "warp",
    "surface_normals",
]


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


def pose_from_axis_angle(axisangle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """SE(3) pose ``T = [R(axisangle) | t]`` from an axis-angle rotation (radians) and a translation.

    Args:
        axisangle: ``(B, 3)`` rotation axis times angle in radians (Rodrigues, via kornia).
        translation: ``(B, 3)`` translation (meters or relative units).
        invert: return ``T^-1 = [R^T | -R^T t]`` instead (Monodepth2's ``invert=True``: the network predicts the
            pose of the other direction).

    Returns:
        ``(B, 4, 4)`` homogeneous transform.

    >>> T = pose_from_axis_angle(torch.tensor([[0.0, 0.0, 0.0]]), torch.tensor([[1.0, 2.0, 3.0]]))
    >>> T[0, :3, 3], pose_from_axis_angle(torch.zeros(1, 3), T[:, :3, 3], invert=True)[0, :3, 3]
    (tensor([1., 2., 3.]), tensor([-1., -2., -3.]))
    """
    _check(axisangle, "axisangle", 2, {1: 3})
    _check(translation, "translation", 2, {1: 3})
    B = axisangle.shape[0]
    _check_batch("translation", translation, B)
    R = axis_angle_to_rotation_matrix(axisangle)  # (B, 3, 3)
    t = translation.to(R.dtype).unsqueeze(-1)  # (B, 3, 1)
    if invert:
        R = R.transpose(1, 2)
        t = -torch.matmul(R, t)
    bottom = torch.zeros(B, 1, 4, dtype=R.dtype, device=R.device)
    bottom[:, 0, 3] = 1.0
    return torch.cat([torch.cat([R, t], dim=2), bottom], dim=1)


def invert_pose(T: Tensor) -> Tensor:
    """Inverse of rigid transforms ``(B, 4, 4)``: ``[R | t]^-1 = [R^T | -R^T t]`` (exact, no matrix inverse).

    >>> T = pose_from_axis_angle(torch.tensor([[0.1, -0.2, 0.3]]), torch.tensor([[1.0, 2.0, 3.0]]))
    >>> bool(torch.allclose(compose(T, invert_pose(T)), torch.eye(4), atol=1e-6))
    True
    """
    _check(T, "T", 3, {1: 4, 2: 4})
    Rt = T[:, :3, :3].transpose(1, 2)
    t = -torch.matmul(Rt, T[:, :3, 3:])
    return torch.cat([torch.cat([Rt, t], dim=2), T[:, 3:, :]], dim=1)


def compose(T_ab: Tensor, T_bc: Tensor) -> Tensor:
    """Compose transforms: ``T_ac = T_ab @ T_bc``, both ``(B, 4, 4)``."""
    _check(T_ab, "T_ab", 3, {1: 4, 2: 4})
    _check(T_bc, "T_bc", 3, {1: 4, 2: 4})
    _check_batch("T_bc", T_bc, T_ab.shape[0])
    return torch.matmul(T_ab, T_bc)


def transform_points(T: Tensor, points: Tensor) -> Tensor:
    """Apply rigid transforms ``(B, 4, 4)`` to points ``(B, 3, ...)`` (e.g. ``(B, 3, H, W)`` or ``(B, 3, N)``).

    Returns points of the same shape: ``R p + t``.

    >>> T = pose_from_axis_angle(torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]]))
    >>> transform_points(T, torch.zeros(1, 3, 1, 1)).flatten()
    tensor([0., 0., 1.])
    """
    _check(T, "T", 3, {1: 4, 2: 4})
    if not isinstance(points, Tensor) or points.dim() < 3 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (B,3,...), got {tuple(getattr(points, 'shape', ()))}")
    B = points.shape[0]
    _check_batch("T", T, B)
    flat = points.reshape(B, 3, -1)
    T = T.to(points.dtype)
    out = torch.matmul(T[:, :3, :3], flat) + T[:, :3, 3:]
    return out.reshape(points.shape)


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


# 8 neighbours as (dv, du), in counter-clockwise order on screen (v points down): right, up-right, up, up-left,
# left, down-left, down, down-right. With this winding the cross products point towards the camera.
_NEIGHBOURS = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]


def surface_normals(points: Tensor, eps: float = 1e-12) -> Tensor:
    """Per-pixel unit surface normals from a back-projected point map (the paper's 3DGS estimate).

    For every pixel ``P_t`` the 8 neighbour vectors ``P_i - P_t`` are taken in circular order, the cross products
    of consecutive pairs ``n_i = (P_i - P_t) x (P_{i+1} - P_t)`` are averaged, ``n_t = 1/8 sum n_i``, and
    normalised. Borders use replicate padding. The winding is chosen so that normals of visible surfaces face the
    camera: ``dot(n, P) < 0`` (e.g. ``(0, 0, -1)`` for a fronto-parallel plane).

    Args:
        points: ``(B, 3, H, W)`` camera-frame points (from :func:`backproject`).
        eps: added to the squared length before normalising (pixels with a degenerate neighbourhood give ~0).

    Returns:
        ``(B, 3, H, W)`` unit normals.

    >>> K = torch.tensor([[[10.0, 0.0, 4.0], [0.0, 10.0, 4.0], [0.0, 0.0, 1.0]]])
    >>> n = surface_normals(backproject(torch.full((1, 1, 8, 8), 3.0), torch.linalg.inv(K)))
    >>> n[0, :, 4, 4]
    tensor([ 0.,  0., -1.])
    """
    _check(points, "points", 4, {1: 3})
    H, W = points.shape[2:]
    padded = F.pad(points, (1, 1, 1, 1), mode="replicate")
    center = points
    vecs = [padded[:, :, 1 + dv : 1 + dv + H, 1 + du : 1 + du + W] - center for dv, du in _NEIGHBOURS]
    total = torch.zeros_like(points)
    for i in range(8):
        total = total + torch.cross(vecs[i], vecs[(i + 1) % 8], dim=1)
    n = total / 8.0
    return n * torch.rsqrt((n * n).sum(dim=1, keepdim=True) + eps)

"""Rigid transforms (SE(3)) in torch, batched ``(B, 4, 4)`` and differentiable: poses from axis-angle + translation
(kornia's Rodrigues), compose, invert, transform points. ``T_a_b`` maps points of frame b into frame a. The NumPy
versions for trajectories are :mod:`dlnet_cli.geometry.se3_numpy`."""

from __future__ import annotations

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from torch import Tensor

from dlnet_cli.geometry.projection import _check, _check_batch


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









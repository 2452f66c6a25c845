"""Rigid transforms in NumPy (float64 ``(4, 4)`` matrices, or batches ``(..., 4, 4)`` where said) for trajectories:
inverse, transforming point sets, rotation angles, and the mean of several estimates of one motion (chordal L2 mean
rotation, arithmetic mean translation). Torch-free, so trajectory files and metrics load fast; the batched,
differentiable torch versions are :mod:`dlnet_cli.geometry.se3`.

>>> T = np.eye(4); T[:3, 3] = [1.0, 2.0, 3.0]
>>> invert_se3(T)[:3, 3].tolist()
[-1.0, -2.0, -3.0]
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def transform_np(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points (float32 out)."""
    R = T[:3, :3].astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    return points @ R.T + t


def invert_se3(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(4, 4)`` or ``(..., 4, 4)``: ``[R | t]^-1 = [R^T | -R^T t]`` (float64)."""
    T = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros(T.shape)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle in radians of ``(..., 3, 3)`` rotation matrices -> ``(P,)`` (flattened): the norm of the
    rotation vector of the nearest rotation (scipy's ``Rotation.from_matrix``, as evo does; robust for small angles,
    unlike ``arccos((trace - 1) / 2)``)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    return Rotation.from_matrix(R).magnitude()


def average_poses(poses: Sequence[np.ndarray]) -> np.ndarray:
    """Mean of 4x4 rigid transforms: chordal L2 mean rotation, arithmetic mean translation."""
    if len(poses) == 1:
        return np.array(poses[0], dtype=np.float64)
    from scipy.spatial.transform import Rotation

    P = np.asarray(poses, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(P[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = P[:, :3, 3].mean(axis=0)
    return out


def interpolate_poses(Pa: np.ndarray, Pb: np.ndarray, fractions: Sequence[float] | np.ndarray) -> np.ndarray:
    """Poses between two rigid transforms ``Pa``, ``Pb`` (4, 4) at ``fractions`` (K,) in [0, 1] -> (K, 4, 4):
    the rotation by spherical linear interpolation (scipy's ``Slerp``, constant angular rate along the geodesic of
    SO(3)), the translation linearly (constant velocity), i.e. the interpolation on SO(3) x R^3 that trajectory
    tools use between timestamps. ``fractions`` 0 and 1 give ``Pa`` and ``Pb``.

    >>> B = np.eye(4); B[:3, 3] = [0.0, 0.0, 2.0]
    >>> interpolate_poses(np.eye(4), B, [0.25])[0, :3, 3].tolist()
    [0.0, 0.0, 0.5]
    """
    from scipy.spatial.transform import Rotation, Slerp

    f = np.asarray(fractions, dtype=np.float64).reshape(-1)
    Pa, Pb = np.asarray(Pa, dtype=np.float64), np.asarray(Pb, dtype=np.float64)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([Pa[:3, :3], Pb[:3, :3]])))
    out = np.tile(np.eye(4), (len(f), 1, 1))
    out[:, :3, :3] = slerp(f).as_matrix()
    out[:, :3, 3] = (1.0 - f)[:, None] * Pa[:3, 3] + f[:, None] * Pb[:3, 3]
    return out

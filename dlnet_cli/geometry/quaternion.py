"""Rotation matrices <-> unit quaternions ``(qx, qy, qz, qw)`` (TUM trajectory order), numerically stable for
every rotation (Shepperd's method), with ``qw >= 0``.
"""

from __future__ import annotations

import numpy as np


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 4) unit quaternions ``qx qy qz qw`` with ``qw >= 0``.

    The matrices are first projected onto the nearest rotation (SVD), then converted with Shepperd's method
    (numerically stable for every angle). numpy only.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    U, _, Vt = np.linalg.svd(R)
    D = np.ones((len(R), 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    R = (U * D[:, None, :]) @ Vt
    q = np.empty((len(R), 4))
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    case = np.where(tr > diag.max(axis=1), 3, diag.argmax(axis=1))  # 3: w is the largest component
    for k in range(4):
        m = case == k
        if not m.any():
            continue
        r = R[m]
        if k == 3:
            s = 2.0 * np.sqrt(1.0 + tr[m])
            q[m] = np.stack(
                [(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 1, 0] - r[:, 0, 1]) / s, s / 4],
                axis=1,
            )
        else:
            i, j, n = k, (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + r[:, i, i] - r[:, j, j] - r[:, n, n])
            qk = np.empty((len(r), 4))
            qk[:, i] = s / 4
            qk[:, j] = (r[:, j, i] + r[:, i, j]) / s
            qk[:, n] = (r[:, n, i] + r[:, i, n]) / s
            qk[:, 3] = (r[:, n, j] - r[:, j, n]) / s
            q[m] = qk
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions ``qx qy qz qw`` (normalised here) -> (N, 3, 3) rotations. numpy only."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )

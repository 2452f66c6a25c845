"""geometry/quaternion.py: rotation <-> quaternion against scipy, every branch."""

from __future__ import annotations

import numpy as np

from dlnet_cli.geometry.quaternion import quaternion_to_rotation, rotation_to_quaternion


def test_quaternion_conversion_matches_scipy_for_every_branch() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    rotvecs = np.concatenate(
        [
            rng.normal(size=(200, 3)),
            np.eye(3) * np.pi,  # 180 degrees about each axis (w = 0)
            np.eye(3) * (np.pi - 1e-9),
            np.zeros((1, 3)),
        ]
    )
    R = Rotation.from_rotvec(rotvecs).as_matrix()
    q = rotation_to_quaternion(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_rotation(q), R, atol=1e-12)
    ref = Rotation.from_matrix(R).as_quat()
    ref[ref[:, 3] < 0] *= -1
    same = np.minimum(np.abs(q - ref).max(axis=1), np.abs(q + ref).max(axis=1))  # q and -q when w = 0
    assert same.max() < 1e-9

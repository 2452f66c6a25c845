"""Road path: arc-length parametrisation, projection onto the path, camera poses along it."""

from __future__ import annotations

import numpy as np

from dlnet_cli.synth.path import RoadPath


def test_path_is_unit_speed_and_projection_inverts_place() -> None:
    path = RoadPath(np.random.default_rng(3), length=50.0)
    s = np.linspace(-30.0, 250.0, 57)
    x, z, _ = path.interp(s)
    step = np.hypot(np.diff(x), np.diff(z))
    assert np.allclose(step, np.diff(s), rtol=1e-4)  # arc length ~ distance (gentle curvature)
    pts = np.array([path.place(float(si), 3.0)[:2] for si in s])
    s2, d2, _ = path.project(pts[:, 0], pts[:, 1], s + 0.5)
    assert np.allclose(s2, s, atol=1e-3) and np.allclose(d2, 3.0, atol=1e-3)


def test_camera_pose_starts_at_the_origin() -> None:
    path = RoadPath(np.random.default_rng(1), length=10.0)
    assert np.allclose(path.camera_pose(0.0, 0.0), np.eye(4), atol=1e-12)
    T = path.camera_pose(5.0, 0.5)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12) and abs(np.linalg.norm(T[:3, 3]) - 5.0) < 1e-3

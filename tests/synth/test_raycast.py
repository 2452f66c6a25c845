"""Ray / primitive intersections against hand-computed hits (rays in world meters, ``t`` = ray parameter)."""

from __future__ import annotations

import math

import numpy as np

from dlnet_cli.synth.raycast import ray_box, ray_cyl, ray_sph


def _rays(*dirs: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.array(dirs, np.float64)
    return d[:, 0], d[:, 1], d[:, 2]


def test_ray_box_axis_aligned_and_rotated() -> None:
    dx, dy, dz = _rays((0.0, 0.0, 1.0), (1.0, 0.0, 0.0))
    # box centered 10 m ahead (o is relative to the center), half-sizes 1 (lateral), 2 (vertical), 3 (along)
    t = ray_box(0.0, 0.0, -10.0, dx, dy, dz, (1.0, 0.0), (1.0, 2.0, 3.0))
    assert t[0] == 7.0 and math.isinf(t[1])
    # yawed by 90 deg: the along axis is now world x, so the front face is 1 m (lateral half-size) away
    c, s = math.cos(math.pi / 2), math.sin(math.pi / 2)
    t = ray_box(0.0, 0.0, -10.0, dx, dy, dz, (c, s), (1.0, 2.0, 3.0))
    assert abs(t[0] - 9.0) < 1e-12


def test_ray_cyl_and_sph() -> None:
    dx, dy, dz = _rays((0.0, 0.0, 1.0), (0.0, -1.0, 1.0))
    t = ray_cyl(0.0, -10.0, 0.0, dx, dy, dz, 0.5, (-1.0, 1.0))  # vertical axis 10 m ahead, y in [-1, 1]
    assert abs(t[0] - 9.5) < 1e-12 and math.isinf(t[1])  # the 45 deg up ray passes above the top
    t = ray_sph(0.0, 0.0, -10.0, dx, dy, dz, 2.0)
    assert abs(t[0] - 8.0) < 1e-12 and math.isinf(t[1])
    # inside the sphere / behind the camera: no hit (only t > NEAR counts)
    assert math.isinf(ray_sph(0.0, 0.0, 10.0, dx, dy, dz, 2.0)[0])

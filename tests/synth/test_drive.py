"""SynthDrive in memory: ground truth consistent (GT warp), determinism, camera height, argument checks, doctest."""

from __future__ import annotations

import doctest

import numpy as np
import pytest
import torch

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.projection import backproject
from dlnet_cli.synth import EVAL_SEED_MIN, SynthDrive


@pytest.mark.parametrize("seed", [0, 11, EVAL_SEED_MIN])
def test_gt_warp_in_memory(seed: int, gt_warp_error) -> None:
    drive = SynthDrive(seed=seed, frames=8, size=(208, 64), speed=14.0, fps=10.0)
    for t in (2, 6):
        rgb_t, depth_t = drive.render(t)
        rgb_s, _ = drive.render(t + 1)
        err, _ = gt_warp_error(rgb_t, depth_t, rgb_s, np.linalg.inv(drive.pose(t + 1)) @ drive.pose(t), drive.K)
        assert err < 0.03, (seed, t, err)


def test_determinism_and_seeds_differ() -> None:
    a = SynthDrive(seed=4, frames=5, size=(96, 32))
    b = SynthDrive(seed=4, frames=5, size=(96, 32))
    c = SynthDrive(seed=5, frames=5, size=(96, 32))
    ra, rb, rc = a.render(3), b.render(3), c.render(3)
    assert np.array_equal(ra[0], rb[0]) and np.array_equal(ra[1], rb[1])
    assert np.array_equal(a.poses(), b.poses())
    assert np.abs(ra[0].astype(int) - rc[0].astype(int)).mean() > 10
    assert not np.allclose(ra[1], rc[1])
    assert not np.allclose(a.poses(), c.poses())


def test_ground_at_camera_height_and_forward_motion() -> None:
    for h in (1.65, 1.2):
        drive = SynthDrive(seed=2, frames=3, size=(208, 64), height=h)
        _, depth = drive.render(0)
        assert np.allclose(drive.pose(0), np.eye(4))
        pts = backproject(
            torch.from_numpy(depth.astype(np.float64))[None, None], torch.linalg.inv(torch.from_numpy(drive.K))[None]
        )[0]
        y = pts[1, -8:, 90:118].flatten()  # bottom center: the road in front of the car
        assert abs(float(y.median()) - h) < 1e-3
        T = drive.pose(2)
        assert T[2, 3] > 1.9 and abs(T[0, 3]) < 0.2 and abs(T[1, 3]) < 1e-9


def test_doctests() -> None:
    import dlnet_cli.synth as synth

    assert doctest.testmod(synth).failed == 0


def test_bad_values_raise() -> None:
    for kw in ({"frames": 0}, {"fps": 0.0}, {"speed": -1.0}, {"height": 0.0}, {"seed": -1}, {"size": (8, 32)}):
        args = {"seed": 1, "frames": 2, "size": (64, 32)} | kw
        with pytest.raises(DlnetError):
            SynthDrive(**args)
    with pytest.raises(IndexError):
        SynthDrive(seed=1, frames=2, size=(64, 32)).render(2)

"""Flat-road and GPS scale recovery on a synthetic drive, the normal check, and the streaming median smoother."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.reconstruct.scale import ScaleSmoother, gps_raw_scale, gps_step_distance, ground_plane_raw_scale
from dlnet_cli.synth import SynthDrive

FACTOR = 0.37  # the "unknown" scale of the relative predictions: true scale = 1 / FACTOR


@pytest.fixture(scope="module")
def drive():
    d = SynthDrive(seed=5, frames=6, size=(416, 128))
    return d, [d.render(i)[1] for i in range(0, 6, 2)]


def test_flat_road_recovers_scale_within_2_percent(drive):
    d, depths = drive
    raws = [ground_plane_raw_scale(z * FACTOR, d.K, camera_height=1.65) for z in depths]
    assert all(r is not None for r in raws)
    errors = [abs(r * FACTOR - 1.0) for r in raws]
    assert max(errors) < 0.02, errors


def test_flat_road_rejects_a_plane_not_below_the_camera(drive):
    d, depths = drive
    z = depths[0] * FACTOR
    assert ground_plane_raw_scale(z, d.K, 1.65, max_angle_deg=20.0) is not None
    # the same scene seen with the image rotated by 90 degrees: the "road" normal is now along x -> rejected
    K = d.K
    zr = np.ascontiguousarray(np.rot90(z))
    Kr = np.array([[K[1, 1], 0, K[1, 2]], [0, K[0, 0], zr.shape[0] - 1 - K[0, 2]], [0, 0, 1]])
    assert ground_plane_raw_scale(zr, Kr, 1.65, rows=(0.0, 1.0), cols=(0.6, 1.0)) is None
    # no valid depth -> None
    assert ground_plane_raw_scale(np.zeros_like(z), K, 1.65) is None


def test_gps_step_scale_exact_and_stops():
    track = GpsTrack(np.array([0.0, 1.0, 2.0, 3.0]), np.array([10.0, 10.0, 0.2, 0.0]), "test")
    dist, speed = gps_step_distance(track, 0.0, 0.1)
    assert dist == pytest.approx(1.0) and speed == pytest.approx(10.0)
    assert gps_raw_scale(track, 0.0, 0.1, translation_norm=0.37) == pytest.approx(1.0 / 0.37)
    assert gps_raw_scale(track, 2.5, 2.6, translation_norm=0.37) is None  # stopped: hold
    assert gps_raw_scale(track, 0.0, 0.1, translation_norm=0.0) is None
    # linear speed ramp: Simpson integrates exactly
    ramp = GpsTrack(np.array([0.0, 10.0]), np.array([0.0, 10.0]), "ramp")
    assert gps_step_distance(ramp, 2.0, 4.0)[0] == pytest.approx(6.0)


def test_smoother_median_hold_and_wait():
    s = ScaleSmoother(window=3)
    out = []
    for v in [None, None, 2.0, 2.0, 100.0, 2.0, None, None, None, 3.0]:
        out += s.push(v)
    out += s.finish()
    assert len(out) == 10
    assert out[:2] == [2.0, 2.0]  # before the first value: wait for it, take it
    assert out[4] == 2.0  # a single outlier is removed by the median
    assert out[7] == out[6]  # no value in the window: hold
    assert out[9] == 3.0
    # the smoother is streaming: a frame is final half a window later
    s = ScaleSmoother(window=9)
    assert s.push(1.0) == [] and s.pending == 1
    for _ in range(4):
        s.push(1.0)
    assert s.pending == 4  # frame 0 is final once frame 4 is known; frames 1-4 wait
    # never a valid value -> NaN (relative units there)
    s = ScaleSmoother(window=3, max_wait=5)
    vals = [v for _ in range(8) for v in s.push(None)] + s.finish()
    assert len(vals) == 8 and all(math.isnan(v) for v in vals)


def test_smoother_sparse_detections_lead_median():
    """A road seen only late (traffic hides it): the frames before take the median of the first values, not the
    first one alone (an outlier would set the scale of the whole start)."""
    s = ScaleSmoother(window=9)
    raws = [None] * 30 + [48.8, 28.2, 20.7, 23.1, 31.7]
    out = [v for r in raws for v in s.push(r)] + s.finish()
    assert len(out) == 35
    assert out[:26] == [28.2] * 26  # median of the first five (window // 2 + 1)
    assert all(20.7 <= v <= 48.8 for v in out)
    # the stream waits for those values (bounded by max_wait), not only for the first one
    s = ScaleSmoother(window=9)
    assert [v for r in [None] * 5 + [2.0, 2.0, 2.0, 2.0] for v in s.push(r)] == []
    assert s.push(2.0)[:5] == [2.0] * 5

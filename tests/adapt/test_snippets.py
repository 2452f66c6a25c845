"""Snippet planning: the photometric motion test, strides, skipped snippets, GPS speed, the held-out split."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.adapt.snippets import _gray_half, gps_distance, photometric_motion, plan_snippets
from dlnet_cli.adapt.video import ArraySequence, VideoFrames, base_stride, candidate_targets, needed_positions
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.io.gps import GpsTrack


def _texture(width: int = 160, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((32, width, 3)) * 255).astype(np.uint8), (5, 5), 0)


def _video(shifts: list[int], fps: float = 10.0) -> VideoFrames:
    """Frames of a texture panned by ``shifts[i]`` pixels (64x32)."""
    tex = _texture()
    frames = {i: np.ascontiguousarray(tex[:, s : s + 64]) for i, s in enumerate(shifts)}
    seq = ArraySequence("pan", frames, Intrinsics(40.0, 40.0, 31.5, 15.5, 64, 32))
    n = len(shifts)
    return VideoFrames(
        seq, {i: i / fps for i in range(n)}, {i: i for i in range(n)}, n, fps, 1, list(range(1, n - 1)), "pan"
    )


def test_photometric_motion_of_a_shifted_ramp_is_closed_form():
    x = np.arange(50, dtype=np.float32)[None].repeat(20, 0)
    a, b = 0.01 * x, 0.01 * (x + 1)  # shifted by one pixel: |a - b| = 0.01, mean |grad| = (0.01 + 0) / 2
    assert photometric_motion(a, b) == pytest.approx(2.0, rel=1e-5)
    assert photometric_motion(a, a) == 0.0


def test_static_frames_are_skipped_and_moving_ones_kept():
    shifts = [2 * i for i in range(10)] + [20] * 10  # panning 2 px a frame, then the camera stops
    plan = plan_snippets(_video(shifts), AdaptOptions(holdout_min=1, holdout_frac=0.0))
    skipped = [s["frame"] for s in plan.skipped]
    assert skipped == list(range(10, 19))  # every middle frame whose next frame is identical to it
    assert all(s["reason"] == "static" and s["value"] == 0.0 for s in plan.skipped)
    moving = sorted([s.target for s in plan.train + plan.holdout])
    assert set(moving) <= set(range(1, 10)) and len(moving) + plan.excluded == 9 and plan.strides == {1: 9}
    assert plan.summary()["skipped_by_reason"] == {"static": 9}


def test_slow_snippets_take_farther_neighbours():
    video = _video([i for i in range(24)])  # 1 px a frame
    g = {p: _gray_half(video.sequence.frame(p)) for p in (8, 9, 10, 11, 12)}
    m1 = min(photometric_motion(g[10], g[9]), photometric_motion(g[10], g[11]))
    m2 = min(photometric_motion(g[10], g[8]), photometric_motion(g[10], g[12]))
    assert m1 < m2
    opts = AdaptOptions(target_motion=(m1 + m2) / 2, holdout_min=0, holdout_frac=0.0)
    plan = plan_snippets(video, opts)
    by_target = {s.target: s for s in plan.train + plan.holdout}
    assert (by_target[10].prev, by_target[10].next) == (8, 12)  # stride 2: the smallest that reaches the target
    # frames 1 and 22 have no neighbour 2 frames away: their largest motion (stride 1) exceeds min_motion
    assert not plan.skipped and (by_target[1].prev, by_target[1].next) == (0, 2)
    plan = plan_snippets(video, opts.replace(min_motion=(m1 + m2) / 2))
    assert [s["frame"] for s in plan.skipped] == [1, 22]  # ... unless min_motion is above it


def test_holdout_is_spread_and_its_neighbours_are_not_trained_on():
    plan = plan_snippets(_video([2 * i for i in range(42)]), AdaptOptions(holdout_frac=0.1))
    held = [s.target for s in plan.holdout]
    assert len(held) == 4 and held == sorted(held) and held[0] > 1 and held[-1] < 40
    train = [s.target for s in plan.train]
    assert all(abs(t - h) > 1 for t in train for h in held)
    assert len(train) + len(held) + plan.excluded + len(plan.skipped) == 40 and plan.excluded == 8


def test_gps_speed_skips_stops_and_gives_step_lengths():
    track = GpsTrack(np.array([0.0, 0.999, 1.0, 5.0]), np.array([0.0, 0.0, 5.0, 5.0]), "csv time,speed")
    plan = plan_snippets(_video([2 * i for i in range(30)]), AdaptOptions(), track)
    assert plan.test == "gps"
    assert [s["frame"] for s in plan.skipped] == list(range(1, 10)) and plan.skipped[0]["reason"] == "gps_speed"
    for t in range(11, 29):
        assert plan.steps_m[t] == pytest.approx((0.5, 0.5), abs=1e-9)  # 5 m/s x 0.1 s
    assert gps_distance(track, 2.0, 3.0) == pytest.approx(5.0)


def test_candidates_of_long_videos_are_bounded():
    assert base_stride(10) == 1 and base_stride(30) == 3 and base_stride(4) == 1
    t = candidate_targets(1000, 3, 3, 50)
    assert len(t) == 50 and t[0] == 3 and t[-1] == 996
    need = needed_positions(t, 3, 3, 1000)
    assert len(need) <= 50 * 7 and all(0 <= q < 1000 for q in need)

"""The car model's translation directions: exact on a circular drive with a tilted camera (a corrupted two-view
direction is replaced by the true one), and left alone for a camera that slides or with too few two-view poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dlnet_cli.adapt.vehicle_motion import vehicle_directions


def _yaw(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _records(cams: list[np.ndarray]) -> dict[int, np.ndarray]:
    """Two-view records ``X_s = R X_t + t`` (unit t) of the snippets (t-1, t, t+1) of camera-to-world poses."""
    out = {}
    for i, t in enumerate(range(1, len(cams) - 1)):
        rec = np.zeros((2, 13))
        for side, s in enumerate((t - 1, t + 1)):
            T = np.linalg.inv(cams[s]) @ cams[t]
            rec[side] = [1.0, *T[:3, :3].ravel(), *(T[:3, 3] / np.linalg.norm(T[:3, 3]))]
        out[i] = rec
    return out


def _arc(n: int, yaw_step: float, mount: np.ndarray) -> list[np.ndarray]:
    """A car turning ``yaw_step`` radians a 1 m step along a circle, its camera turned by ``mount`` on it."""
    cams, heading, pos = [], 0.0, np.zeros(3)
    for _ in range(n):
        C = np.eye(4)
        C[:3, :3], C[:3, 3] = _yaw(heading) @ mount, pos
        cams.append(C)
        pos = pos + _yaw(heading + yaw_step / 2) @ np.array([0.0, 0.0, 1.0])  # the chord: half-way through the turn
        heading += yaw_step
    return cams


def test_a_circular_drive_gets_its_exact_directions():
    mount = cv2.Rodrigues(np.array([0.02, 0.035, 0.01]))[0]  # pitch, yaw, roll of the camera on the car
    truth = _records(_arc(14, np.radians(3.0), mount))
    noisy = {i: r.copy() for i, r in truth.items()}
    noisy[4][1, 10:13] = _yaw(np.radians(10.0)) @ noisy[4][1, 10:13]  # traffic pulled one direction 10 degrees off
    out, rec = vehicle_directions(noisy)
    assert rec["used"] and rec["sides"] == 24 and rec["deviation_median_deg"] < 1e-6
    assert rec["forward"] == pytest.approx(mount.T @ [0.0, 0.0, 1.0], abs=1e-4)  # the car's axis in the camera
    for i in truth:
        assert out[i][:, 10:13] == pytest.approx(truth[i][:, 10:13], abs=1e-6)
        assert np.array_equal(out[i][:, :10], noisy[i][:, :10])  # rotations and flags untouched


def test_a_sliding_camera_and_too_few_sides_are_left_alone():
    rng = np.random.default_rng(0)
    cams = _arc(14, np.radians(1.0), np.eye(3))
    for C in cams[1:]:
        C[:3, 3] += rng.normal(0.0, 0.3, 3)  # a hand-held camera: sideways and up as much as forward
    slides = _records(cams)
    out, rec = vehicle_directions(slides)
    assert not rec["used"] and "not on a car" in rec["reason"] and rec["deviation_median_deg"] > 3.0
    assert out is slides
    few = {i: r for i, r in _records(_arc(5, 0.0, np.eye(3))).items()}  # 3 snippets: 6 sides
    out, rec = vehicle_directions(few)
    assert not rec["used"] and "6 two-view sides" in rec["reason"] and out is few

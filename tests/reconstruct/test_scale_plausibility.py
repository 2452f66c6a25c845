"""Scale plausibility of the road-plane gate: implied speeds over 70 m/s and 2x scale jumps are rejected with their
reason in run.json; under 30 % of the frames through the gate, one warning line names the likely cause."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dlnet_cli.reconstruct.reconstruct_run import run_reconstruct
from dlnet_cli.reconstruct.scale import RoadGate, gate_diagnosis
from dlnet_cli.reconstruct.stream import ScaleConfig

Q = np.array([0.0, 1.0, 0.0])  # a level road 1 depth unit below the camera


def test_implied_speed_over_70_m_s_is_rejected_from_the_first_frame():
    gate = RoadGate(1.65)
    fast = gate.push(Q, 5.0, dt=0.1)  # 1.65 * 5 = 8.25 m in 0.1 s: 82.5 m/s
    assert fast.scale is None and fast.reason == "implied speed 82 m/s over 70"
    ok = gate.push(Q, 1.0, dt=0.1)  # 16.5 m/s
    assert ok.reason is None and ok.scale == pytest.approx(1.65)


def test_a_scale_that_jumps_more_than_2x_is_rejected():
    gate = RoadGate(1.65)
    assert gate.push(Q, 1.0, dt=0.1).reason is None
    up = gate.push(2.5 * Q, 0.4, dt=0.1)  # same step length (the median check passes), 2.5x the scale
    assert up.scale is None and up.reason.startswith("scale jumps 2.50x")
    down = gate.push(0.4 * Q, 2.5, dt=0.1)
    assert down.scale is None and down.reason.startswith("scale jumps 0.40x")
    assert gate.push(1.8 * Q, 1.0 / 1.8, dt=0.1).reason is None  # 1.8x: plausible


def test_gate_diagnosis_names_the_likely_cause():
    assert gate_diagnosis([None] * 3 + ["no plane"] * 7) is None  # 30 % passed: no warning
    speed = gate_diagnosis([None] + ["implied speed 99 m/s over 70"] * 9)
    assert speed.startswith("only 10% of the frames passed") and "--camera-height" in speed and "\n" not in speed
    hood = gate_diagnosis([None] + ["normal 70.0 deg from the down axis"] * 6 + ["scale jumps 3.00x"] * 3)
    assert "static region the mask missed" in hood
    assert "no road visible" in gate_diagnosis(["no plane"] * 4 + ["road residual 3.0x the image's"] * 4)


def test_a_wrong_camera_height_is_rejected_and_reported(gt_drive, tmp_path):
    """10 m/s at 10 frames/s with a 16.5 m camera height (a typo for 1.65): every step implies 100 m/s."""
    src, pre, dp, pp = gt_drive.providers()
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("road", camera_height=16.5))
    road = s["scale"]["road"]
    assert road["accepted"] == 0 and road["pass_share"] == 0.0
    assert all("implied speed" in why for _, why in road["rejected"])
    line = next(w for w in s["warnings"] if "road-plane scale gate" in w)
    assert "--camera-height" in line
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["scale"]["road"]["per_frame"][0]["rejected"].startswith("implied speed")

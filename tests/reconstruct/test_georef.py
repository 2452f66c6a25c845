"""GPS fusion (GTSAM pose graph, :mod:`dlnet_cli.reconstruct.georef`): a synthetic turning drive's GT poses
perturbed as a visual odometry would be (scale error, heading drift, noise) fused with noisy 1 Hz fixes and two
40 m outliers; the heading fit in closed form; the stage's warnings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dlnet_cli.evaluate.trajectory_metrics import ate
from dlnet_cli.io.gps import GpsFixes, GpsTrack
from dlnet_cli.reconstruct.georef import EnuFixes, FusionOptions, GpsFusion, fit_heading, level_rotation
from dlnet_cli.synth import SynthDrive

pytest.importorskip("gtsam")

SEED = 1001  # an evaluation seed (>= 1000): nothing is tuned on it
HEADING = math.radians(30.0)  # camera 0 looks 30 degrees north of east


def perturbed_vo(P: np.ndarray, rng: np.random.Generator, scale: float = 1.03, drift_deg: float = 0.02,
                 rot_noise: float = 5e-4, trans_noise: float = 0.01) -> np.ndarray:
    """GT camera-to-world poses (N, 4, 4) re-chained from their steps with the errors of a visual odometry: every
    step's translation times ``scale``, a heading drift of ``drift_deg`` per step, rotation noise (rad) and
    translation noise (m) per axis."""
    V = [np.eye(4)]
    drift = Rotation.from_rotvec([0.0, math.radians(drift_deg), 0.0])  # about the camera's down axis
    for j in range(1, len(P)):
        step = np.linalg.inv(P[j - 1]) @ P[j]
        step[:3, 3] = step[:3, 3] * scale + rng.normal(0.0, trans_noise, 3)
        step[:3, :3] = (drift * Rotation.from_rotvec(rng.normal(0.0, rot_noise, 3))).as_matrix() @ step[:3, :3]
        V.append(V[-1] @ step)
    return np.stack(V)


def test_fused_drive_beats_visual_only_and_rejects_the_two_outliers():
    fps = 5.0
    d = SynthDrive(seed=SEED, frames=300, size=(416, 128), speed=10.0, fps=fps, turn_deg=90.0)  # 60 s, 600 m
    P = d.poses()
    T = np.eye(4)
    T[:3, :3] = level_rotation(HEADING)
    gt = T @ P  # GT camera-to-ENU poses (origin: the first camera)
    rng = np.random.default_rng(0)
    V = perturbed_vo(P, rng)
    times = np.arange(len(P)) / fps
    tf = np.arange(0.0, times[-1] + 1e-9, 1.0)  # 1 Hz fixes
    enu = gt[np.rint(tf * fps).astype(int), :3, 3].copy()
    sigma = 3.0 / math.sqrt(2.0)  # 3 m horizontal RMS (2.12 m per axis)
    enu[:, :2] += rng.normal(0.0, sigma, (len(tf), 2))
    enu[:, 2] += rng.normal(0.0, 2 * sigma, len(tf))
    outliers = [7, 19]
    enu[7, 0] += 40.0
    enu[19, 1] -= 40.0
    fusion = GpsFusion(EnuFixes(tf, enu, np.full(len(tf), 3.0), np.full(len(tf), 6.0)), FusionOptions())
    got = {}
    for j in range(len(P)):
        got.update({k: X for k, X, _ in fusion.push(j, times[j], V[j], j)})
        assert len(fusion.window) <= (FusionOptions().lag_s + 2) * fps  # the window stays bounded
    got.update({k: X for k, X, _ in fusion.finish()})
    F = np.stack([got[j] for j in range(len(P))])
    fused = float(np.sqrt(np.mean(np.sum((F[:, :2, 3] - gt[:, :2, 3]) ** 2, axis=1))))  # no alignment
    visual = ate(V, P, "sim3").rmse  # visual-only, Sim(3)-aligned to GT
    print(f"fused horizontal RMSE {fused:.2f} m (georeferenced, no alignment); visual-only Sim(3) ATE {visual:.2f} m")
    assert fused <= 1.5, fused
    assert fused < visual
    s = fusion.summary()
    assert sorted(r["fix"] for r in s["rejected"]) == outliers  # both outliers, no good fix
    assert s["fixes_used"] == len(tf) and fusion.failed is None


def test_heading_fit_closed_form():
    rng = np.random.default_rng(1)
    vis = rng.uniform(-50, 50, (20, 3))  # camera-0 points (x right, y down, z forward)
    R = level_rotation(1.1)
    enu = vis @ R.T + np.array([5.0, -7.0, 0.0])
    enu[3, :2] += 60.0  # an outlier
    yaw, t, ok = fit_heading(vis[:, [0, 2]], enu[:, :2], 3.0)
    assert yaw == pytest.approx(1.1, abs=1e-9) and np.allclose(t, [5.0, -7.0]) and not ok[3] and ok.sum() == 19
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ [0, 0, 1], [math.cos(1.1), math.sin(1.1), 0]) and np.allclose(R @ [0, 1, 0], [0, 0, -1])


def test_too_few_fixes_or_a_parked_start_fall_back_to_speed_only():
    from dlnet_cli.io.frames import ArraySource
    from dlnet_cli.reconstruct.georef_run import GeorefStage

    src = ArraySource([np.zeros((8, 8, 3), np.uint8)] * 30, fps=10.0)
    nan2 = np.full(2, np.nan)
    two = GpsFixes(np.array([0.0, 1.0]), np.array([48.0, 48.0001]), np.array([11.0, 11.0]), nan2, nan2, nan2)
    track = GpsTrack(np.array([0.5]), np.array([11.1]), "csv time,lat,lon", "gps.csv", (0.0, 1.0), two)
    warnings: list[str] = []
    assert GeorefStage.create(track, src, print, warnings) is None
    assert "2 position fix(es) within the video" in warnings[0] and "speed only" in warnings[0]
    # fixes that never spread out (parked): the fusion gives up, frames come back with their visual poses
    n = 40
    fx = EnuFixes(np.arange(n) * 1.0, np.zeros((n, 3)), np.full(n, 3.0), np.full(n, 6.0))
    fusion = GpsFusion(fx, FusionOptions(max_init_wait_s=20.0))
    out = [r for j in range(n * 2) for r in fusion.push(j, j * 0.5, np.eye(4), j)] + fusion.finish()
    assert len(out) == n * 2 and fusion.failed and "not fused" in fusion.failed

"""Pose refinement and the robust road-plane scale: an exact pose stays exact, a crafted pose error is corrected,
a synthetic 90-degree turn (the bundled pose network does not turn) is recovered, a wall in the road box is
rejected and the scale held, GPS + camera height report their disagreement, and the Gauss-Newton's sampler agrees
with the training warp."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from dlnet_cli.cli._setup import _scale_mode
from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.trajectory_metrics import ate
from dlnet_cli.geometry.se3_numpy import invert_se3, rotation_angle
from dlnet_cli.geometry.warp import warp
from dlnet_cli.inference.providers import GroundTruthPoses
from dlnet_cli.io.trajectories import read_trajectory_kitti
from dlnet_cli.reconstruct.pose_refiner import PoseRefiner, RefineOptions, View
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.refine import _sample, _select, exp_se3, pyramid, refine_step
from dlnet_cli.reconstruct.scale import LengthScaler, RoadGate, ground_plane_q
from dlnet_cli.reconstruct.stream import FrameStream, ScaleConfig


def _rot_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(rotation_angle(A[:3, :3] @ B[:3, :3].T)[0]))


def _step(poses: np.ndarray, j: int) -> np.ndarray:
    return np.linalg.inv(poses[j + 1]) @ poses[j]  # T_{j+1,j}


def test_gn_sampler_is_the_training_warp(gt_drive):
    """The sparse sampler of the Gauss-Newton gives what :func:`warp` gives at the selected pixels."""
    d, K = gt_drive, gt_drive.drive.K
    T = _step(d.poses, 3)
    level = pyramid(d.rgb[3], d.rgb[4], d.depth[3], K, 1)[0]
    pts, ref, _, _ = _select(level, RefineOptions().config, road=False)
    val, _, ok = _sample(level, T[:3, :3] @ pts + T[:3, 3:])
    h, w = level.It.shape
    src = torch.from_numpy(np.ascontiguousarray(level.src[..., 0]))[None, None]
    warped, valid = warp(src, torch.from_numpy(level.D)[None, None], torch.from_numpy(T).float()[None],
                         torch.from_numpy(K).float()[None])
    u = np.round(K[0, 0] * pts[0] / pts[2] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * pts[1] / pts[2] + K[1, 2]).astype(int)
    expect = warped[0, 0].numpy()[v, u]
    inside = valid[0, 0].numpy()[v, u] > 0
    assert (ok == inside).mean() > 0.99 and ok.sum() > 1000
    np.testing.assert_allclose(val[ok & inside], expect[ok & inside], atol=2e-3)  # OpenCV's 1/32-pixel bilinear


def test_an_exact_pose_stays_exact(gt_drive, tmp_path):
    """GT depth and poses with refinement on (the default): the trajectory stays within 2 mm of GT."""
    src, pre, dp, pp = gt_drive.providers()
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("gps", track=gt_drive.gps()), gt_poses=gt_drive.poses)
    est = read_trajectory_kitti(tmp_path / "trajectory_kitti.txt")
    assert np.abs(est[:, :3, 3] - gt_drive.poses[:, :3, 3]).max() < 2e-3
    assert max(_rot_deg(a, b) for a, b in zip(est, gt_drive.poses, strict=True)) < 0.02
    assert s["refinement"]["enabled"] and s["refinement"]["steps"] == gt_drive.n - 1
    assert s["ate"]["se3_rmse"] < 2e-3


def test_refinement_corrects_a_crafted_pose_error(gt_drive):
    """A step with 2 degrees too little yaw and 20 % too much translation comes back to within 0.05 deg and 3 %."""
    d, K = gt_drive, gt_drive.drive.K
    for j in (2, 9, 15):
        G = _step(d.poses, j)
        bad = G.copy()
        bad[:3, :3] = exp_se3(np.array([0.0, 0.0, 0.0, 0.0, math.radians(2.0), 0.0]))[:3, :3] @ G[:3, :3]
        bad[:3, 3] *= 1.2
        fit = refine_step(d.rgb[j], d.rgb[j + 1], d.depth[j], K, bad)
        assert _rot_deg(bad, G) > 1.9 and _rot_deg(fit.T, G) < 0.05, j
        assert np.linalg.norm(fit.T[:3, 3] - G[:3, 3]) < 0.03 * np.linalg.norm(G[:3, 3]), j


class _UnderTurning(GroundTruthPoses):
    """GT translations, rotations at 30 % of the truth (as a pose network that under-turns)."""

    def _rel(self, a: int, b: int) -> np.ndarray:
        T = super()._rel(a, b)
        from scipy.spatial.transform import Rotation

        T[:3, :3] = Rotation.from_rotvec(0.3 * Rotation.from_matrix(T[:3, :3]).as_rotvec()).as_matrix()
        return T


def _run(src, pre, dp, pp, scale: ScaleConfig, refine: RefineOptions | None) -> tuple[np.ndarray, FrameStream]:
    stream = FrameStream(pre, dp, pp, scale, refine=refine)
    return np.stack([r.pose for r in stream.run(src)]), stream


def test_refinement_corrects_an_under_turning_pose_provider(gt_drive):
    src, pre, dp, _ = gt_drive.providers(factor=1.0)
    pp = _UnderTurning(gt_drive.poses)
    scale = ScaleConfig("gps", track=gt_drive.gps(), window=1)
    raw, _ = _run(src, pre, dp, pp, scale, None)
    ref, stream = _run(src, pre, dp, pp, scale, RefineOptions())
    e_raw, e_ref = ate(raw, gt_drive.poses, "se3").rmse, ate(ref, gt_drive.poses, "se3").rmse
    assert e_ref < 0.4 * e_raw and e_ref < 0.01, (e_raw, e_ref)
    refined = [r["source"] != "pose_net" for r in stream.refiner.records]
    assert sum(refined) >= 0.8 * len(refined)  # the rest: the loss gain of a tiny rotation is under min_gain


@pytest.fixture(scope="module")
def turn_drive():
    """40 frames, 10 m/s, the road turning 90 degrees (39 m of road)."""
    from dlnet_cli.synth import SynthDrive

    d = SynthDrive(seed=21, frames=40, size=(416, 128), speed=10.0, turn_deg=90.0)
    return d, [d.render(i)[0] for i in range(d.frames)], d.poses()


def test_ninety_degree_turn_refined_beats_the_pose_network(turn_drive):
    """The bundled pose network does not turn on this drive; refinement (with the essential-matrix fallback where
    the turn is sharpest) recovers the trajectory."""
    from dlnet_cli.geometry.camera import Intrinsics
    from dlnet_cli.inference.predictor import NetworkDepth, NetworkPose
    from dlnet_cli.inference.preprocess import Preprocessor
    from dlnet_cli.io.frames import ArraySource
    from dlnet_cli.io.gps import GpsTrack
    from dlnet_cli.models.weights import default_weights_path, load_weights

    d, frames, gt = turn_drive
    assert _rot_deg(gt[-1], gt[0]) > 85
    K = d.K
    pre = Preprocessor(d.size, d.size, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.size))
    model = load_weights(default_weights_path())
    gps = GpsTrack(np.arange(d.frames) / d.fps, np.full(d.frames, d.speed), "csv time,speed", "gps.csv")
    scale = ScaleConfig("gps", track=gps)
    dp, pp = NetworkDepth(model), NetworkPose(model)
    raw, _ = _run(ArraySource(frames, fps=d.fps), pre, dp, pp, scale, None)
    ref, stream = _run(ArraySource(frames, fps=d.fps), pre, dp, pp, scale, RefineOptions())
    e_raw, e_ref = ate(raw, gt, "se3").rmse, ate(ref, gt, "se3").rmse
    assert e_ref < 0.5 and e_ref < 0.2 * e_raw, (e_raw, e_ref)
    assert _rot_deg(ref[-1], gt[-1]) < 5.0 < _rot_deg(raw[-1], gt[-1])
    assert any(r["source"].startswith("essential") for r in stream.refiner.records)  # the fallback was needed


def _wall_pair(rng: np.random.Generator, K: np.ndarray, size: tuple[int, int], z: float, forward: float):
    """Frames t, t+1 of a textured wall facing the camera at ``z`` m, the camera moving ``forward`` m."""
    w, h = size
    tex = rng.uniform(0, 255, (h // 4, w // 4, 3)).astype(np.float32)
    import cv2

    img_s = cv2.resize(cv2.GaussianBlur(tex, (0, 0), 1.0), (w, h), interpolation=cv2.INTER_CUBIC)
    T = np.eye(4)
    T[2, 3] = -forward  # T_{t+1,t}: points move towards the camera
    depth_t = np.full((h, w), z, np.float32)
    src = torch.from_numpy(img_s).permute(2, 0, 1)[None]
    warped, _ = warp(src, torch.from_numpy(depth_t)[None, None], torch.from_numpy(T).float()[None],
                     torch.from_numpy(K).float()[None])
    img_t = warped[0].permute(1, 2, 0).numpy()
    return np.clip(img_t, 0, 255).astype(np.uint8), np.clip(img_s, 0, 255).astype(np.uint8), depth_t, T


def test_a_wall_in_the_road_box_is_rejected_and_the_scale_held(gt_drive):
    K, size = gt_drive.drive.K, (gt_drive.width, gt_drive.height)
    a, b, depth, T = _wall_pair(np.random.default_rng(0), K, size, z=6.0, forward=0.5)
    assert ground_plane_q(depth, K) is None  # the depth-map fit: no road below the camera
    fit = refine_step(a, b, depth, K, T, q0=np.array([0.0, 1.0 / 1.65, 0.0]))  # the plane fit starts level
    n = fit.q / np.linalg.norm(fit.q)
    assert abs(n[2]) > 0.9  # the fit finds the wall (normal along the optical axis) ...
    gate = RoadGate(1.65)
    road = gate.push(fit.q, float(np.linalg.norm(fit.T[:3, 3])), fit.road_sigma / fit.sigma, fit.q_rel_std)
    assert road.scale is None and "from the down axis" in road.reason  # ... and the gate rejects it
    # in a sequence: good road frames, the wall, good again -> the wall's frame holds the scale
    good = np.array([0.0, 1.0 / 1.65, 0.0])
    scaler, gate, out = LengthScaler(window=1), RoadGate(1.65), []
    for q in [good, good, good, fit.q, good]:
        est = gate.push(q, 0.5)
        out += scaler.push(est.step_m, 0.5 if est.step_m is not None else None)
    out += scaler.finish()
    assert out == pytest.approx([1.0] * 5)


def test_road_gate_consistency_and_length_scaler():
    gate = RoadGate(1.65, history=4, min_history=2)
    q = np.array([0.0, 1.0, 0.0])
    assert [gate.push(q, 1.0).reason for _ in range(3)] == [None] * 3
    jump = gate.push(2 * q, 1.0)  # the step length doubles from one frame to the next: rejected
    assert jump.scale is None and "off the recent median" in jump.reason
    tilted = gate.push(np.array([0.0, 1.0, 0.2]), 1.0)  # 11 degrees off the recent normals
    assert tilted.scale is None and "off the recent ones" in tilted.reason
    assert gate.push(None).reason == "no plane"
    for _ in range(4):  # rejections in a row reset the reference: a new speed is learnt
        gate.push(3 * q, 1.0)
    assert gate.push(3 * q, 1.0).scale == pytest.approx(4.95)
    s = LengthScaler(window=3)
    out = []
    for m, n in [(None, 1.0), (2.0, 1.0), (2.0, 2.0), (None, 2.0), (2.0, 0.0)]:
        out += s.push(m, n)
    out += s.finish()
    assert out == pytest.approx([2.0, 2.0, 1.0, 1.0, 1.0])  # first frames take the first, no length / norm holds


def test_refined_flat_road_scale_and_gps_with_camera_height(gt_drive, tmp_path):
    src, pre, dp, pp = gt_drive.providers()
    s = run_reconstruct(src, pre, dp, pp, tmp_path / "road", ScaleConfig("road", camera_height=1.65))
    path = s["trajectory"]["length"]
    true = float(np.sum(np.linalg.norm(np.diff(gt_drive.poses[:, :3, 3], axis=0), axis=1)))
    assert abs(path / true - 1) < 0.05 and abs(s["scale"]["median"] * gt_drive.factor - 1) < 0.05
    road = s["scale"]["road"]
    assert road["accepted"] >= gt_drive.n - 4 and abs(road["implied_camera_height_median"] - 1.65) < 0.05
    g = run_reconstruct(src, pre, dp, pp, tmp_path / "gps", ScaleConfig("gps", track=gt_drive.gps(),
                                                                          camera_height=1.65))
    run = json.loads((tmp_path / "gps" / "run.json").read_text())
    check = run["scale"]["road"]
    assert run["scale"]["mode"] == "gps" and g["trajectory"]["length"] == pytest.approx(true, rel=1e-3)
    assert abs(check["disagreement_median"]) < 0.07 and abs(check["implied_camera_height_median"] - 1.65) < 0.12
    frame = next(f for f in check["per_frame"] if f is not None and f["rejected"] is None)
    assert {"disagreement", "implied_camera_height", "confidence", "angle_deg"} <= set(frame)
    assert run["refinement"]["fallbacks"] is not None and "per_step" in run["refinement"]


def test_gps_and_camera_height_together_only_for_reconstruct():
    assert _scale_mode("gps.csv", 1.65, both=True) == "gps"
    with pytest.raises(DlnetError, match="exclude each other in dlnet depth"):
        _scale_mode("gps.csv", 1.65)


def test_no_refine_poses_keeps_the_network_steps(gt_drive, tmp_path):
    src, pre, dp, _ = gt_drive.providers(factor=1.0)
    pp = _UnderTurning(gt_drive.poses)
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("none"), ReconstructOptions(refine_poses=False))
    est = read_trajectory_kitti(tmp_path / "trajectory_kitti.txt")
    T = invert_se3(est[1]) @ est[0]
    np.testing.assert_allclose(T, invert_se3(pp._rel(0, 1)), atol=1e-9)  # step 0 -> 1: snippet 1's backward pose
    assert s["refinement"] == {"enabled": False}


def test_refiner_records_a_fallback_when_the_fit_is_poor(gt_drive):
    """After good steps, a step whose next frame is noise: the fit is poor (its loss far over the recent ones), the
    essential matrix finds nothing, the step keeps the network's pose and run.json says so."""
    from dlnet_cli.reconstruct.pose_refiner import refinement_summary

    d, K = gt_drive, gt_drive.drive.K
    pre = gt_drive.providers()[1]
    ref = PoseRefiner(K, RefineOptions())
    views = [View(d.rgb[j], d.depth[j], d.rgb[j], pre) for j in range(6)]
    for j in range(5):
        ref.step(j, views[j], views[j + 1], _step(d.poses, j))
    noise = np.random.default_rng(0).integers(0, 255, d.rgb[0].shape).astype(np.uint8)
    T, _ = ref.step(5, views[5], View(noise, d.depth[6], noise, pre), _step(d.poses, 5))
    assert ref.records[-1]["poor_fit"] and ref.records[-1]["source"] == "pose_net"
    np.testing.assert_allclose(T, _step(d.poses, 5))
    assert refinement_summary(ref, 7)["fallbacks"]["pose_net"][-1] == 5

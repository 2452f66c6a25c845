"""Pipelines with ground truth injected (synthetic drive): trajectory, scale recovery, fusion accuracy, streaming,
snippet-pose averaging, Ctrl-C, depth files at the input resolution."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.geometry.projection import backproject_np
from dlnet_cli.geometry.se3 import average_poses, transform_np
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.inference.providers import GroundTruthDepth, GroundTruthPoses
from dlnet_cli.io.depthmaps import read_depth_png16
from dlnet_cli.io.frames import ArraySource
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.io.trajectories import read_trajectory_kitti, read_trajectory_tum
from dlnet_cli.reconstruct.depth_run import DepthRunOptions, run_depth
from dlnet_cli.reconstruct.fusion import read_ply_points
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.stream import ScaleConfig
from dlnet_cli.synth import SynthDrive

N = 20
W, H = 416, 128
FACTOR = 0.37  # unknown scale of the injected "relative" depth and translations


@pytest.fixture(scope="module")
def drive():
    d = SynthDrive(seed=3, frames=N, size=(W, H))
    frames = [d.render(i) for i in range(N)]
    rgb = [f[0] for f in frames]
    depth = np.stack([f[1] for f in frames])
    return d, rgb, depth, d.poses()


def _setup(drive, factor=FACTOR):
    d, rgb, depth, poses = drive
    pre = Preprocessor((W, H), (W, H), Intrinsics(d.K[0, 0], d.K[1, 1], d.K[0, 2], d.K[1, 2], W, H))
    src = ArraySource(rgb, fps=d.fps)
    return src, pre, GroundTruthDepth(lambda i: depth[i], factor), GroundTruthPoses(poses, factor)


def _gps(drive):
    d = drive[0]
    t = np.arange(N) / d.fps
    return GpsTrack(t, np.full(N, d.speed), "csv time,speed", "gps.csv")


def test_trajectory_equals_ground_truth_relative_and_metric(drive, tmp_path):
    poses = drive[3]
    src, pre, dp, pp = _setup(drive)
    s = run_reconstruct(src, pre, dp, pp, tmp_path / "rel", ScaleConfig("none"))
    assert s["units"] == "relative" and any("relative units" in w for w in s["warnings"])
    est = read_trajectory_kitti(tmp_path / "rel" / "trajectory_kitti.txt")
    gt_rel = poses.copy()
    gt_rel[:, :3, 3] *= FACTOR
    np.testing.assert_allclose(est, gt_rel, atol=1e-6)
    s = run_reconstruct(src, pre, dp, pp, tmp_path / "gps", ScaleConfig("gps", track=_gps(drive)),
                        gt_poses=poses, gt_timestamps=None)
    est = read_trajectory_kitti(tmp_path / "gps" / "trajectory_kitti.txt")
    np.testing.assert_allclose(est, poses, atol=1e-3)  # metric: equal to GT (mm)
    t, tum = read_trajectory_tum(tmp_path / "gps" / "trajectory_tum.txt")
    np.testing.assert_allclose(t, np.arange(N) / 10.0)
    np.testing.assert_allclose(tum, poses, atol=1e-3)
    scale_err = abs(s["scale"]["median"] * FACTOR - 1.0)
    assert scale_err < 0.01, scale_err
    assert max(abs(v * FACTOR - 1) for v in s["scale"]["per_frame"]) < 0.01
    assert s["ate"]["se3_rmse"] < 1e-3 and s["ate"]["matched"] == N
    for name in ("cloud.ply", "trajectory.ply", "preview_bev.png", "preview_depth.png", "run.json"):
        assert (tmp_path / "gps" / name).is_file()
    run = json.loads((tmp_path / "gps" / "run.json").read_text())
    assert run["scale"]["mode"] == "gps" and run["frames"] == N and run["intrinsics_model"]["fx"] == pytest.approx(
        drive[0].K[0, 0])


def test_flat_road_scale_within_2_percent_and_fusion_accuracy(drive, tmp_path):
    _, _, depth, poses = drive
    src, pre, dp, pp = _setup(drive)
    voxel = 0.1
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("road", camera_height=1.65),
                        ReconstructOptions(voxel=voxel, max_depth=40.0))
    err = abs(s["scale"]["median"] * FACTOR - 1.0)
    assert err < 0.02, err
    assert max(abs(v * FACTOR - 1) for v in s["scale"]["per_frame"]) < 0.02
    # fused points vs the true surface (GT depth of every frame, back-projected with GT poses)
    pts, cols = read_ply_points(tmp_path / "cloud.ply")
    assert len(pts) > 10000 and cols.dtype == np.uint8
    K = drive[0].K
    surface = np.concatenate([transform_np(poses[i], backproject_np(depth[i], K)[0]) for i in range(N)])
    dist = cKDTree(surface).query(pts)[0]
    within = float(np.mean(dist < 2 * voxel))
    assert within >= 0.95, within
    assert np.all(np.linalg.norm(pts - poses[:, :3, 3].mean(0), axis=1) < 40 + 20)


def test_mesh(drive, tmp_path):
    src, pre, dp, pp = _setup(drive)
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("gps", track=_gps(drive)),
                        ReconstructOptions(every=10, mesh=True, voxel=0.2, max_depth=20.0))
    assert s["mesh"]["triangles"] > 1000 and (tmp_path / "mesh.ply").is_file()


def test_streaming_is_batch_size_invariant(drive, tmp_path):
    src, pre, dp, pp = _setup(drive)
    a = run_reconstruct(src, pre, dp, pp, tmp_path / "a", ScaleConfig("gps", track=_gps(drive)),
                        ReconstructOptions(batch_size=1, every=4))
    b = run_reconstruct(src, pre, dp, pp, tmp_path / "b", ScaleConfig("gps", track=_gps(drive)),
                        ReconstructOptions(batch_size=7, every=4))
    np.testing.assert_allclose(read_trajectory_kitti(tmp_path / "a" / "trajectory_kitti.txt"),
                               read_trajectory_kitti(tmp_path / "b" / "trajectory_kitti.txt"), atol=1e-9)
    assert a["scale"]["per_frame"] == pytest.approx(b["scale"]["per_frame"])
    assert a["fused_frames"] == 5


class _BiasedForward(GroundTruthPoses):
    """Exact backward poses, forward poses with a translation error of +0.1 in x."""

    def __call__(self, snippets, positions):
        out = super().__call__(snippets, positions)
        out[:, 1, 0, 3] += 0.1
        return out


def test_snippet_pose_averaging_first_and_last_steps(drive, tmp_path):
    poses = drive[3]
    src, pre, dp, _ = _setup(drive, factor=1.0)
    run_reconstruct(src, pre, dp, _BiasedForward(poses), tmp_path, ScaleConfig("none"), ReconstructOptions(every=50))
    est = read_trajectory_kitti(tmp_path / "trajectory_kitti.txt")
    for j in range(N - 1):
        gt_fwd = np.linalg.inv(poses[j + 1]) @ poses[j]  # T_{j+1,j}
        est_fwd = np.linalg.inv(est[j + 1]) @ est[j]
        expect = 0.0 if j == 0 else 0.1 if j == N - 2 else 0.05  # only backward / only forward / the mean
        np.testing.assert_allclose(est_fwd[:3, 3] - gt_fwd[:3, 3], [expect, 0, 0], atol=1e-9)
    # rotation mean of two rotations = the one in between
    from scipy.spatial.transform import Rotation

    A, B = np.eye(4), np.eye(4)
    B[:3, :3] = Rotation.from_rotvec([0, 0.2, 0]).as_matrix()
    np.testing.assert_allclose(Rotation.from_matrix(average_poses([A, B])[:3, :3]).as_rotvec(), [0, 0.1, 0],
                               atol=1e-9)


def test_ctrl_c_writes_complete_outputs_for_frames_done(drive, tmp_path):
    src, pre, dp, pp = _setup(drive)

    def depth_then_interrupt(images, positions):
        if positions[0] >= 12:
            raise KeyboardInterrupt
        return dp(images, positions)

    with pytest.raises(KeyboardInterrupt):
        run_reconstruct(src, pre, depth_then_interrupt, pp, tmp_path, ScaleConfig("none"),
                        ReconstructOptions(batch_size=4))
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["interrupted"] is True and 2 <= run["frames"] < 12
    assert len(read_trajectory_kitti(tmp_path / "trajectory_kitti.txt")) == run["frames"]
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp / spill files


def test_gps_partly_covering_warns(drive, tmp_path):
    src, pre, dp, pp = _setup(drive)
    track = GpsTrack(np.array([0.0, 1.0]), np.array([10.0, 10.0]), "csv time,speed", "gps.csv")
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("gps", track=track), ReconstructOptions(every=50))
    assert any("does not cover 1.00-1.90 s" in w for w in s["warnings"])


def test_depth_files_at_input_resolution_named_by_frame(drive, tmp_path):
    d, rgb, depth, poses = drive
    pad = 16  # frames 416x160: the default crop keeps the centred 416x128 band = the original frame
    frames = [np.pad(f, ((pad, pad), (0, 0), (0, 0))) for f in rgb[:4]]
    K = Intrinsics(d.K[0, 0], d.K[1, 1], d.K[0, 2], d.K[1, 2] + pad, W, H + 2 * pad)
    pre = Preprocessor((W, H + 2 * pad), (W, H), K)
    assert pre.box == (0, pad, W, H)
    s = run_depth(ArraySource(frames, fps=10), pre, GroundTruthDepth(lambda i: depth[i], FACTOR), tmp_path,
                  ScaleConfig("road", camera_height=1.65),
                  options=DepthRunOptions(formats=("png", "png16", "npy", "mp4")))
    assert s["units"] == "meters" and s["frames"] == 4
    names = sorted(p.name for p in (tmp_path / "npy").iterdir())
    assert names == [f"{i:06d}.npy" for i in range(4)]
    full = np.load(tmp_path / "npy" / "000002.npy")
    assert full.shape == (H + 2 * pad, W)
    assert full[:pad].max() == 0 and full[-pad:].max() == 0
    inside = full[pad:-pad]
    valid = depth[2] > 0
    np.testing.assert_allclose(inside[valid], depth[2][valid], rtol=0.02)  # metric again (flat-road scale)
    png16 = read_depth_png16(tmp_path / "png16" / "000002.png")
    np.testing.assert_allclose(png16, np.clip(full, 0, 255.99), atol=1 / 256 + 1e-6)
    assert (tmp_path / "color" / "000003.png").is_file() and (tmp_path / "depth.mp4").stat().st_size > 0
    assert (tmp_path / "preview_depth.png").is_file()
    assert not [p.name for p in tmp_path.rglob(".*")]


def test_network_providers_follow_the_training_conventions():
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.geometry.se3 import pose_from_axis_angle
    from dlnet_cli.inference.predictor import NetworkDepth, NetworkPose
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import LoadedModel

    torch.manual_seed(0)
    snippets = np.random.default_rng(0).integers(0, 255, (2, 3, 64, 128, 3), dtype=np.uint8)
    x = torch.from_numpy(snippets).permute(0, 1, 4, 2, 3).float() / 255.0  # (B, 3, 3, H, W)
    for pose_input in ("snippet", "pairwise"):
        cfg = ModelConfig(height=64, width=128, variant="CC" if pose_input == "pairwise" else "LL",
                          pose_input=pose_input)
        model = LoadedModel(cfg, build_depth_net(cfg).eval(), build_pose_net(cfg).eval())
        T = NetworkPose(model)(snippets, [1, 2])
        with torch.inference_mode():
            if pose_input == "snippet":
                out = model.pose_net(x.reshape(2, 9, 64, 128)).double()
                ref = [pose_from_axis_angle(out[:, i, :3], out[:, i, 3:]) for i in range(2)]
            else:
                a = model.pose_net(torch.cat([x[:, 0], x[:, 1]], 1))[:, 0].double()
                b = model.pose_net(torch.cat([x[:, 1], x[:, 2]], 1))[:, 0].double()
                ref = [pose_from_axis_angle(a[:, :3], a[:, 3:], invert=True), pose_from_axis_angle(b[:, :3], b[:, 3:])]
        np.testing.assert_allclose(T[:, 0], ref[0].numpy(), atol=1e-6)
        np.testing.assert_allclose(T[:, 1], ref[1].numpy(), atol=1e-6)
        depth = NetworkDepth(model)(snippets[:, 1], [1, 2])
        assert depth.shape == (2, 64, 128) and depth.min() >= cfg.min_depth - 1e-6 and depth.max() <= cfg.max_depth

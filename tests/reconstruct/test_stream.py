"""The streaming core with ground truth injected (synthetic drive): trajectories equal to GT (relative and metric),
batch-size invariance, snippet-pose averaging, bounded memory, frames of several sizes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.se3_numpy import average_poses
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.inference.providers import GroundTruthDepth, GroundTruthPoses
from dlnet_cli.io.frames import ArraySource
from dlnet_cli.io.trajectories import read_trajectory_kitti, read_trajectory_tum
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.stream import FrameStream, PreprocessorPerSize, ScaleConfig, StreamStats, stream_frames


def test_trajectory_equals_ground_truth_relative_and_metric(gt_drive, tmp_path):
    poses, N, FACTOR = gt_drive.poses, gt_drive.n, gt_drive.factor
    src, pre, dp, pp = gt_drive.providers()
    raw = ReconstructOptions(refine_poses=False)  # the chaining itself (refined: test_refine.py)
    s = run_reconstruct(src, pre, dp, pp, tmp_path / "rel", ScaleConfig("none"), raw)
    assert s["units"] == "relative" and any("relative units" in w for w in s["warnings"])
    est = read_trajectory_kitti(tmp_path / "rel" / "trajectory_kitti.txt")
    gt_rel = poses.copy()
    gt_rel[:, :3, 3] *= FACTOR
    np.testing.assert_allclose(est, gt_rel, atol=1e-6)
    s = run_reconstruct(src, pre, dp, pp, tmp_path / "gps", ScaleConfig("gps", track=gt_drive.gps()), raw,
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
        gt_drive.drive.K[0, 0])


def test_streaming_is_batch_size_invariant(gt_drive, tmp_path):
    src, pre, dp, pp = gt_drive.providers()
    a = run_reconstruct(src, pre, dp, pp, tmp_path / "a", ScaleConfig("gps", track=gt_drive.gps()),
                        ReconstructOptions(batch_size=1, every=4))
    b = run_reconstruct(src, pre, dp, pp, tmp_path / "b", ScaleConfig("gps", track=gt_drive.gps()),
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


def test_snippet_pose_averaging_first_and_last_steps(gt_drive, tmp_path):
    poses, N = gt_drive.poses, gt_drive.n
    src, pre, dp, _ = gt_drive.providers(factor=1.0)
    run_reconstruct(src, pre, dp, _BiasedForward(poses), tmp_path, ScaleConfig("none"),
                    ReconstructOptions(every=50, refine_poses=False))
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


def test_frames_come_in_order_with_exact_poses_and_bounded_memory(gt_drive):
    """The stream itself: every frame once, in order, its GT pose and depth times the scale; the frames it holds
    stay bounded by the batch and the scale window's look-ahead, whatever the length."""
    src, pre, dp, pp = gt_drive.providers()
    stream = FrameStream(pre, dp, pp, ScaleConfig("gps", track=gt_drive.gps(), window=5), batch_size=3)
    held = []
    results = []
    for res in stream.run(src):
        held.append(len(stream.recs))
        results.append(res)
    assert [r.position for r in results] == list(range(gt_drive.n))
    assert max(held) <= 3 + 5 // 2 + 2 and not stream.recs and not stream.steps
    for r in results:
        np.testing.assert_allclose(r.pose, gt_drive.poses[r.position], atol=1e-3)
        np.testing.assert_allclose(r.depth, gt_drive.depth[r.position] * gt_drive.factor * r.scale, rtol=1e-5)
        assert r.pre is pre and r.frame.rgb.size == 0  # input RGB not kept unless asked


def test_stream_needs_a_pose_provider_for_gps_and_three_frames(gt_drive):
    src, pre, dp, pp = gt_drive.providers()
    with pytest.raises(DlnetError, match="pose network"):
        list(stream_frames(src, pre, dp, None, ScaleConfig("gps", track=gt_drive.gps())))
    with pytest.raises(DlnetError, match="at least 3"):
        list(stream_frames(ArraySource(gt_drive.rgb[:2]), pre, dp, pp, ScaleConfig("none")))


def test_frames_of_several_sizes_each_get_their_own_preprocessor():
    sizes = [(64, 48), (40, 48), (64, 64), (64, 48)]
    frames = [np.full((h, w, 3), 10 * i, np.uint8) for i, (w, h) in enumerate(sizes)]
    first = Preprocessor(sizes[0], (32, 16))
    depth = GroundTruthDepth(lambda i: np.full((16, 32), 1.0 + i, np.float32))
    stats = StreamStats()
    out = list(stream_frames(ArraySource(frames), PreprocessorPerSize(first), depth, None, ScaleConfig("none"),
                             batch_size=2, keep_input=True, stats=stats))
    assert [r.pre.in_size for r in out] == sizes and out[0].pre is first and out[3].pre is first
    assert out[1].pre.box == (0, 14, 40, 20) and out[2].pre.box == (0, 16, 64, 32)  # the model's 2:1 aspect
    for r, (w, h) in zip(out, sizes, strict=True):
        full = r.pre.uncrop(r.depth)
        assert full.shape == (h, w) and full.max() == 1.0 + r.position
    assert stats.frames == 4
    with pytest.raises(DlnetError, match="expected 64x48"):  # one Preprocessor: one size
        list(stream_frames(ArraySource(frames), first, depth, None, ScaleConfig("none")))

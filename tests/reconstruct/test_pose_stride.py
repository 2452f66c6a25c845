"""``--pose-stride``: a 30 frames/s drive chained at stride 3 (the auto default) against its 10 frames/s rendering,
every frame in the trajectory files, keyframes on the pose network's snippets, the bad values."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.trajectory_metrics import ate
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.geometry.se3_numpy import interpolate_poses
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.inference.providers import GroundTruthDepth, GroundTruthPoses
from dlnet_cli.io.frames import ArraySource
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.io.trajectories import read_trajectory_kitti, read_trajectory_tum
from dlnet_cli.reconstruct.pose_stride import auto_pose_stride, parse_pose_stride, resolve_pose_stride
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.stream import ScaleConfig
from dlnet_cli.synth import SynthDrive

N10 = 16  # frames of the 10 frames/s rendering; the 30 frames/s one has 3 * (N10 - 1) + 1 (the same 15 m)


class _Noisy(GroundTruthPoses):
    """GT snippet poses times ``factor`` with a pose network's errors: rotations at 70 % of the truth, translations
    with a 5 % sideways component (the refinement has something to correct)."""

    def _rel(self, a: int, b: int) -> np.ndarray:
        T = super()._rel(a, b)
        T[:3, :3] = Rotation.from_rotvec(0.7 * Rotation.from_matrix(T[:3, :3]).as_rotvec()).as_matrix()
        T[0, 3] += 0.05 * abs(T[2, 3])
        return T


def _drive(fps: float):
    n = round((N10 - 1) * fps / 10) + 1
    d = SynthDrive(seed=5, frames=n, fps=fps, size=(416, 128), turn_deg=20.0)
    frames = [d.render(i) for i in range(n)]
    K = d.K
    pre = Preprocessor(d.size, d.size, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.size))
    rgb, depth, poses = [f[0] for f in frames], np.stack([f[1] for f in frames]), d.poses()
    gps = GpsTrack(np.arange(n) / fps, np.full(n, d.speed), "csv time,speed", "gps.csv")
    return rgb, depth, poses, pre, gps


@pytest.fixture(scope="module")
def drives():
    return {fps: _drive(fps) for fps in (10.0, 30.0)}


def _run(drive, fps, out, stride=None, factor=0.5):
    rgb, depth, poses, pre, gps = drive
    src = ArraySource(rgb, fps=fps)
    s = run_reconstruct(src, pre, GroundTruthDepth(lambda i: depth[i], factor), _Noisy(poses, factor), out,
                        ScaleConfig("gps", track=gps), ReconstructOptions(voxel=0.5, pose_stride=stride),
                        gt_poses=poses)
    return s, read_trajectory_kitti(out / "trajectory_kitti.txt")


def test_30fps_at_the_auto_stride_matches_the_10fps_rendering(drives, tmp_path):
    s10, est10 = _run(drives[10.0], 10.0, tmp_path / "10")
    s30, est30 = _run(drives[30.0], 30.0, tmp_path / "30")
    poses10, poses30 = drives[10.0][2], drives[30.0][2]
    np.testing.assert_allclose(poses30[::3], poses10, atol=1e-9)  # the same drive, 3x the frames
    assert s10["pose_stride"]["used"] == 1 and s30["pose_stride"]["used"] == 3
    assert s30["pose_stride"]["requested"] == "auto" and s30["frames"] == len(poses30) == 3 * (N10 - 1) + 1
    assert len(s30["refinement"]["per_step"]) == N10 - 1  # the refinement ran on the keyframe steps only
    path = s10["trajectory"]["length"]
    a10, a30 = ate(est10, poses10, "se3").rmse, ate(est30, poses30, "se3").rmse
    assert a30 <= a10 + 0.005 * path, (a10, a30, path)
    assert abs(s30["trajectory"]["length"] / path - 1.0) < 0.03
    t, tum = read_trajectory_tum(tmp_path / "30" / "trajectory_tum.txt")  # every frame, at its own time
    np.testing.assert_allclose(t, np.arange(len(poses30)) / 30.0)
    run = json.loads((tmp_path / "30" / "run.json").read_text())
    assert len(run["scale"]["per_frame"]) == len(poses30)


def test_interpolated_frames_follow_the_ground_truth(drives, tmp_path):
    """Exact keyframe steps (no refinement, factor 1): the frames in between are within 2 cm of the truth,
    the keyframes exact; stride 4 leaves a shorter last step (the last frame is a keyframe)."""
    rgb, depth, poses, pre, gps = drives[30.0]
    src = ArraySource(rgb, fps=30.0)
    s = run_reconstruct(src, pre, GroundTruthDepth(lambda i: depth[i]), GroundTruthPoses(poses), tmp_path,
                        ScaleConfig("none"), ReconstructOptions(voxel=0.5, pose_stride=4, refine_poses=False))
    est = read_trajectory_kitti(tmp_path / "trajectory_kitti.txt")
    assert s["pose_stride"]["used"] == 4 and len(est) == len(poses) == 46
    np.testing.assert_allclose(est[::4], poses[::4], atol=1e-6)
    np.testing.assert_allclose(est[-1], poses[-1], atol=1e-6)
    assert np.abs(est[:, :3, 3] - poses[:, :3, 3]).max() < 0.02  # 2 cm over 4 frames (0.13 s at 10 m/s)


def test_interpolation_is_slerp_and_linear():
    B = np.eye(4)
    B[:3, :3] = Rotation.from_rotvec([0.0, 0.4, 0.0]).as_matrix()
    B[:3, 3] = [1.0, 0.0, 4.0]
    mid = interpolate_poses(np.eye(4), B, [0.0, 0.25, 1.0])
    np.testing.assert_allclose(mid[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(mid[2], B, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_matrix(mid[1, :3, :3]).as_rotvec(), [0.0, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(mid[1, :3, 3], [0.25, 0.0, 1.0])


def test_stride_values():
    assert [auto_pose_stride(f) for f in (5, 10, 25, 30, 60)] == [1, 1, 3, 3, 6]
    assert parse_pose_stride("auto") is None and parse_pose_stride("3") == 3
    assert resolve_pose_stride(None, 60.0, 7) == 3  # 3 keyframes at least
    for bad in ("0", "-2", "fast"):
        with pytest.raises(DlnetError, match="--pose-stride") as err:
            parse_pose_stride(bad)
        assert "\n" not in str(err.value)


def test_cli_rejects_pose_stride_zero(tmp_path):
    from typer.testing import CliRunner

    from dlnet_cli.cli.app import app

    res = CliRunner().invoke(app, ["reconstruct", str(tmp_path), "--fov", "70", "--pose-stride", "0"])
    assert isinstance(res.exception, DlnetError)  # main() prints it as one line
    assert str(res.exception) == "--pose-stride must be auto or a whole number >= 1, got 0"

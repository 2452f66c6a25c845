"""``run_reconstruct`` with ground truth injected (synthetic drive): flat-road scale and fusion accuracy, the mesh,
Ctrl-C, GPS coverage warnings."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dlnet_cli.geometry.projection import backproject_np
from dlnet_cli.geometry.se3_numpy import transform_np
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.io.trajectories import read_trajectory_kitti
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.stream import ScaleConfig


def test_flat_road_scale_within_2_percent_and_fusion_accuracy(gt_drive, tmp_path, read_cloud):
    depth, poses, N, FACTOR = gt_drive.depth, gt_drive.poses, gt_drive.n, gt_drive.factor
    src, pre, dp, pp = gt_drive.providers()
    voxel = 0.1
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("road", camera_height=1.65),  # the depth's plane
                        ReconstructOptions(voxel=voxel, max_depth=40.0, refine_poses=False))
    err = abs(s["scale"]["median"] * FACTOR - 1.0)
    assert err < 0.02, err
    assert max(abs(v * FACTOR - 1) for v in s["scale"]["per_frame"]) < 0.02
    # fused points vs the true surface (GT depth of every frame, back-projected with GT poses)
    pts, cols = read_cloud(tmp_path / "cloud.ply")
    assert len(pts) > 10000 and len(pts) == s["cloud"]["points"] and cols.dtype == np.uint8
    K = gt_drive.drive.K
    surface = np.concatenate([transform_np(poses[i], backproject_np(depth[i], K)[0]) for i in range(N)])
    dist = cKDTree(surface).query(pts)[0]
    within = float(np.mean(dist < 2 * voxel))
    assert within >= 0.95, within
    assert np.all(np.linalg.norm(pts - poses[:, :3, 3].mean(0), axis=1) < 40 + 20)


def test_mesh(gt_drive, tmp_path):
    src, pre, dp, pp = gt_drive.providers()
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("gps", track=gt_drive.gps()),
                        ReconstructOptions(every=10, mesh=True, voxel=0.2, max_depth=20.0))
    assert s["mesh"]["triangles"] > 1000 and (tmp_path / "mesh.ply").is_file()


def test_ctrl_c_writes_complete_outputs_for_frames_done(gt_drive, tmp_path):
    src, pre, dp, pp = gt_drive.providers()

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


def test_gps_partly_covering_warns(gt_drive, tmp_path):
    src, pre, dp, pp = gt_drive.providers()
    track = GpsTrack(np.array([0.0, 1.0]), np.array([10.0, 10.0]), "csv time,speed", "gps.csv")
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("gps", track=track), ReconstructOptions(every=50))
    assert any("does not cover 1.00-1.90 s" in w for w in s["warnings"])

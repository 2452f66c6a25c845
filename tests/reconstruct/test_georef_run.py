"""``run_reconstruct`` with a GPS track that has positions (GT depth and poses injected; exact fixes from the GT
path through a fixed origin and heading): the georeferenced outputs (``cloud.laz`` back to ``cloud.ply`` within
1 mm, ``trajectory.geojson`` starting at the first fix, ``trajectory_enu.txt``) and run.json's ``gps_fusion``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dlnet_cli.geometry.geodesy import LocalTangentPlane
from dlnet_cli.io.gps import GpsFixes, GpsTrack, haversine
from dlnet_cli.io.trajectories import read_trajectory_kitti, read_trajectory_tum
from dlnet_cli.reconstruct.georef import level_rotation
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.stream import ScaleConfig

pytest.importorskip("gtsam")

ORIGIN = (48.137, 11.575, 520.0)  # degrees, degrees, m


def gps_track_of(gt_drive, rate: float = 5.0) -> GpsTrack:
    """Exact fixes at ``rate`` Hz of the drive's GT camera positions, camera 0 at ORIGIN heading 60 degrees."""
    T = np.eye(4)
    T[:3, :3] = level_rotation(math.radians(60.0))
    P = T @ gt_drive.poses
    t_frames = np.arange(gt_drive.n) / gt_drive.drive.fps
    tf = np.arange(0.0, t_frames[-1] + 1e-9, 1.0 / rate)
    enu = np.stack([np.interp(tf, t_frames, P[:, i, 3]) for i in range(3)], axis=1)
    lat, lon, h = LocalTangentPlane(*ORIGIN).to_geodetic(enu)
    nan = np.full(len(tf), np.nan)
    fixes = GpsFixes(tf, lat, lon, h, np.full(len(tf), 0.5), nan)
    t = np.arange(gt_drive.n) / gt_drive.drive.fps
    return GpsTrack(t, np.full(gt_drive.n, gt_drive.drive.speed), "csv time,lat,lon,speed", "gps.csv", fixes=fixes)


@pytest.fixture(scope="module")
def georef_run(gt_drive, tmp_path_factory):
    out = tmp_path_factory.mktemp("georef")
    src, pre, dp, pp = gt_drive.providers()
    track = gps_track_of(gt_drive)
    s = run_reconstruct(src, pre, dp, pp, out, ScaleConfig("gps", track=track),
                        ReconstructOptions(voxel=0.2, max_depth=20.0, refine_poses=False, every=2))
    return out, s, track


def test_outputs_and_run_json(georef_run, gt_drive):
    out, s, track = georef_run
    g = s["gps_fusion"]
    assert g["fused"] and g["failed"] is None and g["rejected"] == [] and g["laz_crs"] == "EPSG:32632"
    assert sorted(g["files"]) == ["cloud.laz", "trajectory.geojson", "trajectory_enu.txt"]
    assert len(g["residual_per_frame"]) == s["frames"] == gt_drive.n and g["residual_max_m"] < 0.1
    assert abs(g["scale_correction"]["median"] - 1.0) < 0.01
    P = read_trajectory_kitti(out / "trajectory_kitti.txt")  # still the first camera's frame, fused poses
    assert np.allclose(P[0], np.eye(4)) and np.abs(P[:, :3, 3] - gt_drive.poses[:, :3, 3]).max() < 0.05
    t, X = read_trajectory_tum(out / "trajectory_enu.txt")
    enu = LocalTangentPlane(*ORIGIN).to_enu(track.fixes.lat[:1], track.fixes.lon[:1], track.fixes.alt[:1])
    assert np.linalg.norm(X[0, :3, 3] - (enu[0] - enu[0])) < 0.05 and len(t) == gt_drive.n


def test_geojson_starts_at_the_first_fix(georef_run):
    out, s, track = georef_run
    gj = json.loads((out / "trajectory.geojson").read_text())
    line = gj["features"][0]
    assert gj["type"] == "FeatureCollection" and line["geometry"]["type"] == "LineString"
    lon, lat, _ = line["geometry"]["coordinates"][0]
    assert haversine(lat, lon, track.fixes.lat[0], track.fixes.lon[0]) < 0.05
    frames = [f for f in gj["features"] if f["properties"]["kind"] == "frame"]
    fixes = [f for f in gj["features"] if f["properties"]["kind"] == "gps_fix"]
    assert len(frames) == s["frames"] and frames[1]["properties"]["time_s"] == pytest.approx(0.1)
    assert len(fixes) == len(track.fixes) and not any(f["properties"]["rejected"] for f in fixes)


def test_laz_reads_back_onto_cloud_ply_within_1mm(georef_run, read_cloud):
    import laspy
    from pyproj import Transformer

    out, s, _ = georef_run
    las = laspy.read(out / "cloud.laz")
    crs = las.header.parse_crs()
    assert crs.to_epsg() == 32632 and las.header.point_format.id == 7
    xyz = np.stack([las.x, las.y, las.z], axis=1)
    lat, lon = Transformer.from_crs(crs, "EPSG:4326").transform(xyz[:, 0], xyz[:, 1])
    g = s["gps_fusion"]["origin"]
    enu = LocalTangentPlane(g["lat"], g["lon"], g["h"]).to_enu(lat, lon, xyz[:, 2])
    _, X = read_trajectory_tum(out / "trajectory_enu.txt")
    back = (enu - X[0, :3, 3]) @ X[0, :3, :3]  # ENU -> the first camera's frame
    pts, cols = read_cloud(out / "cloud.ply")
    assert len(pts) == len(back) == s["cloud"]["points"]
    assert np.linalg.norm(back - pts, axis=1).max() <= 1e-3
    rgb = np.stack([las.red, las.green, las.blue], axis=1) // 257
    assert np.array_equal(rgb, cols)


def test_the_graph_owns_the_scale_noisy_speeds_exact_positions(gt_drive, tmp_path):
    """Speeds 25 % off, alternating every 0.5 s (as speeds from noisy positions are), exact fixes: the fused path
    and the final per-frame scales follow the fixes, not the speeds."""
    src, pre, dp, pp = gt_drive.providers()
    exact = gps_track_of(gt_drive)
    t = np.arange(0.0, 2.0, 0.05)
    v = np.where((t // 0.5) % 2 == 0, 12.5, 7.5)
    track = GpsTrack(t, v, exact.fmt, exact.path, fixes=exact.fixes)
    s = run_reconstruct(src, pre, dp, pp, tmp_path, ScaleConfig("gps", track=track),
                        ReconstructOptions(voxel=0.2, max_depth=20.0, refine_poses=False, every=10))
    P = read_trajectory_kitti(tmp_path / "trajectory_kitti.txt")
    assert np.abs(P[:, :3, 3] - gt_drive.poses[:, :3, 3]).max() < 0.5  # fixes: sigma 0.5 m
    final = np.asarray(s["scale"]["per_frame"]) * gt_drive.factor  # 1 = the GT's metric scale
    stream = final / np.asarray(s["gps_fusion"]["scale_correction"]["per_frame"])
    dev_stream, dev_final = np.abs(stream[:-1] - 1.0).mean(), np.abs(final[:-1] - 1.0).mean()
    assert dev_stream > 0.15 and dev_final < 0.4 * dev_stream, (dev_stream, dev_final)

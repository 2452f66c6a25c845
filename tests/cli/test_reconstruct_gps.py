"""`dlnet reconstruct --gps track.gpx` end to end on a short synthetic drive (tiny random-init weights: the pipeline,
not the networks, is under test): fused, georeferenced outputs; a GPX with 2 fixes (speed only, a warning); an
offset that moves the track off the video (one-line error, nothing written)."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime

import numpy as np
import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.geodesy import LocalTangentPlane
from dlnet_cli.io.gps import haversine
from dlnet_cli.io.trajectories import read_trajectory_kitti
from dlnet_cli.reconstruct.georef import level_rotation

pytest.importorskip("gtsam")


def write_gpx(path, poses: np.ndarray, fps: float, rate: float, every: int = 1) -> tuple[float, float]:
    """A GPX 1.1 track of the camera positions ``poses`` (camera 0 at 48.137 N 11.575 E, heading 45 degrees) at
    ``rate`` Hz; returns the first fix (lat, lon)."""
    T = np.eye(4)
    T[:3, :3] = level_rotation(math.radians(45.0))
    P = T @ poses
    t_frames = np.arange(len(P)) / fps
    tf = np.arange(0.0, t_frames[-1] + 1e-9, 1.0 / rate)[::every]
    enu = np.stack([np.interp(tf, t_frames, P[:, i, 3]) for i in range(3)], axis=1)
    lat, lon, h = LocalTangentPlane(48.137, 11.575, 500.0).to_geodetic(enu)
    t0 = datetime(2025, 6, 1, 8, 30, tzinfo=UTC).timestamp()
    pts = "".join(f'<trkpt lat="{a:.9f}" lon="{b:.9f}"><ele>{c:.3f}</ele><time>'
                  f"{datetime.fromtimestamp(t0 + t, UTC).isoformat(timespec='milliseconds')}</time></trkpt>"
                  for a, b, c, t in zip(lat, lon, h, tf, strict=True))
    path.write_text('<?xml version="1.0"?><gpx version="1.1" creator="dlnet test" '
                    f'xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>{pts}</trkseg></trk></gpx>')
    return float(lat[0]), float(lon[0])


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    base = tmp_path_factory.mktemp("gpscli")
    d = render_drive(base / "drive", frames=24, seed=2, size=(256, 96), progress=False)
    cfg = ModelConfig(height=64, width=128)
    save_weights(base / "w.safetensors", cfg, build_depth_net(cfg), build_pose_net(cfg), {"note": "random init"})
    poses = read_trajectory_kitti(d / "gt" / "poses_kitti.txt")
    first = write_gpx(base / "track.gpx", poses, 10.0, 5.0)
    write_gpx(base / "two.gpx", poses, 10.0, 5.0, every=8)  # fixes at 0 and 1.6 s
    return {"d": d, "w": base / "w.safetensors", "gpx": base / "track.gpx", "two": base / "two.gpx", "first": first}


def _reconstruct(drive, out, gps, *extra):
    d = drive["d"]
    return CliRunner().invoke(app, ["reconstruct", str(d / "frames"), "--fps", "10", "-K", str(d / "K.txt"), "--gps",
                                    str(gps), "--voxel", "0.5", "--max-depth", "30", "-o", str(out), "-w",
                                    str(drive["w"]), "--backend", "torch", *extra])


def test_reconstruct_with_a_gpx_track(drive, tmp_path):
    import laspy

    out = tmp_path / "rec"
    r = _reconstruct(drive, out, drive["gpx"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    run = json.loads((out / "run.json").read_text())
    g = run["gps_fusion"]
    assert g["fused"] and g["fixes_used"] == 12 and g["laz_crs"] == "EPSG:32632" and g["rejected"] == []
    for name in ("cloud.ply", "cloud.laz", "trajectory.geojson", "trajectory_enu.txt", "trajectory_kitti.txt"):
        assert (out / name).is_file(), name
    line = json.loads((out / "trajectory.geojson").read_text())["features"][0]["geometry"]["coordinates"]
    assert len(line) == 24 and haversine(line[0][1], line[0][0], *drive["first"]) < 3.0  # random-init networks
    assert haversine(line[-1][1], line[-1][0], *drive["first"]) > 15  # the fused path follows the track
    las = laspy.read(out / "cloud.laz")
    assert len(las.x) == run["cloud"]["points"] and las.header.parse_crs().to_epsg() == 32632


def test_two_fixes_are_speed_only_and_an_offset_off_the_video_is_an_error(drive, tmp_path):
    out = tmp_path / "two"
    r = _reconstruct(drive, out, drive["two"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    run = json.loads((out / "run.json").read_text())
    assert run["gps_fusion"] is None and not (out / "cloud.laz").exists() and not (out / "trajectory.geojson").exists()
    assert any("2 position fix(es) within the video" in w for w in run["warnings"])
    out = tmp_path / "off"
    r = _reconstruct(drive, out, drive["gpx"], "--gps-offset", "100")
    assert isinstance(r.exception, DlnetError) and "no overlap" in str(r.exception)  # main() prints it, exit 2
    assert not (out.exists() and any(out.iterdir()))

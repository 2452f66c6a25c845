"""``render_drive`` / ``dlnet synth``: every file written, ground truth consistent from the files, CLI errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from dlnet_cli.cli._common import parse_size
from dlnet_cli.cli.app import app
from dlnet_cli.errors import DlnetError
from dlnet_cli.io.trajectories import read_trajectory_kitti, read_trajectory_tum

FILES = ["video.mp4", "K.txt", "gps.csv", "gt/poses_kitti.txt", "gt/poses_tum.txt", "meta.json"]


def _read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _load_K(path: Path) -> np.ndarray:
    rows = [line.split() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")]
    return np.array(rows[:3], dtype=np.float64)


@pytest.fixture(scope="module")
def drive60(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "drive"
    res = CliRunner().invoke(
        app, ["synth", str(out), "--frames", "60", "--seed", "3", "--size", "416x128", "--scene", "street"]
    )
    assert res.exit_code == 0, res.output
    return out


def test_cli_writes_every_file(drive60: Path) -> None:
    for name in FILES:
        assert (drive60 / name).is_file(), name
    frames = sorted((drive60 / "frames").glob("*.png"))
    depths = sorted((drive60 / "gt" / "depth").glob("*.npy"))
    assert [p.name for p in frames[:2]] == ["000000.png", "000001.png"] and len(frames) == 60
    assert [p.stem for p in depths] == [p.stem for p in frames]
    d = np.load(depths[5])
    assert d.dtype == np.float32 and d.shape == (128, 416) and (d == 0).any() and d.max() <= 200.0
    gps = (drive60 / "gps.csv").read_text().splitlines()
    assert gps[0] == "time,speed" and len(gps) == 61 and gps[11] == "1.0,10.0"
    meta = json.loads((drive60 / "meta.json").read_text())
    assert meta["seed"] == 3 and meta["frames"] == 60 and meta["fps"] == 10.0 and meta["camera_height"] == 1.65
    assert meta["width"] == 416 and meta["height"] == 128 and meta["generator"]
    cap = cv2.VideoCapture(str(drive60 / "video.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 60 and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 416
    cap.release()
    kitti = read_trajectory_kitti(drive60 / "gt" / "poses_kitti.txt")
    ts, tum = read_trajectory_tum(drive60 / "gt" / "poses_tum.txt")
    assert kitti.shape == (60, 4, 4) and np.allclose(kitti, tum, atol=1e-9) and np.allclose(ts, np.arange(60) / 10)
    assert np.allclose(kitti[0], np.eye(4))
    # 10 m/s at 10 fps: 1 m between frames, mostly forward (+z)
    steps = np.linalg.norm(np.diff(kitti[:, :3, 3], axis=0), axis=1)
    assert np.allclose(steps, 1.0, atol=2e-3)
    assert kitti[-1, 2, 3] > 55 and abs(kitti[-1, 1, 3]) < 1e-9


def test_gt_warp_consistent_from_files(drive60: Path, gt_warp_error) -> None:
    K = _load_K(drive60 / "K.txt")
    poses = read_trajectory_kitti(drive60 / "gt" / "poses_kitti.txt")
    errs, still = [], []
    for t in range(59):  # every consecutive pair of the 60-frame drive
        rgb_t = _read_rgb(drive60 / "frames" / f"{t:06d}.png")
        rgb_s = _read_rgb(drive60 / "frames" / f"{t + 1:06d}.png")
        depth = np.load(drive60 / "gt" / "depth" / f"{t:06d}.npy")
        T_s_t = np.linalg.inv(poses[t + 1]) @ poses[t]
        err, frac = gt_warp_error(rgb_t, depth, rgb_s, T_s_t, K)
        assert frac > 0.5
        errs.append(err)
        if t % 10 == 0:
            still.append(gt_warp_error(rgb_t, depth, rgb_s, np.eye(4), K)[0])
    assert max(errs) < 0.03, errs
    assert np.mean(still) > 2 * np.mean(errs)  # the test can tell a wrong pose


def test_default_size_and_gt_warp(tmp_path: Path, gt_warp_error) -> None:
    out = tmp_path / "d"
    res = CliRunner().invoke(app, ["synth", str(out), "--frames", "2", "--seed", "5", "--scene", "street"])
    assert res.exit_code == 0, res.output
    for name in FILES:
        assert (out / name).is_file(), name
    rgb0, rgb1 = (_read_rgb(out / "frames" / f"{i:06d}.png") for i in (0, 1))
    assert rgb0.shape == (256, 832, 3)
    poses = read_trajectory_kitti(out / "gt" / "poses_kitti.txt")
    depth = np.load(out / "gt" / "depth" / "000000.npy")
    err, _ = gt_warp_error(rgb0, depth, rgb1, np.linalg.inv(poses[1]) @ poses[0], _load_K(out / "K.txt"))
    assert err < 0.03


def test_out_is_a_file(tmp_path: Path) -> None:
    from dlnet_cli.synth import render_drive

    (tmp_path / "f").write_text("x")
    with pytest.raises(DlnetError, match="not a folder"):
        render_drive(tmp_path / "f", frames=1, seed=0, size=(32, 16), progress=False)


def test_bad_size_exits_2_with_one_line(tmp_path: Path) -> None:
    for bad in ("832", "0x256"):
        proc = subprocess.run(
            [sys.executable, "-m", "dlnet_cli", "synth", str(tmp_path / "x"), "--frames", "2", "--size", bad],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 2, (bad, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "--size" in lines[0], proc.stderr
    assert not (tmp_path / "x").exists()


def test_parse_size() -> None:
    assert parse_size("832x256") == (832, 256) and parse_size("416X128") == (416, 128)
    for bad in ("832", "0x256", "axb", "100000x10", "-5x10", "10x10x3", ""):
        with pytest.raises(DlnetError, match="--size"):
            parse_size(bad)
    with pytest.raises(DlnetError, match="e.g. 416x128"):
        parse_size("x", example="416x128")

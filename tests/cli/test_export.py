"""`dlnet reconstruct --save-frames --rerun` and `dlnet export colmap|nerfstudio` end to end (tiny random-init weights),
and their bad-input errors: one line on stderr, exit 2, nothing written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict[str, Path]:
    """A `reconstruct --save-frames --rerun` run of a short synthetic drive (8 frames, 256x96; model 128x64)."""
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    base = tmp_path_factory.mktemp("export_cli")
    drive = render_drive(base / "drive", frames=8, seed=2, size=(256, 96), progress=False)
    cfg = ModelConfig(height=64, width=128)
    save_weights(base / "w.safetensors", cfg, build_depth_net(cfg), build_pose_net(cfg))
    out = base / "rec"
    args = ["reconstruct", str(drive / "video.mp4"), "-K", str(drive / "K.txt"), "--gps", str(drive / "gps.csv"),
            "-o", str(out), "-w", str(base / "w.safetensors"), "--save-frames", "--every", "2"]
    rrd = base / "run.rrd"
    if _has("rerun"):
        args += ["--rerun", str(rrd)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output + repr(r.exception)
    assert "saved 4 frames (192x96)" in r.output
    return {"drive": drive, "out": out, "rrd": rrd, "base": base, "w": base / "w.safetensors"}


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def _dlnet(*args: str, pythonpath: str = "") -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (pythonpath, str(ROOT)) if p)}
    return subprocess.run([sys.executable, "-m", "dlnet_cli", *args], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=120)


def test_save_frames_writes_native_crops_their_k_and_depth(run):
    out, drive = run["out"], run["drive"]
    saved = json.loads((out / "run.json").read_text())["saved_frames"]
    names = [f["name"] for f in saved["frames"]]
    assert names == ["000000", "000002", "000004", "000006"] and saved["size"] == [192, 96]
    # the 2:1 model crops 32 columns a side of the 256x96 frames: the saved frame is that crop, unresized
    video = cv2.VideoCapture(str(drive / "video.mp4"))
    frame = [video.read()[1] for _ in range(5)][4]  # the decoded video frame 4 (BGR)
    video.release()
    np.testing.assert_array_equal(cv2.imread(str(out / "frames" / "000004.png")), frame[:, 32:224])
    K = np.loadtxt(out / "frames" / "K.txt", comments="#")
    K_in = np.loadtxt(drive / "K.txt", comments="#")
    np.testing.assert_allclose(K, K_in - np.array([[0, 0, 32], [0, 0, 0], [0, 0, 0]]))
    depth = np.load(out / "frames" / "depth" / "000004.npy")
    assert depth.shape == (64, 128) and depth.dtype == np.float32 and depth.min() > 0
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no staging folder left


def test_rerun_recording_written(run):
    if not _has("rerun"):
        pytest.skip("rerun-sdk not installed")
    run_json = json.loads((run["out"] / "run.json").read_text())
    assert run_json["rerun"]["file"] == str(run["rrd"]) and run["rrd"].stat().st_size > 10_000


def test_export_colmap_and_nerfstudio(run, tmp_path):
    r = CliRunner().invoke(app, ["export", "colmap", str(run["out"]), str(tmp_path / "colmap"), "--step", "16"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    assert "4 images" in r.output and "(meters)" in r.output
    assert sorted(p.name for p in (tmp_path / "colmap").iterdir()) == ["cameras.txt", "images", "images.txt",
                                                                       "points3D.txt"]
    r = CliRunner().invoke(app, ["export", "nerfstudio", str(run["out"]), str(tmp_path / "ns")])
    assert r.exit_code == 0, r.output + repr(r.exception)
    tf = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    assert [f["file_path"] for f in tf["frames"]][:2] == ["images/000000.png", "images/000002.png"]
    assert (tf["w"], tf["h"]) == (192, 96) and (tmp_path / "ns" / "sparse_pc.ply").is_file()


def test_without_the_flags_nothing_new(run, tmp_path):
    d = run["drive"]
    r = CliRunner().invoke(app, ["reconstruct", str(d / "video.mp4"), "-K", str(d / "K.txt"), "-o", str(tmp_path),
                                 "-w", str(run["w"]), "--max-frames", "4"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    run_json = json.loads((tmp_path / "run.json").read_text())
    assert "saved_frames" not in run_json and "rerun" not in run_json and not (tmp_path / "frames").exists()


@pytest.mark.slow
def test_bad_inputs_one_line_exit_2_nothing_written(run, tmp_path):
    (tmp_path / "notarun").mkdir()
    plain = tmp_path / "plain"  # a run without --save-frames
    plain.mkdir()
    run_json = json.loads((run["out"] / "run.json").read_text())
    del run_json["saved_frames"]
    (plain / "run.json").write_text(json.dumps(run_json))
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "mine.txt").write_text("keep")
    fake = tmp_path / "fake"  # an environment without the rerun extra
    (fake / "rerun").mkdir(parents=True)
    (fake / "rerun" / "__init__.py").write_text("raise ImportError('No module named rerun')\n")
    d = run["drive"]
    cases = [
        (["export", "colmap", str(tmp_path / "notarun"), str(tmp_path / "o1")], "not a dlnet reconstruct run", ""),
        (["export", "nerfstudio", str(plain), str(tmp_path / "o2")], "has no saved frames", ""),
        (["export", "colmap", str(run["out"]), str(busy)], "not empty (pass --force", ""),
        (["export", "nerfstudio", str(run["out"]), str(busy)], "not empty (pass --force", ""),
        (["reconstruct", str(d / "video.mp4"), "-K", str(d / "K.txt"), "-w", str(run["w"]), "-o", str(tmp_path / "o3"),
          "--rerun", str(tmp_path / "o3.rrd")], "pip install 'dlnet-cli[rerun]'", str(fake)),
    ]
    failures = []
    for args, match, pythonpath in cases:
        r = _dlnet(*args, pythonpath=pythonpath)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        if not (r.returncode == 2 and len(lines) == 1 and lines[0].startswith("dlnet: error:") and match in lines[0]):
            failures.append(f"{args[:2]}: rc={r.returncode} stderr={r.stderr!r}")
    assert not failures, "\n".join(failures)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy", "fake", "notarun", "plain"]
    assert [p.name for p in busy.iterdir()] == ["mine.txt"]

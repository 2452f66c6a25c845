"""`dlnet depth` / `dlnet reconstruct` end to end (tiny random-init weights) and their bad-input errors."""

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
from dlnet_cli.io.depthmaps import colorize_depth

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    """A short synthetic drive (8 frames, 256x96) and tiny random-init LL weights (128x64): depth+pose and
    depth-only."""
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    base = tmp_path_factory.mktemp("cli")
    drive = render_drive(base / "drive", frames=8, seed=2, size=(256, 96), progress=False)
    cfg = ModelConfig(height=64, width=128)
    save_weights(base / "w.safetensors", cfg, build_depth_net(cfg), build_pose_net(cfg), {"note": "random init"})
    save_weights(base / "depth_only.safetensors", cfg, build_depth_net(cfg), None)
    two = base / "two.mp4"
    vw = cv2.VideoWriter(str(two), cv2.VideoWriter_fourcc(*"mp4v"), 10, (256, 96))
    for _ in range(2):
        vw.write(np.zeros((96, 256, 3), np.uint8))
    vw.release()
    return {"drive": drive, "w": base / "w.safetensors", "depth_only": base / "depth_only.safetensors", "two": two,
            "base": base}


def test_depth_on_an_image_folder(data, tmp_path):
    d = data["drive"]
    out = tmp_path / "depth"
    r = CliRunner().invoke(app, ["depth", str(d / "frames"), "-o", str(out), "-w", str(data["w"]),
                                 "--format", "png,png16,npy,mp4", "--camera-height", "1.65", "-K", str(d / "K.txt"),
                                 "--every", "2"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    names = sorted(p.stem for p in (out / "npy").iterdir())
    assert names == ["000000", "000002", "000004", "000006"]  # the input images' names
    dep = np.load(out / "npy" / "000002.npy")
    assert dep.shape == (96, 256) and dep.dtype == np.float32
    assert dep[:, :32].max() == 0 and dep[:, 40:200].min() > 0  # the 2:1 model crops 32 columns a side: 0 there
    assert sorted(p.name for p in (out / "png16").iterdir())[0] == "000000.png"
    run = json.loads((out / "run.json").read_text())
    assert run["units"] == "meters" and run["scale"]["mode"] == "road" and run["frames"] == 4
    assert run["weights"]["metadata"]["note"] == "random init" and len(run["weights"]["sha256"]) == 64
    assert (out / "depth.mp4").stat().st_size > 0 and (out / "preview_depth.png").is_file()


def test_depth_relative_on_a_single_image(data, tmp_path):
    img = data["drive"] / "frames" / "000003.png"
    r = CliRunner().invoke(app, ["depth", str(img), "-o", str(tmp_path), "-w", str(data["w"]), "--format", "npy"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    assert "relative units" in r.output
    assert [p.name for p in (tmp_path / "npy").iterdir()] == ["000003.npy"]


def _photos(data, folder: Path) -> dict[str, np.ndarray]:
    """Three still photos of different sizes (and aspects) made from the drive's frames, written as PNGs."""
    frames = data["drive"] / "frames"
    a = cv2.imread(str(frames / "000000.png"))  # 256x96, wider than the 2:1 model
    b = cv2.imread(str(frames / "000003.png"))[:, 20:220]  # 200x96
    c = cv2.resize(cv2.imread(str(frames / "000005.png")), (150, 110))  # taller than the model aspect
    folder.mkdir()
    photos = {"a": a, "b": b, "c": c}
    for name, img in photos.items():
        cv2.imwrite(str(folder / f"{name}.png"), img)
    return photos


def test_depth_on_photos_of_different_sizes(data, tmp_path):
    """A folder of unrelated photos (no intrinsics, no scale): each at its own size, as if it were alone."""
    photos = _photos(data, tmp_path / "photos")
    w = str(data["w"])
    out = tmp_path / "all"
    r = CliRunner().invoke(app, ["depth", str(tmp_path / "photos"), "-o", str(out), "-w", w,
                                 "--format", "png,png16,npy,mp4"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    run = json.loads((out / "run.json").read_text())
    assert run["frames"] == 3 and run["preprocessing"]["input_size"] == [256, 96]
    assert [f.get("size") for f in run["per_frame"]] == [None, [200, 96], [150, 110]]  # the first: "preprocessing"
    video = cv2.VideoCapture(str(out / "depth.mp4"))  # every photo, fitted into the first one's frame
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 and int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 512
    video.release()
    for name, img in photos.items():
        alone = tmp_path / f"alone_{name}"
        r = CliRunner().invoke(app, ["depth", str(tmp_path / "photos" / f"{name}.png"), "-o", str(alone), "-w", w,
                                     "--format", "png,png16,npy"])
        assert r.exit_code == 0, r.output + repr(r.exception)
        # equal up to float rounding: the network's CPU kernels may round differently in a batch of 3 than of 1
        dep = np.load(out / "npy" / f"{name}.npy")
        assert dep.shape == img.shape[:2]
        np.testing.assert_allclose(dep, np.load(alone / "npy" / f"{name}.npy"), rtol=1e-5, atol=0)
        png16 = cv2.imread(str(out / "png16" / f"{name}.png"), cv2.IMREAD_UNCHANGED).astype(int)
        ref16 = cv2.imread(str(alone / "png16" / f"{name}.png"), cv2.IMREAD_UNCHANGED).astype(int)
        assert png16.shape == img.shape[:2] and np.abs(png16 - ref16).max() <= 1  # a rounding flip at most
        color = cv2.cvtColor(cv2.imread(str(out / "color" / f"{name}.png")), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(color, colorize_depth(dep))  # (random weights: near-flat depth, so a
        # rounding flip can move the stretched colormap; the color image is checked against its own depth)


def test_a_sequence_of_different_sizes_stays_an_error(data, tmp_path):
    """With intrinsics or a scale source the folder is one camera's sequence: one size, else a one-line error."""
    _photos(data, tmp_path / "photos")
    d, w = data["drive"], str(data["w"])
    for extra in (["-K", str(d / "K.txt")], ["--camera-height", "1.65", "-K", str(d / "K.txt")]):
        r = CliRunner().invoke(app, ["depth", str(tmp_path / "photos"), "-o", str(tmp_path / "out"), "-w", w,
                                     "--format", "npy", *extra])
        assert r.exit_code != 0 and "but the first image is 256x96" in str(r.exception), extra


def test_reconstruct_video_gps_gt(data, tmp_path):
    d = data["drive"]
    out = tmp_path / "rec"
    r = CliRunner().invoke(app, ["reconstruct", str(d / "video.mp4"), "-K", str(d / "K.txt"), "--gps",
                                 str(d / "gps.csv"), "--gt-poses", str(d / "gt" / "poses_tum.txt"),
                                 "--max-depth", "1e6", "--voxel", "0.5", "--scale-window", "1", "-o", str(out),
                                 "-w", str(data["w"])])
    assert r.exit_code == 0, r.output + repr(r.exception)
    for name in ("cloud.ply", "trajectory_tum.txt", "trajectory_kitti.txt", "trajectory.ply", "preview_bev.png",
                 "preview_depth.png", "run.json"):
        assert (out / name).is_file(), name
    run = json.loads((out / "run.json").read_text())
    assert run["units"] == "meters" and run["frames"] == 8 and len(run["scale"]["per_frame"]) == 8
    assert run["ate"]["matched"] == 8
    assert run["model_config"]["width"] == 128 and run["intrinsics_input"]["fx"] == pytest.approx(148.48)
    # the path is metric: 7 steps of 1 m (10 m/s at 10 fps) whatever the random network predicts (no smoothing)
    assert run["trajectory"]["length"] == pytest.approx(7.0, rel=1e-4)
    assert "reconstructed 8 frames" in r.output


def _run(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "dlnet_cli", *args], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=120)


def _bad_intrinsics(base: Path) -> dict[str, Path]:
    files = {"empty": "", "2x3": "1 0 2\n0 1 2\n", "text": "hello world\n", "nan": "nan 500 320 240\n",
             "negative focal": "-500 500 128 48\n"}
    out = {}
    for name, text in files.items():
        p = base / f"K_{name.replace(' ', '_')}.txt"
        p.write_text(text)
        out[name] = p
    out["missing"] = base / "K_missing.txt"
    return out


def _cases(data: dict[str, Path]) -> list[tuple[str, list[str], str]]:
    d, w, base = data["drive"], str(data["w"]), data["base"]
    K = str(d / "K.txt")
    video = str(d / "video.mp4")
    (base / "empty.mp4").write_bytes(b"")
    (base / "text.mp4").write_text("not a video\n" * 50)
    (base / "noise.mp4").write_bytes(np.random.default_rng(0).integers(0, 255, 5000, dtype=np.uint8).tobytes())
    (base / "gps_bad.csv").write_text("time,speed\n0,10\n0.1,fast\n")
    (base / "gps_back.csv").write_text("time,speed\n0,10\n0.5,10\n0.2,10\n")
    (base / "gps_far.csv").write_text("time,speed\n100,10\n101,10\n")
    (base / "notweights.safetensors").write_text("definitely not safetensors")
    (base / "afile").write_text("x")
    cases = [
        ("missing input", ["depth", str(base / "nope.mp4"), "-w", w], "does not exist"),
        ("empty input", ["depth", str(base / "empty.mp4"), "-w", w], "is empty"),
        ("non-video input", ["reconstruct", str(base / "text.mp4"), "-K", K, "-w", w], "video"),
        ("unreadable video", ["depth", str(base / "noise.mp4"), "-w", w], "video"),
        ("fewer than 3 frames", ["reconstruct", str(data["two"]), "-K", K, "-w", w], "at least 3"),
        ("fewer than 3 frames, depth --gps", ["depth", str(data["two"]), "--gps", str(d / "gps.csv"), "-w", w],
         "at least 3"),
        ("no intrinsics", ["reconstruct", video, "-w", w], "intrinsics"),
        ("gps malformed", ["reconstruct", video, "-K", K, "--gps", str(base / "gps_bad.csv"), "-w", w], "line 3"),
        ("gps non-monotonic", ["reconstruct", video, "-K", K, "--gps", str(base / "gps_back.csv"), "-w", w],
         "not strictly increasing"),
        ("gps not covering", ["reconstruct", video, "-K", K, "--gps", str(base / "gps_far.csv"), "-w", w],
         "no overlap"),
        ("gps and height", ["depth", video, "--gps", str(d / "gps.csv"), "--camera-height", "1.6", "-w", w],
         "exclude"),
        ("bad format", ["depth", video, "--format", "png,jpeg", "-w", w], "format"),
        ("weights not safetensors", ["depth", video, "-w", str(base / "notweights.safetensors")], "safetensors"),
        ("weights missing", ["depth", video, "-w", str(base / "nope.safetensors")], "not found"),
        ("depth-only weights", ["reconstruct", video, "-K", K, "-w", str(data["depth_only"])], "pose network"),
        ("output not writable", ["reconstruct", video, "-K", K, "-w", w, "-o", str(base / "afile" / "out")],
         "not writable"),
        ("output is a file", ["depth", video, "-w", w, "-o", str(base / "afile")], "not a folder"),
    ]
    for name, path in _bad_intrinsics(base).items():
        cases.append((f"intrinsics {name}", ["reconstruct", video, "-K", str(path), "-w", w], "intrinsics"))
    cases.append(("intrinsics for depth", ["depth", video, "--camera-height", "1.65", "-K",
                                           str(base / "K_2x3.txt"), "-w", w], "intrinsics"))
    return cases


@pytest.mark.slow
def test_bad_inputs_one_line_exit_2_no_output(data, tmp_path):
    failures = []
    for i, (name, args, match) in enumerate(_cases(data)):
        out = tmp_path / f"out{i}"
        if "-o" not in args:
            args = [*args, "-o", str(out)]
        r = _run(*args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        ok = (r.returncode == 2 and len(lines) == 1 and lines[0].startswith("dlnet: error:")
              and match.lower() in lines[0].lower())
        leftovers = [p.name for p in out.rglob("*")] if out.exists() else []
        if not ok or leftovers:
            failures.append(f"{name}: rc={r.returncode} stderr={r.stderr!r} leftovers={leftovers}")
    assert not failures, "\n".join(failures)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can write anywhere")
def test_read_only_output_folder(data, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        r = _run("depth", str(data["drive"] / "video.mp4"), "-w", str(data["w"]), "-o", str(ro / "out"))
        assert r.returncode == 2 and "not writable" in r.stderr
    finally:
        ro.chmod(0o700)

"""`dlnet adapt`, `dlnet depth --adapt`, `dlnet reconstruct --adapt`: bad input is one line (exit 2), outputs
without --adapt are unchanged, a reverted adaptation gives the same outputs, the adapted weights are used."""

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
from dlnet_cli.errors import DlnetError


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict[str, Path]:
    """A 12-frame synthetic drive (128x64), a static-camera copy of its first frame, a 2-frame video, tiny
    random-init weights (64x32)."""
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    base = tmp_path_factory.mktemp("adapt_cli")
    drive = render_drive(base / "drive", frames=12, seed=3, size=(128, 64), progress=False)
    cfg = ModelConfig(height=32, width=64, c=2.0, heads=4, linformer_k=8)
    torch.manual_seed(0)
    save_weights(base / "w.safetensors", cfg, build_depth_net(cfg), build_pose_net(cfg))
    first = cv2.imread(str(drive / "frames" / "000000.png"))
    (base / "static").mkdir()
    for i in range(6):
        cv2.imwrite(str(base / "static" / f"{i:06d}.png"), first)
    two = base / "two.mp4"
    vw = cv2.VideoWriter(str(two), cv2.VideoWriter_fourcc(*"mp4v"), 10, (128, 64))
    for _ in range(2):
        vw.write(first)
    vw.release()
    return {"drive": drive, "K": drive / "K.txt", "w": base / "w.safetensors", "static": base / "static", "two": two}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("DLNET_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "dlnet-cache"))


def _error(args: list[str]) -> str:
    r = CliRunner().invoke(app, args)
    assert isinstance(r.exception, DlnetError), r.output + repr(r.exception)
    msg = str(r.exception)
    assert "\n" not in msg
    return msg


def test_bad_input_is_one_line(data, tmp_path):
    K, w, out = str(data["K"]), str(data["w"]), str(tmp_path / "o")
    frames = str(data["drive"] / "frames")
    assert "at least 3 frames" in _error(["adapt", str(data["two"]), "-K", K, "-w", w, "-o", out])
    assert "at least 3 frames" in _error(["depth", str(data["two"]), "-K", K, "-w", w, "--adapt", "-o", out])
    for cmd in (
        ["adapt", frames, "--minutes", "0"],
        ["adapt", frames, "--adapt-minutes", "-1"],
        ["depth", frames, "--adapt", "--adapt-minutes", "0"],
        ["reconstruct", frames, "--adapt", "--adapt-minutes", "-2"],
    ):
        assert "--adapt-minutes must be a positive number" in _error([*cmd, "-K", K, "-w", w, "-o", out])
    assert "needs the camera intrinsics" in _error(["adapt", frames, "-w", w, "-o", out])
    assert "needs the camera intrinsics" in _error(["depth", frames, "-w", w, "--adapt", "-o", out])
    assert not (tmp_path / "o").exists()


def test_the_real_command_exits_2_with_one_line(data, tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "dlnet_cli",
            "depth",
            str(data["two"]),
            "-K",
            str(data["K"]),
            "--adapt",
            "--adapt-minutes",
            "1",
            "-o",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "at least 3 frames" in r.stderr


def test_without_adapt_outputs_are_unchanged_and_a_reverted_adapt_gives_the_same(data, tmp_path):
    common = [str(data["static"]), "-K", str(data["K"]), "-w", str(data["w"]), "--format", "npy,png16"]
    plain, adapted = tmp_path / "plain", tmp_path / "adapted"
    r = CliRunner().invoke(app, ["depth", *common, "-o", str(plain)])
    assert r.exit_code == 0, r.output + repr(r.exception)
    assert not (plain / "adapt").exists() and "adapt" not in json.loads((plain / "run.json").read_text())
    r = CliRunner().invoke(app, ["depth", *common, "-o", str(adapted), "--adapt", "--adapt-minutes", "0.1"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    run = json.loads((adapted / "run.json").read_text())
    assert run["adapt"]["kept"] is False and "too few" in run["adapt"]["reason"]  # a static camera: nothing to learn
    assert (adapted / "adapt" / "weights.safetensors").read_bytes() == data["w"].read_bytes()
    for f in sorted((plain / "npy").iterdir()) + sorted((plain / "png16").iterdir()):
        assert (adapted / f.parent.name / f.name).read_bytes() == f.read_bytes()


def test_adapt_then_reconstruct_uses_the_adapted_weights(data, tmp_path):
    out = tmp_path / "rec"
    r = CliRunner().invoke(
        app,
        [
            "reconstruct",
            str(data["drive"] / "frames"),
            "-K",
            str(data["K"]),
            "-w",
            str(data["w"]),
            "--adapt",
            "--adapt-minutes",
            "0.02",
            "-o",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output + repr(r.exception)
    run = json.loads((out / "run.json").read_text())
    adapt_run = json.loads((out / "adapt" / "run.json").read_text())
    assert adapt_run["command"] == "adapt" and adapt_run["loop"]["steps"] >= 1
    assert run["adapt"]["kept"] == adapt_run["guard"]["kept"] and run["adapt"]["run"] == str(out / "adapt")
    assert run["weights"]["path"] == str(out / "adapt" / "weights.safetensors")
    assert (out / "cloud.ply").is_file() and (out / "trajectory_tum.txt").is_file()


def test_dlnet_adapt_writes_a_run_folder(data, tmp_path):
    out = tmp_path / "run"
    r = CliRunner().invoke(
        app,
        [
            "adapt",
            str(data["drive"] / "frames"),
            "-K",
            str(data["K"]),
            "-w",
            str(data["w"]),
            "--max-steps",
            "2",
            "--no-pose-refit",
            "-q",
            "-o",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output + repr(r.exception)
    run = json.loads((out / "run.json").read_text())
    assert run["loop"]["steps"] == 2 and run["options"]["max_steps"] == 2
    assert run["options"]["pose_refit"] is False and "pose_refit" not in run
    assert run["start_weights"]["path"] == str(data["w"]) and (out / "weights.safetensors").is_file()
    assert np.isfinite(run["guard"]["holdout_error_before"]) and len(run["replay"]["drives"]) == 4


def _fake_adaptation(weights: Path, proven: bool):
    """What `adapt_before_run` returns after a kept adaptation whose refit did (or did not) prove the lengths."""
    from dlnet_cli.adapt.run import AdaptResult

    refit = {"kept": proven, "fitted": proven, "snippets": 10, "step_lengths": {"ratios_used": 40 if proven else 0},
             "rotation_error_deg_before": {"mean": 1.0}, "rotation_error_deg_after": {"mean": 0.0}}
    summary = {"guard": {"kept": True, "reason": "held-out error fell"}, "loop": {"steps": 3},
               "snippets": {"skipped_by_reason": {}, "train": 9, "holdout": 1, "skipped": 0}, "gps": None,
               "pose_refit": refit}
    return lambda *a, **k: AdaptResult(weights, True, summary)


@pytest.mark.parametrize(
    ("proven", "extra", "window"),
    [(True, ["--no-refine-poses"], 101), (True, [], 9), (False, ["--no-refine-poses"], 9),
     (True, ["--no-refine-poses", "--scale-window", "5"], 5)],
)
def test_proven_step_lengths_take_one_scale_over_101_frames(data, tmp_path, monkeypatch, proven, extra, window):
    """After a refit to proven step lengths the trajectory is the pose network's and keeps one scale, so the
    road-plane scale's running median spans 101 frames; with refinement (steps from the depth), without proven
    lengths, or with --scale-window given, it is what it was."""
    import dlnet_cli.adapt.run as adapt_run

    monkeypatch.setattr(adapt_run, "adapt_before_run", _fake_adaptation(data["w"], proven))
    out = tmp_path / "rec"
    args = ["reconstruct", str(data["drive"] / "frames"), "-K", str(data["K"]), "-w", str(data["w"]),
            "--camera-height", "1.5", "--adapt", "-o", str(out), *extra]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output + repr(r.exception)
    assert json.loads((out / "run.json").read_text())["scale"]["window"] == window

"""Fixtures of the adaptation tests: tiny random-init weights, a short synthetic drive with GT and GPS, a static
video, fast adaptation options, AbsRel of weights on a drive, ``dlnet`` in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dlnet_cli.adapt.options import AdaptOptions

TINY = {"height": 32, "width": 64, "c": 2.0, "heads": 4, "linformer_k": 8}


@pytest.fixture(scope="session")
def adapt_data(tmp_path_factory) -> dict[str, Path]:
    """A 24-frame synthetic drive (128x64, 10 m/s, 10 fps, GT depth, gps.csv), tiny random-init weights (64x32,
    depth + pose), a 2-frame video and a 12-frame static-camera video (the same frame, sensor noise)."""
    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    base = tmp_path_factory.mktemp("adapt")
    drive = render_drive(base / "drive", frames=24, seed=5, size=(128, 64), progress=False)
    cfg = ModelConfig(**TINY)
    torch.manual_seed(0)
    save_weights(base / "w0.safetensors", cfg, build_depth_net(cfg), build_pose_net(cfg), {"note": "random init"})
    first = cv2.imread(str(drive / "frames" / "000000.png"))
    two, static = base / "two.mp4", base / "static"
    vw = cv2.VideoWriter(str(two), cv2.VideoWriter_fourcc(*"mp4v"), 10, (128, 64))
    for _ in range(2):
        vw.write(first)
    vw.release()
    static.mkdir()
    rng = np.random.default_rng(0)
    for i in range(12):
        noisy = np.clip(first.astype(np.float32) + rng.normal(0, 1.0, first.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(static / f"{i:06d}.png"), noisy)
    return {"drive": drive, "w0": base / "w0.safetensors", "two": two, "static": static, "base": base}


@pytest.fixture
def fast_opts() -> AdaptOptions:
    """Options for a tiny network: a few steps at lr 1e-3 (no warm-up), two 10-frame replay drives."""
    return AdaptOptions(
        minutes=5,
        max_steps=30,
        lr=1e-3,
        warmup_steps=0,
        replay_frames=10,
        replay_seeds=(101, 202),
        replay_speeds=(6.0, 12.0),
    )


@pytest.fixture
def replay_cache(tmp_path_factory) -> Path:
    """One replay cache folder for the session (rendered once)."""
    return tmp_path_factory.getbasetemp() / "replay-cache"


def abs_rel(weights: Path, drive: Path) -> float:
    """Mean median-scaled AbsRel of ``weights`` on every frame of a synthetic drive, at the network resolution."""
    from dlnet_cli.evaluate.depth_metrics import evaluate_depth_frame
    from dlnet_cli.inference.predictor import predict_depth
    from dlnet_cli.inference.preprocess import Preprocessor
    from dlnet_cli.io.images import list_images, read_rgb
    from dlnet_cli.io.intrinsics import load_intrinsics
    from dlnet_cli.models.weights import load_weights

    model = load_weights(weights)
    files = list_images(drive / "frames")
    first = read_rgb(files[0])
    pre = Preprocessor(
        (first.shape[1], first.shape[0]), (model.cfg.width, model.cfg.height), load_intrinsics(drive / "K.txt")
    )
    scores = []
    for f in files:
        x = torch.from_numpy(pre(read_rgb(f))).permute(2, 0, 1)[None].float() / 255.0
        with torch.no_grad():
            d = predict_depth(model.depth_net, model.cfg, x)[0, 0].numpy()
        gt = pre.depth_to_model(np.load(drive / "gt" / "depth" / f"{f.stem}.npy"))
        scores.append(evaluate_depth_frame(gt, d, protocol="none").metrics["abs_rel"])
    return float(np.mean(scores))


@pytest.fixture(scope="session")
def absrel():
    """``absrel(weights, drive) -> mean AbsRel``."""
    return abs_rel


def _dlnet(*args: str, cwd: Path, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m dlnet_cli ARGS`` (single-threaded)."""
    full = dict(os.environ, OMP_NUM_THREADS="1", COLUMNS="1000", **(env or {}))
    return subprocess.run(
        [sys.executable, "-m", "dlnet_cli", *args], cwd=cwd, env=full, capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="session")
def run_dlnet():
    """``run_dlnet(*args, cwd=..., env=None, timeout=300)``: the real command in a subprocess."""
    return _dlnet

"""Fixtures of the fleet tests: tiny random-init weights, four short synthetic drives (``drives/dN/video.mp4`` +
``K.txt`` + ``gps.csv``) and a corrupt video, and a local Ray cluster of 2 CPUs for the whole session (started and
stopped here; ``dlnet fleet`` uses a Ray already initialised in its process as it is)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fleet_data(tmp_path_factory) -> dict[str, Path]:
    """``w``: weights (128x64, depth + pose), ``drives``: d0..d3 (8 frames, 256x96, seeds 40..43) and
    ``broken/video.mp4`` (not a video, with a K.txt)."""
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights
    from dlnet_cli.synth import render_drive

    base = tmp_path_factory.mktemp("fleet")
    torch.manual_seed(0)
    cfg = ModelConfig(height=64, width=128)
    save_weights(base / "w.safetensors", cfg, build_depth_net(cfg), build_pose_net(cfg), {"note": "random init"})
    drives = base / "drives"
    for i in range(4):
        render_drive(drives / f"d{i}", frames=8, seed=40 + i, size=(256, 96), progress=False)
        shutil.rmtree(drives / f"d{i}" / "gt")
    (drives / "broken").mkdir()
    (drives / "broken" / "video.mp4").write_bytes(b"this is not a video\n" * 64)
    shutil.copy(drives / "d0" / "K.txt", drives / "broken" / "K.txt")
    return {"w": base / "w.safetensors", "drives": drives, "base": base}


@pytest.fixture(scope="session")
def ray_cluster():
    """A local Ray cluster with 2 CPUs, shut down after the session."""
    ray = pytest.importorskip("ray")
    import logging

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()

"""Fixtures of the reconstruct tests: a synthetic drive with exact ground truth, to inject as the providers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.inference.providers import GroundTruthDepth, GroundTruthPoses
from dlnet_cli.io.frames import ArraySource
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.synth import SynthDrive


@dataclass
class GtDrive:
    """``n`` frames ``width x height`` of a synthetic drive: ``rgb``, GT ``depth`` (n, h, w) and camera-to-world
    ``poses`` (n, 4, 4); ``factor`` is the "unknown" scale of the injected relative depth and translations."""

    drive: SynthDrive
    rgb: list[np.ndarray]
    depth: np.ndarray
    poses: np.ndarray
    n: int = 20
    width: int = 416
    height: int = 128
    factor: float = 0.37

    def providers(self, factor: float | None = None):
        """``(source, preprocessor, depth provider, pose provider)``: GT depth and poses times ``factor``."""
        f = self.factor if factor is None else factor
        d, W, H = self.drive, self.width, self.height
        pre = Preprocessor((W, H), (W, H), Intrinsics(d.K[0, 0], d.K[1, 1], d.K[0, 2], d.K[1, 2], W, H))
        src = ArraySource(self.rgb, fps=d.fps)
        return src, pre, GroundTruthDepth(lambda i: self.depth[i], f), GroundTruthPoses(self.poses, f)

    def gps(self) -> GpsTrack:
        """The drive's speed at every frame time."""
        t = np.arange(self.n) / self.drive.fps
        return GpsTrack(t, np.full(self.n, self.drive.speed), "csv time,speed", "gps.csv")


@pytest.fixture(scope="session")
def gt_drive() -> GtDrive:
    n, size = 20, (416, 128)
    d = SynthDrive(seed=3, frames=n, size=size)
    frames = [d.render(i) for i in range(n)]
    return GtDrive(d, [f[0] for f in frames], np.stack([f[1] for f in frames]), d.poses(), n, *size)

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


@dataclass
class ExportDrive:
    """A drive for the exporters' convention tests: ``n`` native frames ``size`` (``rgb``, GT ``depth``), GT
    camera-to-world ``poses``, the ``crop`` box, and a model resolution ``model`` a third of the crop's, so that
    model pixel ``u`` is native crop pixel ``3u + 1`` exactly: the GT depth at the model resolution is the native GT
    depth sampled there (no interpolation)."""

    drive: SynthDrive
    rgb: list[np.ndarray]
    depth: np.ndarray
    poses: np.ndarray
    crop: tuple[int, int, int, int]
    model: tuple[int, int]

    @property
    def K_saved(self) -> np.ndarray:
        """K of the saved (cropped, native resolution) frames."""
        K = self.drive.K.copy()
        K[0, 2] -= self.crop[0]
        K[1, 2] -= self.crop[1]
        return K

    def model_depth(self, i: int) -> np.ndarray:
        x0, y0, w, h = self.crop
        return self.depth[i][y0 + 1 : y0 + h : 3, x0 + 1 : x0 + w : 3]

    def providers(self):
        """``(source, preprocessor, depth provider, pose provider)`` with exact GT depth and poses (factor 1)."""
        W, H = self.drive.size
        K = self.drive.K
        pre = Preprocessor((W, H), self.model, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], W, H), crop=self.crop)
        src = ArraySource(self.rgb, fps=self.drive.fps)
        return src, pre, GroundTruthDepth(self.model_depth), GroundTruthPoses(self.poses)


@pytest.fixture(scope="session")
def export_drive() -> ExportDrive:
    n, size = 8, (660, 240)
    d = SynthDrive(seed=3, frames=n, size=size)
    frames = [d.render(i) for i in range(n)]
    return ExportDrive(d, [f[0] for f in frames], np.stack([f[1] for f in frames]), d.poses(), (18, 24, 624, 192),
                       (208, 64))


@pytest.fixture(scope="session")
def export_run(export_drive, tmp_path_factory):
    """A ``--save-frames`` reconstruct run of :func:`export_drive` with GT depth and poses (scale 1: the relative
    units are meters)."""
    from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
    from dlnet_cli.reconstruct.stream import ScaleConfig

    out = tmp_path_factory.mktemp("export_run")
    src, pre, dp, pp = export_drive.providers()
    run_reconstruct(src, pre, dp, pp, out, ScaleConfig("none"), ReconstructOptions(save_frames=True, voxel=0.2))
    return out

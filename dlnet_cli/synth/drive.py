"""A procedural drive in memory: :class:`SynthDrive` ties the path, road layout, scene, ray casting and shading.

The generator draws from one ``numpy`` random generator per seed, always in the same order (path, road layout,
scene objects, textures and light), so the same seed gives the same drive, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.synth.constants import ZFAR
from dlnet_cli.synth.layout import build_layout
from dlnet_cli.synth.path import RoadPath
from dlnet_cli.synth.raycast import SKY, cast_ground, cast_objects
from dlnet_cli.synth.scene import build_scene
from dlnet_cli.synth.shading import build_look, shade
from dlnet_cli.synth.spec import WorldSpec


def _check_args(seed, frames, fps, speed, height, size) -> tuple[int, int]:
    """``DlnetError`` (with the CLI option's name) on an out-of-range argument; returns ``(W, H)`` as ints."""
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise DlnetError(f"--seed must be a non-negative integer, got {seed!r}")
    if int(frames) < 1:
        raise DlnetError(f"--frames must be >= 1, got {frames}")
    if not (math.isfinite(fps) and 0 < fps <= 1000):
        raise DlnetError(f"--fps must be in (0, 1000], got {fps}")
    if not (math.isfinite(speed) and 0 <= speed <= 60):
        raise DlnetError(f"--speed must be in [0, 60] m/s, got {speed}")
    if not (math.isfinite(height) and 0.5 <= height <= 5.0):
        raise DlnetError(f"--height must be in [0.5, 5] m, got {height}")
    W, H = int(size[0]), int(size[1])
    if not (16 <= W <= 4096 and 16 <= H <= 4096):
        raise DlnetError(f"--size {W}x{H}: width and height must be between 16 and 4096 pixels")
    return W, H


class SynthDrive:
    """A procedural drive rendered in memory.

    Args:
        seed: layout / texture seed (``>= 1000``: evaluation seeds, never train on them).
        frames: number of frames (the scene is generated for this length).
        fps: frame rate (Hz); frame ``i`` is at time ``i / fps`` s.
        speed: camera speed (m/s), constant.
        height: camera height above the road (m).
        size: ``(width, height)`` in pixels.
        turn_deg: an extra turn of the road (degrees, + = right) over the middle of the drive
            (:class:`~dlnet_cli.synth.path.RoadPath`); 0 keeps every seed's drive as it was.
        spec: the world's content, camera and sensor (:class:`~dlnet_cli.synth.spec.WorldSpec`; default: v1 street).

    Attributes:
        K: ``(3, 3)`` float64 intrinsics (pixel centers at integer coordinates, as :mod:`dlnet_cli.geometry`).
        seed, frames, fps, speed, height, size, layout.
    """

    def __init__(
        self,
        seed: int,
        frames: int = 60,
        fps: float = 10.0,
        speed: float = 10.0,
        height: float = 1.65,
        size: tuple[int, int] = (832, 256),
        turn_deg: float = 0.0,
        spec: WorldSpec | None = None,
    ) -> None:
        W, H = _check_args(seed, frames, fps, speed, height, size)
        self.seed, self.frames, self.fps, self.speed, self.height = int(seed), int(frames), float(fps), speed, height
        self.size = (W, H)
        self.spec = spec = spec or WorldSpec()
        # synth v2 hooks (each feature draws from its own generator; WorldSpec() keeps the v1 street bit for bit):
        # camera (camera.py), scene preset / layout / scenery (scenery.py), traffic (traffic.py), light (shading.py)
        f = 0.58 * W  # KITTI-like horizontal field of view (~81 deg), square pixels
        self.K = np.array([[f, 0.0, W / 2.0], [0.0, f, H / 2.0], [0.0, 0.0, 1.0]])
        rng = np.random.default_rng([int(seed), 0x5EED])
        length = (self.frames - 1) * self.speed / self.fps  # arc length driven (m)
        self.path = RoadPath(rng, length, turn_deg)
        self.layout = build_layout(rng)
        self.scene = build_scene(rng, self.path, self.layout, self.height, length)
        self.look = build_look(rng)
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        dirs = np.stack([(u - self.K[0, 2]) / f, (v - self.K[1, 2]) / f, np.ones_like(u)], -1)
        self._dirs = dirs.reshape(-1, 3)  # (H*W, 3) camera-frame rays with z = 1

    def pose(self, i: int) -> np.ndarray:
        """Camera-to-world pose ``(4, 4)`` of frame ``i`` (world = first camera; ``pose(0)`` is the identity)."""
        if i == 0:
            return np.eye(4)  # exact (the noise and the path are zero there up to rounding)
        return self.path.camera_pose(i * self.speed / self.fps, i / self.fps)

    def poses(self) -> np.ndarray:
        """All camera-to-world poses ``(frames, 4, 4)``."""
        return np.stack([self.pose(i) for i in range(self.frames)])

    def render(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Render frame ``i``: RGB ``(H, W, 3)`` uint8 and depth ``(H, W)`` float32 meters (camera z; 0 = sky)."""
        if not 0 <= int(i) < self.frames:
            raise IndexError(f"frame {i} out of range [0, {self.frames})")
        i = int(i)
        W, H = self.size
        T = self.pose(i)
        R, o = T[:3, :3], T[:3, 3]
        D = (self._dirs @ R.T).reshape(H, W, 3)  # world ray directions with camera z = 1 (ray parameter = depth)
        D32 = [np.ascontiguousarray(D[..., c], dtype=np.float32) for c in range(3)]
        zbuf = np.full((H, W), ZFAR, np.float32)  # nothing farther than ZFAR is drawn
        kind = np.zeros((H, W), np.int8)
        idx = np.full((H, W), -1, np.int64)
        s_cam = i * self.speed / self.fps
        cast_objects(self.scene, self.K, self.size, o, R, D32, s_cam, zbuf, kind, idx)
        ground = cast_ground(self.path, self.layout, self.height, o, D, s_cam, zbuf, kind)
        rgb = shade(self.look, self.scene, self.layout, self.height, self.K, o, R, D, D32, zbuf, kind, idx, ground)
        depth = np.where(kind != SKY, zbuf, np.float32(0.0))
        return rgb, depth

"""A procedural drive in memory: :class:`SynthDrive` ties the path, road layout, scene, ray casting and shading.

The generator draws from one ``numpy`` random generator per seed, always in the same order (path, road layout,
scene objects, textures and light), so the same seed gives the same drive, bit for bit.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.synth.camera import build_camera, distort, distortion_maps
from dlnet_cli.synth.constants import ZFAR
from dlnet_cli.synth.dashcam import Dashcam
from dlnet_cli.synth.layout import build_layout
from dlnet_cli.synth.light import LIGHT_TAG, ShadowMap, SkyDome
from dlnet_cli.synth.path import RoadPath
from dlnet_cli.synth.photos import load_photos
from dlnet_cli.synth.raycast import PRIM_KIND, SKY, cast_ground, cast_objects
from dlnet_cli.synth.scene import Scene, build_scene
from dlnet_cli.synth.scenery import preset
from dlnet_cli.synth.sensor import Sensor
from dlnet_cli.synth.shading import build_look, shade
from dlnet_cli.synth.spec import SynthFrame, WorldSpec
from dlnet_cli.synth.traffic import Traffic, plan_traffic


def _check_args(seed, frames, fps, speed, height, size, spec=None) -> tuple[int, int]:
    """``DlnetError`` (with the CLI option's name) on an out-of-range argument; returns ``(W, H)`` as ints."""
    if spec is not None and not isinstance(spec, WorldSpec):
        raise DlnetError(f"spec must be a WorldSpec, got {type(spec).__name__}")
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
        height: camera height above the road (m); with ``spec.camera`` it is drawn per seed (1.2-2.5 m) instead.
        size: ``(width, height)`` in pixels.
        turn_deg: an extra turn of the road (degrees, + = right) over the middle of the drive
            (:class:`~dlnet_cli.synth.path.RoadPath`); 0 keeps every seed's drive as it was.
        spec: the world's content, camera and sensor (:class:`~dlnet_cli.synth.spec.WorldSpec`; default: v1 street).

    Attributes:
        K: ``(3, 3)`` float64 intrinsics of the undistorted render and its ground truth (pixel centers at integer
            coordinates, as :mod:`dlnet_cli.geometry`); with lens distortion, ``camera.K_lens`` is the recorded
            image's (``K.txt``).
        camera: the :class:`~dlnet_cli.synth.camera.Camera` (intrinsics, height, mounting, lens).
        sensor: the :class:`~dlnet_cli.synth.sensor.Sensor` (``None`` unless ``spec.sensor``).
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
        W, H = _check_args(seed, frames, fps, speed, height, size, spec)
        self.seed, self.frames, self.fps, self.speed, self.height = int(seed), int(frames), float(fps), speed, height
        self.size = (W, H)
        self.spec = spec = spec or WorldSpec()
        # synth v2 hooks (each feature draws from its own generator; WorldSpec() keeps the v1 street bit for bit):
        # camera (camera.py), scene preset / layout / scenery (scenery.py), traffic (traffic.py), light (shading.py)
        # camera (v1: fx = fy = 0.58 W, centered, the given height); K is the undistorted render's (ground truth)
        self.camera = build_camera(self.seed, self.size, height, spec.camera, spec.distortion)
        self.height, self.K = self.camera.height, self.camera.K
        self._lens = distortion_maps(self.camera, self.size) if self.camera.dist is not None else None
        rng = np.random.default_rng([int(seed), 0x5EED])
        length = (self.frames - 1) * self.speed / self.fps  # arc length driven (m)
        self.preset = preset(spec, self.seed, length)  # v2 scene type (scenery.py); None: the v1 street
        self.path = RoadPath(rng, length, turn_deg or (self.preset.turn_deg if self.preset else 0.0))
        self.layout = build_layout(rng, self.preset)
        self.scene = build_scene(rng, self.path, self.layout, self.height, length, self.preset)
        self.look = build_look(rng, np.random.default_rng([self.seed, LIGHT_TAG]) if spec.light else None)
        self._init_camera_light()
        if spec.textures is not None:  # photo detail (photos.py) on the surfaces; the sky dome keeps the noise
            self.look.tex = load_photos(spec.textures, self.seed)
        K = self.K
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        dirs = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        self._dirs = dirs.reshape(-1, 3)  # (H*W, 3) camera-frame rays with z = 1

    def _init_camera_light(self) -> None:
        """The v2 camera mounting on the path, the light's shadow map and the sensor (no v1 draws)."""
        if self.spec.camera:
            self.path.set_mount(self.camera.pitch, self.camera.roll, self.camera.wobble)
        light = self.look.light
        if light is not None:
            light.pix = 1.0 / float(self.K[0, 0])
            light.dome = SkyDome(self.look, light)
            if light.shadow_k > 0:
                planes = (self.height, self.height - self.layout.curb)
                world = self.scene if self.traffic is None else self.traffic.base  # with the parked vehicles
                static = np.arange(getattr(world, "n_sorted", len(world.prims)))  # not the moving vehicles
                light.shadow = ShadowMap(world, self.look.sun, planes, static=static)
        self.sensor = Sensor(self.seed, self.fps) if self.spec.sensor else None
        dash = self.spec.dashcam
        self.dashcam = Dashcam(self.seed, self.size, dash, self.speed) if dash.any else None

    def pose(self, i: int) -> np.ndarray:
        """Camera-to-world pose ``(4, 4)`` of frame ``i`` in the render's world: the road frame at the first
        camera (x right, y down, z forward; camera at y = 0 above the road plane y = height). With the v1 camera
        that is the first camera's frame (``pose(0)`` is the identity); with ``spec.camera`` the camera's static
        pitch / roll tilt frame 0 too (:meth:`trajectory`: world = first camera in every case)."""
        if i == 0 and not self.spec.camera:
            return np.eye(4)  # exact (the noise and the path are zero there up to rounding)
        return self.path.camera_pose(i * self.speed / self.fps, i / self.fps)

    def poses(self) -> np.ndarray:
        """All camera-to-world poses ``(frames, 4, 4)`` (the world of :meth:`pose`)."""
        return np.stack([self.pose(i) for i in range(self.frames)])

    def trajectory(self) -> np.ndarray:
        """Camera-to-world poses ``(frames, 4, 4)`` with world = first camera (``gt/poses_*.txt``; the first is the
        identity); :meth:`poses` itself with the v1 camera."""
        P = self.poses()
        if not self.spec.camera:
            return P
        T = np.linalg.inv(P[0]) @ P
        T[0] = np.eye(4)
        return T

    @cached_property
    def traffic(self) -> Traffic | None:
        """The vehicles in the world (:class:`~dlnet_cli.synth.traffic.Traffic`; ``None`` unless ``spec.traffic``),
        drawn from their own generator on first use; assign a ``Traffic`` to hand-place vehicles."""
        if not self.spec.traffic:
            return None
        preset = getattr(self, "preset", None)
        cross = preset.cross if preset is not None else ()
        vehicles = plan_traffic(self.seed, self.layout, self.frames, self.fps, self.speed, cross)
        return Traffic(self.scene, vehicles, self.path, self.height)

    def render(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Render frame ``i``: RGB ``(H, W, 3)`` uint8 and depth ``(H, W)`` float32 meters (camera z; 0 = sky);
        the undistorted, noise-free render (``SynthFrame.clean``)."""
        rgb, depth, _, _, _ = self._render(i)
        return rgb, depth

    def render_frame(self, i: int) -> SynthFrame:
        """Render frame ``i`` with its per-pixel ground truth (:class:`~dlnet_cli.synth.spec.SynthFrame`): the clean
        render, depth, sky, moving-object mask and object ids; ``rgb`` is what the camera records
        (:meth:`_record`: ``clean`` itself unless lens distortion or sensor effects are on)."""
        clean, depth, kind, idx, scene = self._render(i)
        obj = np.isin(kind, PRIM_KIND) if scene.obj.size else np.zeros(kind.shape, bool)
        ids = np.where(obj, scene.obj[idx] if scene.obj.size else 0, 0).astype(np.int32)
        moving = obj & scene.moving[idx] if scene.obj.size else obj
        rgb = self._record(clean, depth, i)
        static = self.dashcam.static() if self.dashcam is not None else None
        return SynthFrame(rgb=rgb, clean=clean, depth=depth, sky=kind == SKY, moving=moving, ids=ids, static=static)

    def _record(self, clean: np.ndarray, depth: np.ndarray, i: int) -> np.ndarray:
        """The recorded image ``(H, W, 3)`` uint8 of frame ``i`` from its clean render and depth ``(H, W)`` m:
        motion blur along the flow (sensor), lens distortion (camera), the dashcam's reflection and hood, then
        exposure / white balance / gamma, noise and JPEG (sensor), then the dashcam's overlay and letterbox.
        ``clean`` itself (no copy) when all are off."""
        img = clean
        if self.sensor is not None and self.frames > 1:
            j = i + 1 if i + 1 < self.frames else i - 1  # the last frame: toward the previous (the blur is symmetric)
            T = np.linalg.inv(self.pose(j)) @ self.pose(i)
            img = self.sensor.blur(img, depth, self.K, T)
        if self._lens is not None:
            img = distort(img, self._lens)
        if self.dashcam is not None:
            img = self.dashcam.optics(img)
        if self.sensor is not None:
            img = self.sensor.develop(img, i, i / self.fps)
        if self.dashcam is not None:
            img = self.dashcam.burn(img, i / self.fps)
        return img

    def _render(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Scene]:
        """Cast and shade frame ``i``: RGB, depth, ``kind`` / ``idx`` ``(H, W)`` (raycast) and the frame's scene."""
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
        scene = self.scene if self.traffic is None else self.traffic.scene_at(i / self.fps, s_cam, o)
        cast_objects(scene, self.K, self.size, o, R, D32, s_cam, zbuf, kind, idx)
        ground = cast_ground(self.path, self.layout, self.height, o, D, s_cam, zbuf, kind)
        rgb = shade(self.look, scene, self.layout, self.height, self.K, o, R, D, D32, zbuf, kind, idx, ground)
        depth = np.where(kind != SKY, zbuf, np.float32(0.0))
        return rgb, depth, kind, idx, scene

"""Procedural driving scenes rendered with exact ground truth (depth, poses, intrinsics).

A drive is a camera moving forward at ``speed`` m/s, ``height`` m above a flat road that curves gently (random
curvature per seed), with small smooth pitch / yaw / roll noise. The scene is static and made of analytic primitives
that every pixel's ray is intersected with exactly (vectorised ray casting in numpy):

* the road plane ``y = height`` (world = first camera frame: x right, y down, z forward) with asphalt texture and
  lane markings; raised sidewalks (``y = height - curb``) with paving joints and curb faces, out to infinity;
* building blocks (oriented boxes) on both sides with bricks / windows, street lights (cylinders + boxes),
  trees (cylinder trunks + sphere crowns), parked cars (two boxes);
* sky at infinity (depth 0 in the ground truth), a color gradient over the world elevation of the ray.

Every color is a function of the world position and the surface only (world-anchored procedural textures, Lambert
+ ambient lighting with a fixed sun): warping frame t+1 onto frame t with the ground-truth depth, relative pose and
K reproduces frame t up to resampling. Textures are pre-filtered by the pixel footprint (mip-mapped noise,
box-filtered stripes) so that they do not alias. Surfaces farther than ``ZFAR`` m are not drawn.

Same seed, same drive; different seeds give different layouts, curvature, palettes and textures. Seeds
``>= EVAL_SEED_MIN`` (1000) are reserved for evaluation: never train on them.

>>> drive = SynthDrive(seed=1, frames=3, size=(64, 32))
>>> rgb, depth = drive.render(1)
>>> rgb.shape, rgb.dtype.name, depth.shape, depth.dtype.name, drive.K.shape, drive.pose(0).tolist()[0]
((32, 64, 3), 'uint8', (32, 64), 'float32', (3, 3), [1.0, 0.0, 0.0, 0.0])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError

__all__ = ["GENERATOR_VERSION", "EVAL_SEED_MIN", "ZFAR", "SynthDrive", "render_drive", "parse_size"]

GENERATOR_VERSION = "dlnet-synth 1"
EVAL_SEED_MIN = 1000  # seeds >= this are reserved for evaluation
ZFAR = 200.0  # meters: surfaces farther than this (camera z) are not drawn (depth 0, sky color)

_NEAR = 0.05
# the 12 edges of a box whose 8 corners are indexed 4 * x + 2 * y + z (bits: -/+ half-size)
_EDGES = (
    [i for i in range(8) for bit in (1, 2, 4) if not i & bit],
    [i | bit for i in range(8) for bit in (1, 2, 4) if not i & bit],
)
_DS = 0.25  # path table resolution (m)
_BEHIND = 40.0  # scene starts this far behind the first camera (m)
_AHEAD = ZFAR + 60.0  # and ends this far beyond the last camera (m)

# primitive types
_BOX, _CYL, _SPH = 0, 1, 2
# pixel kinds
_SKY, _ROAD, _WALK, _CURB, _KBOX, _KCYL, _KSPH = 0, 1, 2, 3, 4, 5, 6
_PRIM_KIND = np.array([_KBOX, _KCYL, _KSPH], np.int8)
_SMALL = 1500  # primitives covering at most this many pixels (screen rectangle) are ray cast in one batch
# materials
_M_BUILDING, _M_CAR, _M_CABIN, _M_POLE, _M_TRUNK, _M_CROWN, _M_HEDGE = range(7)


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``WxH`` (e.g. ``832x256``) into ``(width, height)``; ``DlnetError`` unless both are in [16, 4096]."""
    parts = str(text).lower().replace(" ", "").split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise DlnetError(f"--size must look like WIDTHxHEIGHT (e.g. 832x256), got {text!r}")
    w, h = int(parts[0]), int(parts[1])
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise DlnetError(f"--size {w}x{h}: width and height must be between 16 and 4096 pixels")
    return w, h


# ------------------------------------------------------------------------------------------------------ textures


class _Noise:
    """Tileable 3-channel 1/f noise (values ~[0, 1]) with a mip pyramid, sampled by the pixel footprint."""

    def __init__(self, rng: np.random.Generator, size: int = 256, beta: float = 1.6) -> None:
        f = np.fft.fftfreq(size)
        fr = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
        amp = np.where(fr > 0, np.maximum(fr, 1.0 / size) ** (-beta / 1.0), 0.0)
        amp[fr > 0.45] = 0.0  # keep level 0 band-limited (no texel-scale aliasing)
        chans = []
        for _ in range(3):
            spec = np.fft.fft2(rng.standard_normal((size, size))) * amp
            img = np.real(np.fft.ifft2(spec))
            img = (img - img.mean()) / (img.std() + 1e-12)
            chans.append(np.clip(0.5 + 0.18 * img, 0.0, 1.0))
        level = np.stack(chans, -1).astype(np.float32)
        self.levels = [level]
        while self.levels[-1].shape[0] > 2:
            a = self.levels[-1]
            self.levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
        self.size = size
        # mip atlas: every level with a 1-texel wrap margin, side by side (one remap samples any mix of levels)
        self.nlev = len(self.levels)
        self._sizes = np.array([lv.shape[0] for lv in self.levels], np.float64)
        self._xoff = np.concatenate([[0.0], np.cumsum(self._sizes + 2)[:-1]])
        self._inv = 0.5 ** np.arange(self.nlev)
        self._inv32 = self._inv.astype(np.float32)
        self._half32 = (0.5 / self._inv).astype(np.float32)
        self._sizes32 = self._sizes.astype(np.float32)
        self._xoff32 = (self._xoff + 1.0).astype(np.float32)
        atlas = np.zeros((size + 2, int(self._xoff[-1] + self._sizes[-1] + 2), 3), np.float32)
        for lv, x0 in zip(self.levels, self._xoff.astype(int), strict=True):
            sz = lv.shape[0]
            atlas[: sz + 2, x0 : x0 + sz + 2] = np.pad(lv, ((1, 1), (1, 1), (0, 0)), mode="wrap")
        self.atlas = atlas

    def sample(self, u: np.ndarray, v: np.ndarray, footprint: np.ndarray, texel: float) -> np.ndarray:
        """Noise at surface coordinates ``(u, v)`` (meters, texel ``texel`` m), box-filtered over ``footprint`` m.

        Trilinear mip-mapping: the level is ``log2(footprint / texel)``. Returns ``(N, 3)`` float32 (three
        independent channels)."""
        n = u.size
        if n == 0:
            return np.empty((0, 3), np.float32)
        lod = np.clip(np.log2(np.maximum(footprint * (1.0 / texel), 1.0)), 0.0, self.nlev - 1.0)
        l0 = lod.astype(np.int64)
        l1 = np.minimum(l0 + 1, self.nlev - 1)
        w1 = (lod - l0).astype(np.float32)[:, None]
        size = float(self.size)
        # texel coordinates reduced to one tile in float64, then float32 (the level-l tile is the level-0 tile / 2^l)
        ut = np.mod(np.asarray(u, np.float64) * (1.0 / texel), size).astype(np.float32)
        vt = np.mod(np.asarray(v, np.float64) * (1.0 / texel), size).astype(np.float32)
        cols = 1024
        rows = (2 * n + cols - 1) // cols
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        for k, lv in enumerate((l0, l1)):
            inv, half = self._inv32[lv], self._half32[lv]  # 2^-l and the level's texel-center offset 2^(l-1)
            x = np.mod(ut - half, size) * inv
            y = np.mod(vt - half, size) * inv
            mx[k * n : (k + 1) * n] = np.minimum(x, self._sizes32[lv] - 1e-3) + self._xoff32[lv]
            my[k * n : (k + 1) * n] = np.minimum(y, self._sizes32[lv] - 1e-3) + 1.0
        out = cv2.remap(
            self.atlas,
            mx.reshape(rows, cols),
            my.reshape(rows, cols),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).reshape(-1, 3)
        return out[:n] * (1.0 - w1) + out[n : 2 * n] * w1


def _pulses(x: np.ndarray, period: float, width: float, fw: np.ndarray) -> np.ndarray:
    """Coverage in [0, 1] of pulses ``[k*period, k*period + width]`` box-filtered over ``[x - fw/2, x + fw/2]``."""
    fw = np.maximum(fw, 1e-4)

    def integral(t: np.ndarray) -> np.ndarray:
        return np.floor(t / period) * width + np.minimum(np.mod(t, period), width)

    return np.clip((integral(x + 0.5 * fw) - integral(x - 0.5 * fw)) / fw, 0.0, 1.0)


def _band(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray, fw: np.ndarray) -> np.ndarray:
    """Coverage of the interval ``[lo, hi]`` box-filtered over ``[x - fw/2, x + fw/2]``."""
    fw = np.maximum(fw, 1e-4)
    return np.clip((np.minimum(x + 0.5 * fw, hi) - np.maximum(x - 0.5 * fw, lo)) / fw, 0.0, 1.0)


# ------------------------------------------------------------------------------------------------------ the scene


@dataclass
class _Layout:
    lane: float  # lane width (m)
    d_right: float  # right curb lateral offset (m, + = right of the camera path)
    d_left: float  # left curb (negative)
    curb: float  # curb height (m)
    walk_right: float  # sidewalk widths (m)
    walk_left: float
    center_line: float  # lateral offset of the center line
    edge_lines: tuple[float, ...]
    dash_period: float
    dash_len: float
    line_width: float
    yellow_center: bool
    parking_right: bool
    parking_left: bool


class SynthDrive:
    """A procedural drive rendered in memory.

    Args:
        seed: layout / texture seed (``>= 1000``: evaluation seeds, never train on them).
        frames: number of frames (the scene is generated for this length).
        fps: frame rate (Hz); frame ``i`` is at time ``i / fps`` s.
        speed: camera speed (m/s), constant.
        height: camera height above the road (m).
        size: ``(width, height)`` in pixels.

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
    ) -> None:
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
        self.seed, self.frames, self.fps, self.speed, self.height = int(seed), int(frames), float(fps), speed, height
        self.size = (W, H)
        f = 0.58 * W  # KITTI-like horizontal field of view (~81 deg), square pixels
        self.K = np.array([[f, 0.0, W / 2.0], [0.0, f, H / 2.0], [0.0, 0.0, 1.0]])
        rng = np.random.default_rng([int(seed), 0x5EED])
        self._build_path(rng)
        self._build_layout(rng)
        self._build_scene(rng)
        self._build_look(rng)
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        dirs = np.stack([(u - self.K[0, 2]) / f, (v - self.K[1, 2]) / f, np.ones_like(u)], -1)
        self._dirs = dirs.reshape(-1, 3)  # (H*W, 3) camera-frame rays with z = 1

    # ----------------------------------------------------------------------------------------------- path, poses

    def _build_path(self, rng: np.random.Generator) -> None:
        length = (self.frames - 1) * self.speed / self.fps
        s = np.arange(-_BEHIND - 20.0, length + _AHEAD + 20.0 + _DS, _DS)
        kappa = np.zeros_like(s)
        amp = rng.uniform(0.2, 1.0) / 350.0  # |curvature| <= 1/350 m^-1: gentle
        for _ in range(2):
            lam = rng.uniform(120.0, 450.0)
            kappa += 0.5 * amp * np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
        i0 = int(np.argmin(np.abs(s)))
        s = s - s[i0]  # exact 0 on the grid

        def integrate(y: np.ndarray) -> np.ndarray:
            c = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(s))])
            return c - c[i0]

        theta = integrate(kappa)
        self._s0, self._theta = s[0], theta
        self._px, self._pz = integrate(np.sin(theta)), integrate(np.cos(theta))
        self._tab = np.stack([self._px, self._pz, np.sin(theta), np.cos(theta), theta], 1)
        self._dtab = np.diff(self._tab, axis=0)
        # smooth orientation noise (radians): sums of sinusoids, zero at t = 0 so that frame 0 is the world frame
        self._noise = []
        for amp_deg in (0.6, 0.45, 0.25):  # yaw, pitch, roll
            comps = [(rng.uniform(0.05, 0.7), rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 1.0)) for _ in range(3)]
            norm = sum(c[2] for c in comps)
            self._noise.append((math.radians(amp_deg) / norm, comps))

    def _interp(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path position x, z and heading at arc length ``s`` (linear interpolation of the table)."""
        v = self._lerp(s)
        return v[:, 0], v[:, 1], v[:, 4]

    def _lerp(self, s: np.ndarray) -> np.ndarray:
        """Rows ``x, z, sin(heading), cos(heading), heading`` of the path table at arc length ``s`` -> (N, 5)."""
        x = np.clip((s - self._s0) * (1.0 / _DS), 0.0, len(self._tab) - 1.000001)
        i = x.astype(np.int64)
        return self._tab[i] + self._dtab[i] * (x - i)[:, None]

    def _project_path(self, x: np.ndarray, z: np.ndarray, s: np.ndarray, iters: int = 3):
        """Curvilinear coordinates (arc length s, lateral d, heading) of ground points ``(x, z)`` (Newton steps
        from the guess ``s``)."""
        for _ in range(iters):
            v = self._lerp(s)
            s = s + (x - v[:, 0]) * v[:, 2] + (z - v[:, 1]) * v[:, 3]
        v = self._lerp(s)
        d = (x - v[:, 0]) * v[:, 3] - (z - v[:, 1]) * v[:, 2]
        return s, d, v[:, 4]

    def _angles(self, t: float) -> tuple[float, float, float]:
        out = []
        for scale, comps in self._noise:
            out.append(scale * sum(a * (math.sin(2 * np.pi * f * t + p) - math.sin(p)) for f, p, a in comps))
        return out[0], out[1], out[2]

    def pose(self, i: int) -> np.ndarray:
        """Camera-to-world pose ``(4, 4)`` of frame ``i`` (world = first camera; ``pose(0)`` is the identity)."""
        t = i / self.fps
        s = np.array([i * self.speed / self.fps])
        px, pz, th = self._interp(s)
        yaw, pitch, roll = self._angles(t)
        yaw += float(th[0])
        cy, sy, cp, sp, cr, sr = (
            math.cos(yaw),
            math.sin(yaw),
            math.cos(pitch),
            math.sin(pitch),
            math.cos(roll),
            math.sin(roll),
        )
        Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        Rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
        T = np.eye(4)
        T[:3, :3] = Ry @ Rx @ Rz
        T[0, 3], T[2, 3] = float(px[0]), float(pz[0])
        if i == 0:
            T = np.eye(4)  # exact (the noise and the path are zero there up to rounding)
        return T

    def poses(self) -> np.ndarray:
        """All camera-to-world poses ``(frames, 4, 4)``."""
        return np.stack([self.pose(i) for i in range(self.frames)])

    # ----------------------------------------------------------------------------------------------- layout

    def _build_layout(self, rng: np.random.Generator) -> None:
        lane = rng.uniform(3.0, 3.7)
        park_r, park_l = rng.random() < 0.7, rng.random() < 0.5
        d_right = lane / 2 + (rng.uniform(2.0, 2.5) if park_r else rng.uniform(0.3, 0.8))
        d_left = -1.5 * lane - (rng.uniform(2.0, 2.5) if park_l else rng.uniform(0.3, 0.8))
        self.layout = _Layout(
            lane=lane,
            d_right=d_right,
            d_left=d_left,
            curb=rng.uniform(0.1, 0.18),
            walk_right=rng.uniform(2.0, 4.5),
            walk_left=rng.uniform(2.0, 4.5),
            center_line=-lane / 2,
            edge_lines=(lane / 2, -1.5 * lane),
            dash_period=rng.uniform(8.0, 14.0),
            dash_len=rng.uniform(2.5, 4.5),
            line_width=rng.uniform(0.1, 0.16),
            yellow_center=bool(rng.random() < 0.35),
            parking_right=park_r,
            parking_left=park_l,
        )

    # ----------------------------------------------------------------------------------------------- objects

    def _place(self, s: float, d: float) -> tuple[float, float, float]:
        px, pz, th = self._interp(np.array([s]))
        th = float(th[0])
        return float(px[0]) + d * math.cos(th), float(pz[0]) - d * math.sin(th), th

    def _build_scene(self, rng: np.random.Generator) -> None:
        L = self.layout
        h, ground = self.height, self.height - L.curb  # road plane, sidewalk plane (y, down)
        s_end = (self.frames - 1) * self.speed / self.fps + _AHEAD
        prims: list[dict] = []

        def box(s, d, half, y_top, y_bot, mat, color, extra=None, yaw_off=0.0):
            x, z, th = self._place(s, d)
            cy = 0.5 * (y_top + y_bot)
            prims.append(
                dict(
                    type=_BOX,
                    s=s,
                    c=(x, cy, z),
                    yaw=th + yaw_off,
                    half=(half[0], 0.5 * (y_bot - y_top), half[1]),
                    mat=mat,
                    color=color,
                    extra=extra or {},
                )
            )

        def cyl(s, d, r, y_top, y_bot, mat, color, side):
            x, z, th = self._place(s, d)
            prims.append(
                dict(
                    type=_CYL,
                    s=s,
                    c=(x, 0.5 * (y_top + y_bot), z),
                    r=r,
                    y=(y_top, y_bot),
                    yaw=th,
                    side=side,
                    mat=mat,
                    color=color,
                    extra={},
                )
            )

        def sph(s, d, r, y_c, mat, color, side):
            x, z, th = self._place(s, d)
            prims.append(dict(type=_SPH, s=s, c=(x, y_c, z), r=r, yaw=th, side=side, mat=mat, color=color, extra={}))

        facade_palette = np.array(
            [
                [0.62, 0.42, 0.32],
                [0.72, 0.64, 0.52],
                [0.55, 0.55, 0.58],
                [0.78, 0.74, 0.66],
                [0.48, 0.30, 0.24],
                [0.66, 0.56, 0.40],
                [0.42, 0.46, 0.50],
                [0.80, 0.78, 0.72],
                [0.58, 0.36, 0.28],
                [0.50, 0.52, 0.44],
            ]
        )
        car_palette = np.array(
            [
                [0.75, 0.1, 0.1],
                [0.1, 0.2, 0.6],
                [0.85, 0.85, 0.85],
                [0.12, 0.12, 0.12],
                [0.5, 0.5, 0.52],
                [0.1, 0.4, 0.2],
                [0.8, 0.6, 0.1],
                [0.35, 0.2, 0.1],
                [0.2, 0.5, 0.7],
                [0.6, 0.6, 0.4],
            ]
        )
        for side in (1.0, -1.0):
            curb_d = L.d_right if side > 0 else L.d_left
            walk = L.walk_right if side > 0 else L.walk_left
            front = abs(curb_d) + walk
            # building blocks
            s = -_BEHIND - rng.uniform(0, 10)
            while s < s_end:
                if rng.random() < 0.15:
                    s += rng.uniform(3.0, 12.0)  # an alley / open lot
                length = rng.uniform(8.0, 28.0)
                depth = rng.uniform(8.0, 18.0)
                setback = rng.uniform(0.3, 3.0)
                tall = rng.uniform(5.0, 26.0)
                color = np.clip(facade_palette[rng.integers(len(facade_palette))] * rng.uniform(0.85, 1.15, 3), 0, 1)
                extra = dict(
                    win_sp=rng.uniform(2.2, 4.0),
                    win_w=rng.uniform(0.9, 1.6),
                    floor=rng.uniform(2.9, 3.6),
                    win_h=rng.uniform(1.1, 1.7),
                    win_col=np.array([0.12, 0.16, 0.22]) * rng.uniform(0.7, 1.6),
                    brick=bool(rng.random() < 0.5),
                    uoff=rng.uniform(0, 100),
                    has_windows=bool(rng.random() < 0.85),
                )
                dc = side * (front + setback + 0.5 * depth)
                box(
                    s + 0.5 * length, dc, (0.5 * depth, 0.5 * length), ground - tall, h + 0.5, _M_BUILDING, color, extra
                )
                if rng.random() < 0.25 and setback > 1.3:  # hedge in front
                    box(
                        s + 0.5 * length,
                        side * (front + 0.5 * setback),
                        (0.3, 0.5 * length - 0.5),
                        ground - rng.uniform(0.6, 1.1),
                        h + 0.2,
                        _M_HEDGE,
                        np.array([0.18, 0.36, 0.12]),
                    )
                s += length
            # street lights
            s = -_BEHIND + rng.uniform(0, 20)
            while s < s_end:
                d = side * (abs(curb_d) + 0.45)
                tall = rng.uniform(5.5, 8.0)
                cyl(s, d, rng.uniform(0.07, 0.11), ground - tall, h + 0.5, _M_POLE, np.array([0.45, 0.46, 0.48]), side)
                box(
                    s,
                    d - side * 0.8,
                    (0.9, 0.07),
                    ground - tall,
                    ground - tall + 0.16,
                    _M_POLE,
                    np.array([0.45, 0.46, 0.48]),
                )
                s += rng.uniform(18.0, 35.0)
            # trees
            s = -_BEHIND + rng.uniform(0, 10)
            while s < s_end:
                if rng.random() < 0.7:
                    d = side * (abs(curb_d) + walk * rng.uniform(0.35, 0.65))
                    trunk = rng.uniform(1.8, 3.2)
                    r = rng.uniform(1.3, 2.6)
                    cyl(
                        s,
                        d,
                        rng.uniform(0.12, 0.22),
                        ground - trunk - r * 0.8,
                        h + 0.5,
                        _M_TRUNK,
                        np.array([0.30, 0.21, 0.13]) * rng.uniform(0.8, 1.2),
                        side,
                    )
                    green = np.array([rng.uniform(0.12, 0.3), rng.uniform(0.3, 0.5), rng.uniform(0.08, 0.18)])
                    sph(s, d, r, ground - trunk - r, _M_CROWN, green, side)
                s += rng.uniform(7.0, 16.0)
            # parked cars
            if L.parking_right if side > 0 else L.parking_left:
                s = -_BEHIND + rng.uniform(0, 5)
                while s < s_end:
                    length, width = rng.uniform(3.9, 4.9), rng.uniform(1.65, 1.9)
                    if rng.random() < 0.6:
                        d = side * (abs(curb_d) - 0.25 - 0.5 * width)
                        color = np.clip(car_palette[rng.integers(len(car_palette))] * rng.uniform(0.85, 1.15), 0, 1)
                        sc = s + 0.5 * length
                        body_top = h - rng.uniform(0.85, 1.0)
                        box(sc, d, (0.5 * width, 0.5 * length), body_top, h - 0.28, _M_CAR, color)
                        cabin_len = length * rng.uniform(0.45, 0.6)
                        box(
                            sc - 0.1 * length,
                            d,
                            (0.45 * width, 0.5 * cabin_len),
                            body_top - rng.uniform(0.4, 0.55),
                            body_top,
                            _M_CABIN,
                            color,
                        )
                    s += length + rng.uniform(0.8, 6.0)
        prims.sort(key=lambda p: p["s"])
        self._prims = prims
        self._prim_s = np.array([p["s"] for p in prims])
        # bounding-box corners (N, 8, 3) for culling
        corners = []
        for p in prims:
            if p["type"] == _BOX:
                hx, hy, hz = p["half"]
            elif p["type"] == _CYL:
                hx = hz = p["r"]
                hy = 0.5 * (p["y"][1] - p["y"][0])
            else:
                hx = hy = hz = p["r"]
            c, sn = math.cos(p["yaw"]), math.sin(p["yaw"])
            nx, nz, tx, tz = c, -sn, sn, c  # local x (lateral) and z (along) axes in world x, z
            cc = []
            for a in (-1, 1):
                for b in (-1, 1):
                    for e in (-1, 1):
                        cc.append(
                            (
                                p["c"][0] + a * hx * nx + e * hz * tx,
                                p["c"][1] + b * hy,
                                p["c"][2] + a * hx * nz + e * hz * tz,
                            )
                        )
            corners.append(cc)
        self._corners = np.array(corners, dtype=np.float64).reshape(-1, 8, 3)
        # per-primitive arrays used by the deferred shading
        n = len(prims)
        self._pc = np.array([p["c"] for p in prims], dtype=np.float64).reshape(n, 3)
        self._pyaw = np.array([p["yaw"] for p in prims], dtype=np.float64)
        self._pcos, self._psin = np.cos(self._pyaw).astype(np.float32), np.sin(self._pyaw).astype(np.float32)
        for p in prims:
            p["cs"] = (math.cos(p["yaw"]), math.sin(p["yaw"]))
            p["c"] = tuple(float(v) for v in p["c"])
            if "half" in p:
                p["half"] = tuple(float(v) for v in p["half"])
        self._pr = np.array([p.get("r", 1.0) for p in prims], dtype=np.float32)
        self._py0 = np.array([p["y"][0] if "y" in p else 0.0 for p in prims], dtype=np.float32)
        self._py1 = np.array([p["y"][1] if "y" in p else 0.0 for p in prims], dtype=np.float32)
        self._pcol = np.array([p["color"] for p in prims], dtype=np.float32).reshape(n, 3)
        self._pmat = np.array([p["mat"] for p in prims], dtype=np.int64)
        self._pside = np.array([p.get("side", 1.0) for p in prims], dtype=np.float32)
        self._ptype = np.array([p["type"] for p in prims], dtype=np.int64)
        keys = ("win_sp", "win_w", "floor", "win_h", "uoff", "has_windows", "brick")
        self._pparam = np.zeros((n, 10))
        for j, p in enumerate(prims):
            if p["mat"] == _M_BUILDING:
                e = p["extra"]
                self._pparam[j, :7] = [float(e[k]) for k in keys]
                self._pparam[j, 7:] = e["win_col"]
        self._phalf = np.array([p.get("half", (1.0, 1.0, 1.0)) for p in prims], dtype=np.float32).reshape(n, 3)
        self._pparam = self._pparam.astype(np.float32)

    def _build_look(self, rng: np.random.Generator) -> None:
        self._tex = _Noise(rng)
        g = rng.uniform(0.2, 0.34)
        self._asphalt = np.array([g, g, g]) * rng.uniform(0.93, 1.07, 3)
        self._concrete = np.array([1.0, 1.0, 1.0]) * rng.uniform(0.5, 0.66) * rng.uniform(0.95, 1.05, 3)
        self._slab = (rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.6))
        az = rng.uniform(0, 2 * np.pi)
        el = rng.uniform(0.5, 1.1)
        sun = np.array([math.cos(el) * math.sin(az), -math.sin(el), math.cos(el) * math.cos(az)])
        self._sun = sun / np.linalg.norm(sun)
        self._ambient = rng.uniform(0.4, 0.55)
        self._sky_h = np.array([0.78, 0.84, 0.92]) * rng.uniform(0.9, 1.05)
        self._sky_z = np.array([0.32, 0.52, 0.86]) * rng.uniform(0.85, 1.1)
        for name in ("_asphalt", "_concrete", "_sky_h", "_sky_z"):
            setattr(self, name, getattr(self, name).astype(np.float32))

    # ----------------------------------------------------------------------------------------------- rendering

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
        self._cast_objects(o, R, D32, s_cam, zbuf, kind, idx)
        ground = self._cast_ground(o, D, s_cam, zbuf, kind)
        rgb = self._shade(o, R, D, D32, zbuf, kind, idx, ground)
        depth = np.where(kind != _SKY, zbuf, np.float32(0.0))
        return rgb, depth

    def _cast_objects(self, o, R, D32, s_cam, zbuf, kind, idx) -> None:
        W, H = self.size
        K = self.K
        lo, hi = np.searchsorted(self._prim_s, [s_cam - _BEHIND, s_cam + ZFAR + 40.0])
        if hi <= lo:
            return
        cand = np.arange(lo, hi)
        cam = (self._corners[cand] - o) @ R  # (N, 8, 3) camera frame
        z = cam[..., 2]
        zmin, zmax = z.min(1), z.max(1)
        keep = (zmax > _NEAR) & (zmin < ZFAR)
        cand, cam, z, zmin = cand[keep], cam[keep], z[keep], zmin[keep]
        # screen rectangle of the part in front of the near plane: front corners + edge / near-plane crossings
        p0, p1 = cam[:, _EDGES[0]], cam[:, _EDGES[1]]  # (N, 12, 3)
        z0, z1 = p0[..., 2], p1[..., 2]
        cross = (z0 - _NEAR) * (z1 - _NEAR) < 0
        w = np.where(cross, (_NEAR - z0) / np.where(cross, z1 - z0, 1.0), 0.0)
        pts = np.concatenate([cam, p0 + (p1 - p0) * w[..., None]], 1)  # (N, 20, 3)
        valid = np.concatenate([z > _NEAR, cross], 1)
        zz = np.maximum(pts[..., 2], _NEAR)
        u = K[0, 0] * pts[..., 0] / zz + K[0, 2]
        v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
        big = 1e9
        u0 = np.clip(np.floor(np.where(valid, u, big).min(1)) - 1, 0, W).astype(np.int64)
        u1 = np.clip(np.ceil(np.where(valid, u, -big).max(1)) + 2, 0, W).astype(np.int64)
        v0 = np.clip(np.floor(np.where(valid, v, big).min(1)) - 1, 0, H).astype(np.int64)
        v1 = np.clip(np.ceil(np.where(valid, v, -big).max(1)) + 2, 0, H).astype(np.int64)
        area = np.maximum(u1 - u0, 0) * np.maximum(v1 - v0, 0)
        small = (area > 0) & (area <= _SMALL)
        self._cast_small(o, D32, zbuf, kind, idx, cand[small], u0[small], u1[small], v0[small], v1[small])
        sel = np.flatnonzero(area > _SMALL)
        sel = sel[np.argsort(zmin[sel], kind="stable")]
        ox, oy, oz = (float(c) for c in o)
        Dx, Dy, Dz = D32
        for j in sel.tolist():  # large rectangles one by one, front to back
            a0, a1, b0, b1, zj = int(u0[j]), int(u1[j]), int(v0[j]), int(v1[j]), float(zmin[j])
            zb = zbuf[b0:b1, a0:a1]
            if zj > _NEAR and zb.max() <= zj:
                continue  # fully hidden behind what is already drawn
            k = int(cand[j])
            p = self._prims[k]
            dx, dy, dz = Dx[b0:b1, a0:a1], Dy[b0:b1, a0:a1], Dz[b0:b1, a0:a1]
            cx, cy, cz = p["c"]
            if p["type"] == _BOX:
                t = _ray_box(ox - cx, oy - cy, oz - cz, dx, dy, dz, p["cs"], p["half"])
            elif p["type"] == _CYL:
                t = _ray_cyl(ox - cx, oz - cz, oy, dx, dy, dz, p["r"], p["y"])
            else:
                t = _ray_sph(ox - cx, oy - cy, oz - cz, dx, dy, dz, p["r"])
            m = t < zb
            if not m.any():
                continue
            zb[m] = t[m]
            kind[b0:b1, a0:a1][m] = (_KBOX, _KCYL, _KSPH)[p["type"]]
            idx[b0:b1, a0:a1][m] = k

    def _cast_small(self, o, D32, zbuf, kind, idx, prim, u0, u1, v0, v1) -> None:
        """Primitives with small screen rectangles, all at once: one (pixel, primitive) pair per rectangle pixel."""
        if prim.size == 0:
            return
        W = self.size[0]
        w = u1 - u0
        n = w * (v1 - v0)
        start = np.concatenate([[0], np.cumsum(n)[:-1]])
        owner = np.repeat(np.arange(prim.size), n)
        local = np.arange(int(n.sum())) - start[owner]
        pix = (v0[owner] + local // w[owner]) * W + u0[owner] + local % w[owner]
        k = prim[owner]
        dx, dy, dz = (c.ravel()[pix] for c in D32)
        oc = (o - self._pc[k]).astype(np.float32)
        typ = self._ptype[k]
        t = np.full(pix.size, np.inf, np.float32)
        for ty, fn in ((_BOX, _ray_box), (_CYL, _ray_cyl), (_SPH, _ray_sph)):
            m = np.flatnonzero(typ == ty)
            if m.size == 0:
                continue
            km, ocm = k[m], oc[m]
            if ty == _BOX:
                hm = self._phalf[km]
                t[m] = fn(
                    ocm[:, 0],
                    ocm[:, 1],
                    ocm[:, 2],
                    dx[m],
                    dy[m],
                    dz[m],
                    (self._pcos[km], self._psin[km]),
                    (hm[:, 0], hm[:, 1], hm[:, 2]),
                )
            elif ty == _CYL:
                t[m] = fn(
                    ocm[:, 0],
                    ocm[:, 2],
                    np.float32(o[1]),
                    dx[m],
                    dy[m],
                    dz[m],
                    self._pr[km],
                    (self._py0[km], self._py1[km]),
                )
            else:
                t[m] = fn(ocm[:, 0], ocm[:, 1], ocm[:, 2], dx[m], dy[m], dz[m], self._pr[km])
        hit = np.flatnonzero(t < ZFAR)
        if hit.size == 0:
            return
        pix, t, k = pix[hit], t[hit], k[hit]
        order = np.lexsort((t, pix))  # per pixel, nearest first
        pix, t, k = pix[order], t[order], k[order]
        first = np.ones(pix.size, bool)
        first[1:] = pix[1:] != pix[:-1]
        pix, t, k = pix[first], t[first], k[first]
        zf = zbuf.ravel()
        better = t < zf[pix]
        pix, t, k = pix[better], t[better], k[better]
        zf[pix] = t
        kind.ravel()[pix] = _PRIM_KIND[self._ptype[k]]
        idx.ravel()[pix] = k

    def _cast_ground(self, o, D, s_cam, zbuf, kind):
        """Road plane, sidewalk plane and curb faces (exact up to the curb's sub-millimeter secant solve)."""
        L = self.layout
        h, hw = self.height, self.height - L.curb
        Dy = D[..., 1]
        with np.errstate(divide="ignore"):
            t1_all = np.where(Dy > 1e-9, hw / Dy, np.inf)  # sidewalk plane (y = h - curb); the camera is at y = 0
        cand = np.flatnonzero(t1_all < zbuf)
        empty = np.zeros(0)
        if cand.size == 0:
            return cand, empty, empty, empty
        Df = D.reshape(-1, 3)
        dx, dy, dz = Df[cand, 0], Df[cand, 1], Df[cand, 2]
        ox, _, oz = (float(c) for c in o)
        _, _, th_c = self._interp(np.array([s_cam]))
        tx, tz = math.sin(th_c[0]), math.cos(th_c[0])
        t1 = t1_all.ravel()[cand]
        x1, z1 = ox + t1 * dx, oz + t1 * dz
        s1, d1, th1 = self._project_path(x1, z1, s_cam + (x1 - ox) * tx + (z1 - oz) * tz)
        walk = (d1 > L.d_right) | (d1 < L.d_left)
        t2 = h / dy
        x2, z2 = ox + t2 * dx, oz + t2 * dz
        s2, d2, th2 = self._project_path(x2, z2, s1, iters=1)
        road = (~walk) & (d2 <= L.d_right) & (d2 >= L.d_left)
        curb = (~walk) & (~road)
        t = np.where(walk, t1, t2)
        s, d, th = np.where(walk, s1, s2), np.where(walk, d1, d2), np.where(walk, th1, th2)
        if curb.any():
            ci = np.flatnonzero(curb)
            target = np.where(d2[ci] > L.d_right, L.d_right, L.d_left)
            ta, tb, da, db = t1[ci], t2[ci], d1[ci], d2[ci]
            tc = ta + (tb - ta) * (target - da) / (db - da)
            sc = s1[ci]
            for _ in range(2):  # secant refinement on the (slightly curved) curb face
                xc, zc = ox + tc * dx[ci], oz + tc * dz[ci]
                sc, dc, thc = self._project_path(xc, zc, sc, iters=1)
                tc = np.clip(tc + (tb - ta) * (target - dc) / (db - da), ta, tb)
            xc, zc = ox + tc * dx[ci], oz + tc * dz[ci]
            sc, dc, thc = self._project_path(xc, zc, sc, iters=1)
            t[ci], s[ci], d[ci], th[ci] = tc, sc, target, thc
        zf = zbuf.ravel()
        ok = t < zf[cand]
        sel = cand[ok]
        zf[sel] = t[ok]
        kind.ravel()[sel] = np.where(walk[ok], _WALK, np.where(road[ok], _ROAD, _CURB))
        return sel, s[ok], d[ok], th[ok]

    def _shade(self, o, R, D, D32, zbuf, kind, idx, ground) -> np.ndarray:
        H, W = zbuf.shape
        f = self.K[0, 0]
        Df = D.reshape(-1, 3)
        kf = kind.ravel()
        # sky: gradient over the world elevation of the ray (a direction: consistent at infinity)
        img = np.empty((H * W, 3), np.float32)
        sky = np.flatnonzero(kf == _SKY)
        if sky.size:
            ds = Df[sky]
            elev = np.clip(-ds[:, 1] / np.sqrt(np.einsum("ij,ij->i", ds, ds)) * 2.5, 0.0, 1.0)
            elev = elev.astype(np.float32)[:, None]
            img[sky] = self._sky_h * (1.0 - elev) + self._sky_z * elev
        du, dv = tuple((R[:, 0] / f).tolist()), tuple((R[:, 1] / f).tolist())  # d(ray)/d(pixel)
        sun, amb = tuple(self._sun.tolist()), float(self._ambient)
        D32f = [c.ravel() for c in D32]
        tex, L = self._tex, self.layout
        zf, idxf = zbuf.ravel(), idx.ravel()
        ox, oy, oz = (float(c) for c in o)
        # ground-like surfaces: per-pixel s, d, heading from the ground pass
        gsel, gs, gd, gth = ground
        gpos = np.full(H * W, -1, np.int64)
        gpos[gsel] = np.arange(gsel.size)
        for kd in (_ROAD, _WALK, _CURB, _KBOX, _KCYL, _KSPH):
            g = np.flatnonzero(kf == kd)
            if g.size == 0:
                continue
            t = zf[g]
            dx, dy, dz = D32f[0][g], D32f[1][g], D32f[2][g]
            if kd in (_ROAD, _WALK, _CURB):
                q = gpos[g]
                s, d, th = gs[q], gd[q].astype(np.float32), gth[q].astype(np.float32)
                cth, sth = np.cos(th), np.sin(th)
                e_d, e_s = (cth, 0.0, -sth), (sth, 0.0, cth)
                t64 = t.astype(np.float64)
                px, py, pz = ox + t64 * Df[g, 0], oy + t * dy, oz + t64 * Df[g, 2]  # world x, z in float64
                if kd == _CURB:
                    side = np.sign(d)
                    n = (-side * cth, 0.0, side * sth)
                else:
                    n = (0.0, -1.0, 0.0)
                a, b = _footprint(t, (dx, dy, dz), n, du, dv)
                fp = _fp(a, b)
                if kd == _ROAD:
                    fine = tex.sample(px, pz, fp, 0.02)
                    coarse = tex.sample(px + 311.0, pz + 97.0, fp, 0.3)
                    shade = (0.55 + 0.9 * fine[:, 0]) * (0.75 + 0.5 * coarse[:, 1])
                    col = self._asphalt * shade[:, None]
                    fd, fs = _along(a, b, e_d), _along(a, b, e_s)
                    w = 0.5 * L.line_width
                    cl = _band(d, L.center_line - w, L.center_line + w, fd) * _pulses(s, L.dash_period, L.dash_len, fs)
                    el = np.zeros_like(d)
                    for c in L.edge_lines:
                        el += _band(d, c - 0.8 * w, c + 0.8 * w, fd)
                    wear = 0.8 + 0.3 * fine[:, 2:3]
                    paint_c = _f32(0.85, 0.68, 0.15) if L.yellow_center else _f32(0.88, 0.88, 0.86)
                    cl, el = cl[:, None], np.minimum(el, 1.0)[:, None]
                    col = col * (1.0 - cl) + paint_c * wear * cl
                    col = col * (1.0 - el) + _f32(0.88, 0.88, 0.86) * wear * el
                elif kd == _WALK:
                    fine = tex.sample(px + 53.0, pz + 17.0, fp, 0.025)
                    fd, fs = _along(a, b, e_d), _along(a, b, e_s)
                    joint = 1.0 - (1.0 - _pulses(s, self._slab[0], 0.03, fs)) * (
                        1.0 - _pulses(d, self._slab[1], 0.03, fd)
                    )
                    col = self._concrete * ((0.7 + 0.6 * fine[:, 0]) * (1.0 - 0.45 * joint))[:, None]
                else:
                    fine = tex.sample(s + 7.0, py, fp, 0.02)
                    col = self._concrete * 1.2 * (0.75 + 0.5 * fine[:, :1])
            else:
                pid = idxf[g]
                oc = (o - self._pc[pid]).astype(np.float32)
                rx = oc[:, 0] + t * dx  # position relative to the primitive center
                ry = oc[:, 1] + t * dy
                rz = oc[:, 2] + t * dz
                cyw, syw = self._pcos[pid], self._psin[pid]
                lx = rx * cyw - rz * syw  # local lateral coordinate
                lz = rx * syw + rz * cyw  # local along-road coordinate
                mat = self._pmat[pid]
                base = self._pcol[pid]
                if kd == _KBOX:
                    # the face hit: the local coordinate that sits on the box boundary (|l| / half-size = 1)
                    half = self._phalf[pid]
                    q = np.stack([np.abs(lx) / half[:, 0], np.abs(ry) / half[:, 1], np.abs(lz) / half[:, 2]], 1)
                    axis = np.argmax(q, axis=1)
                    sgn = np.sign(np.where(axis == 0, lx, np.where(axis == 1, ry, lz)))
                    ax0, ax1, ax2 = axis == 0, axis == 1, axis == 2
                    n = (
                        sgn * np.where(ax0, cyw, np.where(ax2, syw, 0.0)),
                        np.where(ax1, sgn, 0.0),
                        sgn * np.where(ax0, -syw, np.where(ax2, cyw, 0.0)),
                    )
                    u_face = np.where(ax0, lz, lx)
                    e_u = (np.where(ax0, syw, cyw), 0.0, np.where(ax0, cyw, -syw))
                else:
                    rr = self._pr[pid]
                    if kd == _KCYL:
                        n = (rx / rr, 0.0, rz / rr)
                    else:
                        n = (rx / rr, ry / rr, rz / rr)
                    # around the vertical axis, the texture seam faces away from the road
                    u_face = np.arctan2(lz, -self._pside[pid] * lx) * rr
                    e_u = (-n[2], 0.0, n[0])
                a, b = _footprint(t, (dx, dy, dz), n, du, dv)
                fp = _fp(a, b)
                py = oy + t * dy
                elev_m = (self.height - L.curb) - py  # height above the sidewalk
                fine = tex.sample(u_face + 31.0 * pid, elev_m + 13.0 * (pid % 7), fp, 0.03)
                col = base * (0.75 + 0.5 * fine[:, :1])
                if kd == _KBOX:
                    bm = np.flatnonzero(mat == _M_BUILDING)
                    if bm.size:
                        pp = self._pparam[pid[bm]]
                        fu = _along(_take(a, bm), _take(b, bm), _take(e_u, bm))
                        fv = np.abs(a[1][bm]) + np.abs(b[1][bm])
                        ev = elev_m[bm]
                        mortar = _pulses(ev, 0.075, 0.012, fv) * pp[:, 6]
                        cb = col[bm] * (1.0 - 0.3 * mortar[:, None])
                        wu = _pulses_v(u_face[bm] + pp[:, 4], pp[:, 0], pp[:, 1], fu)
                        wv = _pulses_v(ev - 0.9, pp[:, 2], pp[:, 3], fv) * _band(ev, pp[:, 2] * 0.9, np.inf, fv)
                        win = (wu * wv * pp[:, 5] * ~ax1[bm])[:, None]
                        cb = cb * (1.0 - win) + pp[:, 7:10] * (0.8 + 0.5 * fine[bm, 1:2]) * win
                        top = ax1[bm]
                        cb[top] = base[bm][top] * 0.5 * (0.8 + 0.4 * fine[bm][top, :1])
                        col[bm] = cb
                    hm = mat == _M_HEDGE
                    col[hm] = base[hm] * (0.4 + 1.2 * fine[hm, :1])
                    cm = (mat == _M_CABIN) & ~ax1
                    col[cm] = _f32(0.08, 0.1, 0.13) * (0.8 + 0.6 * fine[cm, 1:2]) + 0.1 * base[cm]
                else:
                    col = base * (0.5 + 1.0 * fine[:, :1])
                    cr = mat == _M_CROWN
                    col[cr] = base[cr] * (0.35 + 1.3 * fine[cr, :1]) * (0.8 + 0.4 * fine[cr, 1:2])
            lam = np.maximum(n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2], 0.0)
            shade = amb + (1.0 - amb) * 1.1 * lam
            img[g] = col * (shade[:, None] if np.ndim(shade) else shade)
        return _to_uint8(img.reshape(H, W, 3))


def _take(v: tuple, sel: np.ndarray) -> tuple:
    """Select elements of a vector given as a tuple of arrays / scalars."""
    return tuple(c[sel] if np.ndim(c) else c for c in v)


def _footprint(t, d, n, du, dv):
    """Pixel footprint on the tangent plane of the hit: ``dP/du, dP/dv`` (meters per pixel), as tuples of arrays.

    ``P = o + t D`` with ``t = n.(q - o) / n.D`` on the plane through the hit with normal ``n``; ``du, dv`` are the
    ray derivatives per pixel."""
    nd = n[0] * d[0] + n[1] * d[1] + n[2] * d[2]
    nd = np.where(np.abs(nd) < 1e-3, -1e-3, nd)
    out = []
    for dd in (du, dv):
        k = (n[0] * dd[0] + n[1] * dd[1] + n[2] * dd[2]) / nd
        out.append((t * (dd[0] - d[0] * k), t * (dd[1] - d[1] * k), t * (dd[2] - d[2] * k)))
    return out[0], out[1]


def _fp(a, b) -> np.ndarray:
    """Isotropic footprint size (m): the longer side of the pixel footprint, at most 50 m."""
    la = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
    lb = b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
    return np.minimum(np.sqrt(np.maximum(la, lb)), 50.0)


def _along(a, b, e) -> np.ndarray:
    """Extent along the unit vector ``e`` of the pixel footprint spanned by ``a`` and ``b`` (tuples of arrays)."""
    return np.abs(a[0] * e[0] + a[1] * e[1] + a[2] * e[2]) + np.abs(b[0] * e[0] + b[1] * e[1] + b[2] * e[2])


def _pulses_v(x: np.ndarray, period: np.ndarray, width: np.ndarray, fw: np.ndarray) -> np.ndarray:
    """:func:`_pulses` with per-element period and width."""
    fw = np.maximum(fw, 1e-4)

    def integral(t: np.ndarray) -> np.ndarray:
        return np.floor(t / period) * width + np.minimum(np.mod(t, period), width)

    return np.clip((integral(x + 0.5 * fw) - integral(x - 0.5 * fw)) / fw, 0.0, 1.0)


def _f32(*v: float) -> np.ndarray:
    return np.array(v, np.float32)


def _to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _ray_box(ox, oy, oz, dx, dy, dz, cs, half):
    """Ray / oriented box (yaw about y, ``cs = (cos, sin)``) intersection; ``o`` relative to the box center.

    Returns the ray parameter ``t`` (inf where missed)."""
    c, s = cs
    # local axes: x = (c, 0, -s) (lateral), y, z = (s, 0, c) (along)
    olx, olz = ox * c - oz * s, ox * s + oz * c
    dlx, dlz = dx * c - dz * s, dx * s + dz * c
    hx, hy, hz = half
    with np.errstate(divide="ignore", invalid="ignore"):
        ix, iy, iz = 1.0 / dlx, 1.0 / dy, 1.0 / dlz
        ax1, ax2 = (-hx - olx) * ix, (hx - olx) * ix
        ay1, ay2 = (-hy - oy) * iy, (hy - oy) * iy
        az1, az2 = (-hz - olz) * iz, (hz - olz) * iz
        nx, ny, nz = np.fmin(ax1, ax2), np.fmin(ay1, ay2), np.fmin(az1, az2)
        fx, fy, fz = np.fmax(ax1, ax2), np.fmax(ay1, ay2), np.fmax(az1, az2)
    tnear = np.fmax(np.fmax(nx, ny), nz)
    tfar = np.fmin(np.fmin(fx, fy), fz)
    return np.where((tnear <= tfar) & (tnear > _NEAR), tnear, np.inf)


def _ray_cyl(ox, oz, oy, dx, dy, dz, r, yr):
    """Ray / vertical cylinder side; ``ox, oz`` relative to the axis, ``oy`` absolute, ``yr = (y_top, y_bottom)``."""
    a = dx * dx + dz * dz
    b = ox * dx + oz * dz
    c = ox * ox + oz * oz - r * r
    disc = b * b - a * c
    ok = (disc >= 0) & (a > 1e-12)
    t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / np.where(ok, a, 1.0)
    y = oy + t * dy
    ok &= (t > _NEAR) & (y >= yr[0]) & (y <= yr[1])
    return np.where(ok, t, np.inf)


def _ray_sph(ox, oy, oz, dx, dy, dz, r):
    """Ray / sphere; ``o`` relative to the center."""
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - r * r
    disc = b * b - a * c
    ok = disc >= 0
    t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / a
    ok &= t > _NEAR
    return np.where(ok, t, np.inf)


# ------------------------------------------------------------------------------------------------------ writing


def render_drive(
    out_dir: str | Path,
    frames: int,
    seed: int,
    fps: float = 10.0,
    speed: float = 10.0,
    height: float = 1.65,
    size: tuple[int, int] = (832, 256),
    progress: bool = True,
) -> Path:
    """Render a drive into ``out_dir`` and return it.

    Layout: ``video.mp4`` (mp4v), ``frames/NNNNNN.png``, ``K.txt``, ``gps.csv`` (``time,speed``),
    ``gt/depth/NNNNNN.npy`` (float32 m, 0 = sky), ``gt/poses_kitti.txt``, ``gt/poses_tum.txt`` (camera-to-world,
    world = first camera, timestamps ``i / fps``), ``meta.json``.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from dlnet_cli import outputs
    from dlnet_cli.camera import Intrinsics, write_intrinsics

    drive = SynthDrive(seed=seed, frames=frames, fps=fps, speed=speed, height=height, size=size)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise DlnetError(f"{out} exists and is not a folder")
    try:
        (out / "frames").mkdir(parents=True, exist_ok=True)
        (out / "gt" / "depth").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DlnetError(f"cannot create {out}: {exc.strerror or exc}") from None
    W, H = drive.size
    K = drive.K
    write_intrinsics(out / "K.txt", Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width=W, height=H))
    times = np.arange(drive.frames) / drive.fps
    with Progress(
        TextColumn("[bold]synth[/bold] seed {task.fields[seed]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not progress,
        transient=True,
    ) as bar:
        task = bar.add_task("render", total=drive.frames, seed=seed)
        with outputs.VideoWriter(out / "video.mp4", fps=drive.fps, size=(W, H)) as video:
            for i in range(drive.frames):
                rgb, depth = drive.render(i)
                video.write(rgb)
                outputs.write_png(out / "frames" / f"{i:06d}.png", rgb)
                outputs.write_npy(out / "gt" / "depth" / f"{i:06d}.npy", depth)
                bar.advance(task)
    poses = drive.poses()
    outputs.write_trajectory_kitti(out / "gt" / "poses_kitti.txt", poses)
    outputs.write_trajectory_tum(out / "gt" / "poses_tum.txt", times, poses)
    outputs.write_text(
        out / "gps.csv", "time,speed\n" + "".join(f"{t!r},{float(drive.speed)!r}\n" for t in times.tolist())
    )
    outputs.write_json(
        out / "meta.json",
        {
            "generator": GENERATOR_VERSION,
            "seed": int(seed),
            "eval_seed": bool(seed >= EVAL_SEED_MIN),
            "frames": drive.frames,
            "fps": drive.fps,
            "speed": float(drive.speed),
            "camera_height": float(drive.height),
            "width": W,
            "height": H,
            "zfar": ZFAR,
            "K": K.tolist(),
            "world": "first camera (x right, y down, z forward); poses camera-to-world",
            "depth": "gt/depth/NNNNNN.npy float32 meters (camera z), 0 = sky / farther than zfar",
        },
    )
    return out

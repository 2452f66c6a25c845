"""Sensor effects on the recorded image of a v2 drive (``WorldSpec.sensor``; never on the clean render or the GT).

:class:`Sensor` draws a camera's settings once per drive from the SENSOR generator
(``np.random.default_rng([seed, SENSOR_TAG])``) and each frame's noise and JPEG quality from
``np.random.default_rng([seed, SENSOR_TAG, frame])`` (any frame renders the same alone or in sequence):

* motion blur (:meth:`Sensor.blur`): the exposure (shutter 1/1000-1/60 s) integrates the image along its flow,
  the exact static-scene flow from the GT depth and the relative pose to the next frame;
* exposure / white balance / gamma (:meth:`Sensor.develop`): smooth over time (sums of slow sinusoids), one
  per-channel lookup table per frame;
* Gaussian + shot noise (variance ``read^2 + shot * value``; per frame a random window of one of two Gaussian
  noise images drawn per drive), then JPEG compression at quality 40-90.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

SENSOR_TAG = 0x5E45  # the sensor's random generator: np.random.default_rng([seed, SENSOR_TAG])


def _wave(rng: np.random.Generator, amp: float, periods: tuple[float, float]) -> list[tuple[float, float, float]]:
    """Two sinusoids ``(amplitude, frequency Hz, phase rad)``: total amplitude ``amp``, periods in ``periods`` s."""
    w = rng.uniform(0.3, 1.0, 2)
    w = w / w.sum() * amp
    return [(float(a), 1.0 / rng.uniform(*periods), rng.uniform(0, 2 * np.pi)) for a in w]


def _eval(wave: list[tuple[float, float, float]], t: float) -> float:
    return sum(a * math.sin(2 * math.pi * f * t + p) for a, f, p in wave)


class Sensor:
    """A dashcam's sensor, drawn per ``seed``, for frames at ``fps`` Hz.

    Attributes:
        shutter: exposure time (s); ``exposure_frac``: it over the frame interval (the blur's share of the flow).
        read, shot: noise standard deviation at black (of [0, 1] values) and the shot-noise variance per unit value.
        quality: JPEG quality range ``(lo, hi)`` within 40-90.
        ev, gamma, wb: base exposure (stops), gamma, red / blue gains; their smooth waves in ``waves``.
    """

    def __init__(self, seed: int, fps: float) -> None:
        self.seed = int(seed)
        self._grid: tuple[np.ndarray, ...] | None = None  # pixel rows / columns (H, W) float32, for the blur
        self._bank: np.ndarray | None = None  # (2, H + 64, W + 64, 3) float32 standard normal noise images
        rng = np.random.default_rng([self.seed, SENSOR_TAG])
        self.shutter = math.exp(rng.uniform(math.log(1 / 1000), math.log(1 / 60)))
        self.exposure_frac = min(self.shutter * float(fps), 0.5)
        self.read = rng.uniform(0.002, 0.01)
        self.shot = rng.uniform(1e-4, 1e-3)
        lo = int(rng.integers(40, 76))
        self.quality = (lo, min(lo + int(rng.integers(5, 16)), 90))
        self.ev = rng.uniform(-0.4, 0.3)
        self.gamma = rng.uniform(0.88, 1.12)
        self.wb = rng.uniform(0.93, 1.07, 2)
        self.waves = {
            "ev": _wave(rng, rng.uniform(0.05, 0.3), (4.0, 20.0)),
            "gamma": _wave(rng, rng.uniform(0.0, 0.04), (6.0, 30.0)),
            "r": _wave(rng, rng.uniform(0.0, 0.03), (8.0, 40.0)),
            "b": _wave(rng, rng.uniform(0.0, 0.03), (8.0, 40.0)),
        }

    def settings(self, t: float) -> tuple[np.ndarray, float]:
        """Per-channel gain ``(3,)`` (exposure x white balance) and gamma at time ``t`` (s)."""
        gain = 2.0 ** (self.ev + _eval(self.waves["ev"], t))
        r = self.wb[0] * (1.0 + _eval(self.waves["r"], t))
        b = self.wb[1] * (1.0 + _eval(self.waves["b"], t))
        return gain * np.array([r, 1.0, b]), self.gamma * (1.0 + _eval(self.waves["gamma"], t))

    def blur(self, img: np.ndarray, depth: np.ndarray, K: np.ndarray, T_next: np.ndarray) -> np.ndarray:
        """Motion blur of the undistorted ``img`` ``(H, W, 3)`` uint8 over the exposure: the mean of up to 3 samples
        along the flow ``exposure_frac * (p' - p)`` (pixels), centered on the frame time; ``img`` itself when the
        blur stays under a pixel.

        ``depth`` ``(H, W)`` m (0: sky, moved by the rotation only), ``K`` its intrinsics, ``T_next`` ``(4, 4)``
        camera(i) -> camera(next frame). The flow is computed on every 4th pixel and interpolated (it is smooth)."""
        H, W = depth.shape
        st = 4
        v, u = np.mgrid[0:H:st, 0:W:st].astype(np.float32)
        d = depth[::st, ::st]
        sky = d <= 0
        dd = np.where(sky, np.float32(1.0), d)
        fx, fy, cx, cy = (np.float32(K[0, 0]), np.float32(K[1, 1]), np.float32(K[0, 2]), np.float32(K[1, 2]))
        P = ((u - cx) / fx * dd, (v - cy) / fy * dd, dd)
        R, t = T_next[:3, :3].astype(np.float32), T_next[:3, 3].astype(np.float32)
        Q = [R[r, 0] * P[0] + R[r, 1] * P[1] + R[r, 2] * P[2] + np.where(sky, 0.0, t[r]) for r in range(3)]
        ahead = Q[2] > 1e-3
        z = np.where(ahead, Q[2], np.float32(1.0))
        e = np.float32(self.exposure_frac)
        fu = np.where(ahead, fx * Q[0] / z + cx - u, 0.0).astype(np.float32) * e
        fv = np.where(ahead, fy * Q[1] / z + cy - v, 0.0).astype(np.float32) * e
        n = int(min(math.ceil(float(np.sqrt(fu * fu + fv * fv).max())), 3))
        if n <= 1:
            return img
        fu, fv = (cv2.resize(f, (W, H), interpolation=cv2.INTER_LINEAR) for f in (fu, fv))
        if self._grid is None or self._grid[0].shape != (H, W):
            self._grid = tuple(np.mgrid[0:H, 0:W].astype(np.float32))
        vv, uu = self._grid
        acc = np.zeros((H, W, 3), np.uint16)
        for s in np.linspace(-0.5, 0.5, n, dtype=np.float32):
            one = cv2.remap(img, uu + s * fu, vv + s * fv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            np.add(acc, one, out=acc)
        return cv2.convertScaleAbs(acc, alpha=1.0 / n)

    def develop(self, img: np.ndarray, i: int, t: float) -> np.ndarray:
        """Exposure, white balance, gamma, noise and JPEG artefacts of frame ``i`` at time ``t`` (s):
        ``(H, W, 3)`` uint8 -> ``(H, W, 3)`` uint8."""
        rng = np.random.default_rng([self.seed, SENSOR_TAG, int(i)])
        gain, gamma = self.settings(t)
        x = np.arange(256, dtype=np.float64) / 255.0
        lut = np.stack([np.clip(x * g, 0.0, 1.0) ** (1.0 / gamma) for g in gain], -1)  # (256, 3) in [0, 1]
        lut8 = np.round(lut * 255.0).astype(np.uint8)
        v8 = cv2.LUT(img, lut8[:, None, :])
        # noise std (in 0..255 units) of each value: a float32 table of the 256 values, one LUT
        sig = (255.0 * np.sqrt(self.read**2 + self.shot * np.arange(256) / 255.0)).astype(np.float32)
        v = cv2.LUT(v8, sig) * self._noise(rng, v8.shape)
        v += v8
        v += np.float32(0.5)
        out = np.clip(v, 0, 255, out=v).astype(np.uint8)
        q = int(rng.integers(self.quality[0], self.quality[1] + 1))
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, q])
        return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB) if ok else out

    def _noise(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Standard normal noise ``shape`` float32 for one frame (a view): a random window of one of two per-drive
        Gaussian noise images 64 pixels larger than the frame (drawn once; much cheaper than new draws)."""
        H, W = shape[0], shape[1]
        if self._bank is None or self._bank.shape[1] < H + 64 or self._bank.shape[2] < W + 64:
            bank_rng = np.random.default_rng([self.seed, SENSOR_TAG, 0xBA4C])
            self._bank = bank_rng.standard_normal((2, H + 64, W + 64) + tuple(shape[2:]), dtype=np.float32)
        b, dy, dx = int(rng.integers(2)), int(rng.integers(64)), int(rng.integers(64))
        return self._bank[b, dy : dy + H, dx : dx + W]

    def meta(self) -> dict:
        """The ``meta.json`` sensor entry."""
        return {
            "shutter_s": self.shutter,
            "read_noise": self.read,
            "shot_noise": self.shot,
            "jpeg_quality": list(self.quality),
            "ev": self.ev,
            "gamma": self.gamma,
            "wb_rb": self.wb.tolist(),
        }

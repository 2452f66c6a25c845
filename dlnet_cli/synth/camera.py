"""The camera of a drive: intrinsics (field of view, principal point), mounting (height, pitch, roll, their smooth
wobble) and radial-tangential lens distortion, drawn per seed (:func:`build_camera`).

Two intrinsics matter once the lens distorts:

* ``K_lens`` (``K.txt``, with its ``dist k1 k2 p1 p2 k3`` line): the camera that recorded ``frames/`` and
  ``video.mp4``; a pixel ``u_d = K_lens distort(x)`` for a normalised undistorted ray ``x`` (OpenCV's model).
* ``K`` (:attr:`SynthDrive.K`, the ground truth's): the undistorted image that the tool itself makes from
  ``K.txt`` (``cv2.getOptimalNewCameraMatrix(alpha=0)``, the call of
  :func:`dlnet_cli.inference.preprocess.undistort_maps`); the drive renders it, and ``gt/`` refers to it.

Without distortion ``K == K_lens``. The recorded image is the clean render resampled by :func:`distortion_maps`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

CAMERA_TAG = 0xCA3E  # the camera's random generator: np.random.default_rng([seed, CAMERA_TAG])
V1_FOCAL = 0.58  # v1 camera: fx = fy = 0.58 W (KITTI-like, ~81 deg), principal point at (W / 2, H / 2)
FOV_RANGE = (40.0, 110.0)  # horizontal field of view of K_lens (degrees)
HEIGHT_RANGE = (1.2, 2.5)  # camera height above the road (m)


@dataclass(frozen=True)
class Camera:
    """Intrinsics, mounting and lens of a drive (pixels, meters, radians).

    Attributes:
        K: ``(3, 3)`` intrinsics of the undistorted render (the ground truth's).
        K_lens: ``(3, 3)`` intrinsics of the recorded (distorted) image, written to ``K.txt``; ``K`` without lens.
        dist: OpenCV ``(k1, k2, p1, p2, k3)``, or ``None`` (no distortion).
        height: camera height above the road (m).
        pitch, roll: static mounting offsets (rad; pitch + = looking down, roll + = clockwise in the image).
        wobble: ``((scale, comps), (scale, comps))`` smooth pitch / roll noise (rad), sums of sinusoids
            ``scale * sum(a sin(2 pi f t + p))`` with ``comps = [(f Hz, p rad, a), ...]``; empty for the v1 camera.
    """

    K: np.ndarray
    K_lens: np.ndarray
    dist: tuple[float, ...] | None
    height: float
    pitch: float = 0.0
    roll: float = 0.0
    wobble: tuple = ()

    def fov_deg(self, width: int, lens: bool = True) -> float:
        """Horizontal field of view (degrees) of ``K_lens`` (or of ``K``: ``lens=False``) for ``width`` pixels."""
        fx = float((self.K_lens if lens else self.K)[0, 0])
        return math.degrees(2.0 * math.atan(0.5 * width / fx))

    def meta(self, width: int) -> dict:
        """The ``meta.json`` camera entry (degrees for angles, meters, pixels)."""
        return {
            "fov_deg": self.fov_deg(width),
            "fov_undistorted_deg": self.fov_deg(width, lens=False),
            "height_m": self.height,
            "pitch_deg": math.degrees(self.pitch),
            "roll_deg": math.degrees(self.roll),
            "dist": list(self.dist) if self.dist is not None else None,
            "K_lens": self.K_lens.tolist(),
            "K": self.K.tolist(),
        }


def _k_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def build_camera(seed: int, size: tuple[int, int], height: float, randomise: bool, distortion: bool) -> Camera:
    """The camera of drive ``seed`` for images ``size = (W, H)``.

    ``randomise``: FOV uniform in 40-110 deg, principal point within +-3 % of the size from the center, height
    1.2-2.5 m (instead of ``height``), static pitch -2..+4 deg / roll +-1.5 deg, smooth wobble. ``distortion``:
    :func:`draw_distortion` on top (its own stream, so the other camera draws do not depend on it)."""
    W, H = size
    if randomise:
        rng = np.random.default_rng([int(seed), CAMERA_TAG])
        fov = math.radians(rng.uniform(*FOV_RANGE))
        f = 0.5 * W / math.tan(0.5 * fov)
        cx, cy = W / 2.0 + rng.uniform(-0.03, 0.03) * W, H / 2.0 + rng.uniform(-0.03, 0.03) * H
        height = float(rng.uniform(*HEIGHT_RANGE))
        pitch, roll = math.radians(rng.uniform(-2.0, 4.0)), math.radians(rng.uniform(-1.5, 1.5))
        wobble = []
        for amp_deg, (f_lo, f_hi) in ((rng.uniform(0.1, 0.4), (0.4, 2.5)), (rng.uniform(0.05, 0.3), (0.2, 1.5))):
            comps = [(rng.uniform(f_lo, f_hi), rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 1.0)) for _ in range(3)]
            wobble.append((math.radians(amp_deg) / sum(c[2] for c in comps), comps))
        K_lens = _k_matrix(f, f, cx, cy)
    else:
        f = V1_FOCAL * W
        K_lens, pitch, roll, wobble = _k_matrix(f, f, W / 2.0, H / 2.0), 0.0, 0.0, []
    if not distortion:
        return Camera(K_lens, K_lens, None, float(height), pitch, roll, tuple(wobble))
    dist = draw_distortion(np.random.default_rng([int(seed), CAMERA_TAG, 1]), K_lens, size)
    return Camera(undistorted_K(K_lens, dist, size), K_lens, dist, float(height), pitch, roll, tuple(wobble))


def _radial_ok(k1: float, k2: float, k3: float, r_max: float) -> bool:
    """Whether the radial map ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` rises steadily (slope > 0.2) until it passes
    1.1 ``r_max`` (normalised distorted radius of the image corners): one undistorted ray per distorted pixel."""
    r = np.linspace(0.0, 4.0 * r_max, 2000)
    r2 = r * r
    g = r * (1 + k1 * r2 + k2 * r2 * r2 + k3 * r2**3)
    dg = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2 + 7 * k3 * r2**3
    bad = np.flatnonzero(dg <= 0.2)
    reach = g[bad[0] - 1] if bad.size else g[-1]
    return bool(reach > 1.1 * r_max)


def draw_distortion(rng: np.random.Generator, K_lens: np.ndarray, size: tuple[int, int]) -> tuple[float, ...]:
    """OpenCV ``(k1, k2, p1, p2, k3)`` of a realistic lens for ``K_lens`` and ``size = (W, H)``.

    Mostly barrel: the radial displacement at the image corners is -3 % .. +12 % (+ up to 25 % more for wide
    lenses: KITTI's camera has about 30 %), ``k2`` / ``k3`` of the usual signs and relative sizes, tangential
    terms up to 1.5e-3 (KITTI: ~1e-3). Shrunk by 0.7 until the radial map is one-to-one over the image."""
    W, H = size
    fx, fy, cx, cy = K_lens[0, 0], K_lens[1, 1], K_lens[0, 2], K_lens[1, 2]
    r_max = math.hypot(max(cx, W - 1 - cx) / fx, max(cy, H - 1 - cy) / fy)
    wide = min(max((2 * math.degrees(math.atan(0.5 * W / fx)) - 40.0) / 70.0, 0.0), 1.0)
    a = rng.uniform(-0.03, 0.12 + 0.13 * wide)  # relative radial displacement at the corner (+ = barrel)
    b, c = rng.uniform(0.2, 0.6), rng.uniform(-0.1, 0.1)
    p1, p2 = rng.uniform(-1.5e-3, 1.5e-3, 2)
    r2 = r_max * r_max
    for _ in range(20):
        k1, k2, k3 = -a / r2, a * b / r2**2, -a * b * c / r2**3
        if _radial_ok(k1, k2, k3, r_max):
            break
        a *= 0.7
    return (float(k1), float(k2), float(p1), float(p2), float(k3))


def undistorted_K(K_lens: np.ndarray, dist: tuple[float, ...], size: tuple[int, int]) -> np.ndarray:
    """``(3, 3)`` K of the undistorted image that the tool makes from ``K.txt``: the same call as
    :func:`dlnet_cli.inference.preprocess.undistort_maps` (``alpha = 0``: only valid pixels, same size)."""
    new_K, _roi = cv2.getOptimalNewCameraMatrix(K_lens, np.asarray(dist, np.float64), size, 0, size)
    return np.asarray(new_K, np.float64)


def distortion_maps(cam: Camera, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps ``(H, W)`` float32 (x, y): for each pixel of the distorted (recorded) image, where it
    comes from in the undistorted render of ``cam.K`` (iterative undistortion to convergence, 1e-6 px)."""
    W, H = size
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-6)
    und = cv2.undistortPoints(pts, cam.K_lens, np.asarray(cam.dist, np.float64), None, cam.K, criteria=crit)
    und = und.reshape(H, W, 2).astype(np.float32)
    return np.ascontiguousarray(und[..., 0]), np.ascontiguousarray(und[..., 1])


def distort(clean: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The recorded image ``(H, W, C)`` of the undistorted render ``clean`` (bilinear; distorted pixels whose ray
    leaves the render, near the corners, mirror the border: the tool's undistortion crops them away)."""
    return cv2.remap(clean, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)

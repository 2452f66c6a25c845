"""World-anchored procedural textures, pre-filtered by the pixel footprint so that they do not alias.

* :class:`Noise`: tileable 3-channel 1/f noise with a mip pyramid (trilinear mip-mapping by the footprint);
* :func:`pulses` / :func:`pulses_v` / :func:`band`: box-filtered stripes (lane markings, joints, windows);
* :func:`footprint`, :func:`footprint_size`, :func:`along`: the pixel footprint on the surface hit (meters).

Vectors are tuples ``(x, y, z)`` of arrays or scalars (structure-of-arrays), one element per pixel.
"""

from __future__ import annotations

import cv2
import numpy as np

Vec = tuple  # (x, y, z): arrays of shape (N,) and / or scalars


class Noise:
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
        self._set_level(np.stack(chans, -1).astype(np.float32))

    def _set_level(self, level: np.ndarray) -> None:
        """Level 0 ``(S, S, C)`` float32 (``S`` a power of two), its mip pyramid and the atlas that samples it."""
        size = level.shape[0]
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
        atlas = np.zeros((size + 2, int(self._xoff[-1] + self._sizes[-1] + 2), level.shape[2]), np.float32)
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


def pulses(x: np.ndarray, period: float, width: float, fw: np.ndarray) -> np.ndarray:
    """Coverage in [0, 1] of pulses ``[k*period, k*period + width]`` box-filtered over ``[x - fw/2, x + fw/2]``."""
    fw = np.maximum(fw, 1e-4)

    def integral(t: np.ndarray) -> np.ndarray:
        return np.floor(t / period) * width + np.minimum(np.mod(t, period), width)

    return np.clip((integral(x + 0.5 * fw) - integral(x - 0.5 * fw)) / fw, 0.0, 1.0)


def pulses_v(x: np.ndarray, period: np.ndarray, width: np.ndarray, fw: np.ndarray) -> np.ndarray:
    """:func:`pulses` with per-element period and width."""
    fw = np.maximum(fw, 1e-4)

    def integral(t: np.ndarray) -> np.ndarray:
        return np.floor(t / period) * width + np.minimum(np.mod(t, period), width)

    return np.clip((integral(x + 0.5 * fw) - integral(x - 0.5 * fw)) / fw, 0.0, 1.0)


def band(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray, fw: np.ndarray) -> np.ndarray:
    """Coverage of the interval ``[lo, hi]`` box-filtered over ``[x - fw/2, x + fw/2]``."""
    fw = np.maximum(fw, 1e-4)
    return np.clip((np.minimum(x + 0.5 * fw, hi) - np.maximum(x - 0.5 * fw, lo)) / fw, 0.0, 1.0)


def footprint(t: np.ndarray, d: Vec, n: Vec, du: Vec, dv: Vec) -> tuple[Vec, Vec]:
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


def footprint_size(a: Vec, b: Vec) -> np.ndarray:
    """Isotropic footprint size (m): the longer side of the pixel footprint, at most 50 m."""
    la = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
    lb = b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
    return np.minimum(np.sqrt(np.maximum(la, lb)), 50.0)


def along(a: Vec, b: Vec, e: Vec) -> np.ndarray:
    """Extent along the unit vector ``e`` of the pixel footprint spanned by ``a`` and ``b`` (tuples of arrays)."""
    return np.abs(a[0] * e[0] + a[1] * e[1] + a[2] * e[2]) + np.abs(b[0] * e[0] + b[1] * e[1] + b[2] * e[2])


def take(v: Vec, sel: np.ndarray) -> Vec:
    """Select elements of a vector given as a tuple of arrays / scalars."""
    return tuple(c[sel] if np.ndim(c) else c for c in v)

"""Surface detail from real photographs (``WorldSpec.textures``): a folder of images or a video, cut into a few
hundred random crops and turned into world-anchored albedo detail.

:func:`load_photos` returns a :class:`PhotoTexture`, a drop-in for the procedural
:class:`~dlnet_cli.synth.textures.Noise` of the drive's look (``Look.tex``): three tileable channels of high-passed,
normalised luminance (mean 0.5, standard deviation 0.18, like the noise, so every material keeps its contrast) with
the same mip pyramid, so surfaces sample it by their world surface coordinates (meters) filtered by the pixel
footprint; :func:`tint` samples its colour (mean 1) for materials that want it. Textures never touch the geometry:
the depth is the same with or without them.

Crops come from the photos' random generator ``np.random.default_rng([seed, WORLD_TAG, PHOTO_TAG])``: the same
seed and source give the same texture, and the scenery draws are unchanged by switching photos on.
"""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.frames import VideoSource
from dlnet_cli.io.images import IMAGE_EXTENSIONS, is_image, list_images, read_rgb
from dlnet_cli.synth.textures import Noise

PHOTO_TAG = 0x9470  # the photos' generator: np.random.default_rng([seed, WORLD_TAG, PHOTO_TAG])
WORLD_TAG = 0x5CE7E  # (scenery.WORLD_TAG)
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg")
MAX_SOURCES = 32  # images (or video frames) read from a source
MAX_SIDE = 480  # pixels: sources are shrunk to this longer side first
_LUMA = np.array([0.299, 0.587, 0.114], np.float32)


class MipTexture(Noise):
    """A tileable ``(S, S, C)`` float32 image (``S`` a power of two) with :class:`Noise`'s mip atlas and
    footprint-filtered :meth:`~dlnet_cli.synth.textures.Noise.sample` (which returns the first 3 channels)."""

    def __init__(self, level: np.ndarray) -> None:  # noqa: D107 - the class docstring says it
        self._set_level(np.ascontiguousarray(level, np.float32))


class PhotoTexture(MipTexture):
    """Albedo detail from photographs: 3 independent channels of normalised luminance detail (``sample``, values
    in [0, 1], mean 0.5) and a colour ``tint_tex`` (RGB, mean 1, within [0.7, 1.3])."""

    def __init__(self, detail: np.ndarray, tint_rgb: np.ndarray) -> None:  # noqa: D107
        super().__init__(detail)
        self.tint_tex = MipTexture(tint_rgb)


def tint(tex: Noise, u: np.ndarray, v: np.ndarray, footprint: np.ndarray, texel: float) -> np.ndarray | float:
    """The photographs' colour ``(N, 3)`` float32 (mean 1) at surface coordinates ``(u, v)`` (m, texel ``texel``
    m), filtered over ``footprint`` m; ``1.0`` when ``tex`` is the procedural noise (no photos)."""
    if not isinstance(tex, PhotoTexture):
        return 1.0
    return tex.tint_tex.sample(u, v, footprint, texel)


def load_photos(source: str | Path, seed: int, crops: int = 300, size: int = 512) -> PhotoTexture:
    """A :class:`PhotoTexture` of ``size`` x ``size`` texels from ``crops`` random crops of ``source`` (a folder
    of images, a folder of videos, one image or one video; ``DlnetError`` when it holds none)."""
    frames = _read_source(Path(source))
    rng = np.random.default_rng([int(seed), WORLD_TAG, PHOTO_TAG])
    tiles = [_mosaic(rng, frames, crops // 3, size) for _ in range(3)]
    detail = np.stack([_detail(t @ _LUMA) for t in tiles], -1)
    return PhotoTexture(detail, _tint(tiles[0]))


def _read_source(path: Path) -> tuple[np.ndarray, ...]:
    """The source's images / frames (RGB uint8, longer side <= MAX_SIDE), cached by path, size and time."""
    if not path.exists():
        raise DlnetError(f"--textures {path} does not exist")
    st = path.stat()
    return _read_cached(str(path.resolve()), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=2)
def _read_cached(path_str: str, _mtime: int, _size: int) -> tuple[np.ndarray, ...]:
    path = Path(path_str)
    if path.is_dir():
        images = list_images(path, "textures")
        if images:
            pick = np.linspace(0, len(images) - 1, min(len(images), MAX_SOURCES)).round().astype(int)
            return tuple(_shrink(read_rgb(images[i])) for i in sorted(set(pick.tolist())))
        videos = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
        if not videos:
            raise DlnetError(
                f"--textures folder {path} holds no image ({' '.join(IMAGE_EXTENSIONS)}) "
                f"or video ({' '.join(VIDEO_EXTENSIONS)})"
            )
        per = max(1, MAX_SOURCES // len(videos[:8]))
        return tuple(f for v in videos[:8] for f in _video_frames(v, per))
    if is_image(path):
        return (_shrink(read_rgb(path)),)
    return _video_frames(path, MAX_SOURCES)


def _video_frames(path: Path, n: int) -> tuple[np.ndarray, ...]:
    """Up to ``n`` frames spread over the first 3000 frames of a video (``DlnetError`` if it is not one)."""
    try:
        total = VideoSource(path).total_frames
        every = max(1, min(total, 3000) // n)
        frames = tuple(_shrink(f.rgb) for f in VideoSource(path, every=every, max_frames=n))
    except DlnetError as exc:
        raise DlnetError(f"--textures {path} is not an image folder, an image or a video: {exc}") from None
    if not frames:
        raise DlnetError(f"--textures {path}: no frame could be decoded")
    return frames


def _shrink(rgb: np.ndarray) -> np.ndarray:
    """``rgb`` with its longer side at most MAX_SIDE pixels (area filtered)."""
    h, w = rgb.shape[:2]
    f = MAX_SIDE / max(h, w)
    if f >= 1.0:
        return rgb
    return cv2.resize(rgb, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)


def _mosaic(rng: np.random.Generator, frames: tuple[np.ndarray, ...], n: int, size: int) -> np.ndarray:
    """``(size, size, 3)`` float32 RGB in [0, 1]: ``n`` random square crops (32-160 px, resized to 48-128 texels,
    randomly flipped) laid over each other on a torus with feathered edges (tileable)."""
    acc = np.empty((size, size, 3), np.float32)
    acc[:] = np.mean([f[::8, ::8].reshape(-1, 3).mean(0) for f in frames], 0) / 255.0  # the mean colour
    for _ in range(n):
        img = frames[int(rng.integers(len(frames)))]
        h, w = img.shape[:2]
        c = int(min(rng.uniform(32.0, 160.0), h, w))
        y, x = int(rng.integers(h - c + 1)), int(rng.integers(w - c + 1))
        t = int(rng.integers(48, 129))
        crop = cv2.resize(img[y : y + c, x : x + c], (t, t), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        ramp = np.clip(np.minimum(np.arange(t), np.arange(t)[::-1]) / (0.2 * t), 0.0, 1.0)
        alpha = (np.outer(ramp, ramp) ** 2)[..., None].astype(np.float32)
        ys, xs = (int(rng.integers(size)) + np.arange(t)) % size, (int(rng.integers(size)) + np.arange(t)) % size
        region = np.ix_(ys, xs)
        acc[region] = acc[region] * (1.0 - alpha) + crop * alpha
    return acc


def _fft_filter(img: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """A tileable ``(S, S)`` image filtered by the frequency gain ``gain`` ``(S, S)`` (periodic boundaries)."""
    return np.real(np.fft.ifft2(np.fft.fft2(img) * gain))


def _radial(size: int) -> np.ndarray:
    """``(S, S)`` radial frequency (cycles per texel) of the FFT grid."""
    f = np.fft.fftfreq(size)
    return np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)


def _detail(lum: np.ndarray) -> np.ndarray:
    """Luminance ``(S, S)`` -> detail in [0, 1] (mean 0.5, std 0.18): high-passed (no shading gradients larger
    than a quarter tile), band-limited below 0.45 cycles per texel (no texel-scale aliasing), normalised."""
    fr = _radial(lum.shape[0])
    f0 = 4.0 / lum.shape[0]
    gain = (1.0 - np.exp(-0.5 * (fr / f0) ** 2)) * (fr <= 0.45)
    z = _fft_filter(lum.astype(np.float64), gain)
    z = (z - z.mean()) / (z.std() + 1e-9)
    return np.clip(0.5 + 0.18 * z, 0.0, 1.0).astype(np.float32)


def _tint(rgb: np.ndarray) -> np.ndarray:
    """RGB ``(S, S, 3)`` -> colour tint ``(S, S, 3)`` float32 around 1 (chromaticity, smoothed over ~3 texels,
    half strength, within [0.7, 1.3])."""
    chroma = rgb / (rgb @ _LUMA + 0.03)[..., None]
    gain = np.exp(-0.5 * (_radial(rgb.shape[0]) * 2 * np.pi * 3.0) ** 2)
    smooth = np.stack([_fft_filter(chroma[..., c].astype(np.float64), gain) for c in range(3)], -1)
    smooth /= smooth.reshape(-1, 3).mean(0)
    return np.clip(1.0 + 0.5 * (smooth - 1.0), 0.7, 1.3).astype(np.float32)

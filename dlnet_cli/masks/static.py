"""The static region of a dashcam video (:func:`static_mask`): pixels that do not move with the scene while the
camera moves - the car's hood, the dashboard, a mount, burnt-in text and logos, letterbox bars - found from the
video itself.

From ``frames`` spread through the video (:func:`sample_frames`, :data:`SAMPLES` of them), in grey:

1. **letterbox** (:func:`letterbox`): rows / columns at the image border that stay black (<= :data:`BLACK` grey
   levels) in every frame;
2. **still**: a temporal robust spread (1.4826 x the median absolute deviation over the frames) under
   :data:`STILL_SPREAD` grey levels - the scene moving through a pixel changes it, noise and JPEG do not much;
3. **static edges**: the Sobel gradient is strong and keeps its direction over the frames (``|mean g| / mean |g|``
   over :data:`COHERENCE`, ``|mean g|`` over :data:`EDGE` grey levels per pixel): the hood's edge, a text box's
   border;
4. candidates = still or static edge, less the sky (:func:`dlnet_cli.masks.sky.sky_mask`, in most frames: the sky
   barely moves but is not static); OpenCV morphology: an opening removes specks, a closing fills the strokes of
   changing text, the static edges split the still pixels into regions; each region is kept when it is at least
   :data:`MIN_AREA` of the image and set off from the moving scene: the pixels around it (inside the picture) are
   at least :data:`MIN_EDGE_SHARE` static edges, or move :data:`MIN_SPREAD_RATIO` x more than the region does (a
   hood against the road rushing by) - a distant field by the horizon is still too, but neither - and nothing passed
   through it (at most :data:`MAX_PASSED` of its pixels ever deviate by :data:`PASS_DEV`: the uniform asphalt of a
   straight highway between lane lines that stand still is still most of the time, but cars, dashes and shadows
   cross it); holes are filled
   and the region's own side of its edge added back; burnt-in text and logos are where static edges are dense
   (:data:`TEXT_DENSITY`);
5. thin structures go (an opening of :data:`THIN` pixels: lane lines and the horizon of a straight road stand
   still in the image), and so do regions away from the picture's top and bottom border (:data:`BORDER`: hoods,
   dashboards, mounts and burnt-in text sit there; the horizon of a straight road at the sides does not);
6. the ego-motion check: when the camera hardly moves (over :data:`MAX_SHARE` of the picture is still), nothing is
   static (a parked car's video), and :attr:`StaticMask.note` says why.

A semi-transparent reflection on the windshield is not static (the scene moves through it) and stays out.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.masks.sky import sky_mask

SAMPLES = 32  # frames spread through the video
BLACK = 16  # grey levels: a letterbox bar's pixels stay at or below this in every frame
STILL_SPREAD = 4.5  # grey levels (0-255): temporal robust spread of a still pixel
EDGE = 24.0  # Sobel (3x3) magnitude of the mean gradient of a static edge
COHERENCE = 0.8  # |mean g| / mean |g| of a static edge
MIN_AREA = 0.002  # share of the image: smaller regions are specks
MIN_EDGE_SHARE = 0.8  # share of a region's surrounding pixels that are static edges
MIN_SPREAD_RATIO = 4.0  # or: the pixels around a region move this many times more than the region
PASS_DEV = 30.0  # grey levels: a pixel something passed through at least once (its largest deviation over the frames)
MAX_PASSED = 0.05  # share of a region's pixels that something passed through: more, and it is scene (a uniform road)
THIN = 5  # pixels: static structures thinner than this (lane lines, a horizon on a straight road) are removed
BORDER = 0.06  # a static region comes within this share of the picture's height of its top or bottom
TEXT_DENSITY = 0.35  # share of static-edge pixels in a 7x7 window of burnt-in text
MAX_SHARE = 0.6  # over this share of the picture still: the camera hardly moves, no mask
MAX_WIDTH = 640  # the statistics run at most this wide (the mask is resized back)


@dataclass
class StaticMask:
    """``mask`` (H, W) bool (True = static: the pixel does not follow the camera's motion), ``letterbox``
    ``(top, bottom, left, right)`` bar sizes in pixels, the ``frames`` it was found from and a ``note`` (why it is
    empty, when it is)."""

    mask: np.ndarray
    letterbox: tuple[int, int, int, int]
    frames: int
    note: str | None = None

    @property
    def share(self) -> float:
        """Share of the image that is static."""
        return float(self.mask.mean()) if self.mask.size else 0.0

    def to_dict(self) -> dict:
        return {"share": round(self.share, 5), "letterbox": list(self.letterbox), "frames": self.frames,
                "note": self.note}


def sample_frames(frames: Iterable[np.ndarray], total: int, n: int = SAMPLES) -> list[np.ndarray]:
    """``n`` of the ``total`` frames of ``frames`` (RGB ``(H, W, 3)`` uint8, in order), evenly spread from the first
    to the last (all of them when there are fewer)."""
    want = set(np.unique(np.round(np.linspace(0, max(total - 1, 0), min(n, max(total, 1)))).astype(int)).tolist())
    return [f for i, f in enumerate(frames) if i in want]


def letterbox(frames: Sequence[np.ndarray], black: int = BLACK) -> tuple[int, int, int, int]:
    """Sizes ``(top, bottom, left, right)`` in pixels of the bars at the border of ``frames`` (RGB ``(H, W, 3)``
    uint8) whose pixels stay <= ``black`` in every frame (0 where there is none)."""
    peak = np.max(np.stack([f.max(axis=2) for f in frames]), axis=0)  # (H, W) brightest value over the frames
    rows, cols = peak.max(axis=1) <= black, peak.max(axis=0) <= black

    def run(flags: np.ndarray) -> int:
        n = int(np.argmin(flags)) if not flags.all() else len(flags)
        return n if n < len(flags) // 2 else 0

    return run(rows), run(rows[::-1]), run(cols), run(cols[::-1])


def _statistics(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``gray`` (N, h, w) float32 -> the temporal robust spread (h, w), the static-edge mask (h, w) bool and the
    passed mask (h, w) bool: the largest deviation from the median over :data:`PASS_DEV` (a car, a lane dash or a
    shadow went through the pixel at least once: the robust spread does not see what passes rarely)."""
    med = np.median(gray, axis=0)
    dev = np.abs(gray - med[None])
    spread = 1.4826 * np.median(dev, axis=0)
    passed = dev.max(axis=0) > PASS_DEV
    gx = np.stack([cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) for g in gray])
    gy = np.stack([cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) for g in gray])
    mean_mag = np.sqrt(gx * gx + gy * gy).mean(axis=0)
    coherent = np.hypot(gx.mean(axis=0), gy.mean(axis=0))
    edge = (coherent > EDGE) & (coherent > COHERENCE * np.maximum(mean_mag, 1e-6))
    return spread, edge, passed


def _gray(frames: Sequence[np.ndarray], width: int) -> np.ndarray:
    """(N, h, w) float32 grey frames at ``width`` (as recorded: a per-frame brightness normalisation, driven by
    the moving scene, would move the static pixels)."""
    H, W = frames[0].shape[:2]
    size = (width, max(1, int(round(H * width / W))))
    return np.stack([cv2.resize(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), size, interpolation=cv2.INTER_AREA)
                     for f in frames]).astype(np.float32)


def _keep_regions(cand: np.ndarray, edge: np.ndarray, spread: np.ndarray, inside: np.ndarray,
                  passed: np.ndarray) -> np.ndarray:
    """The connected regions of ``cand`` (h, w) bool that are large enough and set off from the moving scene:
    the pixels around them (inside the picture ``inside``) are at least :data:`MIN_EDGE_SHARE` static edges, or
    move :data:`MIN_SPREAD_RATIO` x more than the region (``spread``: temporal spread); and that nothing passed
    through (at most :data:`MAX_PASSED` of their pixels in ``passed``: a uniform road between static lane lines is
    still most of the time, but cars, dashes and shadows cross it); holes filled."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=4)
    near_edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    keep = np.zeros(cand.shape, bool)
    k3 = np.ones((3, 3), np.uint8)
    for lab in range(1, n):
        if stats[lab, cv2.CC_STAT_AREA] < MIN_AREA * cand.size:
            continue
        region = labels == lab
        ring = cv2.dilate(region.astype(np.uint8), k3, iterations=3).astype(bool) & ~region & inside & ~near_edge
        edge_ring = cv2.dilate(region.astype(np.uint8), k3, iterations=2).astype(bool) & ~region & inside
        edge_share = (edge_ring & near_edge).sum() / max(int(edge_ring.sum()), 1)
        ratio = float(np.median(spread[ring])) / max(float(np.median(spread[region])), 0.5) if ring.any() else 0.0
        if passed[region].mean() > MAX_PASSED:
            continue
        if edge_ring.any() and (edge_share >= MIN_EDGE_SHARE or ratio >= MIN_SPREAD_RATIO):
            keep |= region
    filled = keep.astype(np.uint8)
    contours, _ = cv2.findContours(filled, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    return filled.astype(bool)


def static_mask(frames: Sequence[np.ndarray]) -> StaticMask:
    """The static region of the frames (RGB ``(H, W, 3)`` uint8 of one video, spread through it; see the module
    docstring). Fewer than 3 frames: nothing is static."""
    if len(frames) < 3:
        H, W = frames[0].shape[:2] if len(frames) else (0, 0)
        return StaticMask(np.zeros((H, W), bool), (0, 0, 0, 0), len(frames), "fewer than 3 frames")
    H, W = frames[0].shape[:2]
    bars = letterbox(frames)
    width = min(W, MAX_WIDTH)
    gray = _gray(frames, width)
    h, w = gray.shape[1:]
    t, b, lft, r = (int(round(v * width / W)) for v in bars)
    inside = np.zeros((h, w), bool)
    inside[t : h - b, lft : w - r] = True
    spread, edge, passed = _statistics(gray)
    edge &= inside
    still = (spread < STILL_SPREAD) & inside & ~_sky(frames, bars, (w, h), (t, b, lft, r))
    if still.sum() > MAX_SHARE * max(int(inside.sum()), 1):
        return StaticMask(_bars(H, W, bars), bars, len(frames), "the camera hardly moves: only letterbox bars")
    k3 = np.ones((3, 3), np.uint8)
    cand = cv2.morphologyEx(still.astype(np.uint8), cv2.MORPH_CLOSE, k3).astype(bool) & ~edge  # split at edges
    cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_OPEN, k3).astype(bool)
    region = _keep_regions(cand, edge, spread, inside, passed) | _text(edge)
    grown = cv2.dilate(region.astype(np.uint8), k3, iterations=2).astype(bool)
    region |= grown & edge & (spread < STILL_SPREAD)  # the region's own side of its static edge
    k = np.ones((THIN, THIN), np.uint8)
    region = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_CLOSE, k)
    region = _near_border(cv2.morphologyEx(region, cv2.MORPH_OPEN, k).astype(bool), inside)
    full = cv2.resize(region.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST).astype(bool)
    return StaticMask(full | _bars(H, W, bars), bars, len(frames))


def _near_border(region: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """The connected regions of ``region`` that come within :data:`BORDER` of the picture's top or bottom border
    (``inside``'s): hoods, dashboards, mounts, timestamps and logos do; the still far field around the focus of
    expansion and the horizon at the sides of a short straight drive do not."""
    h, w = region.shape
    m = max(1, int(round(BORDER * h)))
    core = cv2.erode(inside.astype(np.uint8), np.ones((2 * m + 1, 1), np.uint8),
                     borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    n, labels = cv2.connectedComponents(region.astype(np.uint8), connectivity=8)
    near = np.unique(labels[region & ~core])
    return np.isin(labels, near[near > 0])


def _text(edge: np.ndarray) -> np.ndarray:
    """(h, w) bool: burnt-in text and logos, where static edges are dense (over :data:`TEXT_DENSITY` of a 7x7
    window; a horizon or a hood's edge is a line, under it), closed into blocks of at least :data:`MIN_AREA`."""
    dense = (cv2.blur(edge.astype(np.float32), (7, 7)) > TEXT_DENSITY).astype(np.uint8)
    dense = cv2.morphologyEx(dense, cv2.MORPH_CLOSE, np.ones((5, 9), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dense, connectivity=8)
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= MIN_AREA * edge.size)
    return np.isin(labels, big[big > 0])


def _sky(frames: Sequence[np.ndarray], bars: tuple[int, int, int, int], size: tuple[int, int],
         small: tuple[int, int, int, int]) -> np.ndarray:
    """(h, w) bool: the sky (:func:`dlnet_cli.masks.sky.sky_mask` inside the letterbox) in most frames, at
    ``size``."""
    H, W = frames[0].shape[:2]
    w, h = size
    t, b, lft, r = small
    votes = np.mean([cv2.resize(sky_mask(f[bars[0] : H - bars[1], bars[2] : W - bars[3]]).astype(np.uint8),
                                (w - lft - r, h - t - b), interpolation=cv2.INTER_NEAREST) for f in frames], axis=0)
    out = np.zeros((h, w), bool)
    out[t : h - b, lft : w - r] = votes > 0.5
    return out


def _bars(H: int, W: int, bars: tuple[int, int, int, int]) -> np.ndarray:
    """(H, W) bool of the letterbox bars."""
    m = np.zeros((H, W), bool)
    t, b, lft, r = bars
    m[:t], m[H - b :], m[:, :lft], m[:, W - r :] = True, True, True, True
    return m


def load_mask(path: str | Path, size: tuple[int, int]) -> np.ndarray:
    """A user's mask (``--mask FILE.png``: white = use, black = leave out; any image OpenCV reads, grey > 127 is
    white) for a ``size = (W, H)`` video -> (H, W) bool, True = static (left out). One-line ``DlnetError`` when it
    cannot be read, has another size or is all black."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise DlnetError(f"--mask {path}: not an image OpenCV can read")
    W, H = size
    if img.shape != (H, W):
        raise DlnetError(f"--mask {path} is {img.shape[1]}x{img.shape[0]}, the video is {W}x{H}")
    use = img > 127
    if not use.any():
        raise DlnetError(f"--mask {path} is all black: no pixel would be used (white = use)")
    return ~use


def mask_png(static: np.ndarray) -> np.ndarray:
    """(H, W) bool static mask -> (H, W) uint8 image in the ``--mask`` convention (255 = use, 0 = static)."""
    return np.where(static, np.uint8(0), np.uint8(255))

"""Which snippets of the video the adaptation trains on, which it holds out for the guard, which it skips.

A snippet (t-k, t, t+k) teaches depth only if the camera moved: with ``--gps`` a snippet needs ``min_speed`` m/s at
t; without, the photometric test :func:`photometric_motion` (the identity error between neighbours relative to the
image's gradient, about the image motion in pixels at half the network resolution) must exceed ``min_motion`` for
both neighbours; otherwise it is skipped, and run.json says which and why. The stride k (in base strides, up to
``max_stride``) is the smallest whose motion reaches ``target_motion`` (a wider baseline for slow snippets), else
the one of the largest motion.

The guard's held-out snippets are evenly spaced among the moving ones; no training snippet has a held-out target
or one of its direct neighbours as its target (so the depth network never sees a held-out target frame).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np

from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.adapt.video import VideoFrames
from dlnet_cli.io.gps import GpsTrack, speeds_at
from dlnet_cli.train.dataset import Snippet


def _gray_half(rgb: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 -> (h/2, w/2) float32 gray in [0, 1]."""
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    h, w = g.shape
    return cv2.resize(g, (max(1, w // 2), max(1, h // 2)), interpolation=cv2.INTER_AREA)


def photometric_motion(a: np.ndarray, b: np.ndarray) -> float:
    """``mean|a - b| / mean|grad a|`` of two gray images (H, W) float: for a small shift of a textured image
    about the shift in pixels; ~0.05 for a static camera's sensor noise."""
    gx = np.abs(np.diff(a, axis=1)).mean()
    gy = np.abs(np.diff(a, axis=0)).mean()
    return float(np.abs(a - b).mean() / max(0.5 * (gx + gy), 1e-6))


def gps_distance(track: GpsTrack, t0: float, t1: float) -> float:
    """Meters driven between times t0 and t1 (s): the interpolated GPS speed integrated (trapezoid, 8 parts)."""
    ts = np.linspace(t0, t1, 9)
    v = speeds_at(track, ts)
    return float(abs(np.sum((v[1:] + v[:-1]) * 0.5 * np.diff(ts))))


def snippet_gps_steps(track: GpsTrack, times: dict[int, float], sn: Snippet) -> tuple[float, float]:
    """GPS meters of a snippet's two steps (target -> prev, target -> next); ``times``: position -> seconds."""
    t = times
    return gps_distance(track, t[sn.prev], t[sn.target]), gps_distance(track, t[sn.target], t[sn.next])


@dataclass
class SnippetPlan:
    """``train`` / ``holdout`` snippets (positions), ``skipped`` (``{"frame", "reason", "value"}``), ``excluded``
    (moving snippets left out beside held-out ones), ``steps_m`` target position -> GPS meters to (prev, next)
    (empty without GPS), ``test`` ("gps" or "photometric"), ``strides`` (stride k -> snippets)."""

    train: list[Snippet]
    holdout: list[Snippet]
    skipped: list[dict] = field(default_factory=list)
    excluded: int = 0
    steps_m: dict[int, tuple[float, float]] = field(default_factory=dict)
    test: str = "photometric"
    strides: dict[int, int] = field(default_factory=dict)

    def summary(self) -> dict:
        reasons = Counter(s["reason"] for s in self.skipped)
        return {
            "motion_test": self.test,
            "candidates": len(self.train) + len(self.holdout) + len(self.skipped) + self.excluded,
            "train": len(self.train),
            "holdout": len(self.holdout),
            "holdout_frames": [s.target for s in self.holdout],
            "excluded_beside_holdout": self.excluded,
            "skipped": len(self.skipped),
            "skipped_by_reason": dict(reasons),
            "strides": {str(k): v for k, v in sorted(self.strides.items())},
            "skipped_snippets": self.skipped,
        }


def _pick_stride(
    p: int, s: int, frames: dict, motion, opts: AdaptOptions, floor: float
) -> tuple[Snippet | None, float]:
    """The snippet of middle ``p``: the smallest stride k (neighbours k * s away) whose motion ``motion(p, q)`` (the
    smaller of the two neighbours') reaches ``opts.target_motion``, else the stride of the largest motion if that
    exceeds ``floor``; (None, the largest motion) when none does."""
    best_k, best = 0, 0.0
    for k in range(1, opts.max_stride + 1):
        a, b = p - k * s, p + k * s
        if a < 0 or b not in frames:
            break
        m = min(motion(p, a), motion(p, b))
        if m > best:
            best_k, best = k, m
        if m >= opts.target_motion:
            return Snippet(0, a, p, b), m
    if best_k and best > floor:
        return Snippet(0, p - best_k * s, p, p + best_k * s), best
    return None, best


def _moving(
    video: VideoFrames, opts: AdaptOptions, track: GpsTrack | None
) -> tuple[list[Snippet], list[dict], dict[int, tuple[float, float]]]:
    """The moving snippets (with their stride), the skipped ones, GPS step lengths."""
    s, seq = video.base_stride, video.sequence
    gray: dict[int, np.ndarray] = {}

    def g(p: int) -> np.ndarray:
        if p not in gray:
            gray[p] = _gray_half(seq.frame(p))
        return gray[p]

    def motion(p: int, q: int) -> float:
        return photometric_motion(g(p), g(q))

    moving: list[Snippet] = []
    skipped: list[dict] = []
    steps: dict[int, tuple[float, float]] = {}
    t = video.times
    for p in video.targets:
        frame = video.indices[p]
        if track is not None:
            v = float(speeds_at(track, np.array([t[p]]))[0])
            if v < opts.min_speed:
                skipped.append({"frame": frame, "reason": "gps_speed", "value": round(v, 4)})
                continue
        sn, best = _pick_stride(p, s, seq.frames, motion, opts, -1.0 if track is not None else opts.min_motion)
        if sn is None:
            skipped.append({"frame": frame, "reason": "static", "value": round(best, 4)})
            continue
        moving.append(sn)
        if track is not None:
            steps[p] = snippet_gps_steps(track, t, sn)
    return moving, skipped, steps


def plan_snippets(video: VideoFrames, opts: AdaptOptions, track: GpsTrack | None = None) -> SnippetPlan:
    """Split the video's candidate snippets into train / held-out / skipped (see the module doc)."""
    moving, skipped, steps = _moving(video, opts, track)
    n = len(moving)
    n_hold = int(min(opts.holdout_max, max(opts.holdout_min, round(opts.holdout_frac * n))))
    holdout: list[Snippet] = []
    if n >= n_hold + 2 * n_hold + 1:  # room for the held-out ones, their neighbours and at least one to train on
        pick = np.round(np.linspace(0, n - 1, n_hold + 2)[1:-1]).astype(int)  # evenly, not at the very ends
        holdout = [moving[i] for i in sorted(set(pick.tolist()))]
    radius = video.base_stride
    held = [h.target for h in holdout]
    train = [m for m in moving if all(abs(m.target - t) > radius for t in held)]
    excluded = n - len(train) - len(holdout)
    strides = Counter((m.next - m.target) // video.base_stride for m in moving)
    test = "gps" if track is not None else "photometric"
    return SnippetPlan(train, holdout, skipped, excluded, steps, test, dict(strides))

"""Metric scale for relative (self-supervised) depth and poses: GPS speed or a flat road of known camera height.

Monocular networks predict depth and translation up to one unknown factor per frame; multiplying both by a
per-frame scale ``s_t`` makes them metric.

* **GPS** (:func:`gps_raw_scale`): per step ``t -> t+1``, ``s = distance / |t_pred|`` where the distance is the GPS
  speed integrated over the step (Simpson's rule on the interpolated speed at start, middle and end) and ``|t_pred|``
  the norm of the predicted translation. Steps slower than ``min_speed`` (0.5 m/s: stops, creeping) or with a
  vanishing predicted translation give no value (the scale is held, see below).
* **Flat road** (:func:`ground_plane_raw_scale`): back-project the lower image region (rows ``rows`` and columns
  ``cols`` as fractions of the image), fit a plane with RANSAC (Open3D ``segment_plane``; threshold relative to the
  points' median depth), accept it when its normal is within ``max_angle_deg`` (20) of the camera's down axis (+y),
  the camera lies above it and it holds enough inliers; ``s = camera_height / plane distance``.
* **Smoothing** (:class:`ScaleSmoother`): a centred running median over ``window`` frames of the valid raw values.
  A frame whose window holds no valid value keeps the previous frame's scale (stops, a car filling the road); the
  frames before the first window with a value take the median of the first ``window // 2 + 1`` valid values (they
  wait for them, bounded by ``max_wait`` frames): where the road is seen only now and then (traffic hides it), one
  detection would otherwise set the scale of everything before it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import islice

import numpy as np

from dlnet_cli.io.gps import GpsTrack, speeds_at


def gps_step_distance(track: GpsTrack, t0: float, t1: float) -> tuple[float, float]:
    """Distance (m) driven between ``t0`` and ``t1`` seconds and the mean speed (m/s), Simpson's rule."""
    v0, vm, v1 = speeds_at(track, np.array([t0, 0.5 * (t0 + t1), t1]))
    mean = (v0 + 4.0 * vm + v1) / 6.0
    return float(mean * (t1 - t0)), float(mean)


def gps_raw_scale(
    track: GpsTrack, t0: float, t1: float, translation_norm: float, min_speed: float = 0.5, min_norm: float = 1e-6
) -> float | None:
    """Raw scale of the step ``t0 -> t1`` (seconds) with predicted translation norm ``translation_norm`` (relative
    units), or None when the car is (nearly) stopped or the prediction has no translation."""
    dist, speed = gps_step_distance(track, t0, t1)
    if speed < min_speed or not math.isfinite(translation_norm) or translation_norm < min_norm or t1 <= t0:
        return None
    return dist / translation_norm


def fit_ground_plane(
    points: np.ndarray, threshold: float, iterations: int = 100, seed: int = 0
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """RANSAC plane of (N, 3) points with Open3D ``segment_plane``.

    Returns:
        ``(n, d, inliers)``: unit normal (3,), offset (n . p + d = 0), inlier indices; None with < 3 points.
    """
    import open3d as o3d

    if len(points) < 3:
        return None
    o3d.utility.random.seed(seed)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    model, inliers = pcd.segment_plane(distance_threshold=float(threshold), ransac_n=3, num_iterations=iterations)
    n = np.asarray(model[:3], dtype=np.float64)
    norm = float(np.linalg.norm(n))
    if not math.isfinite(norm) or norm == 0.0:
        return None
    return n / norm, float(model[3]) / norm, np.asarray(inliers, dtype=np.int64)


def ground_plane_raw_scale(depth: np.ndarray, K: np.ndarray, camera_height: float, **kw) -> float | None:
    """Raw flat-road scale of one frame from its depth map alone: ``camera_height / distance(camera, road plane)``
    (:func:`ground_plane_q`, same keyword arguments); None when no acceptable road plane is found."""
    q = ground_plane_q(depth, K, **kw)
    return None if q is None else camera_height * float(np.linalg.norm(q))


def ground_plane_q(
    depth: np.ndarray,
    K: np.ndarray,
    rows: tuple[float, float] = (0.6, 1.0),
    cols: tuple[float, float] = (0.2, 0.8),
    max_angle_deg: float = 20.0,
    rel_threshold: float = 0.005,
    min_inlier_ratio: float = 0.2,
    stride: int = 2,
    iterations: int = 200,
    seed: int = 0,
) -> np.ndarray | None:
    """The road plane of one depth map as ``q = n / h`` (3,): unit normal n (towards the road, +y = down) over the
    camera's distance h to the plane, in 1 / depth units (``camera_height * |q|`` is the metric scale).

    Args:
        depth: (h, w) depth in relative units (0 = invalid).
        K: (3, 3) intrinsics of ``depth``'s resolution.
        rows, cols: the road region as fractions of the image height / width.
        max_angle_deg: largest accepted angle between the normal and the camera's down axis.
        rel_threshold: RANSAC inlier distance as a fraction of the region's median depth.
        stride: pixel subsampling of the region.

    Returns:
        ``q``, or None when no acceptable road plane is found (too few points or inliers, a normal far from the
        down axis, the camera not above the plane).
    """
    h, w = depth.shape
    r0, r1 = int(rows[0] * h), max(int(rows[1] * h), int(rows[0] * h) + 1)
    c0, c1 = int(cols[0] * w), max(int(cols[1] * w), int(cols[0] * w) + 1)
    z = depth[r0:r1:stride, c0:c1:stride].astype(np.float64)
    vs, us = np.mgrid[r0:r1:stride, c0:c1:stride]
    valid = np.isfinite(z) & (z > 0)
    if valid.sum() < 30:
        return None
    z, us, vs = z[valid], us[valid].astype(np.float64), vs[valid].astype(np.float64)
    med = float(np.median(z))
    z = z / med  # normalized so the threshold is relative
    pts = np.stack([(us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z], axis=1)
    fit = fit_ground_plane(pts, rel_threshold, iterations, seed)
    if fit is None:
        return None
    n, d, inliers = fit
    if len(inliers) < min_inlier_ratio * len(pts):
        return None
    if math.degrees(math.acos(min(1.0, abs(n[1])))) > max_angle_deg:
        return None
    # the camera (origin) must be above the road: road points have y > 0 (y is down)
    if float(np.mean(pts[inliers, 1])) <= 0.0:
        return None
    dist = abs(d) * med
    if dist <= 0.0 or not math.isfinite(dist):
        return None
    return (n if n[1] > 0 else -n) / dist


@dataclass
class RoadEstimate:
    """One frame's road-plane estimate: ``scale`` (meters per depth unit, ``camera_height * |q|``), ``step_m`` (the
    metric length of the frame's step, ``scale * |t|``; both None when rejected), ``height`` (the camera's distance
    to the plane in depth units, ``1 / |q|``), ``angle_deg`` (normal vs the camera's down axis), ``confidence`` in
    [0, 1] and the ``reason`` of a rejection."""

    scale: float | None
    step_m: float | None
    height: float | None
    angle_deg: float | None
    confidence: float
    reason: str | None = None

    def to_dict(self) -> dict:
        return {"scale": self.scale, "step_m": self.step_m, "height_units": self.height,
                "angle_deg": self.angle_deg, "confidence": round(self.confidence, 4), "rejected": self.reason}


class RoadGate:
    """Accepts or rejects the road plane of each frame (``q = n / h``, 1 / depth units, fitted with the frame's step
    of translation norm ``|t|`` in the same units) before it becomes a scale.

    Rejected: no plane; a normal more than ``max_angle_deg`` from the camera's down axis (a wall, a car, a slope in
    the road box); more than ``max_normal_change_deg`` from the median normal of the last ``history`` accepted
    frames; a metric step length (``camera_height |q| |t|``) more than ``max_jump`` (relative) from their median
    (the speed changes slowly; checked once ``min_history`` frames are accepted and the median is over
    ``min_step`` m); a scale whose relative standard deviation (Gauss-Newton covariance) is over ``max_rel_std``
    (no baseline, no texture); road pixels fitting the plane worse than ``max_sigma_ratio`` x the image's residual.
    Plausibility, from the first frame on (hard limits, outside the confidence): an implied speed (step length over
    the step's ``dt`` seconds) over ``max_speed`` (70 m/s = 252 km/h), or a scale more than ``max_scale_jump`` (2x)
    or less than its inverse times the last accepted frame's (a plane fitted on the hood or a reflection, a wrong
    ``--camera-height``). A rejected frame gets no raw value: the smoother holds the last good one; ``history``
    rejections in a row reset the reference (it was learnt on bad frames). ``confidence`` is the product of the
    margins (angle, normal and step consistency, fit), each 1 at a perfect fit and 0 at its limit.
    """

    def __init__(self, camera_height: float, max_angle_deg: float = 15.0, max_normal_change_deg: float = 6.0,
                 max_jump: float = 0.25, max_rel_std: float = 0.1, max_sigma_ratio: float = 2.5, history: int = 9,
                 min_history: int = 3, min_step: float = 0.05, max_speed: float = 70.0, max_scale_jump: float = 2.0):
        self.camera_height = camera_height
        self.max_angle, self.max_normal_change, self.max_jump = max_angle_deg, max_normal_change_deg, max_jump
        self.max_rel_std, self.max_sigma_ratio = max_rel_std, max_sigma_ratio
        self.history, self.min_history, self.min_step = history, min_history, min_step
        self.max_speed, self.max_scale_jump = max_speed, max_scale_jump
        self.last_scale: float | None = None  # the last accepted frame's scale (the 2x jump check)
        self.accepted: list[tuple[float, np.ndarray]] = []  # (step length m, unit normal) of the last accepted
        self.rejected_run = 0  # consecutive rejections; ``history`` of them reset the reference

    def push(self, q: np.ndarray | None, t_norm: float = 1.0, sigma_ratio: float = 1.0,
             rel_std: float = 0.0, dt: float | None = None) -> RoadEstimate:
        """Judge one frame's plane ``q`` (3,) (None: no fit) with its step's ``t_norm``, the road / image residual
        ``sigma_ratio``, the relative standard deviation ``rel_std`` of ``|q|`` and the step's duration ``dt`` (s;
        None: no speed check)."""
        if q is None or not np.all(np.isfinite(q)) or float(np.linalg.norm(q)) <= 0:
            return RoadEstimate(None, None, None, None, 0.0, "no plane")
        qn = float(np.linalg.norm(q))
        n = q / qn
        angle = math.degrees(math.acos(min(1.0, max(-1.0, float(n[1])))))
        scale, step = self.camera_height * qn, self.camera_height * qn * float(t_norm)
        checks = [(angle / self.max_angle, f"normal {angle:.1f} deg from the down axis")]
        if len(self.accepted) >= self.min_history:
            med = float(np.median([a[0] for a in self.accepted]))
            ref = np.median([a[1] for a in self.accepted], axis=0)
            turn = math.degrees(math.acos(min(1.0, float(n @ ref / np.linalg.norm(ref)))))
            checks.append((turn / self.max_normal_change, f"normal {turn:.1f} deg off the recent ones"))
            if med > self.min_step:
                jump = abs(step / med - 1.0)
                checks.append((jump / self.max_jump, f"step {step:.2f} m is {jump:.0%} off the recent median"))
        rel = rel_std if math.isfinite(rel_std) else math.inf
        checks.append((rel / self.max_rel_std, f"scale uncertain ({rel:.0%})"))
        ratio = sigma_ratio if math.isfinite(sigma_ratio) else math.inf
        checks.append(((ratio - 1.0) / (self.max_sigma_ratio - 1.0), f"road residual {ratio:.1f}x the image's"))
        confidence = float(np.prod([min(1.0, max(0.0, 1.0 - c)) for c, _ in checks]))
        reason = self._implausible(scale, step, dt) or next((why for c, why in checks if c > 1.0), None)
        if reason is not None:
            self.rejected_run += 1
            if self.rejected_run >= self.history:  # the reference itself is off: learn it again
                self.accepted, self.rejected_run, self.last_scale = [], 0, None
            return RoadEstimate(None, None, 1.0 / qn, angle, confidence, reason)
        self.rejected_run = 0
        self.last_scale = scale
        self.accepted = (self.accepted + [(step, n)])[-self.history:]
        return RoadEstimate(scale, step, 1.0 / qn, angle, confidence)

    def _implausible(self, scale: float, step: float, dt: float | None) -> str | None:
        """The plausibility reason of a rejection (None: plausible): implied speed, or a jump from the last
        accepted scale."""
        if dt is not None and dt > 0 and step / dt > self.max_speed:
            return f"{IMPLIED_SPEED} {step / dt:.0f} m/s over {self.max_speed:.0f}"
        if self.last_scale is not None and self.last_scale > 0:
            ratio = scale / self.last_scale
            if ratio > self.max_scale_jump or ratio < 1.0 / self.max_scale_jump:
                return f"{SCALE_JUMP} {ratio:.2f}x the last accepted frame's"
        return None


IMPLIED_SPEED = "implied speed"
SCALE_JUMP = "scale jumps"
MIN_PASS_SHARE = 0.3  # under this share of frames through the road gate: one warning with the likely cause


def gate_diagnosis(reasons: list[str | None]) -> str | None:
    """One line when under :data:`MIN_PASS_SHARE` of the frames' road estimates passed the gate (``reasons``: the
    rejection reason of each, None = accepted), with the likely cause from the commonest reasons; else None."""
    if not reasons:
        return None
    passed = sum(r is None for r in reasons) / len(reasons)
    if passed >= MIN_PASS_SHARE:
        return None
    rejected = [r for r in reasons if r is not None]
    share = lambda key: sum(key in r for r in rejected) / len(rejected)  # noqa: E731
    if share(IMPLIED_SPEED) >= 0.3:
        cause = "a wrong --camera-height (the speeds it implies are implausible)"
    elif share("from the down axis") + share("off the recent ones") + share(SCALE_JUMP) >= 0.5:
        cause = "a static region the mask missed (hood, dashboard reflection: the planes fitted are not the road)"
    else:
        cause = "no road visible in front of the car (traffic, a hood, darkness, a textureless road)"
    return (f"only {passed:.0%} of the frames passed the road-plane scale gate: likely {cause}; see scale.road "
            "in run.json")


class ScaleSmoother:
    """Centred running median of per-frame raw scales, streaming.

    ``push(raw)`` (raw scale or None, frame by frame, in order) returns the smoothed scales of the frames that are
    final now; ``finish()`` returns the rest. A frame is final once ``window // 2`` later raw values are known.
    Frames without any valid value in their window hold the previous smoothed scale; frames before the first valid
    value take the median of the first ``window // 2 + 1`` valid values (they wait for them at most ``max_wait``
    frames; fewer if the video ends first). Frames with no scale at all get NaN (the caller decides: relative units
    there).

    >>> s = ScaleSmoother(window=3)
    >>> [v for raw in (None, None, None, 4.0, 2.0) for v in s.push(raw)] + s.finish()
    [3.0, 3.0, 4.0, 3.0, 3.0]
    """

    def __init__(self, window: int = 9, max_wait: int = 100):
        self.half = max(0, int(window) // 2)
        self.max_wait = max_wait
        self.raw: list[float | None] = []
        self.next = 0
        self.prev: float | None = None
        self.first_valid: int | None = None

    def push(self, raw: float | None) -> list[float]:
        valid = raw is not None and math.isfinite(raw) and raw > 0
        self.raw.append(float(raw) if valid else None)
        if valid and self.first_valid is None:
            self.first_valid = len(self.raw) - 1
        return self._drain(final=False)

    def finish(self) -> list[float]:
        return self._drain(final=True)

    @property
    def pending(self) -> int:
        """Frames pushed but not yet returned."""
        return len(self.raw) - self.next

    def _value(self, i: int) -> float:
        lo, hi = max(0, i - self.half), min(len(self.raw), i + self.half + 1)
        vals = [v for v in self.raw[lo:hi] if v is not None]
        if vals:
            return float(np.median(vals))
        if self.prev is not None:
            return self.prev
        lead = self._lead()
        return float(np.median(lead)) if lead else math.nan

    def _lead(self) -> list[float]:
        """The first ``window // 2 + 1`` valid raw values (fewer while they are not all known)."""
        if self.first_valid is None:
            return []
        valid = (self.raw[j] for j in range(self.first_valid, len(self.raw)) if self.raw[j] is not None)
        return list(islice(valid, self.half + 1))

    def _drain(self, final: bool) -> list[float]:
        out = []
        n = len(self.raw)
        while self.next < n:
            i = self.next
            if not final and i + self.half >= n:
                break
            if not final and self.prev is None and len(self._lead()) <= self.half and n - i < self.max_wait:
                break  # wait for the first valid values
            v = self._value(i)
            out.append(v)
            if math.isfinite(v):
                self.prev = v
            self.next += 1
        return out


class LengthScaler:
    """Per-frame scales from the metric lengths of the frames' steps (GPS distance, or the road plane's
    ``camera_height |q| |t|``), streaming.

    The raw lengths ``m_j`` (m; None where there is none) are smoothed by a :class:`ScaleSmoother` (running median
    over ``window`` frames, holds), then divided by the step's translation norm: ``s_j = median(m)_j / |t_j|``.
    Smoothing lengths rather than scales keeps each frame's own depth units (a network's depth scale can drift from
    frame to frame; the refined translation is in the units of its frame's depth) while the speed is smoothed.
    Frames without a valid length or norm hold the previous scale; those before the first valid one take it.
    """

    def __init__(self, window: int = 9, max_wait: int = 100, min_norm: float = 1e-6):
        self.smoother = ScaleSmoother(window, max_wait)
        self.min_norm = min_norm
        self.norms: list[float | None] = []
        self.done = 0
        self.prev: float | None = None
        self.waiting = 0  # frames output before the first scale (they take it)

    def push(self, length: float | None, norm: float | None) -> list[float]:
        """One frame's raw step length (m) and its step's translation norm; returns the scales final now."""
        ok = length is not None and norm is not None and math.isfinite(norm) and norm > self.min_norm
        self.norms.append(float(norm) if ok else None)
        return self._convert(self.smoother.push(length if ok else None), final=False)

    def finish(self) -> list[float]:
        return self._convert(self.smoother.finish(), final=True)

    def _convert(self, lengths: list[float], final: bool) -> list[float]:
        out: list[float] = []
        for m in lengths:
            norm = self.norms[self.done]
            self.done += 1
            if norm is not None and math.isfinite(m):
                s = m / norm
                out += [s] * self.waiting
                self.waiting = 0
                self.prev = s
                out.append(s)
            elif self.prev is not None:
                out.append(self.prev)
            else:
                self.waiting += 1
        if final or self.waiting > self.smoother.max_wait:
            out += [math.nan] * self.waiting
            self.waiting = 0
        return out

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
  A frame whose window holds no valid value keeps the previous frame's scale (stops, a car filling the road); before
  the first valid value, frames wait for it (bounded by ``max_wait`` frames) and take it.
"""

from __future__ import annotations

import math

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


def ground_plane_raw_scale(
    depth: np.ndarray,
    K: np.ndarray,
    camera_height: float,
    rows: tuple[float, float] = (0.6, 1.0),
    cols: tuple[float, float] = (0.2, 0.8),
    max_angle_deg: float = 20.0,
    rel_threshold: float = 0.005,
    min_inlier_ratio: float = 0.2,
    stride: int = 2,
    iterations: int = 200,
    seed: int = 0,
) -> float | None:
    """Raw flat-road scale of one frame: ``camera_height / distance(camera, road plane)``.

    Args:
        depth: (h, w) depth in relative units (0 = invalid).
        K: (3, 3) intrinsics of ``depth``'s resolution.
        camera_height: meters above the road.
        rows, cols: the road region as fractions of the image height / width.
        rel_threshold: RANSAC inlier distance as a fraction of the region's median depth.
        stride: pixel subsampling of the region.

    Returns:
        The scale, or None when no acceptable road plane is found.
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
    x = (us - K[0, 2]) / K[0, 0] * z
    y = (vs - K[1, 2]) / K[1, 1] * z
    pts = np.stack([x, y, z], axis=1)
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
    return camera_height / dist


class ScaleSmoother:
    """Centred running median of per-frame raw scales, streaming.

    ``push(raw)`` (raw scale or None, frame by frame, in order) returns the smoothed scales of the frames that are
    final now; ``finish()`` returns the rest. A frame is final once ``window // 2`` later raw values are known.
    Frames without any valid value in their window hold the previous smoothed scale; frames before the first valid
    value take the first valid one (they wait for it at most ``max_wait`` frames). Frames with no scale at all get
    NaN (the caller decides: relative units there).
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
        if self.first_valid is not None:
            return float(self.raw[self.first_valid])  # type: ignore[arg-type]
        return math.nan

    def _drain(self, final: bool) -> list[float]:
        out = []
        n = len(self.raw)
        while self.next < n:
            i = self.next
            if not final and i + self.half >= n:
                break
            if not final and self.prev is None and self.first_valid is None and n - i < self.max_wait:
                break  # wait for the first valid value
            v = self._value(i)
            out.append(v)
            if math.isfinite(v):
                self.prev = v
            self.next += 1
        return out

"""Sparse depth the video itself proves: KLT feature tracks triangulated on the static parts of a snippet.

For a snippet's target frame t, corners (``cv2.goodFeaturesToTrack``) are tracked frame by frame
(``cv2.calcOpticalFlowPyrLK``, kept only where the backward track returns within ``fb_px``) to the farthest
neighbour on each side that the video holds (``t +- k * stride``, k <= max_stride: a wider baseline where motion is
small). Each side gives a relative pose from the essential matrix (``cv2.findEssentialMat``, USAC-accurate RANSAC +
``cv2.recoverPose`` with K): its inliers are the static parts (a car crossing or driving towards the camera fails
the epipolar test); the inliers are triangulated (``cv2.triangulatePoints``) and a point is kept only if it lies in
front of both cameras, reprojects within ``reproj_px`` in both and its rays meet at ``min_angle_deg`` or more (a car
that drives with the camera barely moves in the image: its points triangulate to infinity at a tiny angle and are
dropped). With both sides, the second side's depths are scaled to the first's (median ratio on the points both
kept) and a point whose two depths disagree by more than ``max_disagree`` is dropped (three-view consistency).

The result (:func:`sparse_depth`) is an (H, W) float32 map at the frames' (the network's) resolution, 0 = no point,
up to one unknown scale per snippet (normalised to median 1). No motion, no texture or too few tracks give an empty
map, never an error.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class TrackParams:
    """Feature tracking and triangulation thresholds (pixels at the frames' resolution, degrees)."""

    max_corners: int = 1000
    quality: float = 0.001
    min_distance: int = 3
    fb_px: float = 0.5
    ransac_px: float = 0.3
    reproj_px: float = 1.0
    min_angle_deg: float = 1.0
    min_points: int = 12
    max_disagree: float = 0.1


def gray(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (H, W) uint8 gray."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def klt_step(a: np.ndarray, b: np.ndarray, pts: np.ndarray, fb_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Track ``pts`` (N, 2) float32 from gray image a to b with a forward-backward check; (pts in b, ok (N,))."""
    if len(pts) == 0:
        return pts, np.zeros(0, bool)
    lk = {"winSize": (15, 15), "maxLevel": 3, "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    p0 = pts.reshape(-1, 1, 2).astype(np.float32)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **lk)
    p0b, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **lk)
    fb = np.linalg.norm((p0b - p0).reshape(-1, 2), axis=1)
    h, w = a.shape
    q = p1.reshape(-1, 2)
    inside = (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < fb_px) & inside
    return q, ok


def track_path(grays: list[np.ndarray], pts: np.ndarray, fb_px: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Track ``pts`` of ``grays[0]`` through every following image; (pts, alive (N,)) in each of ``grays[1:]``."""
    cur, alive, out = pts.astype(np.float32), np.ones(len(pts), bool), []
    for a, b in zip(grays[:-1], grays[1:], strict=True):
        nxt, ok = klt_step(a, b, cur, fb_px)
        cur, alive = np.where(ok[:, None], nxt, cur), alive & ok
        out.append((cur, alive))
    return out


def track_chain(grays: list[np.ndarray], pts: np.ndarray, fb_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Track ``pts`` of ``grays[0]`` through every following image to the last; (pts in the last, alive (N,))."""
    path = track_path(grays, pts, fb_px)
    return path[-1] if path else (pts.astype(np.float32), np.ones(len(pts), bool))


def two_view_pose(
    p0: np.ndarray, p1: np.ndarray, K: np.ndarray, prm: TrackParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The relative pose of matches p0 <-> p1 (N, 2): (R (3, 3), t (3,) unit, inliers (N,) bool) with
    ``X_1 = R X_0 + t`` (USAC-accurate essential matrix + ``cv2.recoverPose``); None with fewer than ``min_points``
    inliers or no essential matrix."""
    if len(p0) < max(prm.min_points, 5):
        return None
    E, inl = cv2.findEssentialMat(p0, p1, K, method=cv2.USAC_ACCURATE, prob=0.999, threshold=prm.ransac_px)
    if E is None or E.shape != (3, 3) or inl is None:
        return None
    _, R, t, inl = cv2.recoverPose(E, p0, p1, K, mask=inl.copy())
    inl = inl.ravel() > 0
    if inl.sum() < prm.min_points:
        return None
    return R, t.ravel(), inl


def two_view_depth(p0: np.ndarray, p1: np.ndarray, K: np.ndarray, prm: TrackParams) -> tuple[np.ndarray, np.ndarray]:
    """Depth in view 0 (unit baseline) of matches p0 <-> p1 (N, 2); (depth (N,) float64, keep (N,) bool).

    Keeps essential-matrix inliers in front of both cameras, reprojecting within ``reproj_px`` in both, with a
    triangulation angle of at least ``min_angle_deg``."""
    n = len(p0)
    pose = two_view_pose(p0, p1, K, prm)
    if pose is None:
        return np.zeros(n), np.zeros(n, bool)
    R, t, inl = pose
    t = t.reshape(3, 1)
    P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = K @ np.hstack([R, t])
    Xh = cv2.triangulatePoints(P0, P1, p0.T.astype(np.float64), p1.T.astype(np.float64))
    w = Xh[3]
    X = (Xh[:3] / np.where(np.abs(w) < 1e-12, 1e-12, w)).T  # (N, 3) in view 0
    X1 = X @ R.T + t.ravel()
    z0, z1 = X[:, 2], X1[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        e0 = np.linalg.norm((X @ K.T)[:, :2] / (X @ K.T)[:, 2:] - p0, axis=1)
        e1 = np.linalg.norm((X1 @ K.T)[:, :2] / (X1 @ K.T)[:, 2:] - p1, axis=1)
        c1 = -R.T @ t.ravel()  # camera 1's centre in view 0
        r0, r1 = X, X - c1
        cos = (r0 * r1).sum(1) / (np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1))
    angle = np.degrees(np.arccos(np.clip(np.nan_to_num(cos, nan=1.0), -1.0, 1.0)))
    keep = inl & (z0 > 0) & (z1 > 0) & (e0 < prm.reproj_px) & (e1 < prm.reproj_px) & (angle >= prm.min_angle_deg)
    keep &= np.isfinite(z0)
    return z0, keep


def _side(grays: list[np.ndarray], pts: np.ndarray, K: np.ndarray, prm: TrackParams) -> tuple[np.ndarray, np.ndarray]:
    """Depth of ``pts`` (target = grays[0]) from the farthest frame of ``grays`` that yields points, trying nearer
    ones when it yields none; (depth (N,), keep (N,))."""
    for last in range(len(grays), 1, -1):
        q, alive = track_chain(grays[:last], pts, prm.fb_px)
        if alive.sum() < prm.min_points:
            continue
        d, keep = two_view_depth(pts[alive], q[alive], K, prm)
        if keep.sum() >= prm.min_points:
            depth, ok = np.zeros(len(pts)), np.zeros(len(pts), bool)
            depth[alive], ok[alive] = d, keep
            return depth, ok
    return np.zeros(len(pts)), np.zeros(len(pts), bool)


def _merge(sides: list[tuple[np.ndarray, np.ndarray]], max_disagree: float) -> tuple[np.ndarray, np.ndarray]:
    """One depth per point from one or two sides (the second scaled to the first on common points)."""
    (d0, k0), rest = sides[0], sides[1:]
    if not rest:
        return d0, k0
    d1, k1 = rest[0]
    both = k0 & k1
    if not both.any():  # no common point: no common scale either; keep the side with more points
        return (d0, k0) if k0.sum() >= k1.sum() else (d1, k1)
    d1 = d1 * np.median(d0[both] / d1[both])
    agree = np.abs(np.log(np.where(both, d0, 1.0) / np.where(both, d1, 1.0))) <= np.log1p(max_disagree)
    depth = np.where(both, np.sqrt(np.abs(d0 * d1)), np.where(k0, d0, d1))
    keep = (both & agree) | (k0 & ~k1) | (k1 & ~k0)
    return depth, keep


def sparse_depth(
    before: list[np.ndarray], target: np.ndarray, after: list[np.ndarray], K: np.ndarray, prm: TrackParams | None = None
) -> np.ndarray:
    """The sparse depth (H, W) float32 of ``target`` (H, W, 3) uint8 RGB (see the module doc).

    before / after: the neighbour frames on each side in order of distance from the target (nearest first); K:
    (3, 3) intrinsics at that resolution. Up to scale (median 1); 0 = no point."""
    prm = prm or TrackParams()
    H, W = target.shape[:2]
    out = np.zeros((H, W), np.float32)
    g = gray(target)
    corners = cv2.goodFeaturesToTrack(g, prm.max_corners, prm.quality, prm.min_distance, blockSize=5)
    if corners is None or len(corners) < prm.min_points:
        return out
    pts = corners.reshape(-1, 2).astype(np.float32)
    K = np.asarray(K, np.float64)
    sides = [_side([g] + [gray(f) for f in seq], pts, K, prm) for seq in (after, before) if seq]
    sides = [s for s in sides if s[1].any()]
    if not sides:
        return out
    depth, keep = _merge(sides, prm.max_disagree)
    keep &= np.isfinite(depth) & (depth > 0)
    if keep.sum() < prm.min_points:
        return out
    d = depth[keep] / np.median(depth[keep])
    u = np.clip(np.round(pts[keep, 0]).astype(int), 0, W - 1)
    v = np.clip(np.round(pts[keep, 1]).astype(int), 0, H - 1)
    order = np.argsort(-d)  # the nearest point wins a shared pixel (written last)
    out[v[order], u[order]] = d[order].astype(np.float32)
    return out


def neighbours(frames: dict[int, np.ndarray], target: int, stride: int, max_stride: int) -> tuple[list, list]:
    """The frames ``target -+ k * stride`` (k = 1 .. max_stride) that ``frames`` holds, nearest first, up to the
    first missing one on each side; (before, after)."""
    sides: tuple[list, list] = ([], [])
    for side, sign in zip(sides, (-1, 1), strict=True):
        for k in range(1, max_stride + 1):
            q = target + sign * k * stride
            if q not in frames:
                break
            side.append(frames[q])
    return sides


def snippet_sparse_depths(
    frames: dict[int, np.ndarray], targets: list[int], K: np.ndarray, stride: int, max_stride: int
) -> tuple[dict[int, np.ndarray], dict]:
    """The sparse depth of every target (list index -> (H, W) float32) and a record for run.json: snippets, how
    many got points, the median points per snippet (over all snippets) and the seconds taken."""
    import time

    t0 = time.monotonic()
    out: dict[int, np.ndarray] = {}
    for i, p in enumerate(targets):
        before, after = neighbours(frames, p, stride, max_stride)
        out[i] = sparse_depth(before, frames[p], after, K)
    counts = [int((m > 0).sum()) for m in out.values()]
    rec = {
        "snippets": len(out),
        "with_points": int(sum(c > 0 for c in counts)),
        "median_points": float(np.median(counts)) if counts else 0.0,
        "seconds": round(time.monotonic() - t0, 2),
    }
    return out, rec

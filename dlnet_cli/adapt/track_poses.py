"""Relative poses the video itself proves: the two-view geometry of a snippet's KLT tracks, to supervise the pose net.

For each side of a snippet (target t, neighbour s = ``prev`` or ``next``), corners of the target are tracked frame by
frame (base stride) to s (:func:`~dlnet_cli.train.tracks.track_chain`), and the essential matrix of the static
matches gives ``T_s_t`` up to the length of its translation (:func:`~dlnet_cli.train.tracks.two_view_pose`):
rotation R and the unit translation direction, in the pose network's convention ``X_s = R X_t + t``. On a real
98-degree KITTI turn these rotations are within 0.04 degrees of the GT per frame (median), where the bundled pose
network under-turns. A side is kept only when it has ``min_inliers`` inliers and translational parallax: the median
inlier displacement after removing the rotation (``p_s`` against ``K R K^-1 p_t``) of at least ``min_parallax_px``
(a camera that only turns, or barely moves, leaves the translation direction and the essential matrix
ill-defined).

A snippet's record is an (2, 13) float32 array, rows ``prev``, ``next``: ``[ok, R (9, row-major), t (3)]`` with ok
= 1 for a kept side, all 0 otherwise. A horizontal flip of the frames maps it to ``F R F``, ``F t`` with
``F = diag(-1, 1, 1)`` (:func:`flip_pose_record`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from dlnet_cli.train.dataset import Snippet
from dlnet_cli.train.tracks import TrackParams, gray, track_chain, two_view_pose

FLIP = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class PoseParams:
    """Acceptance of a two-view pose: inliers, translational parallax (pixels at the frames' resolution)."""

    min_inliers: int = 30
    min_parallax_px: float = 1.0


def side_pose(
    grays: list[np.ndarray], pts: np.ndarray, K: np.ndarray, prm: TrackParams, pp: PoseParams
) -> np.ndarray | None:
    """``[R (9), t (3)]`` (12,) of ``T_last_first`` from ``pts`` (N, 2) of ``grays[0]`` tracked through ``grays`` to
    the last image; None when it is not accepted (see the module doc)."""
    q, alive = track_chain(grays, pts, prm.fb_px)
    if alive.sum() < pp.min_inliers:
        return None
    p0, p1 = pts[alive].astype(np.float64), q[alive].astype(np.float64)
    pose = two_view_pose(p0, p1, K, prm)
    if pose is None:
        return None
    R, t, inl = pose
    if inl.sum() < pp.min_inliers:
        return None
    H = K @ R @ np.linalg.inv(K)  # the image motion of the rotation alone
    h = np.hstack([p0[inl], np.ones((int(inl.sum()), 1))]) @ H.T
    parallax = np.linalg.norm(h[:, :2] / h[:, 2:] - p1[inl], axis=1)
    if not np.median(parallax) >= pp.min_parallax_px:
        return None
    return np.concatenate([R.ravel(), t / max(np.linalg.norm(t), 1e-12)])


def snippet_pose(
    frames: dict[int, np.ndarray],
    sn: Snippet,
    K: np.ndarray,
    stride: int,
    prm: TrackParams | None = None,
    pp: PoseParams | None = None,
) -> np.ndarray:
    """The (2, 13) record of snippet ``sn`` (see the module doc); ``frames`` position -> (H, W, 3) uint8 RGB at the
    resolution of K (3, 3), ``stride`` the positions between tracked frames."""
    prm, pp = prm or TrackParams(), pp or PoseParams()
    out = np.zeros((2, 13), np.float32)
    g = gray(frames[sn.target])
    corners = cv2.goodFeaturesToTrack(g, prm.max_corners, prm.quality, prm.min_distance, blockSize=5)
    if corners is None or len(corners) < pp.min_inliers:
        return out
    pts = corners.reshape(-1, 2).astype(np.float32)
    for row, src in enumerate((sn.prev, sn.next)):
        step = stride if src > sn.target else -stride
        chain = list(range(sn.target, src + step, step))
        if len(chain) < 2 or chain[-1] != src or any(p not in frames for p in chain):
            continue
        rec = side_pose([g] + [gray(frames[p]) for p in chain[1:]], pts, np.asarray(K, np.float64), prm, pp)
        if rec is not None:
            out[row, 0], out[row, 1:] = 1.0, rec
    return out


def side_step(R: np.ndarray, t: np.ndarray, side: int) -> tuple[np.ndarray, np.ndarray]:
    """The step of one snippet side with ``X_s = R X_t + t`` (side 0 = prev: the step ``prev -> target``; 1 = next:
    ``target -> next``): (Q (3, 3), the rotation from its end camera into its start camera; the unit direction
    (3,) of the end camera's centre in the start camera)."""
    c = -R.T @ t if side == 1 else t
    return (R.T if side == 1 else R), c / max(float(np.linalg.norm(c)), 1e-12)


def flip_pose_record(rec: np.ndarray) -> np.ndarray:
    """The (..., 2, 13) record(s) of the horizontally flipped frames: ``F R F``, ``F t`` (ok unchanged)."""
    out = rec.copy()
    R = rec[..., 1:10].reshape(*rec.shape[:-1], 3, 3)
    out[..., 1:10] = (FLIP @ R @ FLIP).reshape(*rec.shape[:-1], 9)
    out[..., 10:] = rec[..., 10:] @ FLIP
    return out


def snippet_poses(
    frames: dict[int, np.ndarray], snippets: list[Snippet], K: np.ndarray, stride: int
) -> tuple[dict[int, np.ndarray], dict]:
    """The (2, 13) record of every snippet (list index -> array) and a record for run.json: snippets, sides kept
    (of 2 per snippet), the median rotation angle of the kept sides (degrees) and the seconds taken."""
    t0 = time.monotonic()
    out = {i: snippet_pose(frames, sn, K, stride) for i, sn in enumerate(snippets)}
    kept = [r for rec in out.values() for r in rec if r[0] > 0]
    angles = [np.degrees(np.arccos(np.clip((r[1] + r[5] + r[9] - 1) / 2, -1, 1))) for r in kept]
    rec = {
        "snippets": len(out),
        "sides_kept": len(kept),
        "sides": 2 * len(out),
        "median_rotation_deg": round(float(np.median(angles)), 4) if angles else None,
        "seconds": round(time.monotonic() - t0, 2),
    }
    return out, rec

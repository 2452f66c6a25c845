"""Two-view geometry from OpenCV: the relative rotation (and translation direction) of two frames from feature
matches and the essential matrix - the rotation prior / fallback of the pose refinement
(:mod:`dlnet_cli.reconstruct.pose_refiner`).

ORB features (``max_features``, at most ``max_width`` pixels wide: larger frames are downscaled, K follows), brute-force
Hamming matches with cross-check, ``cv2.findEssentialMat`` (RANSAC, 1 px, p = 0.999) and ``cv2.recoverPose`` (the
cheirality check picks the one of four decompositions with the points in front of both cameras).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class TwoView:
    """``T`` (4, 4) = ``T_{b,a}`` (maps points of frame a into frame b) with a unit translation (direction only),
    ``inliers`` of the essential matrix after the cheirality check, ``matches`` before RANSAC."""

    T: np.ndarray
    inliers: int
    matches: int


def to_gray(rgb: np.ndarray, K: np.ndarray, max_width: int = 1280) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 frame -> grey uint8 at most ``max_width`` wide and its K (pixel centres at integers)."""
    g = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    K = np.asarray(K, dtype=np.float64).copy()
    if g.shape[1] > max_width:
        f = max_width / g.shape[1]
        size = (max_width, max(1, round(g.shape[0] * f)))
        fy = size[1] / g.shape[0]
        g = cv2.resize(g, size, interpolation=cv2.INTER_AREA)
        K[0, 0], K[0, 2] = K[0, 0] * f, (K[0, 2] + 0.5) * f - 0.5
        K[1, 1], K[1, 2] = K[1, 1] * fy, (K[1, 2] + 0.5) * fy - 0.5
    return g, K


def essential_motion(
    gray_a: np.ndarray, gray_b: np.ndarray, K: np.ndarray, max_features: int = 2000, min_inliers: int = 30
) -> TwoView | None:
    """Relative motion of grey frames a -> b (same size, intrinsics ``K`` (3, 3)); None with fewer than
    ``min_inliers`` inliers (textureless, no motion, too few matches)."""
    orb = cv2.ORB_create(max_features)
    ka, da = orb.detectAndCompute(gray_a, None)
    kb, db = orb.detectAndCompute(gray_b, None)
    if da is None or db is None or len(ka) < min_inliers or len(kb) < min_inliers:
        return None
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(da, db)
    if len(matches) < min_inliers:
        return None
    pa = np.float64([ka[m.queryIdx].pt for m in matches])
    pb = np.float64([kb[m.trainIdx].pt for m in matches])
    try:
        E, mask = cv2.findEssentialMat(pa, pb, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
        if E is None or E.shape != (3, 3):
            return None
        n, R, t, mask = cv2.recoverPose(E, pa, pb, K, mask=mask)
    except cv2.error:  # degenerate matches (e.g. no motion): OpenCV's solver gives up
        return None
    if n < min_inliers:
        return None
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t[:, 0] / max(float(np.linalg.norm(t)), 1e-12)
    return TwoView(T, int(n), len(matches))

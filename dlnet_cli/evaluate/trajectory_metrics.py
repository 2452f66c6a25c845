"""Trajectory metrics: ATE, RPE, KITTI odometry errors, 5-frame snippet ATE, and the alignment and timestamp
association they need.

Pure numpy; no I/O. Poses are ``(N, 4, 4)`` float64 homogeneous camera-to-world matrices (``p_world = T @ p_cam``),
matched index by index. The metrics follow ``evo`` (ATE / RPE, Umeyama alignment, timestamp association), the
KITTI odometry devkit (``t_err`` / ``r_err`` over 100..800 m segments) and SfMLearner / Monodepth2's 5-frame
snippet ATE.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.se3_numpy import invert_se3, rotation_angle

Align = Literal["sim3", "se3", "none"]


def umeyama_alignment(x: np.ndarray, y: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (Umeyama 1991) with ``y ~ s R x + t``.

    Args:
        x: ``(N, m)`` source points (e.g. estimated positions).
        y: ``(N, m)`` target points (e.g. ground-truth positions).
        with_scale: estimate ``s`` (Sim(m)); otherwise ``s = 1`` (SE(m)).

    Returns:
        ``R`` ``(m, m)`` rotation (det +1), ``t`` ``(m,)``, ``s`` float.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise DlnetError(f"alignment needs two (N, m) point sets of equal shape, got {x.shape} and {y.shape}")
    n, m = x.shape
    mean_x = x.mean(axis=0)
    mean_y = y.mean(axis=0)
    xc = x - mean_x
    yc = y - mean_y
    sigma_x = float(np.sum(xc**2)) / n
    cov = yc.T @ xc / n
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise DlnetError("the trajectory is degenerate (all positions on a point): alignment is not possible")
    s_mat = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s_mat[m - 1, m - 1] = -1.0
    r = u @ s_mat @ vt
    c = float(np.trace(np.diag(d) @ s_mat)) / sigma_x if with_scale else 1.0
    t = mean_y - c * (r @ mean_x)
    return r, t, c


def sim3_matrix(r: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """``(4, 4)`` similarity ``[[s R, t], [0, 1]]``."""
    out = np.eye(4)
    out[:3, :3] = s * r
    out[:3, 3] = t
    return out


def apply_alignment(poses: np.ndarray, r: np.ndarray, t: np.ndarray, s: float) -> np.ndarray:
    """Apply ``p -> s R p + t`` to camera-to-world poses ``(N, 4, 4)``; rotations stay orthonormal (evo's
    ``scale`` then ``transform``)."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, 3] = s * (out[:, :3, 3] @ r.T) + t
    out[:, :3, :3] = r @ out[:, :3, :3]
    return out


def align_trajectory(est: np.ndarray, gt: np.ndarray, align: Align = "sim3") -> tuple[np.ndarray, np.ndarray, float]:
    """Align ``est`` onto ``gt`` by their positions -> (aligned est ``(N,4,4)``, similarity ``(4,4)``, scale)."""
    if align == "none":
        return np.array(est, dtype=np.float64, copy=True), np.eye(4), 1.0
    if align not in ("sim3", "se3"):
        raise DlnetError(f"unknown alignment {align!r} (choose sim3, se3 or none)")
    r, t, s = umeyama_alignment(est[:, :3, 3], gt[:, :3, 3], with_scale=align == "sim3")
    return apply_alignment(est, r, t, s), sim3_matrix(r, t, s), s


def _check_pair(est: np.ndarray, gt: np.ndarray) -> None:
    if est.shape != gt.shape or est.ndim != 3 or est.shape[1:] != (4, 4):
        raise DlnetError(f"trajectories must be matched (N, 4, 4) arrays, got {est.shape} and {gt.shape}")
    if len(est) < 2:
        raise DlnetError("trajectories need at least 2 matched poses")


def _stats(errors: np.ndarray) -> dict[str, float]:
    return {
        "rmse": float(np.sqrt(np.mean(errors**2))),
        "mean": float(np.mean(errors)),
        "median": float(np.median(errors)),
        "std": float(np.std(errors)),
        "min": float(np.min(errors)),
        "max": float(np.max(errors)),
    }


@dataclass
class AteResult:
    """Absolute trajectory error: per-pose position error ``errors`` ``(N,)`` (m, after alignment), statistics,
    the alignment ``scale`` and ``transform`` ``(4,4)``, and the aligned estimate ``aligned`` ``(N,4,4)``."""

    errors: np.ndarray
    stats: dict[str, float]
    scale: float
    transform: np.ndarray
    aligned: np.ndarray

    @property
    def rmse(self) -> float:
        return self.stats["rmse"]


def ate(est: np.ndarray, gt: np.ndarray, align: Align = "sim3") -> AteResult:
    """ATE (evo ``APE`` translation part): align ``est`` to ``gt`` (Umeyama SE(3)/Sim(3) or none), then the
    position errors ``|t_est_i - t_gt_i|``. ``est``, ``gt``: matched ``(N, 4, 4)`` camera-to-world poses."""
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_pair(est, gt)
    aligned, transform, scale = align_trajectory(est, gt, align)
    errors = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
    return AteResult(errors, _stats(errors), scale, transform, aligned)


@dataclass
class RpeResult:
    """Relative pose error over pairs ``(i, i + delta)``: ``trans_errors`` (m) and ``rot_errors_deg`` ``(P,)``,
    their statistics, and the pair indices ``pairs`` ``(P, 2)``."""

    trans_errors: np.ndarray
    rot_errors_deg: np.ndarray
    trans_stats: dict[str, float]
    rot_stats: dict[str, float]
    pairs: np.ndarray


def rpe(est: np.ndarray, gt: np.ndarray, delta: int = 1, all_pairs: bool = True) -> RpeResult:
    """RPE with evo's semantics: ``E_i = (Q_i^-1 Q_{i+d})^-1 (P_i^-1 P_{i+d})`` (``Q`` ground truth, ``P`` estimate),
    translation error ``|trans(E_i)|`` and rotation error ``angle(E_i)`` in degrees.

    Args:
        est, gt: matched ``(N, 4, 4)`` poses (align ``est`` first when its scale is arbitrary).
        delta: frame distance ``d`` >= 1.
        all_pairs: every ``(i, i+d)`` (evo ``--all_pairs``); otherwise consecutive ``(0, d), (d, 2d), ...``.
    """
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_pair(est, gt)
    n = len(est)
    if delta < 1:
        raise DlnetError(f"--delta must be >= 1 (got {delta})")
    if all_pairs:
        i = np.arange(0, n - delta)
        j = i + delta
    else:
        ids = np.arange(0, n, delta)
        i, j = ids[:-1], ids[1:]
    if len(i) == 0:
        raise DlnetError(f"--delta {delta} is not smaller than the number of matched poses ({n})")
    q_rel = invert_se3(gt[i]) @ gt[j]
    p_rel = invert_se3(est[i]) @ est[j]
    e = invert_se3(q_rel) @ p_rel
    trans = np.linalg.norm(e[:, :3, 3], axis=1)
    rot = np.rad2deg(rotation_angle(e[:, :3, :3]))
    return RpeResult(trans, rot, _stats(trans), _stats(rot), np.stack([i, j], axis=1))


KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)


def kitti_odometry_errors(
    est: np.ndarray, gt: np.ndarray, lengths: Sequence[float] = KITTI_LENGTHS, step: int = 10
) -> dict[str, object] | None:
    """The KITTI odometry devkit's ``t_err`` / ``r_err`` (``evaluate_odometry.cpp``).

    For every ``step``-th first frame and every segment length ``L``, the last frame is the first one whose
    ground-truth path distance exceeds ``L``; the error pose ``(P_f^-1 P_l)^-1 (Q_f^-1 Q_l)`` gives
    ``|t| / L`` and ``angle / L``. Averaged over all segments.

    Returns:
        ``None`` when the trajectory is shorter than the shortest length, else ``t_err`` (%), ``r_err``
        (deg / 100 m), ``segments`` (count) and ``per_length`` ``{L: {"t_err", "r_err", "segments"}}``.
    """
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_pair(est, gt)
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(steps)])
    firsts, lasts, lens = [], [], []
    for first in range(0, len(gt), step):
        for length in lengths:
            # first i >= first with dist[i] > dist[first] + length (searchsorted on the non-decreasing distances)
            last = int(np.searchsorted(dist, dist[first] + length, side="right"))
            if last >= len(gt):
                continue
            firsts.append(first)
            lasts.append(last)
            lens.append(float(length))
    if not firsts:
        return None
    f = np.array(firsts)
    la = np.array(lasts)
    seg_len = np.array(lens)
    delta_gt = invert_se3(gt[f]) @ gt[la]
    delta_est = np.linalg.inv(est[f]) @ est[la]
    err = np.linalg.inv(delta_est) @ delta_gt
    d = 0.5 * (err[:, 0, 0] + err[:, 1, 1] + err[:, 2, 2] - 1.0)
    r_err = np.arccos(np.clip(d, -1.0, 1.0)) / seg_len
    t_err = np.linalg.norm(err[:, :3, 3], axis=1) / seg_len
    per_length = {}
    for length in lengths:
        sel = seg_len == float(length)
        if sel.any():
            per_length[str(int(length)) if float(length).is_integer() else str(length)] = {
                "t_err": float(np.mean(t_err[sel]) * 100.0),
                "r_err": float(np.rad2deg(np.mean(r_err[sel])) * 100.0),
                "segments": int(sel.sum()),
            }
    return {
        "t_err": float(np.mean(t_err) * 100.0),
        "r_err": float(np.rad2deg(np.mean(r_err)) * 100.0),
        "segments": len(f),
        "per_length": per_length,
    }


def snippet_ate(est: np.ndarray, gt: np.ndarray, length: int = 5) -> dict[str, float]:
    """The 5-frame snippet ATE of SfMLearner / Monodepth2 (``compute_ate`` in ``evaluate_pose.py``).

    For every start ``i`` (``0 .. N-2``) the snippet ``i .. i+length-1`` (shorter at the end) is expressed in
    its first camera (``T_i^-1 T_k``) for both trajectories; the estimate is translated so the first positions
    coincide and scaled by the least-squares factor ``sum(gt.pred) / sum(pred^2)``; the error is
    ``sqrt(sum |scale * pred - gt|^2) / n`` (sic: divided by the snippet length ``n``, not its square root, as in
    the published code, so numbers compare with published tables). Returns ``mean``, ``std``, ``snippets``.
    """
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_pair(est, gt)
    errs = []
    for i in range(len(gt) - 1):
        k = slice(i, min(i + length, len(gt)))
        g = (np.linalg.inv(gt[i]) @ gt[k])[:, :3, 3]
        p = (np.linalg.inv(est[i]) @ est[k])[:, :3, 3]
        p = p + (g[0] - p[0])[None, :]
        denom = float(np.sum(p**2))
        scale = float(np.sum(g * p)) / denom if denom > 0 else 0.0
        errs.append(float(np.sqrt(np.sum((p * scale - g) ** 2))) / len(g))
    arr = np.array(errs)
    return {"mean": float(arr.mean()), "std": float(arr.std()), "snippets": len(arr)}


def associate_timestamps(
    stamps_est: np.ndarray, stamps_gt: np.ndarray, max_diff: float = 0.01, offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-timestamp association with evo's semantics (``evo.core.sync.associate_trajectories``).

    Starts from the trajectory with fewer poses (so none of its poses is lost to a one-to-many match); a pair is
    kept when the nearest stamp of the other trajectory is within ``max_diff`` seconds. ``offset`` (s) is added
    to the ground-truth stamps.

    Returns:
        ``(idx_est, idx_gt)`` int arrays of equal length (possibly empty).
    """
    a = np.asarray(stamps_est, dtype=np.float64)
    b = np.asarray(stamps_gt, dtype=np.float64) + offset
    gt_longer = len(b) > len(a)
    short, long_ = (a, b) if gt_longer else (b, a)
    idx_s, idx_l = _match_sorted(short, long_, max_diff)
    if gt_longer:
        return idx_s, idx_l
    return idx_l, idx_s


def _match_sorted(short: np.ndarray, long_: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """For each stamp of ``short``, the closest stamp of ``long_`` within ``max_diff`` (evo's tie rules)."""
    if len(long_) == 0 or len(short) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    if not np.all(np.diff(long_) >= 0):
        diffs = np.abs(long_[None, :] - short[:, None])
        best = np.argmin(diffs, axis=1)
        keep = diffs[np.arange(len(short)), best] <= max_diff
        return np.nonzero(keep)[0], best[keep]
    inside = (short >= long_[0] - max_diff) & (short <= long_[-1] + max_diff)
    idx2 = np.minimum(np.searchsorted(long_, short, side="right"), len(long_) - 1)
    diff_ub = long_[idx2] - short
    diff_lb = np.where(idx2 > 0, short - long_[np.maximum(idx2 - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    keep = inside & (take_ub | take_lb)
    best = np.where(take_ub, idx2, idx2 - 1)
    return np.nonzero(keep)[0], best[keep].astype(int)

"""Step lengths the video proves up to one scale: each snippet's baseline ratio, chained and fused with the network.

The corners of a snippet's target t, tracked to both neighbours (``prev``, ``next``) and triangulated with each
side's two-view pose at unit baseline (:func:`~dlnet_cli.adapt.tracks.two_view_depth`), have depths ``Z / L_prev``
and ``Z / L_next`` for the same static points (Z their true depth, L the side's baseline). So the median over the
points both sides keep of ``log(d_prev / d_next)`` is ``log(L_next / L_prev)``, with the median's standard error
``1.25 * 1.4826 * MAD / sqrt(n)``; a ratio is used only when that error is at most ``max_se`` (open highway views:
far points, tiny angles) (:func:`baseline_ratio`).

:func:`chain_lengths` fuses these ratios with the pose network's own step lengths ``N`` (log units, least squares):
``sum_i (x_i - log N_i)^2 / prior_sigma^2 + sum_p (x_next(p) - x_prev(p) - log r_p)^2 / se_p^2``. The network's
length error is mostly slow drift, which its step-to-step ratios do not show: on synthetic training drives (seeds 30
and 33, after adapting) the 9-step moving average of its log length error has a spread (std) of 0.14 and 0.13, its
step-to-step differences 0.06 and 0.05. So its prior is weak (``prior_sigma`` 0.2): the ratios decide the lengths
wherever they exist, the network sets the overall scale and bridges the steps without a ratio. A ratio is an
outlier, and left out, when it disagrees with the network's own ratio by more than ``gate`` times ``sqrt(2 s^2 +
se^2)``: ``s`` the robust spread of the network's ratios against the proven ones over ``sqrt 2``, measured on the
video (after their median, the network's own bias between a snippet's prev and next side, is taken off; floored at
``min_sigma``). With fewer than ``min_ratios`` ratios ``s`` cannot be measured and the network's lengths are kept as
they are. Against the GT of training drives 30, 32 and 33 the accepted ratios are off by 0.009-0.017 (median
absolute log error; seed 31, a highway, gives one ratio, 0.33 off: what the gate is for), and the fusion takes the
median absolute log error of the lengths (the refit's targets) from the adapted network's 0.138 to 0.048 (seed 33;
seed 30, with fewer ratios: 0.121 -> 0.097; both measured on the rendered frames, without undistorting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dlnet_cli.adapt.tracks import TrackParams, gray, track_chain, two_view_depth
from dlnet_cli.train.dataset import Snippet


@dataclass(frozen=True)
class RatioParams:
    """Acceptance of a baseline ratio and of its fusion: standard error (log units), common points, outlier gate
    (sigmas), the floor of the network's measured ratio noise (log units), the ratios needed to measure it, the
    network prior's sigma (log units)."""

    max_se: float = 0.02
    min_points: int = 12
    gate: float = 3.0
    min_sigma: float = 0.01
    min_ratios: int = 5
    prior_sigma: float = 0.2


def _side_depth(grays: list[np.ndarray], pts: np.ndarray, K: np.ndarray, prm: TrackParams) -> tuple[np.ndarray, ...]:
    """Unit-baseline depth (N,) of ``pts`` of ``grays[0]`` tracked through ``grays`` and its keep mask (N,)."""
    depth, keep = np.zeros(len(pts)), np.zeros(len(pts), bool)
    q, alive = track_chain(grays, pts, prm.fb_px)
    if alive.sum() >= prm.min_points:
        depth[alive], keep[alive] = two_view_depth(pts[alive], q[alive], K, prm)
    return depth, keep


def baseline_ratio(
    frames: dict[int, np.ndarray],
    sn: Snippet,
    K: np.ndarray,
    stride: int,
    prm: TrackParams | None = None,
    rp: RatioParams | None = None,
) -> tuple[float, float] | None:
    """``(log(L_next / L_prev), standard error)`` of snippet ``sn`` (see the module doc), or None when not accepted;
    ``frames`` position -> (H, W, 3) uint8 RGB at the resolution of K (3, 3), ``stride`` positions per track step."""
    prm, rp = prm or TrackParams(), rp or RatioParams()
    chains = [list(range(sn.target, sn.prev - 1, -stride)), list(range(sn.target, sn.next + 1, stride))]
    if any(len(c) < 2 or c[-1] not in (sn.prev, sn.next) or any(p not in frames for p in c) for c in chains):
        return None
    g = gray(frames[sn.target])
    corners = cv2.goodFeaturesToTrack(g, prm.max_corners, prm.quality, prm.min_distance, blockSize=5)
    if corners is None or len(corners) < rp.min_points:
        return None
    pts = corners.reshape(-1, 2).astype(np.float32)
    K = np.asarray(K, np.float64)
    (d_prev, k_prev), (d_next, k_next) = (_side_depth([g] + [gray(frames[p]) for p in c[1:]], pts, K, prm)
                                          for c in chains)
    both = k_prev & k_next & (d_prev > 0) & (d_next > 0)
    if both.sum() < rp.min_points:
        return None
    lr = np.log(d_prev[both] / d_next[both])
    m = float(np.median(lr))
    se = 1.25 * 1.4826 * float(np.median(np.abs(lr - m))) / math.sqrt(len(lr))
    return (m, se) if se <= rp.max_se else None


def snippet_ratios(
    frames: dict[int, np.ndarray], snippets: list[Snippet], K: np.ndarray, stride: int
) -> tuple[np.ndarray, np.ndarray]:
    """(log ratio (N,), standard error (N,)) of every snippet, NaN where none is accepted."""
    out = np.full((len(snippets), 2), np.nan)
    for i, sn in enumerate(snippets):
        r = baseline_ratio(frames, sn, K, stride)
        if r is not None:
            out[i] = r
    return out[:, 0], out[:, 1]


def chain_lengths(
    snippets: list[Snippet], net: np.ndarray, log_ratio: np.ndarray, se: np.ndarray, rp: RatioParams | None = None
) -> tuple[np.ndarray, dict]:
    """Fused step lengths (N, 2) of the snippets' sides (prev, next) in the network's units (see the module doc)
    from the network's lengths ``net`` (N, 2) > 0 and the ratios ``log_ratio``, ``se`` (N,) (NaN = none); and a
    record for run.json. A step two snippets share (``t -> t+1`` is one's next, the other's prev) is one unknown."""
    rp = rp or RatioParams()
    steps: dict[tuple[int, int], int] = {}
    sides = np.array([[steps.setdefault(k, len(steps)) for k in ((s.prev, s.target), (s.target, s.next))]
                      for s in snippets]).reshape(-1, 2)
    m = len(steps)
    log_net = np.log(np.maximum(net, 1e-12))
    prior = np.bincount(sides.ravel(), log_net.ravel(), m) / np.bincount(sides.ravel(), minlength=m)
    has = np.isfinite(log_ratio) & np.isfinite(se)
    rec = {"snippets": len(snippets), "ratios": int(has.sum())}
    if has.sum() < rp.min_ratios:
        return net.astype(np.float64), {**rec, "ratios_used": 0, "note": f"fewer than {rp.min_ratios} ratios"}
    r = log_ratio[has] - (log_net[has, 1] - log_net[has, 0])
    bias = float(np.median(r))  # the network's own prev / next asymmetry, the same in every snippet
    sigma = max(rp.min_sigma, 1.4826 * float(np.median(np.abs(r - bias))) / math.sqrt(2.0))
    resid = np.where(has, log_ratio - (log_net[:, 1] - log_net[:, 0]) - bias, np.nan)
    use = has & (np.abs(np.nan_to_num(resid)) <= rp.gate * np.sqrt(2 * sigma**2 + np.nan_to_num(se) ** 2))
    rows, rhs, w = [np.eye(m)], [prior], [np.full(m, 1.0 / rp.prior_sigma)]
    if use.any():
        A = np.zeros((int(use.sum()), m))
        idx = np.flatnonzero(use)
        A[np.arange(len(idx)), sides[idx, 1]] += 1.0
        A[np.arange(len(idx)), sides[idx, 0]] -= 1.0
        rows.append(A)
        rhs.append(log_ratio[idx])
        w.append(1.0 / np.maximum(se[idx], 1e-4))
    A, b, wt = np.vstack(rows), np.concatenate(rhs), np.concatenate(w)
    x = np.linalg.lstsq(A * wt[:, None], b * wt, rcond=None)[0]
    rec = {
        **rec,
        "ratios_used": int(use.sum()),
        "network_sigma": round(sigma, 4),
        "network_side_bias": round(bias, 4),
        "median_change": round(float(np.median(np.abs(x - prior))), 4),
    }
    return np.exp(x)[sides], rec

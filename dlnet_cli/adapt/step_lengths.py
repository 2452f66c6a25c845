"""Step lengths the video proves up to one scale: chord ratios of triangulated tracks over spans of one to three
steps, fused with the pose network's own lengths.

**Chord ratios** (:func:`target_ratios`). The corners of a target frame t, tracked to the frames ``t + s`` for the
signed spans ``s = ±1, ±2, ±3`` (base-stride steps; those in the video) and triangulated with each pair's two-view
pose at unit baseline (:func:`~dlnet_cli.train.tracks.two_view_depth`), have depths ``Z / B(t, t+s)`` for the same
static points (Z their true depth, B the chord: the distance between the two cameras). So for two spans a, b the
median over the points both keep of ``log(d_a / d_b)`` is ``log(B(t, t+b) / B(t, t+a))``, with the median's standard
error ``1.25 * 1.4826 * MAD / sqrt(n)``; a ratio is used only when that error is at most ``max_se`` (open highway
views: far points, tiny angles). The pair ``(-1, +1)`` is the ratio of the target's two steps; the longer spans tie
steps up to six apart, so the lengths do not drift as a chain of neighbour ratios does (on a training drive, seed
33: 0.13 of slow log-length drift left by the network, 0.014 with these spans, 0.07 with neighbour ratios alone).

**Fusion** (:func:`fuse_lengths`). A chord is the norm of a sum of steps, ``B(t, t+s) = |sum_i L_i V_i|``, with the
steps' directions ``V_i`` composed from the two-view rotations and directions (the network's where no two-view pose
was kept; :func:`step_geometry`); so the log lengths ``x_i`` are a robust nonlinear least-squares fit (SciPy
``least_squares``, soft-L1) of the measured ratios (sigma ``sqrt(se^2 + floor^2)``: one target's ratios share its
tracks, so their error is not all in ``se``), the network's step-to-step changes of log length (its error is slow
drift, not step to step: sigma = the robust spread of its neighbour ratios against the measured ones, floored at
``min_step_sigma``, :func:`_step_sigma`) and, weakly, its lengths themselves (``level_sigma``: only the overall
scale, which the ratios cannot see), each ``x_i`` within ``max_change`` of the network's. Ratios off by more than
``gate`` times ``sqrt(s^2 + se^2)`` (s: the robust spread of the residuals) are left out and the fit is made again,
up to ``passes`` times. With fewer than ``min_ratios`` ratios the network's lengths are kept as they are.

Chosen on synthetic training drives (seeds 30, 32, 33; their adapted networks' trajectories with these lengths in
place of the network's, Sim(3) ATE): 0.880 -> 0.695, 0.0995 -> 0.082, 0.653 -> 0.107 (neighbour ratios alone:
0.884, 0.0995, 0.374); spans up to 4 or 8 were worse on seeds 30 and 32 (the two-view poses of far frames drift),
a fixed step-to-step sigma of 0.1 diverged on seed 30 (0.03 and the measured spread, 0.035 there, did not).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dlnet_cli.adapt.track_poses import side_step
from dlnet_cli.train.dataset import Snippet
from dlnet_cli.train.tracks import TrackParams, gray, track_path, two_view_depth


@dataclass(frozen=True)
class LengthParams:
    """Chord ratios (spans in base-stride steps, standard error and common points to accept one) and their fusion
    (noise floor, the network's step-to-step and level sigmas, bound of the change, all in log units; outlier gate
    in sigmas and passes; the ratios needed)."""

    spans: tuple[int, ...] = (1, 2, 3)
    max_se: float = 0.02
    min_points: int = 12
    floor: float = 0.02
    step_sigma: float | None = None
    min_step_sigma: float = 0.01
    level_sigma: float = 1.0
    max_change: float = 0.7
    gate: float = 3.0
    passes: int = 3
    min_ratios: int = 5


@dataclass(frozen=True)
class ChordRatio:
    """``log(B(t, t + b) / B(t, t + a))`` of target position ``target`` (spans a, b in base-stride steps) and its
    standard error (log units)."""

    target: int
    a: int
    b: int
    log_ratio: float
    se: float


def _span_depth(pts: np.ndarray, q: np.ndarray, alive: np.ndarray, K: np.ndarray, prm: TrackParams) -> tuple:
    """Unit-baseline depth (N,) of ``pts`` tracked to ``q`` (``alive`` (N,) of them) and its keep mask (N,)."""
    depth, keep = np.zeros(len(pts)), np.zeros(len(pts), bool)
    if alive.sum() >= prm.min_points:
        depth[alive], keep[alive] = two_view_depth(pts[alive], q[alive], K, prm)
    return depth, keep & (depth > 0)


def target_ratios(
    frames: dict[int, np.ndarray],
    target: int,
    K: np.ndarray,
    stride: int,
    lp: LengthParams | None = None,
    prm: TrackParams | None = None,
) -> list[ChordRatio]:
    """The accepted chord ratios of ``target`` (see the module doc); ``frames`` position -> (H, W, 3) uint8 RGB at
    the resolution of K (3, 3), ``stride`` positions a step."""
    lp, prm = lp or LengthParams(), prm or TrackParams()
    if target not in frames:
        return []
    g = gray(frames[target])
    corners = cv2.goodFeaturesToTrack(g, prm.max_corners, prm.quality, prm.min_distance, blockSize=5)
    if corners is None or len(corners) < lp.min_points:
        return []
    pts, K = corners.reshape(-1, 2).astype(np.float32), np.asarray(K, np.float64)
    depths: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for sign in (-1, 1):  # one tracking pass a side, the spans' frames on the way
        chain = []
        for j in range(1, max(lp.spans) + 1):
            if target + sign * stride * j not in frames:
                break
            chain.append(target + sign * stride * j)
        path = track_path([g] + [gray(frames[p]) for p in chain], pts, prm.fb_px)
        for k in (k for k in lp.spans if k <= len(path)):
            depth, keep = _span_depth(pts, *path[k - 1], K, prm)
            if keep.sum() >= lp.min_points:
                depths[sign * k] = (depth, keep)
    out = []
    spans = sorted(depths)
    for i, a in enumerate(spans):
        for b in spans[i + 1:]:
            both = depths[a][1] & depths[b][1]
            if both.sum() < lp.min_points:
                continue
            lr = np.log(depths[a][0][both] / depths[b][0][both])
            m = float(np.median(lr))
            se = 1.25 * 1.4826 * float(np.median(np.abs(lr - m))) / math.sqrt(len(lr))
            if se <= lp.max_se:
                out.append(ChordRatio(target, a, b, m, se))
    return out


def chord_ratios(
    frames: dict[int, np.ndarray], targets: list[int], K: np.ndarray, stride: int, lp: LengthParams | None = None
) -> list[ChordRatio]:
    """The accepted chord ratios of every target position of ``targets``."""
    return [r for t in targets for r in target_ratios(frames, t, K, stride, lp)]


@dataclass
class StepGeometry:
    """The steps of a snippet chain: ``start`` (M,) positions (a step goes ``start -> start + stride``), ``Q`` (M,
    3, 3) the rotation from the step's end camera into its start camera, ``d`` (M, 3) the unit direction of the step
    in the start camera, ``log_net`` (M,) the network's log length, and ``sides`` (N, 2) each snippet side's step."""

    start: np.ndarray
    Q: np.ndarray
    d: np.ndarray
    log_net: np.ndarray
    sides: np.ndarray
    stride: int


def _rotation(axis_angle: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis_angle, np.float64).reshape(3, 1))[0]


def step_geometry(snippets: list[Snippet], records: dict[int, np.ndarray], out: np.ndarray) -> StepGeometry:
    """The steps of ``snippets`` (consecutive at one stride) from their two-view ``records`` (index -> (2, 13),
    :mod:`~dlnet_cli.adapt.track_poses`) where kept, else the network's outputs ``out`` (N, 2, 6: axis-angle,
    translation)."""
    starts = sorted({p for s in snippets for p in (s.prev, s.target)})  # a step is keyed by its start position
    keys = {p: i for i, p in enumerate(starts)}
    sides = np.array([[keys[s.prev], keys[s.target]] for s in snippets], dtype=np.int64).reshape(-1, 2)
    stride = snippets[0].target - snippets[0].prev if snippets else 1
    m = len(keys)
    Q, d, found = np.tile(np.eye(3), (m, 1, 1)), np.tile([0.0, 0.0, 1.0], (m, 1)), np.zeros(m, int)
    log_len = np.log(np.maximum(np.linalg.norm(out[..., 3:], axis=-1), 1e-12))
    for i in range(len(snippets)):
        for side in (0, 1):
            step, rec = sides[i, side], records[i][side]
            rank = 2 if rec[0] > 0.5 else 1  # two-view poses first, the network where none was kept
            if rank > found[step]:
                R, t = (rec[1:10].reshape(3, 3), rec[10:13]) if rank == 2 else (_rotation(out[i, side, :3]),
                                                                                 out[i, side, 3:])
                Q[step], d[step] = side_step(np.asarray(R, np.float64), np.asarray(t, np.float64), side)
                found[step] = rank
    log_net = np.bincount(sides.ravel(), log_len.ravel(), m) / np.bincount(sides.ravel(), minlength=m)
    return StepGeometry(np.array(starts, dtype=np.int64), Q, d, log_net, sides, stride)


def _chord_index(geom: StepGeometry, ratios: list[ChordRatio]) -> tuple[np.ndarray, np.ndarray]:
    """Node indices (C, 2, 2) of each ratio's two chords ``(t, t + a)``, ``(t, t + b)`` on the chain of steps, and
    a mask (C,) of the ratios whose chords lie on it (every step they span is known)."""
    pos = {int(p): i for i, p in enumerate(geom.start)}
    end = {int(p) + geom.stride: i for i, p in enumerate(geom.start)}
    node = {**{p: i + 1 for p, i in end.items()}, **pos}  # a start wins: it is the node the sums begin at
    contiguous = np.r_[True, np.diff(geom.start) == geom.stride]
    seg = np.cumsum(~contiguous)
    idx = np.zeros((len(ratios), 2, 2), np.int64)
    ok = np.zeros(len(ratios), bool)
    for c, r in enumerate(ratios):
        ends = [r.target, r.target + r.a * geom.stride, r.target + r.b * geom.stride]
        if not all(p in node for p in ends):
            continue
        n = [node[p] for p in ends]
        lo, hi = min(n), max(n)
        if hi - 1 < len(seg) and seg[lo] == seg[hi - 1]:
            idx[c] = [[n[0], n[1]], [n[0], n[2]]]
            ok[c] = True
    return idx, ok


def _world_directions(geom: StepGeometry) -> np.ndarray:
    """(M, 3) step directions in the first camera of the chain (a gap restarts the composition: a chord never
    crosses one, and its norm does not see the rotation between segments)."""
    W, V = np.eye(3), np.zeros_like(geom.d)
    for i in range(len(geom.start)):
        if i and geom.start[i] != geom.start[i - 1] + geom.stride:
            W = np.eye(3)
        V[i] = W @ geom.d[i]
        W = W @ geom.Q[i]
    return V


def _step_sigma(geom: StepGeometry, ratios: list[ChordRatio], lp: LengthParams) -> float:
    """How far the network's step-to-step changes of log length are off (log units): the robust spread of its
    ratio of each target's two steps against the measured one (after their median: the network's own bias between
    a snippet's prev and next side), floored at ``min_step_sigma``; ``min_step_sigma`` with fewer than
    ``min_ratios`` neighbour ratios."""
    step = {int(p): i for i, p in enumerate(geom.start)}
    diff = [geom.log_net[step[r.target]] - geom.log_net[step[r.target - geom.stride]] - r.log_ratio
            for r in ratios if (r.a, r.b) == (-1, 1) and r.target in step and r.target - geom.stride in step]
    if len(diff) < lp.min_ratios:
        return lp.min_step_sigma
    d = np.asarray(diff)
    return max(lp.min_step_sigma, 1.4826 * float(np.median(np.abs(d - np.median(d)))))


def fuse_lengths(
    geom: StepGeometry, ratios: list[ChordRatio], lp: LengthParams | None = None
) -> tuple[np.ndarray, dict]:
    """Fused step lengths (N, 2) of the snippet sides ``geom.sides`` in the network's units (see the module doc) and
    a record for run.json."""
    from scipy.optimize import least_squares

    lp = lp or LengthParams()
    idx, on = _chord_index(geom, ratios)
    rec = {"spans": list(lp.spans), "ratios": len(ratios)}
    if on.sum() < lp.min_ratios:
        net = np.exp(geom.log_net)[geom.sides]
        return net, {**rec, "ratios_used": 0, "note": f"fewer than {lp.min_ratios} ratios"}
    idx = idx[on]
    m = np.array([r.log_ratio for r, u in zip(ratios, on, strict=True) if u])
    se = np.array([r.se for r, u in zip(ratios, on, strict=True) if u])
    V, prior = _world_directions(geom), geom.log_net
    step_sigma = lp.step_sigma if lp.step_sigma is not None else _step_sigma(geom, ratios, lp)
    linked = np.flatnonzero(np.diff(geom.start) == geom.stride)  # steps i with a step i + 1 after them

    def measured(x: np.ndarray) -> np.ndarray:
        nodes = np.vstack([np.zeros(3), np.cumsum(np.exp(x)[:, None] * V, axis=0)])
        chord = np.linalg.norm(nodes[idx[..., 1]] - nodes[idx[..., 0]], axis=-1)  # (C, 2)
        return np.log(np.maximum(chord[:, 1], 1e-12)) - np.log(np.maximum(chord[:, 0], 1e-12)) - m

    lo, hi = prior - lp.max_change, prior + lp.max_change
    x, use = prior.copy(), np.ones(len(m), bool)
    for _ in range(lp.passes):
        sig = np.sqrt(se[use] ** 2 + lp.floor**2)

        def residuals(z: np.ndarray, use=use, sig=sig) -> np.ndarray:
            step = (z[linked + 1] - z[linked] - prior[linked + 1] + prior[linked]) / step_sigma
            return np.concatenate([(z - prior) / lp.level_sigma, step, measured(z)[use] / sig])

        x = least_squares(residuals, x, bounds=(lo, hi), loss="soft_l1", f_scale=2.0).x
        r = measured(x)
        s = 1.4826 * float(np.median(np.abs(r[use])))
        new = np.abs(r) <= lp.gate * np.sqrt(s**2 + se**2)
        if np.array_equal(new, use) or new.sum() < lp.min_ratios:
            break
        use = new
    rec = {
        **rec,
        "ratios_used": int(use.sum()),
        "step_sigma": round(step_sigma, 4),
        "residual_sigma": round(s, 4),
        "median_change": round(float(np.median(np.abs(x - prior))), 4),
    }
    return np.exp(x)[geom.sides], rec

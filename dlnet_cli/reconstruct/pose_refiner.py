"""What the stream does with each step ``t -> t+1`` after the pose network (:class:`PoseRefiner`): photometric
refinement (:func:`dlnet_cli.reconstruct.refine.refine_step`, with the road plane when a camera height is known),
the checks, the two-view fallback, the road-plane scale (:class:`dlnet_cli.reconstruct.scale.RoadGate`), and the
record of what happened for run.json.

Per step:

1. refine from the pose network's ``T_{t+1,t}``; the road plane starts from the depth map's RANSAC plane of the
   road box (:func:`~dlnet_cli.reconstruct.scale.ground_plane_q`), else the last accepted one;
2. score the network's pose and the refined one with the training's photometric loss at half resolution
   (:func:`~dlnet_cli.reconstruct.refine.level_costs`); the refined pose is kept when it lowers the loss by at
   least ``min_gain`` (3 %: an exact pose stays exact); the road plane comes from the refinement either way;
3. the fit is **poor** when it raised the loss (by over ``min_gain``), had too few valid pixels, or the best loss
   is over ``poor_ratio`` x the median of the last ``history`` steps' losses; then the essential matrix of the
   two frames (:func:`~dlnet_cli.reconstruct.twoview.essential_motion`, input resolution, at most 1280 px wide)
   gives a rotation: ``[R_E | t_net]`` and its photometric refinement join the candidates; the lowest loss wins.

``source`` of each step (run.json): ``photometric`` (refined from the network), ``essential+photometric`` (refined
from the essential-matrix rotation), ``essential`` (that rotation, unrefined), ``pose_net`` (the network's pose:
no candidate lowered the loss by ``min_gain``). The last three are the fallbacks.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import torch

from dlnet_cli.geometry.se3_numpy import rotation_angle
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.reconstruct.refine import RefineConfig, StepFit, level_costs, pyramid, pyramid_levels, refine_step
from dlnet_cli.reconstruct.scale import RoadEstimate, RoadGate, ground_plane_q
from dlnet_cli.reconstruct.twoview import essential_motion, to_gray


@dataclass
class RefineOptions:
    """``enabled`` (``--no-refine-poses`` turns it off), ``essential`` (the two-view fallback), ``poor_ratio`` and
    ``history`` (the poor-fit test), ``min_gain`` (a refined pose replaces the network's only when it lowers the
    photometric loss by this fraction: an exact pose stays exact), ``config`` of the Gauss-Newton."""

    enabled: bool = True
    essential: bool = True
    min_gain: float = 0.03
    poor_ratio: float = 1.5
    history: int = 10
    config: RefineConfig = field(default_factory=RefineConfig)


@dataclass
class View:
    """What a step needs of one frame: the model input ``rgb`` (h, w, 3) uint8, its relative ``depth`` (h, w), the
    input ``frame`` (H, W, 3) uint8 (None when it was not kept) and its preprocessor."""

    rgb: np.ndarray
    depth: np.ndarray
    frame: np.ndarray | None
    pre: Preprocessor


@contextmanager
def _one_thread():
    """Torch and OpenCV on one thread: the refinement's small arrays gain nothing from more, and spinning worker
    threads slow them down badly on a busy machine."""
    import cv2

    n, n_cv = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)
        cv2.setNumThreads(n_cv)


def _rot_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(math.degrees(rotation_angle(A[:3, :3] @ B[:3, :3].T)[0]))


class PoseRefiner:
    """Refines the steps of one stream (see the module docstring); ``camera_height`` (m) adds the road plane and its
    scale estimates. ``records`` (one dict per step) and ``seconds`` go to run.json via :meth:`summary`."""

    def __init__(self, K: np.ndarray, options: RefineOptions, camera_height: float | None = None):
        self.K = np.asarray(K, dtype=np.float64)
        self.opts = options
        self.gate = RoadGate(camera_height) if camera_height is not None else None
        self.q_last: np.ndarray | None = None
        self.costs: list[float] = []
        self.records: list[dict] = []
        self.seconds = 0.0

    def step(self, j: int, a: View, b: View, T_net: np.ndarray,
             dt: float | None = None) -> tuple[np.ndarray, RoadEstimate | None]:
        """The final ``T_{j+1,j}`` of step j (frames ``a`` = j, ``b`` = j+1, ``dt`` seconds apart: the road gate's
        speed check) and frame j's road estimate."""
        t0 = time.perf_counter()
        with _one_thread():
            T, fit, record = self._choose(a, b, T_net)
            road = self._road(fit, dt) if self.gate is not None else None
        record = {"step": j, **record, "rotation_change_deg": round(_rot_deg(T, T_net), 4)}
        if road is not None:
            record["road"] = road.to_dict()
        self.records.append(record)
        self.seconds += time.perf_counter() - t0
        return T, road

    def _q0(self, a: View) -> np.ndarray | None:
        """Start of the road plane: the RANSAC plane of the road box's depth, else the last accepted plane, else a
        level road at the box's median height."""
        cfg = self.opts.config
        q = ground_plane_q(a.depth, self.K, rows=cfg.road_rows, cols=cfg.road_cols, iterations=100)
        if q is not None or self.q_last is not None:
            return q if q is not None else self.q_last
        h, w = a.depth.shape
        rows = slice(int(cfg.road_rows[0] * h), int(cfg.road_rows[1] * h))
        y = a.depth[rows] * ((np.arange(h)[rows] - self.K[1, 2]) / self.K[1, 1])[:, None]
        y = y[a.depth[rows] > 0]
        return np.array([0.0, 1.0 / float(np.median(y)), 0.0]) if len(y) and np.median(y) > 0 else None

    def _refine(self, levels: list, a: View, T0: np.ndarray) -> StepFit | None:
        q0 = self._q0(a) if self.gate is not None else None
        return refine_step(a.rgb, None, a.depth, self.K, T0, q0, self.opts.config, levels=levels)

    def _choose(self, a: View, b: View, T_net: np.ndarray) -> tuple[np.ndarray, StepFit | None, dict]:
        """Candidates and their photometric losses; the lowest wins (see the module docstring)."""
        levels = pyramid(a.rgb, b.rgb, a.depth, self.K, pyramid_levels(a.rgb.shape[1], self.opts.config))
        score = levels[1] if len(levels) > 1 and a.rgb.shape[1] >= 400 else levels[0]  # half res from 416 px
        fit = self._refine(levels, a, T_net)
        c_net, c_fit = level_costs(score, [T_net, fit.T if fit is not None else T_net])
        c_fit = c_fit if fit is not None else math.inf
        recent = self.costs[-self.opts.history:]
        poor = fit is None or c_fit > c_net * (1.0 + self.opts.min_gain) or (
            len(recent) >= 3 and min(c_fit, c_net) > self.opts.poor_ratio * float(np.median(recent)))
        cands = [("pose_net", T_net, None, c_net)]
        if fit is not None:
            cands.append(("photometric", fit.T, fit, c_fit))
        if poor and self.opts.essential:
            cands += self._essential_candidates(levels, score, a, b, T_net)
        keep = 1.0 - self.opts.min_gain  # a refined pose must beat the network's by min_gain
        source, T, best_fit, cost = min(cands, key=lambda c: c[3] if c[0] == "pose_net" else c[3] / keep)
        if math.isfinite(cost):
            self.costs.append(cost)
        record = {"source": source, "cost_net": round(c_net, 5), "cost": round(cost, 5), "poor_fit": bool(poor)}
        return T, best_fit if best_fit is not None else fit, record

    def _essential_candidates(self, levels: list, score, a: View, b: View, T_net: np.ndarray) -> list[tuple]:
        """``[R_E | t_net]`` and its refinement, when the essential matrix of the input frames is found."""
        if a.frame is None or b.frame is None or a.frame.size == 0 or b.frame.size == 0 or a.pre.K_in is None:
            return []
        x0, y0, w, h = a.pre.box
        K_crop = a.pre.K_in.crop(x0, y0, w, h).K
        ga, K_e = to_gray(a.pre.undistort(a.frame)[y0 : y0 + h, x0 : x0 + w], K_crop)
        gb, _ = to_gray(b.pre.undistort(b.frame)[y0 : y0 + h, x0 : x0 + w], K_crop)
        tv = essential_motion(ga, gb, K_e)
        if tv is None:
            return []
        T_e = np.array(T_net, dtype=np.float64)
        T_e[:3, :3] = tv.T[:3, :3]
        fit = self._refine(levels, a, T_e)
        c_e, c_fit = level_costs(score, [T_e, fit.T if fit is not None else T_e])
        out = [("essential", T_e, None, c_e)]
        if fit is not None:
            out.append(("essential+photometric", fit.T, fit, c_fit))
        return out

    def _road(self, fit: StepFit | None, dt: float | None = None) -> RoadEstimate:
        """Frame j's road estimate from the chosen fit (none when the chosen pose was not refined)."""
        if fit is None or fit.q is None:
            return self.gate.push(None)
        ratio = fit.road_sigma / fit.sigma if fit.sigma > 0 and math.isfinite(fit.road_sigma) else math.inf
        est = self.gate.push(fit.q, float(np.linalg.norm(fit.T[:3, 3])), ratio, fit.q_rel_std, dt)
        if est.scale is not None:
            self.q_last = fit.q
        return est


def refinement_summary(refiner: PoseRefiner | None, frames: int) -> dict:
    """The ``refinement`` block of run.json: method, steps, the fallback steps by source, seconds, ms per frame and
    one record per step (source, photometric losses, rotation change, road estimate)."""
    if refiner is None:
        return {"enabled": False}
    fallbacks: dict[str, list[int]] = {}
    for r in refiner.records:
        if r["source"] != "photometric":
            fallbacks.setdefault(r["source"], []).append(r["step"])
    return {"enabled": True, "method": "photometric Gauss-Newton on SE(3) (3-level pyramid, Huber, training warp), "
            "road plane jointly with a camera height; essential-matrix rotation where the fit is poor",
            "steps": len(refiner.records), "fallbacks": fallbacks, "seconds": refiner.seconds,
            "ms_per_frame": 1000.0 * refiner.seconds / frames if frames else None, "per_step": refiner.records}


def road_summary(scales: list[float], roads: list[RoadEstimate | None], mode: str) -> dict | None:
    """The ``scale.road`` block of run.json (None without road estimates): per frame the estimate, the camera
    height it implies with the final scale (m: ``scale_j * height_j``) and, with GPS, the road scale's
    disagreement with the GPS scale (``road / gps - 1``)."""
    if not any(r is not None for r in roads):
        return None
    per_frame, heights, disagree = [], [], []
    for s, r in zip(scales, roads, strict=True):
        if r is None:
            per_frame.append(None)
            continue
        d = r.to_dict()
        if r.height is not None and math.isfinite(s):
            d["implied_camera_height"] = s * r.height
            if r.scale is not None:
                heights.append(s * r.height)
        if mode == "gps" and r.scale is not None and math.isfinite(s) and s > 0:
            d["disagreement"] = r.scale / s - 1.0
            disagree.append(d["disagreement"])
        per_frame.append(d)
    rejected = [[i, r.reason] for i, r in enumerate(roads) if r is not None and r.reason is not None]
    judged = [r for r in roads if r is not None]
    accepted = sum(1 for r in judged if r.reason is None)
    out = {"accepted": accepted, "pass_share": round(accepted / len(judged), 4), "rejected": rejected,
           "implied_camera_height_median": float(np.median(heights)) if heights else None, "per_frame": per_frame}
    if mode == "gps":
        out["disagreement_median"] = float(np.median(disagree)) if disagree else None
    return out

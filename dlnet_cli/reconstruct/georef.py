"""GPS positions fused with the visual trajectory in a pose graph (GTSAM): georeferenced camera poses.

The graph (:class:`GpsFusion`; GTSAM side in :mod:`~dlnet_cli.reconstruct.georef_graph`): per frame a ``Pose3``
in the local ENU frame at the first fix in the video (:class:`~dlnet_cli.geometry.geodesy.LocalTangentPlane`,
meters) and a scale correction ``s`` (1 = the stream's GPS-speed / road scale, its starting value: the graph owns
the final metric scale; a random walk of ``scale_walk`` per step, prior 1 +- ``scale_prior``); per step a scaled
between factor measured by the refined visual step (rotation ``step_rot_rad`` per axis, translation ``step_rel`` of
the step's length); per fix a ``GPSFactor`` (sigma: the fix's stated accuracy, else :attr:`FusionOptions.sigma_m`
times max(1, HDOP); vertical x ``vertical_factor``, or ``no_height_sigma_m`` without heights) under a Cauchy robust
kernel, so that a GPS jump does not bend the path. A fix between two frames is attached to the nearer one, moved
by the visual motion between the fix's time and the frame's.

Streaming, a **sliding window** (a fixed-lag smoother; memory flat on long drives): frames wait in the window until
the newest frame is :attr:`~FusionOptions.lag_s` seconds later, then leave it with their pose final (the fused
cloud needs final poses when it fuses a frame, and its far tiles are spilled for good: a final batch solve would
have to keep every frame's depth until the end). The window is re-solved every ``solve_every_s`` seconds of
frames by GTSAM's ``BatchFixedLagSmoother`` (Levenberg-Marquardt), which marginalises the frames that left (their
information stays as a prior on the window). The first solve waits for ``init_fixes`` fixes spanning
``init_baseline_m``: a 2-D rigid fit of the visual positions to them (camera 0 taken
as level: x right, y down, z forward) gives the heading and the initial guess; the first frame's roll and pitch get
a prior of ``level_sigma_rad``. After the solve, a fix whose horizontal residual exceeds ``reject_sigmas`` of its
sigma is *rejected* (reported; the kernel has already down-weighted it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dlnet_cli.io.gps_track import GpsFixes


@dataclass
class FusionOptions:
    """Noise model (meters, radians) and window of :class:`GpsFusion` (see the module docstring)."""

    lag_s: float = 10.0
    solve_every_s: float = 1.0
    sigma_m: float = 3.0
    vertical_factor: float = 2.0
    no_height_sigma_m: float = 100.0
    step_rot_rad: float = 0.004
    step_rel: float = 0.01
    step_min_m: float = 0.01
    scale_prior: float = 0.2
    scale_walk: float = 0.002
    cauchy_k: float = 2.5
    reject_sigmas: float = 5.0
    level_sigma_rad: float = 0.05
    init_fixes: int = 3
    init_baseline_m: float = 15.0
    max_init_wait_s: float = 60.0


@dataclass
class EnuFixes:
    """Fixes in the ENU frame: ``times`` (M,) s, ``enu`` (M, 3) m, ``sigma_h`` / ``sigma_v`` (M,) m."""

    times: np.ndarray
    enu: np.ndarray
    sigma_h: np.ndarray
    sigma_v: np.ndarray


def enu_fixes(fixes: GpsFixes, plane, opts: FusionOptions) -> EnuFixes:
    """``fixes`` in ``plane``'s ENU frame (:class:`~dlnet_cli.geometry.geodesy.LocalTangentPlane`) with their
    sigmas (see the module docstring); a fix without height gets the origin's and a loose vertical sigma."""
    has_h = np.isfinite(fixes.alt)
    enu = plane.to_enu(fixes.lat, fixes.lon, np.where(has_h, fixes.alt, plane.h0))
    hdop = np.where(np.isfinite(fixes.hdop), np.maximum(fixes.hdop, 1.0), 1.0)
    sig = np.where(np.isfinite(fixes.accuracy), fixes.accuracy, opts.sigma_m * hdop)
    sig_v = np.where(has_h, opts.vertical_factor * sig, opts.no_height_sigma_m)
    return EnuFixes(np.asarray(fixes.times, np.float64), enu, sig, sig_v)


def level_rotation(heading: float) -> np.ndarray:
    """Camera-to-ENU rotation (3, 3) of a level camera (x right, y down, z forward) whose forward axis points at
    ``heading`` (radians, counter-clockwise from east)."""
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])


def fit_heading(vis_xz: np.ndarray, enu_xy: np.ndarray, sigma: float) -> tuple[float, np.ndarray, np.ndarray]:
    """2-D rigid fit (Kabsch) of visual positions to ENU fixes, twice (the second time without the fixes off by
    more than 3 sigma or 3 median residuals): ``(heading (rad), translation (2,), inlier mask (M,))``.

    vis_xz: (M, 2) camera-0 x (right) and z (forward) of the frames the fixes are attached to; enu_xy: (M, 2)
    east, north of the fixes (m).
    """
    ok = np.ones(len(vis_xz), bool)
    for _ in range(2):
        a, b = vis_xz[ok], enu_xy[ok]
        ca, cb = a.mean(0), b.mean(0)
        # camera x (right) and z (forward) in level ENU at heading 0: right = (0, -1), forward = (1, 0)
        p = np.stack([(a - ca)[:, 1], -(a - ca)[:, 0]], axis=1)
        h = p.T @ (b - cb)
        yaw = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
        R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        t = cb - R @ np.array([ca[1], -ca[0]])
        q = np.stack([vis_xz[:, 1], -vis_xz[:, 0]], axis=1) @ R.T + t
        res = np.linalg.norm(q - enu_xy, axis=1)
        ok = res <= max(3.0 * sigma, 3.0 * float(np.median(res)))
        if ok.sum() < 2:
            ok = res <= np.sort(res)[1]
    return yaw, t, ok


@dataclass
class _Frame:
    """A frame in the window: its key, time (s), visual pose (4, 4), the caller's payload."""

    key: int
    time: float
    visual: np.ndarray
    payload: object
    fixes: list[int] = field(default_factory=list)


class GpsFusion:
    """The streaming pose graph (see the module docstring): :meth:`push` frames in order, get back the frames whose
    pose is final as ``(payload, ENU pose (4, 4), scale correction)``; :meth:`finish` releases the rest.
    ``failed`` says why the fusion gave up before its first solve (None: it did not): the frames then come back
    with their visual poses and a correction of 1."""

    def __init__(self, fixes: EnuFixes, opts: FusionOptions | None = None):
        self.fx = fixes
        self.opts = opts or FusionOptions()
        self.window: list[_Frame] = []
        self.est: dict[int, tuple[np.ndarray, float]] = {}  # key -> current ENU pose (4, 4), scale correction
        self.anchor: _Frame | None = None
        self.anchor_pose: tuple[np.ndarray, float] | None = None
        self.next_fix = 0
        self.solved_at: float | None = None
        self.failed: str | None = None
        self.residuals: dict[int, float] = {}  # fix index -> horizontal residual (m) after its final solve
        self.fix_frame: dict[int, int] = {}  # fix index -> frame key
        self.solves = 0
        self.graph = None  # the GTSAM smoother (georef_graph.WindowSmoother), from the first solve on

    @property
    def initialized(self) -> bool:
        return self.anchor is not None or bool(self.est)

    def push(self, key: int, time: float, visual: np.ndarray, payload: object
             ) -> list[tuple[object, np.ndarray, float]]:
        """Add frame ``key`` (increasing) at ``time`` (s) with its visual camera-to-world pose (4, 4, metric);
        returns the frames whose fused pose is final as ``(payload, ENU pose (4, 4), scale correction)``."""
        f = _Frame(key, float(time), np.asarray(visual, np.float64), payload)
        prev = self.window[-1] if self.window else self.anchor
        if prev is not None and self.initialized:
            pose, s = self.est[prev.key] if prev.key in self.est else self.anchor_pose
            step = np.linalg.inv(prev.visual) @ f.visual
            step[:3, 3] *= s
            self.est[key] = (pose @ step, s)
        self.window.append(f)
        self._attach(final=False)
        if self.failed is not None:
            return self._release(len(self.window))
        if not self.initialized and not self._try_init(final=False):
            return []
        if self.solved_at is None or time - self.solved_at >= self.opts.solve_every_s:
            self._solve()
            self.solved_at = time
            return self._release(sum(1 for w in self.window if w.time <= time - self.opts.lag_s))
        return []

    def finish(self) -> list[tuple[object, np.ndarray, float]]:
        """Solve the window with every remaining fix and release all its frames."""
        if not self.window:
            return []
        self._attach(final=True)
        if self.failed is None and (self.initialized or self._try_init(final=True)):
            self._solve()
        return self._release(len(self.window))

    def _attach(self, final: bool) -> None:
        """Attach the fixes whose two neighbouring frames are in (or, ``final``, any left) to the nearer frame."""
        w, t = self.window, self.fx.times
        while self.next_fix < len(t):
            tf = t[self.next_fix]
            first = self.anchor.time if self.anchor is not None else w[0].time
            if tf < first - 0.5 * self._dt():
                self.next_fix += 1  # before the video (or before the window: too late to use)
                continue
            if tf > w[-1].time and not final:
                return
            if tf > w[-1].time + 0.5 * self._dt():
                self.next_fix = len(t)  # after the video
                return
            near = min(w, key=lambda f: abs(f.time - tf))
            near.fixes.append(self.next_fix)
            self.fix_frame[self.next_fix] = near.key
            self.next_fix += 1

    def _dt(self) -> float:
        w = self.window
        return (w[-1].time - w[0].time) / (len(w) - 1) if len(w) > 1 else 0.1

    def _visual_at(self, tf: float) -> np.ndarray:
        """The visual position (3,) at time ``tf``, linear between the window's frames (held at its ends)."""
        ts = np.array([f.time for f in self.window])
        ps = np.stack([f.visual[:3, 3] for f in self.window])
        return np.array([np.interp(tf, ts, ps[:, i]) for i in range(3)])

    def _measurement(self, f: _Frame, i: int, pose: np.ndarray) -> np.ndarray:
        """Fix ``i`` moved to frame ``f``'s time by the visual motion (rotated into ENU by the frame's ``pose``)."""
        d_vis = f.visual[:3, 3] - self._visual_at(self.fx.times[i])
        R = pose[:3, :3] @ f.visual[:3, :3].T  # visual -> ENU
        return self.fx.enu[i] + R @ d_vis

    def _try_init(self, final: bool) -> bool:
        """The heading fit and the initial guess once enough fixes span enough distance (see the module docstring);
        gives up (``failed``) when the window waits longer than ``max_init_wait_s``."""
        from dlnet_cli.reconstruct.georef_graph import initial_guess

        o = self.opts
        idx = [i for f in self.window for i in f.fixes]
        span = np.ptp(self.fx.enu[idx, :2], axis=0) if idx else np.zeros(2)
        enough = len(idx) >= o.init_fixes and float(np.hypot(*span)) >= o.init_baseline_m
        waited = self.window[-1].time - self.window[0].time
        if not enough or (waited < o.lag_s and not final):
            if waited > o.max_init_wait_s or (final and len(idx) < o.init_fixes):
                self.failed = (f"fewer than {o.init_fixes} GPS fixes spanning {o.init_baseline_m:g} m in the first "
                               f"{waited:.0f} s of the video: positions not fused")
            elif final and not enough:
                self.failed = f"the GPS fixes span less than {o.init_baseline_m:g} m: positions not fused"
            return False
        self.est.update(initial_guess(self))
        return True

    def _solve(self) -> None:
        from dlnet_cli.reconstruct.georef_graph import WindowSmoother

        if self.graph is None:
            self.graph = WindowSmoother(self.opts)
        self.est.update(self.graph.update(self))
        self.solves += 1

    def _release(self, n: int) -> list[tuple[object, np.ndarray, float]]:
        """The first ``n`` frames of the window leave it (at least one stays unless all go); their fixes' residuals
        are final."""
        n = min(n, len(self.window))
        out = []
        for f in self.window[:n]:
            pose, s = self.est.pop(f.key, (f.visual, 1.0))
            for i in f.fixes:
                self.residuals[i] = float(np.linalg.norm((self._measurement(f, i, pose) - pose[:3, 3])[:2]))
            out.append((f.payload, pose, s))
            self.anchor, self.anchor_pose = f, (pose, s)
        del self.window[:n]
        return out

    def summary(self) -> dict:
        """The fixes used (attached), their residuals (m), the rejected ones (residual > ``reject_sigmas`` sigma)."""
        idx = sorted(self.residuals)
        res = np.array([self.residuals[i] for i in idx])
        sig = self.fx.sigma_h[idx] if idx else np.zeros(0)
        rejected = [i for i, r, s in zip(idx, res, sig, strict=True) if r > self.opts.reject_sigmas * s]
        good = np.array([r for i, r in zip(idx, res, strict=True) if i not in set(rejected)])
        return {
            "fixes_in_file": len(self.fx.times),
            "fixes_used": len(idx),
            "rejected": [{"fix": i, "time": float(self.fx.times[i]), "frame": self.fix_frame[i],
                          "residual_m": self.residuals[i], "sigma_m": float(self.fx.sigma_h[i])} for i in rejected],
            "residual_rmse_m": float(np.sqrt(np.mean(good**2))) if len(good) else None,
            "residual_max_m": float(good.max()) if len(good) else None,
            "solves": self.solves,
        }

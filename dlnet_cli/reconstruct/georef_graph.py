"""The GTSAM side of :mod:`dlnet_cli.reconstruct.georef`: the initial guess of a window (heading fit) and the
fixed-lag smoother of the pose graph. Poses are camera-to-ENU 4x4 matrices (meters).

Variables per frame j: ``x_j`` (``Pose3``) and ``s_j`` (a 1-vector: the graph's correction of the stream's metric
scale for the step j -> j+1, starting at 1). Factors: the first frame's level prior and a weak prior ``s_0 = 1``
(``scale_prior``); per step a *scaled between factor* (a GTSAM ``CustomFactor``: error ``Log(Z(s)^-1 x_i^-1 x_j)``
with ``Z(s)`` the visual step with its translation times ``s_i``; analytic Jacobians, the right Jacobian of
``Log`` taken as identity, as GTSAM's own ``BetweenFactor`` does near zero error) and a random walk
``s_j - s_i`` (``scale_walk`` per step); per fix a ``GPSFactor`` under a Cauchy kernel."""

from __future__ import annotations

import gtsam
import numpy as np

from dlnet_cli.reconstruct.georef import FusionOptions, GpsFusion, fit_heading, level_rotation


def initial_guess(fusion: GpsFusion) -> dict[int, tuple[np.ndarray, float]]:
    """ENU poses and scale corrections (key -> ((4, 4), 1.0)) of the window's frames: the visual trajectory moved
    by the 2-D rigid fit of its positions at the fixes' times to the fixes (camera 0 level; height from the fixes
    that have one, else 0)."""
    fx = fusion.fx
    idx = [i for f in fusion.window for i in f.fixes]
    vis = np.stack([fusion._visual_at(fx.times[i]) for i in idx])
    yaw, t2, ok = fit_heading(vis[:, [0, 2]], fx.enu[idx, :2], float(np.median(fx.sigma_h[idx])))
    T = np.eye(4)
    T[:3, :3] = level_rotation(yaw)
    T[:2, 3] = t2
    has_h = ok & (fx.sigma_v[idx] < fusion.opts.no_height_sigma_m)
    if has_h.any():
        T[2, 3] = float(np.mean(fx.enu[idx, 2][has_h] - (vis[has_h] @ T[:3, :3].T)[:, 2]))
    return {f.key: (T @ f.visual, 1.0) for f in fusion.window}


X = gtsam.symbol_shorthand.X
S = gtsam.symbol_shorthand.S


def _scaled_between(step: np.ndarray):
    """The error function of the scaled between factor of one visual ``step`` (4, 4) (see the module docstring);
    keys ``x_i``, ``x_j``, ``s_i``."""
    R, t = step[:3, :3], step[:3, 3]
    dt = np.concatenate([np.zeros(3), -R.T @ t])  # d(Z(s)^-1)/ds as a left perturbation

    def error(this, values, H):
        ki, kj, ks = this.keys()
        s = float(values.atVector(ks)[0])
        Z = gtsam.Pose3(gtsam.Rot3(R), gtsam.Point3(s * t))
        A = values.atPose3(ki).between(values.atPose3(kj))
        E = Z.between(A)
        if H is not None:
            H[0] = -A.inverse().AdjointMap()
            H[1] = np.eye(6)
            H[2] = (E.inverse().AdjointMap() @ dt).reshape(6, 1)
        return gtsam.Pose3.Logmap(E)

    return error


def _scale_walk(this, values, H):
    """Error ``s_j - s_i`` of the scale's random walk (keys ``s_i``, ``s_j``)."""
    ki, kj = this.keys()
    if H is not None:
        H[0], H[1] = -np.eye(1), np.eye(1)
    return values.atVector(kj) - values.atVector(ki)


def _step_noise(step: np.ndarray, o: FusionOptions):
    """Noise of a visual step (4, 4): rotation ``step_rot_rad`` per axis, translation ``step_rel`` of its length
    (at least ``step_min_m``) per axis."""
    s_t = max(o.step_min_m, o.step_rel * float(np.linalg.norm(step[:3, 3])))
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([o.step_rot_rad] * 3 + [s_t] * 3))


def _first_prior(key: int, pose: np.ndarray, o: FusionOptions) -> gtsam.PriorFactorPose3:
    """The first frame's prior: roll and pitch level within ``level_sigma_rad`` (camera x = pitch, z = roll
    axes), heading and position free (the fixes set them)."""
    sig = np.array([o.level_sigma_rad, 3.0, o.level_sigma_rad, 1e4, 1e4, 1e4])
    return gtsam.PriorFactorPose3(key, gtsam.Pose3(pose), gtsam.noiseModel.Diagonal.Sigmas(sig))


class WindowSmoother:
    """GTSAM's ``BatchFixedLagSmoother`` over the frames of a :class:`~dlnet_cli.reconstruct.georef.GpsFusion`:
    each :meth:`update` adds the window's new frames (the first with the level prior, the others with the
    between factor of their visual step) and new fixes (robust ``GPSFactor``), solves (Levenberg-Marquardt) and
    marginalises the frames older than the smoother's lag (``lag_s`` + 2 ``solve_every_s`` + 1 s: the fusion
    releases a frame before it is marginalised, with the estimate of the last solve it took part in)."""

    def __init__(self, o: FusionOptions):
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(50)
        params.setRelativeErrorTol(1e-6)
        self.smoother = gtsam.BatchFixedLagSmoother(o.lag_s + 2.0 * o.solve_every_s + 1.0, params)
        self.opts = o
        self.kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(o.cauchy_k)
        self.last = None  # the last frame added
        self.fixes_added: set[int] = set()

    def update(self, fusion: GpsFusion) -> dict[int, tuple[np.ndarray, float]]:
        """Add what is new in ``fusion``'s window, solve; returns the window's ENU poses and scale corrections
        (key -> ((4, 4), s))."""
        o, fx = self.opts, fusion.fx
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        last_key = self.last.key if self.last is not None else -1
        for f in fusion.window:
            if f.key <= last_key:
                continue
            values.insert(X(f.key), gtsam.Pose3(fusion.est[f.key][0]))
            values.insert(S(f.key), np.array([fusion.est[f.key][1]]))
            stamps.insert((X(f.key), f.time))
            stamps.insert((S(f.key), f.time))
            if self.last is None:
                graph.add(_first_prior(X(f.key), fusion.est[f.key][0], o))
                graph.add(gtsam.PriorFactorVector(S(f.key), np.array([1.0]),
                                                  gtsam.noiseModel.Isotropic.Sigma(1, o.scale_prior)))
            else:
                i = self.last.key
                step = np.linalg.inv(self.last.visual) @ f.visual
                graph.add(gtsam.CustomFactor(_step_noise(step, o), [X(i), X(f.key), S(i)], _scaled_between(step)))
                graph.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, o.scale_walk), [S(i), S(f.key)],
                                             _scale_walk))
            self.last = f
        for f in fusion.window:
            for i in f.fixes:
                if i in self.fixes_added:
                    continue
                noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([fx.sigma_h[i], fx.sigma_h[i], fx.sigma_v[i]]))
                z = fusion._measurement(f, i, fusion.est[f.key][0])
                robust = gtsam.noiseModel.Robust.Create(self.kernel, noise)
                graph.add(gtsam.GPSFactor(X(f.key), gtsam.Point3(z), robust))
                self.fixes_added.add(i)
        self.smoother.update(graph, values, stamps)
        est = self.smoother.calculateEstimate()
        return {f.key: (est.atPose3(X(f.key)).matrix(), float(est.atVector(S(f.key))[0])) for f in fusion.window
                if est.exists(X(f.key))}

"""Photometric pose refinement of one step ``t -> t+1`` after the pose network, with the road plane fitted jointly.

The pose network's ``T_{t+1,t}`` (maps points of frame t into frame t+1) is refined by minimising the photometric
reprojection error of frame t against frame t+1 at the model resolution (416x128), with the predicted depth of
frame t: Gauss-Newton on a 6-vector twist ``xi = (v, w)`` (left update ``T <- exp(xi) T``, analytic Jacobian of the
bilinearly sampled grey value), coarse to fine over an image pyramid (default 3 levels), Huber weights (k = 1.345 x
the residuals' robust sigma), only pixels with valid depth, the ``points`` pixels of strongest gradient per level
(sky and flat regions carry no information and are left out). A soft prior keeps the translation direction near
the pose network's (``direction_prior`` x the mean translational Hessian diagonal on the component perpendicular to
it): with a wrong depth map (real scenes seen by a network trained on synthetic ones) the photometric optimum
trades a yaw rotation against a sideways translation, and the network's direction is smooth.

**Road plane.** With a camera height (flat-road scale, or the GPS camera-height check), the pixels of the road box
(rows ``road_rows``, columns ``road_cols`` as fractions of the image: the road just in front of the car) do not use
the predicted depth: their depth is the plane's, ``z = 1 / (q . K^-1 (u, v, 1))`` with ``q = n / h`` (unit normal
``n``, distance ``h`` in the units of the step's translation), and ``q`` joins the twist in the Gauss-Newton
(9 parameters). The plane is thus fitted from the two views, where the road is, independent of the depth network's
errors on it; :mod:`dlnet_cli.reconstruct.scale` turns it into a metric scale (``camera_height * |q|``) with its
checks (normal near the camera's down axis, temporal consistency).

The result is checked with the training loss: :func:`photometric_cost` warps frame t+1 onto frame t with
:func:`dlnet_cli.geometry.warp.warp` (the training's view synthesis) and averages
:func:`dlnet_cli.train.losses.photometric_error` (0.85 SSIM + 0.15 L1) over the valid pixels; a refinement that does
not lower it is discarded (:mod:`dlnet_cli.reconstruct.pose_refiner` decides the fallbacks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

LUMA = (0.299, 0.587, 0.114)


@dataclass
class RefineConfig:
    """Settings of :func:`refine_step`: pyramid ``levels`` (the coarsest at least ``min_width`` px wide),
    Gauss-Newton ``iters`` per level (finest first), ``points`` (strongest-gradient pixels per level), ``huber``
    (k in robust sigmas), ``direction_prior`` (weight of the translation-direction prior), ``damping``
    (Levenberg-Marquardt factor on the Hessian diagonal), the road box (``road_rows``, ``road_cols``: fractions of
    the image), ``pose_first`` (pose-only iterations on the coarsest level before the plane joins), ``plane_levels``
    (the finest levels that fit the plane), ``plane_prior`` (relative uncertainty of the plane's start: a Tikhonov
    term ``sigma^2 |q - q0|^2 / (plane_prior |q0|)^2`` keeps a textureless road box from wandering) and
    ``min_points`` (fewer valid pixels: no result); a level ends early once an update is under ``tolerance``
    (radians; 2x that relative for the translation, 10x for the plane)."""

    levels: int = 3
    min_width: int = 100
    iters: tuple[int, ...] = (4, 5, 6)
    points: int = 2000
    huber: float = 1.345
    direction_prior: float = 0.1
    damping: float = 1e-3
    road_rows: tuple[float, float] = (0.65, 1.0)
    road_cols: tuple[float, float] = (0.35, 0.65)
    plane_prior: float = 0.3
    pose_first: int = 6
    plane_levels: int = 3
    tolerance: float = 5e-4
    min_points: int = 150


@dataclass
class StepFit:
    """The refined ``T`` (4, 4) = ``T_{t+1,t}``, the road plane ``q`` (3,) = normal / distance (None without
    a road fit), the robust residual sigma of the image and of the road pixels (grey levels in [0, 1]), the
    number of road pixels used at the finest level and the relative standard deviation of ``|q|`` (hence of the
    road scale) from the Gauss-Newton covariance ``sigma^2 H^-1`` (nan without a road fit)."""

    T: np.ndarray
    q: np.ndarray | None
    sigma: float
    road_sigma: float
    road_points: int
    q_rel_std: float = math.nan


@dataclass
class _Level:
    """One pyramid level: target grey ``It`` (h, w), source grey and its x / y gradients ``src`` (h, w, 3), target
    depth ``D`` (h, w) and intrinsics ``K`` (3, 3); float32 NumPy except K."""

    It: np.ndarray
    src: np.ndarray
    D: np.ndarray
    K: np.ndarray


def gray(rgb: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 -> (h, w) float32 luma in [0, 1]."""
    return (np.asarray(rgb, dtype=np.float32) @ np.float32(LUMA) / 255.0).astype(np.float32)


def _gradients(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences (h, w) -> x and y gradients (zero on the border)."""
    gx, gy = np.zeros_like(img), np.zeros_like(img)
    gx[:, 1:-1] = 0.5 * (img[:, 2:] - img[:, :-2])
    gy[1:-1] = 0.5 * (img[2:] - img[:-2])
    return gx, gy


def _pool(x: np.ndarray) -> np.ndarray:
    """2x2 mean (odd last row / column dropped)."""
    h, w = x.shape[0] // 2 * 2, x.shape[1] // 2 * 2
    x = x[:h, :w]
    return 0.25 * (x[0::2, 0::2] + x[1::2, 0::2] + x[0::2, 1::2] + x[1::2, 1::2])


def _down(img: np.ndarray, depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Halve a level: 2x2 mean of the image and of the depth (0 unless all 4 are valid); K for pixel centres at
    integers (``c' = (c + 0.5) / 2 - 0.5``)."""
    valid = (depth > 0).astype(np.float32)
    count = _pool(valid)
    mean = _pool(depth * valid) / np.maximum(count, 1e-6)
    K2 = K.copy()
    K2[:2, :2] /= 2.0
    K2[:2, 2] = (K[:2, 2] + 0.5) / 2.0 - 0.5
    return _pool(img), np.where(count > 0.99, mean, 0.0).astype(np.float32), K2


def pyramid(rgb_t: np.ndarray, rgb_s: np.ndarray, depth_t: np.ndarray, K: np.ndarray, levels: int) -> list[_Level]:
    """The levels of a step (finest first): frame t (target, with depth) and frame t+1 (source)."""
    It, Is = gray(rgb_t), gray(rgb_s)
    D = np.ascontiguousarray(depth_t, dtype=np.float32)
    K = np.asarray(K, dtype=np.float64)
    out = []
    for lvl in range(levels):
        if lvl:
            It, D, K = _down(It, D, K)
            Is = _pool(Is)
        src = np.ascontiguousarray(np.stack([Is, *_gradients(Is)], -1))
        out.append(_Level(It, src, D, K))
    return out


def pyramid_levels(width: int, cfg: RefineConfig) -> int:
    """``cfg.levels``, fewer when the coarsest level would be under ``min_width`` pixels wide (416 px: 3 levels,
    208 px: 2)."""
    return max(1, min(cfg.levels, 1 + int(math.log2(max(width, 1) / cfg.min_width))))


def _road_box(h: int, w: int, cfg: RefineConfig) -> tuple[int, int, int, int]:
    return int(cfg.road_rows[0] * h), int(cfg.road_rows[1] * h), int(cfg.road_cols[0] * w), int(cfg.road_cols[1] * w)


def _select(level: _Level, cfg: RefineConfig, road: bool) -> tuple[np.ndarray, ...]:
    """Pixels of one level: the strongest-gradient valid-depth pixels (outside the road box with a road fit) as
    points ``(3, N)`` of frame t with their grey values, and the road box's rays ``(3, M)`` (z = 1) with theirs."""
    It, D, K = level.It, level.D, level.K
    h, w = It.shape
    gx, gy = _gradients(It)
    ok = D > 0
    ok[:1], ok[-1:], ok[:, :1], ok[:, -1:] = False, False, False, False
    r0, r1, c0, c1 = _road_box(h, w, cfg)
    if road:
        ok[r0:r1, c0:c1] = False
    idx = np.flatnonzero(ok)
    if len(idx) > cfg.points:
        score = (gx * gx + gy * gy).reshape(-1)[idx]
        idx = idx[np.argpartition(score, len(idx) - cfg.points)[-cfg.points:]]
    v, u = (idx // w).astype(np.float64), (idx % w).astype(np.float64)
    z = D.reshape(-1)[idx].astype(np.float64)
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    ref = It.reshape(-1)[idx].astype(np.float64)
    if not road:
        return pts, ref, np.zeros((3, 0)), np.zeros(0)
    step = max(1, int(math.sqrt((r1 - r0) * (c1 - c0) / cfg.points)))
    vr, ur = np.mgrid[r0:r1:step, c0:c1:step]
    vr, ur = vr.reshape(-1), ur.reshape(-1)
    has_depth = D[vr, ur] > 0  # no depth: a static region (the hood) or invalid, not the road
    vr, ur = vr[has_depth], ur[has_depth]
    rays = np.stack([(ur - K[0, 2]) / K[0, 0], (vr - K[1, 2]) / K[1, 1], np.ones(len(ur))])
    return pts, ref, rays, It[vr, ur].astype(np.float64)


def _sample(level: _Level, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source grey values at the projections of points ``p`` (3, N) of the source camera (bilinear, border
    replicated, pixel centres at integers: :func:`dlnet_cli.geometry.warp.warp`'s sampling), ``d value / d p``
    (N, 3) and the mask of points in front of the camera and inside the image (warp's ``valid``)."""
    K = level.K
    h, w = level.It.shape
    X, Y, Z = p
    iz = 1.0 / np.maximum(Z, 1e-3)
    u = K[0, 0] * X * iz + K[0, 2]
    v = K[1, 1] * Y * iz + K[1, 2]
    ok = (Z > 1e-3) & (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)
    mx = np.clip(u, -1.0, w).astype(np.float32)[None]
    my = np.clip(v, -1.0, h).astype(np.float32)[None]
    s = cv2.remap(level.src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0].astype(np.float64)
    dx, dy = s[:, 1] * (K[0, 0] * iz), s[:, 2] * (K[1, 1] * iz)
    return s[:, 0], np.stack([dx, dy, -(dx * X + dy * Y) * iz], 1), ok


def _system(level: _Level, sel: tuple, T: np.ndarray, q: np.ndarray | None, cfg: RefineConfig):
    """Weighted normal equations ``(H, b)`` of one Gauss-Newton step (6 or 9 unknowns), the robust sigma, the
    road pixels' sigma and count."""
    pts, ref, rays, road_ref = sel
    R, t = T[:3, :3], T[:3, 3:]
    n_img = pts.shape[1]
    p, Rr, z, inv = R @ pts + t, None, None, None
    if q is not None and rays.shape[1]:
        inv = q @ rays
        z = 1.0 / np.maximum(inv, 1e-4)
        Rr = R @ rays
        p = np.concatenate([p, Rr * z + t], 1)
        ref = np.concatenate([ref, road_ref])
    val, g, ok = _sample(level, p)
    if z is not None:
        ok[n_img:] &= inv > 1e-4
    J = np.concatenate([g, np.cross(p.T, g)], 1)
    if z is not None:
        dq = ((g[n_img:] * Rr.T).sum(1) * -(z * z))[:, None] * rays.T
        J = np.concatenate([J, np.concatenate([np.zeros((n_img, 3)), dq])], 1)
    r, J = (val - ref)[ok], J[ok]
    if len(r) < cfg.min_points:
        return None
    a = np.abs(r)
    sigma = 1.4826 * float(np.median(a)) + 1e-4
    k = cfg.huber * sigma
    Jw = J * np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))[:, None]
    road_ok = ok[n_img:]
    road_r = (val[n_img:] - ref[n_img:])[road_ok]
    road_sigma = 1.4826 * float(np.median(np.abs(road_r))) if len(road_r) > 10 else math.nan
    # einsum, not BLAS: no thread pool for 9 x 9 sums (OpenBLAS threads fight the networks' on a busy machine)
    return np.einsum("ni,nj->ij", Jw, J), np.einsum("ni,n->i", Jw, r), sigma, road_sigma, int(road_ok.sum())


def exp_se3(xi: np.ndarray) -> np.ndarray:
    """SE(3) exponential of a twist ``(v, w)`` (6,) -> (4, 4)."""
    v, w = np.asarray(xi[:3], np.float64), np.asarray(xi[3:], np.float64)
    th = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-9:
        Rm, V = np.eye(3) + W, np.eye(3)
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th**2
        Rm = np.eye(3) + a * W + b * W @ W
        V = np.eye(3) + b * W + (th - math.sin(th)) / th**3 * W @ W
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rm, V @ v
    return T


def _direction_prior(H: np.ndarray, b: np.ndarray, T: np.ndarray, direction: np.ndarray, weight: float) -> None:
    """Add (in place) ``lam |P_perp t|^2`` to the system: the translation's component perpendicular to
    ``direction`` (unit) is pulled to 0, ``lam = weight * mean(diag H_tt)``."""
    P = np.eye(3) - np.outer(direction, direction)
    lam = weight * float(np.diag(H)[:3].mean())
    H[:3, :3] += lam * P
    b[:3] += lam * (P @ T[:3, 3])


def refine_step(
    rgb_t: np.ndarray,
    rgb_s: np.ndarray,
    depth_t: np.ndarray,
    K: np.ndarray,
    T0: np.ndarray,
    q0: np.ndarray | None = None,
    cfg: RefineConfig | None = None,
    levels: list[_Level] | None = None,
) -> StepFit | None:
    """Refine ``T0`` = ``T_{t+1,t}`` (4, 4) of frames ``rgb_t``, ``rgb_s`` (h, w, 3) uint8 with ``depth_t`` (h, w)
    (relative units; 0 = invalid) and ``K`` (3, 3) of that resolution; with ``q0`` (3,) (normal / distance, 1 /
    depth units) also the road plane. ``levels``: their :func:`pyramid`, when already built. None when too few
    pixels are valid.

    With a plane, the pose alone is refined first on the coarsest level (``pose_first`` iterations), so that its
    translation is in the depth map's units before the plane (which starts in those units) joins it."""
    cfg = cfg or RefineConfig()
    T = np.array(T0, dtype=np.float64)
    q0 = None if q0 is None else np.array(q0, dtype=np.float64)
    norm = float(np.linalg.norm(T[:3, 3]))
    direction = T[:3, 3] / norm if norm > 1e-9 else None
    levels = levels or pyramid(rgb_t, rgb_s, depth_t, K, pyramid_levels(rgb_t.shape[1], cfg))
    order = list(range(len(levels)))[::-1]  # coarsest first
    plan = [(order[0], False, cfg.pose_first)] if q0 is not None and cfg.pose_first else []
    plan += [(lvl, q0 is not None and lvl < cfg.plane_levels, cfg.iters[min(lvl, len(cfg.iters) - 1)])
             for lvl in order]
    q, fit = (None if q0 is None else q0.copy()), None
    for lvl, with_plane, iters in plan:
        sel = _select(levels[lvl], cfg, with_plane)
        for _ in range(iters):
            got = _gn_update(levels[lvl], sel, T, q if with_plane else None, q0, direction, cfg)
            if got is None:
                return fit
            T_new, q_new, fit_sigma = got
            small = _converged(T, T_new, q if with_plane else None, q_new, cfg.tolerance)
            T, q = T_new, (q_new if with_plane else q)
            fit = StepFit(T, q if with_plane else None, *fit_sigma)
            if small:
                break
    return fit


def _converged(T: np.ndarray, T_new: np.ndarray, q: np.ndarray | None, q_new: np.ndarray | None, tol: float) -> bool:
    """The update moved the rotation by under ``tol`` rad, the translation by under ``2 tol`` and the plane by
    under ``10 tol`` of their norms (next level)."""
    dR = T_new[:3, :3] @ T[:3, :3].T
    rot = math.acos(max(-1.0, min(1.0, (float(np.trace(dR)) - 1.0) / 2.0)))
    norm = max(float(np.linalg.norm(T[:3, 3])), 1e-9)
    ok = rot < tol and float(np.linalg.norm(T_new[:3, 3] - T[:3, 3])) < 2 * tol * norm
    if q is not None and q_new is not None:
        ok = ok and float(np.linalg.norm(q_new - q)) < 10 * tol * max(float(np.linalg.norm(q)), 1e-9)
    return ok


def _gn_update(level: _Level, sel: tuple, T: np.ndarray, q: np.ndarray | None, q0: np.ndarray | None,
               direction: np.ndarray | None, cfg: RefineConfig):
    """One damped Gauss-Newton update of ``T`` (and ``q``) with the priors; None when it fails (too few pixels,
    not finite). Returns ``(T, q, (sigma, road_sigma, road_points, q_rel_std))``."""
    system = _system(level, sel, T, q, cfg)
    if system is None:
        return None
    H, b, sigma, road_sigma, n_road = system
    if direction is not None and cfg.direction_prior > 0:
        _direction_prior(H, b, T, direction, cfg.direction_prior)
    if q is not None:
        lam = sigma**2 / (cfg.plane_prior * float(np.linalg.norm(q0))) ** 2
        H[6:, 6:] += lam * np.eye(3)
        b[6:] += lam * (q - q0)
    H = H + cfg.damping * np.diag(np.diag(H)) + 1e-12 * np.eye(len(b))
    try:
        dx = -np.linalg.solve(H, b)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(dx)):
        return None
    T = exp_se3(dx[:6]) @ T
    rel_std = math.nan
    if q is not None:
        dq, qn = dx[6:], float(np.linalg.norm(q))
        q = q + dq * min(1.0, 0.25 * qn / max(float(np.linalg.norm(dq)), 1e-12))  # trust region: 25 % of |q|
        rel_std = _rel_std(H, q, sigma)
    return T, q, (sigma, road_sigma, n_road, rel_std)


def _rel_std(H: np.ndarray, q: np.ndarray, sigma: float) -> float:
    """Relative standard deviation of ``|q|`` from the covariance ``sigma^2 H^-1`` (9 x 9, q last)."""
    C = sigma**2 * np.linalg.inv(H)[6:, 6:]
    n = float(np.linalg.norm(q))
    g = q / n if n > 0 else np.zeros(3)
    return float(math.sqrt(max(float(g @ C @ g), 0.0)) / n) if n > 0 else math.inf


def level_costs(level: _Level, poses: list[np.ndarray]) -> list[float]:
    """The training's photometric loss (0.85 SSIM + 0.15 L1, :func:`dlnet_cli.train.losses.photometric_error`) of
    the target of pyramid ``level`` against its source warped with the level's depth and each ``T_{t+1,t}`` of
    ``poses`` (:func:`dlnet_cli.geometry.warp.warp`, batched), averaged over the valid pixels (inf when under 1 %
    are). Scoring at half resolution (level 1) costs a quarter of full resolution."""
    h, w = level.It.shape
    return _costs(torch.from_numpy(level.It), torch.from_numpy(np.ascontiguousarray(level.src[..., 0])),
                  torch.from_numpy(level.D), level.K, poses)


def _costs(It: Tensor, Is: Tensor, D: Tensor, K: np.ndarray, poses: list[np.ndarray]) -> list[float]:
    from dlnet_cli.geometry.warp import warp
    from dlnet_cli.train.losses import photometric_error

    B, shape = len(poses), (len(poses), 1, *It.shape)
    Tt = torch.from_numpy(np.stack([np.asarray(T, dtype=np.float32) for T in poses]))
    Kt = torch.from_numpy(np.asarray(K, dtype=np.float32))[None].expand(B, 3, 3)
    warped, valid = warp(Is.expand(shape), D.expand(shape), Tt, Kt)
    err = (photometric_error(warped, It.expand(shape)) * valid).sum((1, 2, 3))
    n = valid.sum((1, 2, 3))
    return [float(e / c) if c >= 0.01 * D.numel() else math.inf for e, c in zip(err, n, strict=True)]


def photometric_cost(rgb_t: np.ndarray, rgb_s: np.ndarray, depth_t: np.ndarray, T: np.ndarray, K: np.ndarray) -> float:
    """:func:`level_costs` of one pose at full resolution (frames (h, w, 3) uint8, depth (h, w))."""
    D = torch.from_numpy(np.ascontiguousarray(depth_t, dtype=np.float32))
    return _costs(torch.from_numpy(gray(rgb_t)), torch.from_numpy(gray(rgb_s)), D, K, [T])[0]

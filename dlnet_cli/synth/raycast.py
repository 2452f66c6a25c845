"""Exact vectorised ray casting: objects (boxes, cylinders, spheres), then the road, sidewalk and curb surfaces.

Rays are ``P = o + t D`` in world meters with camera-z-normalised directions ``D`` (``D`` has camera z = 1), so the
ray parameter ``t`` is the depth (m). The casts fill, per pixel, ``zbuf`` ``(H, W)`` float32 (nearest ``t``, m;
starts at ``ZFAR``), ``kind`` ``(H, W)`` int8 (what was hit: ``SKY``, ``ROAD``, ...) and ``idx`` ``(H, W)`` int64
(the primitive hit, -1 for none).
"""

from __future__ import annotations

import math

import numpy as np

from dlnet_cli.synth.constants import BEHIND, NEAR, ZFAR
from dlnet_cli.synth.layout import Layout
from dlnet_cli.synth.path import RoadPath
from dlnet_cli.synth.scene import BOX, CYL, SPH, Scene

# pixel kinds
SKY, ROAD, WALK, CURB, KBOX, KCYL, KSPH = 0, 1, 2, 3, 4, 5, 6
PRIM_KIND = np.array([KBOX, KCYL, KSPH], np.int8)  # indexed by primitive type
SMALL = 1500  # primitives covering at most this many pixels (screen rectangle) are ray cast in one batch
# the 12 edges of a box whose 8 corners are indexed 4 * x + 2 * y + z (bits: -/+ half-size)
_EDGES = (
    [i for i in range(8) for bit in (1, 2, 4) if not i & bit],
    [i | bit for i in range(8) for bit in (1, 2, 4) if not i & bit],
)


def ray_box(ox, oy, oz, dx, dy, dz, cs, half):
    """Ray / oriented box (yaw about y, ``cs = (cos, sin)``) intersection; ``o`` relative to the box center.

    Returns the ray parameter ``t`` (inf where missed)."""
    c, s = cs
    # local axes: x = (c, 0, -s) (lateral), y, z = (s, 0, c) (along)
    olx, olz = ox * c - oz * s, ox * s + oz * c
    dlx, dlz = dx * c - dz * s, dx * s + dz * c
    hx, hy, hz = half
    with np.errstate(divide="ignore", invalid="ignore"):
        ix, iy, iz = 1.0 / dlx, 1.0 / dy, 1.0 / dlz
        ax1, ax2 = (-hx - olx) * ix, (hx - olx) * ix
        ay1, ay2 = (-hy - oy) * iy, (hy - oy) * iy
        az1, az2 = (-hz - olz) * iz, (hz - olz) * iz
        nx, ny, nz = np.fmin(ax1, ax2), np.fmin(ay1, ay2), np.fmin(az1, az2)
        fx, fy, fz = np.fmax(ax1, ax2), np.fmax(ay1, ay2), np.fmax(az1, az2)
    tnear = np.fmax(np.fmax(nx, ny), nz)
    tfar = np.fmin(np.fmin(fx, fy), fz)
    return np.where((tnear <= tfar) & (tnear > NEAR), tnear, np.inf)


def ray_cyl(ox, oz, oy, dx, dy, dz, r, yr):
    """Ray / vertical cylinder side; ``ox, oz`` relative to the axis, ``oy`` absolute, ``yr = (y_top, y_bottom)``."""
    a = dx * dx + dz * dz
    b = ox * dx + oz * dz
    c = ox * ox + oz * oz - r * r
    disc = b * b - a * c
    ok = (disc >= 0) & (a > 1e-12)
    t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / np.where(ok, a, 1.0)
    y = oy + t * dy
    ok &= (t > NEAR) & (y >= yr[0]) & (y <= yr[1])
    return np.where(ok, t, np.inf)


def ray_sph(ox, oy, oz, dx, dy, dz, r):
    """Ray / sphere; ``o`` relative to the center."""
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - r * r
    disc = b * b - a * c
    ok = disc >= 0
    t = (-b - np.sqrt(np.where(ok, disc, 0.0))) / a
    ok &= t > NEAR
    return np.where(ok, t, np.inf)


def cast_objects(scene: Scene, K: np.ndarray, size: tuple[int, int], o, R, D32, s_cam: float, zbuf, kind, idx) -> None:
    """Nearest object hit per pixel, in place (camera at ``o`` (3,), rotation ``R`` (3, 3), path arc ``s_cam`` m).

    Primitives near the camera's arc length are culled by their bounding boxes; those with small screen rectangles
    are cast in one batch, the large ones one by one front to back. ``D32``: the ray directions as three
    ``(H, W)`` float32 arrays. Only the first ``scene.n_sorted`` primitives (default: all) are sorted by arc
    length; the rest (moving vehicles, :mod:`.traffic`) are candidates in every frame."""
    W, H = size
    ns = getattr(scene, "n_sorted", scene.s.size)
    lo, hi = np.searchsorted(scene.s[:ns], [s_cam - BEHIND, s_cam + ZFAR + 40.0])
    cand = np.arange(lo, max(hi, lo))
    if ns < scene.s.size:
        cand = np.concatenate([cand, np.arange(ns, scene.s.size)])
    if cand.size == 0:
        return
    cam = (scene.corners[cand] - o) @ R  # (N, 8, 3) camera frame
    z = cam[..., 2]
    zmin, zmax = z.min(1), z.max(1)
    keep = (zmax > NEAR) & (zmin < ZFAR)
    cand, cam, zmin = cand[keep], cam[keep], zmin[keep]
    u0, u1, v0, v1 = _screen_rects(cam, K, W, H, scene.obj[cand] > 0)  # vehicles: tight rectangles
    area = np.maximum(u1 - u0, 0) * np.maximum(v1 - v0, 0)
    small = (area > 0) & (area <= SMALL)
    _cast_small(scene, W, o, D32, zbuf, kind, idx, cand[small], u0[small], u1[small], v0[small], v1[small])
    sel = np.flatnonzero(area > SMALL)
    sel = sel[np.argsort(zmin[sel], kind="stable")]
    for j in sel.tolist():  # large rectangles one by one, front to back
        _cast_one(
            scene,
            int(cand[j]),
            (int(u0[j]), int(u1[j]), int(v0[j]), int(v1[j])),
            float(zmin[j]),
            o,
            D32,
            zbuf,
            kind,
            idx,
        )


def _screen_rects(cam: np.ndarray, K: np.ndarray, W: int, H: int, tight=None) -> tuple[np.ndarray, ...]:
    """Pixel rectangles ``u0, u1, v0, v1`` (``(N,)`` int64, end exclusive, clipped to the image, 1-2 pixel margin)
    of the part in front of the near plane of boxes with camera-frame corners ``cam`` ``(N, 8, 3)`` (m): the
    front corners and the edge / near-plane crossings. Rows where ``tight`` ``(N,)`` is set get the pixel centers
    inside the projection only (0.001 pixel margin): many small vehicle parts cost less."""
    z = cam[..., 2]
    p0, p1 = cam[:, _EDGES[0]], cam[:, _EDGES[1]]  # (N, 12, 3)
    z0, z1 = p0[..., 2], p1[..., 2]
    cross = (z0 - NEAR) * (z1 - NEAR) < 0
    w = np.where(cross, (NEAR - z0) / np.where(cross, z1 - z0, 1.0), 0.0)
    pts = np.concatenate([cam, p0 + (p1 - p0) * w[..., None]], 1)  # (N, 20, 3)
    valid = np.concatenate([z > NEAR, cross], 1)
    zz = np.maximum(pts[..., 2], NEAR)
    u = K[0, 0] * pts[..., 0] / zz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
    big = 1e9
    umin, umax = np.where(valid, u, big).min(1), np.where(valid, u, -big).max(1)
    vmin, vmax = np.where(valid, v, big).min(1), np.where(valid, v, -big).max(1)
    u0 = np.clip(np.floor(umin) - 1, 0, W).astype(np.int64)
    u1 = np.clip(np.ceil(umax) + 2, 0, W).astype(np.int64)
    v0 = np.clip(np.floor(vmin) - 1, 0, H).astype(np.int64)
    v1 = np.clip(np.ceil(vmax) + 2, 0, H).astype(np.int64)
    if tight is not None and tight.any():
        u0 = np.where(tight, np.clip(np.ceil(umin - 1e-3), 0, W), u0).astype(np.int64)
        u1 = np.where(tight, np.clip(np.floor(umax + 1e-3) + 1, 0, W), u1).astype(np.int64)
        v0 = np.where(tight, np.clip(np.ceil(vmin - 1e-3), 0, H), v0).astype(np.int64)
        v1 = np.where(tight, np.clip(np.floor(vmax + 1e-3) + 1, 0, H), v1).astype(np.int64)
    return u0, u1, v0, v1


def _cast_one(scene: Scene, k: int, rect: tuple[int, int, int, int], zmin: float, o, D32, zbuf, kind, idx) -> None:
    """Primitive ``k`` over its screen rectangle ``(u0, u1, v0, v1)``; skipped when all of it is already nearer
    than its bounding box's nearest camera z ``zmin`` (m)."""
    a0, a1, b0, b1 = rect
    zb = zbuf[b0:b1, a0:a1]
    if zmin > NEAR and zb.max() <= zmin:
        return  # fully hidden behind what is already drawn
    p = scene.prims[k]
    ox, oy, oz = (float(c) for c in o)
    Dx, Dy, Dz = D32
    dx, dy, dz = Dx[b0:b1, a0:a1], Dy[b0:b1, a0:a1], Dz[b0:b1, a0:a1]
    cx, cy, cz = p.c
    if p.type == BOX:
        t = ray_box(ox - cx, oy - cy, oz - cz, dx, dy, dz, p.cs, p.half)
    elif p.type == CYL:
        t = ray_cyl(ox - cx, oz - cz, oy, dx, dy, dz, p.r, p.y)
    else:
        t = ray_sph(ox - cx, oy - cy, oz - cz, dx, dy, dz, p.r)
    m = t < zb
    if not m.any():
        return
    zb[m] = t[m]
    kind[b0:b1, a0:a1][m] = (KBOX, KCYL, KSPH)[p.type]
    idx[b0:b1, a0:a1][m] = k


def _ray_prims(scene: Scene, k: np.ndarray, oc: np.ndarray, oy: float, dx, dy, dz) -> np.ndarray:
    """Ray parameters ``(M,)`` float32 (inf: missed) of rays ``(dx, dy, dz)`` against primitives ``k`` ``(M,)``;
    ``oc`` ``(M, 3)`` float32: the camera relative to each primitive's center, ``oy`` the camera's world y."""
    typ = scene.type[k]
    t = np.full(k.size, np.inf, np.float32)
    for ty in (BOX, CYL, SPH):
        m = np.flatnonzero(typ == ty)
        if m.size == 0:
            continue
        km, ocm = k[m], oc[m]
        if ty == BOX:
            hm = scene.half[km]
            cs = (scene.cos[km], scene.sin[km])
            t[m] = ray_box(ocm[:, 0], ocm[:, 1], ocm[:, 2], dx[m], dy[m], dz[m], cs, (hm[:, 0], hm[:, 1], hm[:, 2]))
        elif ty == CYL:
            yr = (scene.y0[km], scene.y1[km])
            t[m] = ray_cyl(ocm[:, 0], ocm[:, 2], oy, dx[m], dy[m], dz[m], scene.radius[km], yr)
        else:
            t[m] = ray_sph(ocm[:, 0], ocm[:, 1], ocm[:, 2], dx[m], dy[m], dz[m], scene.radius[km])
    return t


def _cast_small(scene: Scene, W: int, o, D32, zbuf, kind, idx, prim, u0, u1, v0, v1) -> None:
    """Primitives with small screen rectangles, all at once: one (pixel, primitive) pair per rectangle pixel."""
    if prim.size == 0:
        return
    w = u1 - u0
    n = w * (v1 - v0)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    owner = np.repeat(np.arange(prim.size), n)
    local = np.arange(int(n.sum())) - start[owner]
    pix = (v0[owner] + local // w[owner]) * W + u0[owner] + local % w[owner]
    k = prim[owner]
    dx, dy, dz = (c.ravel()[pix] for c in D32)
    oc = (o - scene.center[k]).astype(np.float32)
    t = _ray_prims(scene, k, oc, np.float32(o[1]), dx, dy, dz)
    hit = np.flatnonzero(t < ZFAR)
    if hit.size == 0:
        return
    pix, t, k = pix[hit], t[hit], k[hit]
    order = np.lexsort((t, pix))  # per pixel, nearest first
    pix, t, k = pix[order], t[order], k[order]
    first = np.ones(pix.size, bool)
    first[1:] = pix[1:] != pix[:-1]
    pix, t, k = pix[first], t[first], k[first]
    zf = zbuf.ravel()
    better = t < zf[pix]
    pix, t, k = pix[better], t[better], k[better]
    zf[pix] = t
    kind.ravel()[pix] = PRIM_KIND[scene.type[k]]
    idx.ravel()[pix] = k


def cast_ground(path: RoadPath, layout: Layout, height: float, o, D, s_cam: float, zbuf, kind):
    """Road plane, sidewalk plane and curb faces (exact up to the curb's sub-millimeter secant solve), in place.

    ``D``: ``(H, W, 3)`` float64 ray directions. Returns ``(sel, s, d, heading)``: the flat pixel indices drawn
    and their path coordinates (arc length m, lateral offset m, path heading rad), for the shading."""
    L = layout
    h, hw = height, height - L.curb
    Dy = D[..., 1]
    with np.errstate(divide="ignore"):
        t1_all = np.where(Dy > 1e-9, hw / Dy, np.inf)  # sidewalk plane (y = h - curb); the camera is at y = 0
    cand = np.flatnonzero(t1_all < zbuf)
    empty = np.zeros(0)
    if cand.size == 0:
        return cand, empty, empty, empty
    Df = D.reshape(-1, 3)
    dx, dy, dz = Df[cand, 0], Df[cand, 1], Df[cand, 2]
    ox, _, oz = (float(c) for c in o)
    _, _, th_c = path.interp(np.array([s_cam]))
    tx, tz = math.sin(th_c[0]), math.cos(th_c[0])
    t1 = t1_all.ravel()[cand]
    x1, z1 = ox + t1 * dx, oz + t1 * dz
    s1, d1, th1 = path.project(x1, z1, s_cam + (x1 - ox) * tx + (z1 - oz) * tz)
    walk = (d1 > L.d_right) | (d1 < L.d_left)
    t2 = h / dy
    x2, z2 = ox + t2 * dx, oz + t2 * dz
    s2, d2, th2 = path.project(x2, z2, s1, iters=1)
    road = (~walk) & (d2 <= L.d_right) & (d2 >= L.d_left)
    curb = (~walk) & (~road)
    t = np.where(walk, t1, t2)
    s, d, th = np.where(walk, s1, s2), np.where(walk, d1, d2), np.where(walk, th1, th2)
    if curb.any():
        ci = np.flatnonzero(curb)
        target = np.where(d2[ci] > L.d_right, L.d_right, L.d_left)
        tc, sc, thc = _solve_curb(path, ox, oz, dx[ci], dz[ci], (t1[ci], t2[ci]), (d1[ci], d2[ci]), s1[ci], target)
        t[ci], s[ci], d[ci], th[ci] = tc, sc, target, thc
    zf = zbuf.ravel()
    ok = t < zf[cand]
    sel = cand[ok]
    zf[sel] = t[ok]
    kind.ravel()[sel] = np.where(walk[ok], WALK, np.where(road[ok], ROAD, CURB))
    return sel, s[ok], d[ok], th[ok]


def _solve_curb(path: RoadPath, ox: float, oz: float, dx, dz, tab, dab, s_guess, target):
    """Where rays cross the (slightly curved) curb face at lateral offset ``target`` (m), between their sidewalk
    and road plane hits ``tab = (t_a, t_b)`` (lateral offsets ``dab``): secant steps. Returns ``t, s, heading``."""
    ta, tb = tab
    da, db = dab
    tc = ta + (tb - ta) * (target - da) / (db - da)
    sc = s_guess
    for _ in range(2):  # secant refinement on the (slightly curved) curb face
        xc, zc = ox + tc * dx, oz + tc * dz
        sc, dc, thc = path.project(xc, zc, sc, iters=1)
        tc = np.clip(tc + (tb - ta) * (target - dc) / (db - da), ta, tb)
    xc, zc = ox + tc * dx, oz + tc * dz
    sc, dc, thc = path.project(xc, zc, sc, iters=1)
    return tc, sc, thc

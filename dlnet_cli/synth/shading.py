"""Deferred shading of a cast frame: materials (asphalt with lane markings, paving, curbs, facades with bricks and
windows, hedges, car cabins, poles, trunks, crowns), Lambert + ambient lighting with a fixed sun, and the sky.

Every color is a function of the world position and the surface only (world-anchored textures, filtered by the
pixel footprint): the same point looks the same from every frame. Colors are float32 RGB in [0, 1] until the
final :func:`to_uint8`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dlnet_cli.synth.layout import Layout
from dlnet_cli.synth.light import Light, draw_light, haze, lit, mover_shadow_masks, sky_color
from dlnet_cli.synth.materials import curb_v2, median, paint_round, paint_scenery, road_marks, shop_windows, walk_v2
from dlnet_cli.synth.materials import paving as _paving
from dlnet_cli.synth.photos import PhotoTexture, tint
from dlnet_cli.synth.raycast import CURB, KBOX, KCYL, KSPH, ROAD, SKY, WALK
from dlnet_cli.synth.scene import M_BUILDING, M_CABIN, M_CROWN, M_FOLIAGE, M_GRASS, M_HEDGE, Scene
from dlnet_cli.synth.textures import Noise, along, band, footprint, footprint_size, pulses, pulses_v, take
from dlnet_cli.synth.vehicles import paint_vehicles

_WHITE_PAINT = (0.88, 0.88, 0.86)
_YELLOW_PAINT = (0.85, 0.68, 0.15)


def f32(*v: float) -> np.ndarray:
    """A float32 vector."""
    return np.array(v, np.float32)


def to_uint8(img: np.ndarray) -> np.ndarray:
    """Float RGB in [0, 1] -> uint8 (rounded, clipped)."""
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


@dataclass
class Look:
    """The palette and light of a drive (RGB float32 in [0, 1]; the sun is a unit world direction, y down)."""

    tex: Noise
    asphalt: np.ndarray  # (3,)
    concrete: np.ndarray  # (3,) sidewalks and curbs
    slab: tuple[float, float]  # sidewalk slab size along / across the road (m)
    sun: np.ndarray  # (3,) float64, towards the sun
    ambient: float  # ambient share of the lighting
    sky_h: np.ndarray  # (3,) sky at the horizon
    sky_z: np.ndarray  # (3,) sky at the zenith
    light: Light | None = None  # v2 light (sun / sky / clouds / haze / shadows, light.py); None: the v1 light


def build_look(rng: np.random.Generator, light_rng: np.random.Generator | None = None) -> Look:
    """Random textures, palette and sun (draws from ``rng`` in a fixed order); with ``light_rng`` (the LIGHT
    generator) the light and sky are then redrawn from it (:func:`~dlnet_cli.synth.light.draw_light`)."""
    tex = Noise(rng)
    g = rng.uniform(0.2, 0.34)
    asphalt = np.array([g, g, g]) * rng.uniform(0.93, 1.07, 3)
    concrete = np.array([1.0, 1.0, 1.0]) * rng.uniform(0.5, 0.66) * rng.uniform(0.95, 1.05, 3)
    slab = (rng.uniform(0.8, 1.6), rng.uniform(0.8, 1.6))
    az = rng.uniform(0, 2 * np.pi)
    el = rng.uniform(0.5, 1.1)
    sun = np.array([math.cos(el) * math.sin(az), -math.sin(el), math.cos(el) * math.cos(az)])
    ambient = rng.uniform(0.4, 0.55)
    sky_h = np.array([0.78, 0.84, 0.92]) * rng.uniform(0.9, 1.05)
    sky_z = np.array([0.32, 0.52, 0.86]) * rng.uniform(0.85, 1.1)
    c32 = np.float32
    look = Look(
        tex,
        asphalt.astype(c32),
        concrete.astype(c32),
        slab,
        sun / np.linalg.norm(sun),
        ambient,
        sky_h.astype(c32),
        sky_z.astype(c32),
    )
    if light_rng is not None:
        look.light = draw_light(light_rng, look)
    return look


@dataclass
class _Frame:
    """What the casts left for one frame, flattened over the ``H * W`` pixels."""

    o: np.ndarray  # (3,) camera center (m)
    D: np.ndarray  # (H*W, 3) float64 world ray directions (camera z = 1)
    D32: list  # 3 x (H*W,) float32 ray direction components
    z: np.ndarray  # (H*W,) float32 hit depth (m)
    idx: np.ndarray  # (H*W,) primitive hit
    du: tuple  # d(ray)/d(pixel column), world
    dv: tuple  # d(ray)/d(pixel row)
    gpos: np.ndarray  # (H*W,) position of the pixel in the ground pass arrays (-1: none)
    ground: tuple  # (sel, s, d, heading) from cast_ground

    def rays(self, g: np.ndarray) -> tuple[np.ndarray, tuple]:
        """Depth ``t`` and float32 direction ``(dx, dy, dz)`` of pixels ``g``."""
        return self.z[g], (self.D32[0][g], self.D32[1][g], self.D32[2][g])


def shade(
    look: Look, scene: Scene, layout: Layout, height: float, K, o, R, D, D32, zbuf, kind, idx, ground
) -> np.ndarray:
    """RGB ``(H, W, 3)`` uint8 of a cast frame (``zbuf``, ``kind``, ``idx`` ``(H, W)``, ``ground`` from
    :func:`~dlnet_cli.synth.raycast.cast_ground`; camera at ``o``, rotation ``R``, ray directions ``D``)."""
    H, W = zbuf.shape
    f = K[0, 0]
    kf = kind.ravel()
    gsel = ground[0]
    gpos = np.full(H * W, -1, np.int64)
    gpos[gsel] = np.arange(gsel.size)
    fr = _Frame(
        o=o,
        D=D.reshape(-1, 3),
        D32=[c.ravel() for c in D32],
        z=zbuf.ravel(),
        idx=idx.ravel(),
        du=tuple((R[:, 0] / f).tolist()),
        dv=tuple((R[:, 1] / K[1, 1]).tolist()),
        gpos=gpos,
        ground=ground,
    )
    img = np.empty((H * W, 3), np.float32)
    sky = np.flatnonzero(kf == SKY)
    if sky.size:
        img[sky] = _sky(look, fr.D[sky])
    movers = _mover_shadows(look, scene, layout, height, (o, R, K, (W, H)))
    for kd in (ROAD, WALK, CURB, KBOX, KCYL, KSPH):
        g = np.flatnonzero(kf == kd)
        if g.size == 0:
            continue
        if kd in (ROAD, WALK, CURB):
            col, n = _ground_color(fr, look, layout, kd, g)
        else:
            col, n = _object_color(fr, look, scene, height - layout.curb, kd, g)
        img[g] = _lit(look, col, n, _ground_shadow(look, fr, g, movers, kd) if kd in (ROAD, WALK) else None)
    _atmosphere(look, fr, img, kf)
    return to_uint8(img.reshape(H, W, 3))


def _sky(look: Look, ds: np.ndarray) -> np.ndarray:
    """Sky color ``(N, 3)``: a gradient over the world elevation of the rays ``ds`` ``(N, 3)`` (a direction:
    consistent at infinity); with the v2 light also the sun glow and clouds (:func:`~.light.sky_color`)."""
    if look.light is not None:
        return sky_color(look, look.light, ds)
    elev = np.clip(-ds[:, 1] / np.sqrt(np.einsum("ij,ij->i", ds, ds)) * 2.5, 0.0, 1.0)
    elev = elev.astype(np.float32)[:, None]
    return look.sky_h * (1.0 - elev) + look.sky_z * elev


def _lit(look: Look, col: np.ndarray, n: tuple, shadow: np.ndarray | None = None) -> np.ndarray:
    """Lambert + ambient lighting of colors ``col`` ``(N, 3)`` with unit normals ``n`` (tuple of arrays / scalars);
    the v2 light is colored and ``shadow`` ``(N,)`` (1: sun blocked) dims its sun term (:func:`~.light.lit`)."""
    if look.light is not None:
        return lit(look.light, look.sun, col, n, shadow)
    sun, amb = tuple(look.sun.tolist()), float(look.ambient)
    lam = np.maximum(n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2], 0.0)
    light = amb + (1.0 - amb) * 1.1 * lam
    return col * (light[:, None] if np.ndim(light) else light)


def _mover_shadows(look: Look, scene: Scene, layout: Layout, height: float, cam: tuple) -> list | None:
    """The moving vehicles' shadows on the road plane as seen by ``cam = (o, R, K, (W, H))``
    (:func:`~.light.mover_shadow_masks`; the sidewalks use it too: vehicle shadows reach them rarely and a curb
    height off) when the v2 light casts shadows, else ``None``."""
    if look.light is None or look.light.shadow is None:
        return None
    return mover_shadow_masks(scene, look.sun, (height,), cam)


def _ground_shadow(look: Look, fr: _Frame, g: np.ndarray, movers: list | None = None, kd: int = ROAD):
    """Cast shadow ``(N,)`` float32 in [0, 1] on ground pixels ``g`` of kind ``kd`` (the v2 light's static
    :class:`~.light.ShadowMap`, filtered by the pixel footprint along the ray, and the frame's ``movers`` masks),
    or ``None`` without one."""
    sm = look.light.shadow if look.light is not None else None
    if sm is None:
        return None
    t, (dx, dy, dz) = fr.rays(g)
    x, z = np.float32(fr.o[0]) + t * dx, np.float32(fr.o[2]) + t * dz  # float32: ~0.1 mm at 1 km, cells are 0.1 m
    fp = t * np.float32(look.light.pix) / np.maximum(np.abs(dy), np.float32(1e-3))  # along-ray footprint (m)
    out = sm.lookup(x, 0 if kd == ROAD else 1, z, fp)  # the road plane, the sidewalk plane
    if movers is not None:
        out = np.maximum(out, movers[0][g] * np.float32(1.0 / 255.0))
    return out


def _atmosphere(look: Look, fr: _Frame, img: np.ndarray, kf: np.ndarray) -> None:
    """The v2 light's haze over every surface pixel of ``img`` ``(H*W, 3)``, in place (no-op for the v1 light)."""
    if look.light is None or not math.isfinite(look.light.haze_m):
        return
    sel = np.flatnonzero(kf != SKY)
    if sel.size:
        t, (dx, dy, dz) = fr.rays(sel)
        haze(look.light, img, t * np.sqrt(dx * dx + dy * dy + dz * dz), sel)


def _ground_color(fr: _Frame, look: Look, layout: Layout, kd: int, g: np.ndarray) -> tuple[np.ndarray, tuple]:
    """Color ``(N, 3)`` and normal of road / sidewalk / curb pixels ``g`` (path coordinates from the ground pass)."""
    t, dvec = fr.rays(g)
    _, gs, gd, gth = fr.ground
    q = fr.gpos[g]
    s, d, th = gs[q], gd[q].astype(np.float32), gth[q].astype(np.float32)
    cth, sth = np.cos(th), np.sin(th)
    e_d, e_s = (cth, 0.0, -sth), (sth, 0.0, cth)  # across / along the road
    ox, oy, oz = (float(c) for c in fr.o)
    t64 = t.astype(np.float64)
    px, py, pz = ox + t64 * fr.D[g, 0], oy + t * dvec[1], oz + t64 * fr.D[g, 2]  # world x, z in float64
    if kd == CURB:
        side = np.sign(d)
        n = (-side * cth, 0.0, side * sth)
    else:
        n = (0.0, -1.0, 0.0)
    a, b = footprint(t, dvec, n, fr.du, fr.dv)
    fp = footprint_size(a, b)
    if kd == ROAD:
        col = _asphalt(look, layout, px, pz, s, d, along(a, b, e_d), along(a, b, e_s), fp)
    elif kd == WALK:
        fd, fs = along(a, b, e_d), along(a, b, e_s)
        v1 = layout.scene == "street"
        col = _paving(look, px, pz, s, d, fd, fs, fp) if v1 else walk_v2(look, layout, px, pz, s, d, fd, fs, fp)
    else:
        fine = look.tex.sample(s + 7.0, py, fp, 0.02)
        col = curb_v2(look, layout, look.concrete * 1.2 * (0.75 + 0.5 * fine[:, :1]), fine)
    if isinstance(look.tex, PhotoTexture):  # the photographs' colour (photos.py)
        col = col * tint(look.tex, px, pz, fp, 0.05)
    return col, n


def _asphalt(look: Look, L: Layout, px, pz, s, d, fd, fs, fp) -> np.ndarray:
    """Asphalt with the dashed center line and the edge lines; ``fd``, ``fs``: footprint across / along (m)."""
    fine = look.tex.sample(px, pz, fp, 0.02)
    coarse = look.tex.sample(px + 311.0, pz + 97.0, fp, 0.3)
    grain = (0.55 + 0.9 * fine[:, 0]) * (0.75 + 0.5 * coarse[:, 1])
    col = look.asphalt * grain[:, None]
    w = 0.5 * L.line_width
    cl = band(d, L.center_line - w, L.center_line + w, fd) * pulses(s, L.dash_period, L.dash_len, fs)
    el = np.zeros_like(d)
    for c in L.edge_lines:
        el += band(d, c - 0.8 * w, c + 0.8 * w, fd)
    if L.scene != "street":
        cl, el = road_marks(L, s, d, fd, fs, cl, el)
    wear = 0.8 + 0.3 * fine[:, 2:3]
    paint_c = f32(*_YELLOW_PAINT) if L.yellow_center else f32(*_WHITE_PAINT)
    cl, el = cl[:, None], np.minimum(el, 1.0)[:, None]
    col = col * (1.0 - cl) + paint_c * wear * cl
    col = col * (1.0 - el) + f32(*_WHITE_PAINT) * wear * el
    return col if L.median is None else median(look, L, col, px, pz, d, fd, fp)


def _box_face(lx, ry, lz, half, cyw, syw):
    """The face of each box hit (the local coordinate on the boundary, ``|l| / half-size = 1``): world normal,
    horizontal face coordinate ``u`` (m), its world direction, and whether it is the top / bottom face."""
    q = np.stack([np.abs(lx) / half[:, 0], np.abs(ry) / half[:, 1], np.abs(lz) / half[:, 2]], 1)
    axis = np.argmax(q, axis=1)
    sgn = np.sign(np.where(axis == 0, lx, np.where(axis == 1, ry, lz)))
    ax0, ax1, ax2 = axis == 0, axis == 1, axis == 2
    n = (
        sgn * np.where(ax0, cyw, np.where(ax2, syw, 0.0)),
        np.where(ax1, sgn, 0.0),
        sgn * np.where(ax0, -syw, np.where(ax2, cyw, 0.0)),
    )
    u_face = np.where(ax0, lz, lx)
    e_u = (np.where(ax0, syw, cyw), 0.0, np.where(ax0, cyw, -syw))
    return n, u_face, e_u, ax1


def _object_color(fr: _Frame, look: Look, scene: Scene, walk_y: float, kd: int, g: np.ndarray):
    """Color ``(N, 3)`` and normal of box / cylinder / sphere pixels ``g``; ``walk_y``: the sidewalk plane y (m)."""
    t, (dx, dy, dz) = fr.rays(g)
    pid = fr.idx[g]
    oc = (fr.o - scene.center[pid]).astype(np.float32)
    rx = oc[:, 0] + t * dx  # position relative to the primitive center
    ry = oc[:, 1] + t * dy
    rz = oc[:, 2] + t * dz
    cyw, syw = scene.cos[pid], scene.sin[pid]
    lx = rx * cyw - rz * syw  # local lateral coordinate
    lz = rx * syw + rz * cyw  # local along-road coordinate
    if kd == KBOX:
        n, u_face, e_u, top = _box_face(lx, ry, lz, scene.half[pid], cyw, syw)
    else:
        rr = scene.radius[pid]
        n = (rx / rr, 0.0, rz / rr) if kd == KCYL else (rx / rr, ry / rr, rz / rr)
        # around the vertical axis, the texture seam faces away from the road
        u_face = np.arctan2(lz, -scene.side[pid] * lx) * rr
        e_u = (-n[2], 0.0, n[0])
    a, b = footprint(t, (dx, dy, dz), n, fr.du, fr.dv)
    fp = footprint_size(a, b)
    py = float(fr.o[1]) + t * dy
    elev_m = walk_y - py  # height above the sidewalk
    fine = look.tex.sample(u_face + 31.0 * pid, elev_m + 13.0 * (pid % 7), fp, 0.03)
    mat, base = scene.mat[pid], scene.color[pid]
    if kd == KBOX:
        return _box_color(scene.param, pid, mat, base, fine, (a, b), e_u, u_face, elev_m, top), n
    return _round_color(mat, base, fine), n


def _round_color(mat, base, fine) -> np.ndarray:
    """Cylinders and spheres ``(N, 3)``: poles and trunks (plain), tree crowns (two-tone foliage)."""
    col = base * (0.5 + 1.0 * fine[:, :1])
    cr = mat == M_CROWN
    col[cr] = base[cr] * (0.35 + 1.3 * fine[cr, :1]) * (0.8 + 0.4 * fine[cr, 1:2])
    for m in (M_GRASS, M_FOLIAGE):  # hills, forest crowns (materials.py)
        g = np.flatnonzero(mat == m)
        if g.size:
            col[g] = paint_round(m, base[g], fine[g])
    return col


def _box_color(param, pid, mat, base, fine, ab, e_u, u_face, elev_m, top) -> np.ndarray:
    """Boxes ``(N, 3)``: buildings (:func:`_facade`), hedges, car bodies (plain), cabins (dark glass, painted roof).

    ``param``: :attr:`Scene.param`, ``pid`` the primitives hit, ``ab`` the pixel footprint, ``e_u`` / ``u_face`` /
    ``elev_m``: the face's horizontal direction and face coordinates (m), ``top``: on the top face."""
    col = base * (0.75 + 0.5 * fine[:, :1])
    bm = np.flatnonzero(mat == M_BUILDING)
    if bm.size:
        a, b = take(ab[0], bm), take(ab[1], bm)
        fu, fv = along(a, b, take(e_u, bm)), np.abs(a[1]) + np.abs(b[1])
        col[bm] = _facade(col[bm], base[bm], fine[bm], param[pid[bm]], fu, fv, u_face[bm], elev_m[bm], top[bm])
    hm = mat == M_HEDGE
    col[hm] = base[hm] * (0.4 + 1.2 * fine[hm, :1])
    cm = (mat == M_CABIN) & ~top
    col[cm] = f32(0.08, 0.1, 0.13) * (0.8 + 0.6 * fine[cm, 1:2]) + 0.1 * base[cm]
    paint_vehicles(col, mat, base, fine, top)  # M_BODY .. M_BUMPER (vehicles.py)
    paint_scenery(col, mat, base, fine, top, u_face, elev_m, ab, e_u)  # M_ROOF .. M_FOLIAGE (materials.py)
    return col


def _facade(col, base, fine, pp, fu, fv, u_face, ev, top) -> np.ndarray:
    """Building colors ``(N, 3)``: mortar lines (bricks), windows on the walls, a darker roof.

    ``pp`` ``(N, 10)``: the building parameters (:attr:`Scene.param`); ``fu``, ``fv``: the pixel footprint (m)
    along the face's horizontal / vertical; ``u_face`` / ``ev``: face coordinates (m) along it / above the
    sidewalk; ``top``: the pixel is on the top face."""
    mortar = pulses(ev, 0.075, 0.012, fv) * pp[:, 6]
    cb = col * (1.0 - 0.3 * mortar[:, None])
    wu = pulses_v(u_face + pp[:, 4], pp[:, 0], pp[:, 1], fu)
    lo = pp[:, 2] * 0.9  # windows from the first floor up; has_windows 3 (houses): from the ground floor
    v2 = pp[:, 5] > 1.5  # has_windows: 0 none, 1 windows, 2 windows + shop windows, 3 windows on every floor
    if v2.any():
        lo = np.where(pp[:, 5] > 2.5, 0.0, lo)
    wv = pulses_v(ev - 0.9, pp[:, 2], pp[:, 3], fv) * band(ev, lo, np.inf, fv)
    win = (wu * wv * np.minimum(pp[:, 5], 1.0) * ~top)[:, None]
    cb = cb * (1.0 - win) + pp[:, 7:10] * (0.8 + 0.5 * fine[:, 1:2]) * win
    if v2.any():
        cb = shop_windows(cb, pp, fu, fv, u_face, ev, fine, top)
    cb[top] = base[top] * 0.5 * (0.8 + 0.4 * fine[top, :1])
    return cb

"""Materials of the v2 scenery (called by :mod:`.shading`): the ground beyond the curbs (sidewalk paving, grass,
fields, asphalt patches), v2 lane markings and grass medians, shop windows, and the scenery primitives (roofs,
fences, guard rails, concrete, grass, foliage).

Every color is a function of the world point and the surface only (world-anchored; path coordinates ``s``, ``d``
or face coordinates in meters) and box-filtered by the pixel footprint (``fd``, ``fs``: across / along the road;
``fu``, ``fv``: along a face's horizontal / vertical; ``fp``: isotropic, all meters). Colors are float32 RGB
``(N, 3)`` in [0, 1]; ``fine`` is the ``(N, 3)`` noise (or photo detail) sample of the surface.
"""

from __future__ import annotations

import numpy as np

from dlnet_cli.synth.layout import CENTER_DASHED, CENTER_DOUBLE, G_ASPHALT, G_FIELD, G_GRASS, G_PAVING, Layout
from dlnet_cli.synth.scene import M_CONCRETE, M_FENCE, M_FOLIAGE, M_GRASS, M_RAIL, M_ROOF
from dlnet_cli.synth.textures import along, band, pulses, pulses_v, take

# field variants (Patches var of G_FIELD): plowed soil, green crop rows, ripe grain, meadow
_FIELD_BASE = np.array([[0.36, 0.27, 0.19], [0.33, 0.26, 0.17], [0.70, 0.60, 0.32], [0.34, 0.46, 0.18]], np.float32)
_FIELD_ROW = np.array([[0.22, 0.16, 0.11], [0.20, 0.38, 0.12], [0.56, 0.46, 0.22], [0.30, 0.42, 0.16]], np.float32)
_FIELD_PERIOD = np.array([0.8, 0.75, 0.3, 1.0], np.float32)  # row spacing (m)
_FIELD_WIDTH = np.array([0.35, 0.45, 0.12, 0.0], np.float32)  # row width (m)
_FIELD_ACROSS = np.array([False, True, False, False])  # rows across the road (else along it)
_DRY = np.array([0.42, 0.38, 0.22], np.float32)


def f32(*v: float) -> np.ndarray:
    """A float32 vector."""
    return np.array(v, np.float32)


def paving(look, px, pz, s, d, fd, fs, fp) -> np.ndarray:
    """Sidewalk concrete slabs with joints (``look``: the drive's :class:`~.shading.Look`)."""
    fine = look.tex.sample(px + 53.0, pz + 17.0, fp, 0.025)
    joint = 1.0 - (1.0 - pulses(s, look.slab[0], 0.03, fs)) * (1.0 - pulses(d, look.slab[1], 0.03, fd))
    return look.concrete * ((0.7 + 0.6 * fine[:, 0]) * (1.0 - 0.45 * joint))[:, None]


def _grass(look, L: Layout, px, pz, fp) -> np.ndarray:
    """Grass with fine blades, coarse patchiness and dry spots."""
    fine = look.tex.sample(px + 71.0, pz + 29.0, fp, 0.03)
    coarse = look.tex.sample(px + 7.0, pz + 211.0, fp, 0.4)
    col = np.asarray(L.grass, np.float32) * ((0.55 + 0.9 * fine[:, :1]) * (0.7 + 0.6 * coarse[:, 1:2]))
    dry = np.clip((coarse[:, 2:3] - 0.55) * 4.0, 0.0, 1.0) * 0.6
    return col * (1.0 - dry) + _DRY * (0.6 + 0.8 * fine[:, 1:2]) * dry


def _plain_asphalt(look, px, pz, fp) -> np.ndarray:
    """Asphalt without markings (cross streets, driveways)."""
    fine = look.tex.sample(px + 17.0, pz + 331.0, fp, 0.02)
    coarse = look.tex.sample(px + 311.0, pz + 97.0, fp, 0.3)
    return look.asphalt * ((0.55 + 0.9 * fine[:, :1]) * (0.75 + 0.5 * coarse[:, 1:2]))


def _field(look, px, pz, s, dd, fd, fs, fp, var) -> np.ndarray:
    """Field rows of variant ``var`` ``(N,)`` (0 plowed, 1 green rows, 2 grain, 3 meadow), rows along or across."""
    fine = look.tex.sample(px + 143.0, pz + 59.0, fp, 0.03)
    across = _FIELD_ACROSS[var]
    row = pulses_v(np.where(across, s, dd), _FIELD_PERIOD[var], _FIELD_WIDTH[var], np.where(across, fs, fd))
    row = row.astype(np.float32)[:, None]
    col = _FIELD_BASE[var] * (1.0 - row) + _FIELD_ROW[var] * row
    return col * (0.65 + 0.7 * fine[:, :1]) * (0.85 + 0.3 * fine[:, 2:3])


def walk_v2(look, L: Layout, px, pz, s, d, fd, fs, fp) -> np.ndarray:
    """Ground beyond the curbs of a v2 layout: ``walk_mat`` out to the sidewalk / verge width, ``far_mat`` beyond,
    :class:`~.layout.Patches` on top, blended by their footprint coverage."""
    n = s.size
    right = d > 0
    dd = np.abs(d) - np.where(right, L.d_right, -L.d_left)  # meters beyond the curb
    near = band(dd, -1.0, np.where(right, L.walk_right, L.walk_left), fd).astype(np.float32)
    w = {m: np.zeros(n, np.float32) for m in (G_PAVING, G_GRASS, G_FIELD, G_ASPHALT)}
    w[L.walk_mat] += near
    w[L.far_mat] += 1.0 - near
    var = np.zeros(n, np.int64)
    for side, m in ((1.0, right), (-1.0, ~right)):
        sel = np.flatnonzero(m)
        cover, mat, v = L.patches.lookup(side, s[sel], dd[sel], fs[sel], fd[sel])
        hit = cover > 0
        sel, cover, mat = sel[hit], cover[hit], mat[hit]
        var[sel] = v[hit]
        for k in w:
            w[k][sel] *= 1.0 - cover
        for k in np.unique(mat).tolist():
            w[k][sel[mat == k]] += cover[mat == k]
    col = np.zeros((n, 3), np.float32)
    for k, wk in w.items():
        g = np.flatnonzero(wk > 1e-4)
        if g.size == 0:
            continue
        if k == G_PAVING:
            c = paving(look, px[g], pz[g], s[g], d[g], fd[g], fs[g], fp[g])
        elif k == G_GRASS:
            c = _grass(look, L, px[g], pz[g], fp[g])
        elif k == G_FIELD:
            c = _field(look, px[g], pz[g], s[g], dd[g], fd[g], fs[g], fp[g], var[g])
        else:
            c = _plain_asphalt(look, px[g], pz[g], fp[g])
        col[g] += wk[g, None] * c
    return col


def road_marks(L: Layout, s, d, fd, fs, cl, el):
    """v2 lane markings: the center line by ``L.center_style`` (replacing ``cl``, the v1 dashed one) and the dashed
    lane lines added to the white coverage ``el``. Returns ``(cl, el)``, coverages in [0, 1]."""
    w = 0.5 * L.line_width
    if L.center_style == CENTER_DOUBLE:
        c = L.center_line
        cl = band(d, c - 0.1 - 2 * w, c - 0.1, fd) + band(d, c + 0.1, c + 0.1 + 2 * w, fd)
    elif L.center_style != CENTER_DASHED:
        cl = np.zeros_like(d)
    for c in L.lane_lines:
        el = el + band(d, c - 0.8 * w, c + 0.8 * w, fd) * pulses(s, L.dash_period, L.dash_len, fs)
    return cl, el


def median(look, L: Layout, col, px, pz, d, fd, fp) -> np.ndarray:
    """A grass median over ``L.median`` (lateral meters) blended into the road colors ``col``, in place."""
    wm = band(d, L.median[0], L.median[1], fd).astype(np.float32)
    g = np.flatnonzero(wm > 1e-4)
    if g.size:
        col[g] = col[g] * (1.0 - wm[g, None]) + _grass(look, L, px[g], pz[g], fp[g]) * wm[g, None]
    return col


def curb_v2(look, L: Layout, col, fine) -> np.ndarray:
    """Curb faces of a v2 layout: the concrete ``col`` (city, residential) or a dark asphalt edge (grass verges)."""
    if L.walk_mat != G_GRASS:
        return col
    return look.asphalt * (0.5 + 0.5 * fine[:, :1])


def shop_windows(cb, pp, fu, fv, u_face, ev, fine, top) -> np.ndarray:
    """Ground-floor shop windows (wide panes between 0.7 m pillars, under a sign band) on buildings with
    ``has_windows == 2`` (:attr:`Scene.param` column 5), in place; ``ev``: meters above the sidewalk."""
    g = np.flatnonzero((pp[:, 5] > 1.5) & (pp[:, 5] < 2.5) & ~top & (ev - 0.5 * fv < 0.9 * pp[:, 2]))
    if g.size == 0:
        return cb
    p, e = pp[g], ev[g]
    top_glass = 0.9 * p[:, 2] - 0.45
    period = 2.0 * p[:, 0]
    wu = pulses_v(u_face[g] + p[:, 4], period, period - 0.7, fu[g])
    glass = (wu * band(e, 0.45, top_glass, fv[g]))[:, None]
    sign = band(e, top_glass + 0.05, top_glass + 0.4, fv[g])[:, None]
    inside = f32(0.30, 0.27, 0.22) * (0.5 + 0.9 * fine[g, 1:2])
    sign_col = np.clip(1.0 - 0.8 * p[:, 7:10] * 4.0, 0.05, 0.95)
    c = cb[g] * (1.0 - glass) + inside * glass
    cb[g] = c * (1.0 - sign) + sign_col * sign
    return cb


def paint_scenery(col, mat, base, fine, top, u_face, elev_m, ab, e_u) -> None:
    """Box scenery materials, in place: roofs (tile rows), board fences, guard rails (W-beam ridges), concrete
    (formwork joints), grass, foliage. ``ab``: the pixel footprint, ``e_u``: the face's horizontal direction."""

    def fu(g):
        return along(take(ab[0], g), take(ab[1], g), take(e_u, g))

    def fv(g):
        return np.abs(ab[0][1][g]) + np.abs(ab[1][1][g])

    for m in (M_ROOF, M_FENCE, M_RAIL, M_CONCRETE, M_GRASS, M_FOLIAGE):
        g = np.flatnonzero(mat == m)
        if g.size == 0:
            continue
        b, f = base[g], fine[g]
        if m == M_ROOF:
            rows = np.where(top[g], 0.0, pulses(elev_m[g], 0.3, 0.05, fv(g)))[:, None]
            col[g] = b * (0.7 + 0.6 * f[:, :1]) * (1.0 - 0.4 * rows)
        elif m == M_FENCE:
            joints = np.where(top[g], 0.0, pulses(u_face[g], 0.12, 0.02, fu(g)))[:, None]
            col[g] = b * (0.75 + 0.5 * f[:, :1]) * (1.0 - 0.45 * joints)
        elif m == M_RAIL:
            ridge = pulses(elev_m[g], 0.155, 0.06, fv(g))[:, None]
            col[g] = b * (0.8 + 0.4 * f[:, :1]) * (0.75 + 0.4 * ridge)
        elif m == M_CONCRETE:
            joints = np.where(top[g], 0.0, pulses(u_face[g], 6.0, 0.03, fu(g)))[:, None]
            col[g] = b * (0.8 + 0.4 * f[:, :1]) * (0.9 + 0.2 * f[:, 1:2]) * (1.0 - 0.35 * joints)
        else:
            col[g] = paint_round(m, b, f)


def paint_round(m: int, base, fine) -> np.ndarray:
    """Grass (``M_GRASS``: hills, embankments) and foliage (``M_FOLIAGE``: forest edges, blotchy) colors."""
    if m == M_GRASS:  # low contrast: the noise tile (7.7 m) would show as bands on a 100 m hill
        return base * (0.8 + 0.4 * fine[:, :1]) * (0.9 + 0.2 * fine[:, 1:2])
    return base * (0.3 + 1.4 * fine[:, :1]) * (0.7 + 0.6 * fine[:, 1:2])

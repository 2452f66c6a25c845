"""Roadside structures of the v2 scene types, as groups of primitives on a :class:`~dlnet_cli.synth.scene._Builder`:
houses with roofs, fences, guard rails, concrete barriers, overpasses, tree lines, hills and utility poles.

Positions are path coordinates: arc length ``s`` (m), lateral offset ``d`` (m, + = right); heights are world ``y``
(m, down): ``h`` the road plane, ``ground`` the plane beyond the curbs. Long structures (fences, rails, barriers) are
chains of straight boxes at most ``seg`` m long, so that they follow the road's curves.
"""

from __future__ import annotations

import math

import numpy as np

from dlnet_cli.synth.scene import (
    M_BUILDING,
    M_CONCRETE,
    M_CROWN,
    M_FENCE,
    M_FOLIAGE,
    M_GRASS,
    M_HEDGE,
    M_POLE,
    M_RAIL,
    M_ROOF,
    M_TRUNK,
    _Builder,
)

ROOF_PALETTE = np.array(
    [[0.55, 0.25, 0.18], [0.24, 0.24, 0.26], [0.38, 0.26, 0.18], [0.30, 0.33, 0.38], [0.48, 0.16, 0.12]]
)
WALL_PALETTE = np.array(
    [[0.86, 0.84, 0.78], [0.80, 0.74, 0.58], [0.66, 0.70, 0.74], [0.72, 0.60, 0.50], [0.62, 0.42, 0.32]]
)
FENCE_PALETTE = np.array([[0.86, 0.86, 0.84], [0.48, 0.34, 0.22], [0.36, 0.36, 0.34]])
GALVANIZED = np.array([0.62, 0.64, 0.66])
CONCRETE = np.array([0.66, 0.65, 0.62])


def chain(b: _Builder, s0: float, s1: float, d: float, half_d: float, y: tuple[float, float], mat: int, col, seg):
    """A run of straight boxes from arc length ``s0`` to ``s1`` (m) centered at lateral ``d``, lateral half-size
    ``half_d`` (m), spanning ``y = (y_top, y_bottom)`` (m); pieces at most ``seg`` m long."""
    n = max(1, math.ceil((s1 - s0) / seg))
    step = (s1 - s0) / n
    for i in range(n):
        # 2 cm overlap between pieces: no cracks on the outside of curves
        b.box(s0 + (i + 0.5) * step, d, (half_d, 0.5 * step + 0.02), y[0], y[1], mat, col)


def house(b: _Builder, rng: np.random.Generator, s: float, side: float, front: float, ground: float, h: float):
    """A one- or two-storey house centered at arc length ``s`` (m) whose front wall is ``front`` m from the path on
    ``side``, with a stepped gable (or hip) roof; returns ``(length along the road, depth)`` (m)."""
    length, depth = rng.uniform(8.0, 13.0), rng.uniform(7.0, 11.0)
    floors = 1 + int(rng.random() < 0.6)
    floor = rng.uniform(2.7, 3.1)
    wall = floors * floor + rng.uniform(0.3, 0.8)
    color = np.clip(WALL_PALETTE[rng.integers(len(WALL_PALETTE))] * rng.uniform(0.9, 1.1, 3), 0, 1)
    extra = dict(
        win_sp=rng.uniform(2.6, 3.6),
        win_w=rng.uniform(0.9, 1.4),
        floor=floor,
        win_h=rng.uniform(1.1, 1.4),
        win_col=np.array([0.14, 0.17, 0.22]) * rng.uniform(0.7, 1.4),
        brick=bool(rng.random() < 0.3),
        uoff=rng.uniform(0, 100),
        has_windows=3.0,  # windows on every floor (shading._facade)
    )
    dc = side * (front + 0.5 * depth)
    b.box(s, dc, (0.5 * depth, 0.5 * length), ground - wall, h + 0.3, M_BUILDING, color, extra)
    roof_col = np.clip(ROOF_PALETTE[rng.integers(len(ROOF_PALETTE))] * rng.uniform(0.85, 1.15), 0, 1)
    kind = int(rng.integers(3))  # 0: ridge along the road, 1: gable facing the road, 2: hip roof
    rise, oh, tiers = rng.uniform(1.6, 3.2), rng.uniform(0.25, 0.5), 4
    for j in range(tiers):
        f = 1.0 - j / tiers
        hd, hl = 0.5 * depth + oh, 0.5 * length + oh
        if kind in (0, 2):
            hd *= f
        if kind in (1, 2):
            hl *= f
        y1 = ground - wall - j * rise / tiers
        b.box(s, dc, (hd, hl), y1 - rise / tiers, y1 + (0.05 if j == 0 else 0.0), M_ROOF, roof_col)
    if rng.random() < 0.4:  # chimney
        top = ground - wall - rise - 0.8
        b.box(
            s + 0.25 * length, dc, (0.3, 0.3), top, ground - wall, M_BUILDING, color * 0.8, extra | {"has_windows": 0}
        )
    return length, depth


def fence(b: _Builder, rng: np.random.Generator, s0: float, s1: float, d: float, ground: float, seg: float) -> None:
    """A board fence (``M_FENCE``) or a hedge (``M_HEDGE``) from ``s0`` to ``s1`` (m) at lateral ``d``."""
    if rng.random() < 0.6:
        col = np.clip(FENCE_PALETTE[rng.integers(len(FENCE_PALETTE))] * rng.uniform(0.9, 1.1), 0, 1)
        chain(b, s0, s1, d, 0.03, (ground - rng.uniform(0.9, 1.6), ground), M_FENCE, col, seg)
    else:
        col = np.array([0.16, 0.34, 0.11]) * rng.uniform(0.8, 1.2)
        chain(b, s0, s1, d, 0.4, (ground - rng.uniform(0.8, 1.5), ground + 0.1), M_HEDGE, col, seg)


def hedgerow(b: _Builder, rng: np.random.Generator, s0: float, s1: float, d: float, ground: float, seg: float):
    """A field's hedgerow (``M_HEDGE``, 1.2-2.5 m tall, 1.2 m thick) from ``s0`` to ``s1`` (m) at lateral ``d``."""
    col = np.array([0.15, 0.30, 0.10]) * rng.uniform(0.8, 1.2, 3)
    chain(b, s0, s1, d, 0.6, (ground - rng.uniform(1.2, 2.5), ground + 0.1), M_HEDGE, col, seg)


def guard_rail(b: _Builder, s0: float, s1: float, d: float, base: float, seg: float, facing: float) -> None:
    """A W-beam guard rail (``M_RAIL``) on posts every 4 m, from ``s0`` to ``s1`` (m) at lateral ``d``, standing on
    ``y = base`` (m); the beam is on the post's side ``facing`` (+1 / -1: towards +d / -d, the traffic)."""
    chain(b, s0, s1, d + facing * 0.12, 0.04, (base - 0.76, base - 0.45), M_RAIL, GALVANIZED, seg)
    for s in np.arange(s0 + 1.0, s1, 4.0):
        b.box(float(s), d, (0.06, 0.06), base - 0.72, base, M_RAIL, GALVANIZED * 0.8)


def barrier(b: _Builder, s0: float, s1: float, d: float, base: float, seg: float) -> None:
    """A concrete median barrier (``M_CONCRETE``, 0.6 m wide, 0.85 m tall) on ``y = base`` at lateral ``d``."""
    chain(b, s0, s1, d, 0.3, (base - 0.85, base), M_CONCRETE, CONCRETE, seg)


def overpass(b: _Builder, rng: np.random.Generator, s: float, d_lo: float, d_hi: float, h: float, ground: float):
    """A bridge across the road at arc length ``s`` (m): a concrete deck over lateral ``d_lo .. d_hi`` (m) with
    parapets, 5-6 m above the road, on piers beyond the road edges and abutments at its ends."""
    half_d = 0.5 * (d_hi - d_lo) + rng.uniform(6.0, 10.0)
    dc = 0.5 * (d_hi + d_lo)
    half_s = rng.uniform(5.0, 8.0)
    bottom = h - rng.uniform(5.0, 6.0)
    top = bottom - rng.uniform(1.0, 1.6)
    col = CONCRETE * rng.uniform(0.85, 1.1)
    b.box(s, dc, (half_d, half_s), top, bottom, M_CONCRETE, col)
    for e in (-1.0, 1.0):
        b.box(s + e * (half_s - 0.15), dc, (half_d, 0.15), top - 1.0, top, M_CONCRETE, col)
        b.box(s, dc + e * (half_d - 1.5), (1.5, half_s), top, ground + 0.2, M_CONCRETE, col * 0.95)  # abutment
    for d in (d_lo - 1.2, d_hi + 1.2):
        b.box(s, d, (0.6, 0.6 * half_s), bottom, ground + 0.2, M_CONCRETE, col * 0.9)


def tree_line(b: _Builder, rng: np.random.Generator, s0: float, s1: float, side: float, front: float, ground: float):
    """A forest edge (``M_FOLIAGE``) from ``s0`` to ``s1`` (m), ``front`` m from the path on ``side``: blocks whose
    height wanders (8-18 m) under round crowns along the top edge and lower crowns in front, so that neither the
    skyline nor the front is flat."""
    green = np.array([rng.uniform(0.1, 0.2), rng.uniform(0.22, 0.34), rng.uniform(0.06, 0.12)])
    s, tall = s0, rng.uniform(9.0, 16.0)
    back = front + 3.0  # the blocks' front face; crowns reach out to ``front``
    while s < s1:
        step, deep = rng.uniform(6.0, 10.0), rng.uniform(12.0, 25.0)
        tall = float(np.clip(tall + rng.uniform(-2.5, 2.5), 8.0, 18.0))
        col = np.clip(green * rng.uniform(0.8, 1.2, 3), 0, 1)
        dc = side * (back + 0.5 * deep)
        b.box(s + 0.5 * step, dc, (0.5 * deep, 0.5 * step + 0.5), ground - tall + 1.0, ground + 0.3, M_FOLIAGE, col)
        for k in range(2 if rng.random() < 0.6 else 1):  # crowns on the top: at the front edge, then behind it
            r = rng.uniform(2.5, 4.5)
            d = back + (0.3 * r if k == 0 else rng.uniform(0.3, 0.7) * deep)
            b.sph(s + rng.uniform(0, step), side * d, r, ground - tall + r, M_FOLIAGE, col, side)
        if rng.random() < 0.5:  # a lower crown in front
            r = rng.uniform(2.5, 4.0)
            y = ground - rng.uniform(r + 0.5, max(tall - r, r + 1.0))
            b.sph(s + rng.uniform(0, step), side * (front + r), r, y, M_FOLIAGE, col, side)
        s += step


def lone_tree(b: _Builder, rng: np.random.Generator, s: float, d: float, ground: float, h: float) -> None:
    """A free-standing tree (trunk cylinder, crown sphere) at ``(s, d)``."""
    trunk, r = rng.uniform(2.0, 4.0), rng.uniform(1.8, 4.0)
    side = 1.0 if d > 0 else -1.0
    col = np.array([0.30, 0.21, 0.13]) * rng.uniform(0.8, 1.2)
    b.cyl(s, d, rng.uniform(0.15, 0.3), ground - trunk - 0.8 * r, h + 0.3, M_TRUNK, col, side)
    green = np.array([rng.uniform(0.12, 0.28), rng.uniform(0.28, 0.46), rng.uniform(0.08, 0.16)])
    b.sph(s, d, r, ground - trunk - r, M_CROWN, green, side)


def hill(b: _Builder, rng: np.random.Generator, s: float, d: float, ground: float, grass) -> None:
    """A distant hill: a mostly buried sphere (``M_GRASS``, radius 30-60 m) centered at ``(s, d)``.

    Its culling arc length is its near end + 40 m, so that it is a candidate in every frame that can see it."""
    r = rng.uniform(30.0, 60.0)
    col = np.clip(np.asarray(grass) * rng.uniform(0.7, 1.0), 0, 1)
    b.sph(s, d, r, ground + r * rng.uniform(0.6, 0.9), M_GRASS, col, 1.0 if d > 0 else -1.0)
    b.prims[-1].s = s - r + 40.0


def berm(b: _Builder, rng: np.random.Generator, s: float, d: float, ground: float, grass) -> None:
    """A grass embankment (``M_GRASS`` box, 2-5 m tall, 30-60 m long) centered at ``(s, d)``."""
    length, tall = rng.uniform(30.0, 60.0), rng.uniform(2.0, 5.0)
    col = np.clip(np.asarray(grass) * rng.uniform(0.8, 1.05), 0, 1)
    b.box(s, d, (rng.uniform(4.0, 8.0), 0.5 * length), ground - tall, ground + 0.5, M_GRASS, col)


def utility_pole(b: _Builder, rng: np.random.Generator, s: float, d: float, ground: float, h: float) -> None:
    """A wooden utility pole with a cross arm at ``(s, d)``."""
    tall = rng.uniform(8.0, 10.0)
    col = np.array([0.33, 0.25, 0.17]) * rng.uniform(0.85, 1.15)
    b.cyl(s, d, rng.uniform(0.1, 0.14), ground - tall, h + 0.3, M_POLE, col, 1.0 if d > 0 else -1.0)
    b.box(s, d, (0.9, 0.06), ground - tall + 0.5, ground - tall + 0.62, M_POLE, col)

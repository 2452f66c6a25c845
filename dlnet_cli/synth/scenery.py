"""Synth v2 scene types: what stands along the road in a ``city``, ``residential``, ``highway`` or ``rural`` drive.

:func:`preset` turns a :class:`~dlnet_cli.synth.spec.WorldSpec` and a seed into a :class:`Preset` (the scene type,
``mixed`` resolved per seed, the extra turn of the road, the cross streets); ``None`` for the v1 ``street``.
:func:`~dlnet_cli.synth.layout.build_layout` and :func:`~dlnet_cli.synth.scene.build_scene` take it and then draw
from its generator (``np.random.default_rng([seed, WORLD_TAG])``, in a fixed order), never from the v1 stream:

* city: tall, dense blocks 0-2 m behind narrow sidewalks, shop windows, a far row of towers, street lights;
* residential: houses with roofs 4-10 m behind fences / hedges, lawns, driveways, yard trees, parking lanes;
* highway: 2-3 lanes each way, shoulders, guard rails, a median barrier, embankments, hills, overpasses;
* rural: a narrow road, grass verges, fields, forest edges, utility poles, sparse farmhouses.

Nothing is placed where the road's curve would fold it over itself or push it into the road (:class:`Clearance`),
nor across a cross street (an intersection: a gap in the buildings with asphalt beyond the sidewalk; one sits
where a drive turns by 45 degrees or more).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dlnet_cli.synth import roadside as rs
from dlnet_cli.synth.constants import AHEAD, BEHIND
from dlnet_cli.synth.layout import G_ASPHALT, G_FIELD, G_PAVING, Layout
from dlnet_cli.synth.path import RoadPath
from dlnet_cli.synth.scene import _add_buildings, _add_street_lights, _add_trees, _Builder
from dlnet_cli.synth.spec import WorldSpec

WORLD_TAG = 0x5CE7E  # the WORLD generator: np.random.default_rng([seed, WORLD_TAG])
V2_SCENES = ("city", "residential", "highway", "rural")
_MIN_RADIUS = {"city": 20.0, "residential": 20.0, "highway": 250.0, "rural": 30.0}  # of the extra turn (m)
_MAX_TURN = {"city": 90.0, "residential": 90.0, "highway": 30.0, "rural": 90.0}  # degrees
_CROSS = {"city": (60.0, 140.0, 10.0, 14.0), "residential": (70.0, 160.0, 8.0, 10.0), "rural": (150.0, 300.0, 5.0, 7.0)}


@dataclass
class Preset:
    """A v2 world's scenery choices for one seed.

    Attributes:
        scene: ``city``, ``residential``, ``highway`` or ``rural``.
        rng: the WORLD generator (after the preset's own draws), for the layout, then the scene.
        turn_deg: extra turn of the road over the middle of the drive (degrees, + = right; RoadPath's ``turn_deg``).
        cross: arc lengths ``(s0, s1)`` (m) of cross streets (intersections).
        density: 0.6-1.0, scales how many trees, houses and poles stand along the road.
    """

    scene: str
    rng: np.random.Generator
    turn_deg: float = 0.0
    cross: list[tuple[float, float]] = field(default_factory=list)
    density: float = 1.0

    def populate(self, b: _Builder, layout: Layout, height: float, length: float) -> None:
        """Place this scene type's objects on ``b`` (and its ground patches on ``layout``) over the scene's arc
        length ``[-BEHIND, length + AHEAD]`` m, the camera ``height`` m above the road."""
        clear = Clearance(b.path, length, self.cross)
        ground = height - layout.curb
        for s0, s1 in self.cross:
            for side in (1.0, -1.0):
                start = 0.0 if self.scene == "rural" else (layout.walk_right if side > 0 else layout.walk_left)
                layout.patches.add(side, s0, s1, start, math.inf, G_ASPHALT)
        _POPULATE[self.scene](self, b, layout, (height, ground, length + AHEAD), clear)


def preset(spec: WorldSpec, seed: int, length: float) -> Preset | None:
    """The scenery of a ``spec`` drive of ``length`` m for ``seed`` (``None``: the v1 street)."""
    if spec.scene == "street":
        return None
    rng = np.random.default_rng([int(seed), WORLD_TAG])
    pick = V2_SCENES[int(rng.integers(len(V2_SCENES)))]  # drawn always, so "mixed" = the scene it picks
    scene = pick if spec.scene == "mixed" else spec.scene
    u = rng.random()
    turn = 0.0 if u < 0.45 else rng.uniform(10.0, 45.0) if u < 0.8 else rng.uniform(45.0, 90.0)
    # RoadPath spreads the turn as a raised cosine over 70 % of the drive: its peak curvature is 2 turn / (0.7 L)
    limit = math.degrees(0.35 * length / _MIN_RADIUS[scene])
    turn = math.copysign(min(turn, limit, _MAX_TURN[scene]), rng.random() - 0.5)
    cross: list[tuple[float, float]] = []
    if scene in _CROSS:
        gap_lo, gap_hi, w_lo, w_hi = _CROSS[scene]
        if abs(turn) >= 45.0:
            w = rng.uniform(w_lo, w_hi)
            cross.append((0.5 * length - 0.5 * w, 0.5 * length + 0.5 * w))
        s = rng.uniform(0.2, 1.0) * gap_lo
        while s < length + AHEAD:
            w = rng.uniform(w_lo, w_hi)
            if all(s + w < c0 - 20.0 or s > c1 + 20.0 for c0, c1 in cross):
                cross.append((s, s + w))
            s += rng.uniform(gap_lo, gap_hi)
    return Preset(scene, rng, turn, sorted(cross), rng.uniform(0.6, 1.0))


class Clearance:
    """Where roadside objects may stand: not across a cross street, not where the offset of the curving road
    folds (curvature x lateral offset > 0.5) and not where a straight object would bulge > 0.5 m towards it."""

    def __init__(self, path: RoadPath, length: float, cross: list[tuple[float, float]]) -> None:
        self.s = np.arange(-BEHIND - 20.0, length + AHEAD + 20.0, 1.0)
        self.kappa = np.gradient(path.interp(self.s)[2], self.s)  # curvature (1/m, + = turning right)
        self.cross = cross

    def __call__(self, s0: float, s1: float, d: float, room: float = 0.5) -> bool:
        """May an object over arc lengths ``[s0, s1]`` (m) reaching lateral offset ``d`` (m, signed) stand, bulging
        at most ``room`` m towards the road?"""
        if any(s0 < c1 and s1 > c0 for c0, c1 in self.cross):
            return False
        i0, i1 = np.searchsorted(self.s, [s0 - 5.0, s1 + 5.0])
        k = self.kappa[i0 : max(i1, i0 + 1)] * math.copysign(1.0, d)  # + = the object is on the inside
        kin = float(k.max(initial=0.0))
        if kin * abs(d) > 0.5:
            return False
        return 0.125 * (s1 - s0) ** 2 * kin < room  # the sagitta of a straight object on the inside

    def seg(self, s0: float, s1: float, cap: float = 20.0) -> float:
        """Longest straight piece (m, <= ``cap``) over ``[s0, s1]`` that stays within 5 cm of the curve."""
        i0, i1 = np.searchsorted(self.s, [s0, s1])
        k = float(np.abs(self.kappa[i0 : max(i1, i0 + 1)]).max(initial=0.0))
        return float(np.clip(math.sqrt(0.4 / max(k, 1e-9)), 2.0, cap))


def _city(pr: Preset, b: _Builder, L: Layout, hg: tuple[float, float, float], clear: Clearance) -> None:
    """Blocks close to the road with shop windows, a far row of towers, street lights, a few trees."""
    h, ground, s_end = hg
    rng = pr.rng
    for side in (1.0, -1.0):
        curb_d, walk = L.curb_at(side), L.walk_right if side > 0 else L.walk_left
        front = abs(curb_d) + walk
        size = ((10.0, 30.0), (10.0, 24.0), (0.0, 2.0), (10.0, 45.0))
        _add_buildings(b, rng, side, front, ground, h, s_end, size, 0.05, True, clear)
        far = ((15.0, 40.0), (10.0, 20.0), (0.0, 15.0), (25.0, 70.0))
        _add_buildings(b, rng, side, front + 26.0, ground, h, s_end, far, 0.3, False, clear)
        _add_street_lights(b, rng, side, curb_d, ground, h, s_end, (20.0, 30.0), clear)
        _add_trees(b, rng, side, curb_d, walk, ground, h, s_end, 0.3 * pr.density, (8.0, 14.0), clear)


def _residential(pr: Preset, b: _Builder, L: Layout, hg: tuple[float, float, float], clear: Clearance) -> None:
    """Lots of 14-24 m: a house 4-10 m behind the sidewalk, a fence or hedge with a driveway gap, yard trees."""
    h, ground, s_end = hg
    rng = pr.rng
    for side in (1.0, -1.0):
        curb_d, walk = L.curb_at(side), L.walk_right if side > 0 else L.walk_left
        front = abs(curb_d) + walk  # the property line
        s = -BEHIND - rng.uniform(0.0, 10.0)
        while s < s_end:
            lot, setback = rng.uniform(14.0, 24.0), rng.uniform(4.0, 10.0)
            mid = s + 0.5 * lot  # the house (<= 13 m long) stands 4-10 m behind the fence, which follows the curve
            if rng.random() < pr.density and clear(
                mid - 8.0, mid + 8.0, side * (front + setback + 12.0), setback - 1.0
            ):
                _lot(pr, b, L, (h, ground), clear, (s, lot, side, front, setback))
            s += lot
        _add_trees(b, rng, side, curb_d, walk, ground, h, s_end, 0.15 * pr.density, (10.0, 18.0), clear)
        if side > 0 or rng.random() < 0.3:
            _add_street_lights(b, rng, side, curb_d, ground, h, s_end, (35.0, 50.0), clear)


def _lot(pr: Preset, b: _Builder, L: Layout, hg: tuple[float, float], clear: Clearance, lot: tuple) -> None:
    """One residential lot ``(s0, width, side, property line, setback)`` (m)."""
    h, ground = hg
    s0, width, side, front, setback = lot
    rng = pr.rng
    walk = L.walk_right if side > 0 else L.walk_left
    sc = s0 + 0.5 * width + rng.uniform(-1.5, 1.5)
    length, depth = rs.house(b, rng, sc, side, front + setback, ground, h)
    gap0 = s0 + 0.8 if rng.random() < 0.5 else s0 + width - 4.0  # the driveway's 3.2 m
    L.patches.add(side, gap0, gap0 + 3.2, walk, walk + setback + depth, G_PAVING if rng.random() < 0.5 else G_ASPHALT)
    if rng.random() < 0.75:
        seg = clear.seg(s0, s0 + width)
        d = side * (front + 0.4)
        if gap0 - s0 > 1.0:
            rs.fence(b, rng, s0 + 0.05, gap0, d, ground, seg)
        if s0 + width - gap0 - 3.2 > 1.0:
            rs.fence(b, rng, gap0 + 3.2, s0 + width - 0.05, d, ground, seg)
    if rng.random() < 0.6 * pr.density:
        st = s0 + width - 2.5 if gap0 < sc else s0 + 2.5
        rs.lone_tree(b, rng, st, side * (front + rng.uniform(1.5, max(setback - 1.5, 1.6))), ground, h)


def _highway(pr: Preset, b: _Builder, L: Layout, hg: tuple[float, float, float], clear: Clearance) -> None:
    """Guard rails, the median's barrier or rails, embankments, tree lines, hills, overpasses."""
    h, ground, s_end = hg
    rng = pr.rng
    s0, seg = -BEHIND, clear.seg(-BEHIND, s_end)
    for side in (1.0, -1.0):
        curb_d = L.curb_at(side)
        if rng.random() < 0.8:
            rs.guard_rail(b, s0, s_end, side * (abs(curb_d) + rng.uniform(0.5, 1.2)), ground, seg, -side)
        s = s0 + rng.uniform(0.0, 40.0)
        while s < s_end:  # embankments, tree lines
            span, u = rng.uniform(40.0, 120.0), rng.random()
            dd = abs(curb_d) + rng.uniform(8.0, 25.0)
            if u < 0.35 and clear(s, s + span, side * (dd + 10.0), dd - abs(curb_d) - 4.0):
                rs.berm(b, rng, s + 0.5 * span, side * (dd + 5.0), ground, L.grass)
            elif u < 0.65 and clear(s, s + span, side * (dd + 30.0), math.inf):  # blocks follow the curve
                rs.tree_line(b, rng, s, s + span, side, dd, ground)
            s += span + rng.uniform(10.0, 60.0)
        for _ in range(int(rng.integers(1, 4))):
            rs.hill(b, rng, rng.uniform(0.0, s_end), side * rng.uniform(90.0, 160.0), ground, L.grass)
    if L.median is None:
        rs.barrier(b, s0, s_end, L.center_line, h, seg)
    else:
        for d, facing in ((L.median[0] + 0.6, -1.0), (L.median[1] - 0.6, 1.0)):
            rs.guard_rail(b, s0, s_end, d, h, seg, facing)
    if rng.random() < 0.7:
        s = rng.uniform(5.0, 60.0) + 0.3 * (s_end - AHEAD)
        while s < s_end - 20.0:
            rs.overpass(b, rng, s, L.d_left, L.d_right, h, ground)
            s += rng.uniform(150.0, 400.0)


def _rural(pr: Preset, b: _Builder, L: Layout, hg: tuple[float, float, float], clear: Clearance) -> None:
    """Fields (ground patches) and forest edges in stretches, farmhouses, lone trees, a line of utility poles."""
    h, ground, s_end = hg
    rng = pr.rng
    pole_side = 1.0 if rng.random() < 0.5 else -1.0
    for side in (1.0, -1.0):
        curb_d, walk = L.curb_at(side), L.walk_right if side > 0 else L.walk_left
        s = -BEHIND - rng.uniform(0.0, 30.0)
        while s < s_end:
            span, u = rng.uniform(40.0, 160.0), rng.random()
            front = walk + rng.uniform(0.5, 4.0)
            if u < 0.35 and clear(s, s + span, side * (abs(curb_d) + front + 30.0), math.inf):
                rs.tree_line(b, rng, s, s + span, side, abs(curb_d) + front, ground)
            elif u < 0.8:
                L.patches.add(side, s, s + span, front, math.inf, G_FIELD, int(rng.integers(4)))
                if rng.random() < 0.3 and clear(s, s + span, side * (abs(curb_d) + front), math.inf):
                    seg = clear.seg(s, s + span)
                    rs.hedgerow(b, rng, s, s + span, side * (abs(curb_d) + front - 0.7), ground, seg)
            if rng.random() < 0.35 * pr.density:
                dd, mid = abs(curb_d) + rng.uniform(15.0, 45.0), s + 0.5 * span
                if clear(mid - 8.0, mid + 8.0, side * (dd + 12.0), dd - abs(curb_d) - 1.0):
                    rs.house(b, rng, mid, side, dd, ground, h)
            s += span
        for _ in range(int(rng.integers(2, 7) * pr.density)):
            st, dd = rng.uniform(-BEHIND, s_end), abs(curb_d) + rng.uniform(3.0, 25.0)
            if clear(st - 4.0, st + 4.0, side * (dd + 4.0)):
                rs.lone_tree(b, rng, st, side * dd, ground, h)
        if side == pole_side:
            s = -BEHIND + rng.uniform(0.0, 40.0)
            while s < s_end:
                d = side * (abs(curb_d) + 0.6 * walk)
                if clear(s - 1.0, s + 1.0, d + side):
                    rs.utility_pole(b, rng, s, d, ground, h)
                s += rng.uniform(35.0, 50.0)
        for _ in range(int(rng.integers(0, 3))):
            rs.hill(b, rng, rng.uniform(0.0, s_end), side * rng.uniform(100.0, 170.0), ground, L.grass)


_POPULATE = {"city": _city, "residential": _residential, "highway": _highway, "rural": _rural}

"""The static objects along the road: building blocks (with hedges), street lights, trees and parked cars.

Every object is made of analytic primitives (:class:`Prim`: oriented boxes, vertical cylinders, spheres) in world
meters (x right, y down, z forward; the road plane is ``y = height``, the sidewalks ``y = height - curb``).
:func:`build_scene` places them by arc length / lateral offset along the :class:`~dlnet_cli.synth.path.RoadPath`;
:class:`Scene` holds them sorted by arc length with the per-primitive arrays that ray casting and shading use.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dlnet_cli.synth.constants import AHEAD, BEHIND
from dlnet_cli.synth.layout import Layout
from dlnet_cli.synth.path import RoadPath

if TYPE_CHECKING:
    from dlnet_cli.synth.scenery import Preset

Clear = Callable[[float, float, float], bool]  # clear(s0, s1, d): may an object stand over [s0, s1] out to d (m)?

# primitive types
BOX, CYL, SPH = 0, 1, 2
# materials
M_BUILDING, M_CAR, M_CABIN, M_POLE, M_TRUNK, M_CROWN, M_HEDGE = range(7)
# synth v2 materials: vehicles (traffic.py), then scenery (scenery.py)
M_BODY, M_GLASS, M_WHEEL, M_LAMP, M_BUMPER = range(7, 12)
M_ROOF, M_FENCE, M_RAIL, M_CONCRETE, M_GRASS, M_FOLIAGE = range(12, 18)
# per-building parameters, in the order of the columns of Scene.param (then 3 columns of window color)
_BUILDING_KEYS = ("win_sp", "win_w", "floor", "win_h", "uoff", "has_windows", "brick")

_FACADE_PALETTE = np.array(
    [
        [0.62, 0.42, 0.32],
        [0.72, 0.64, 0.52],
        [0.55, 0.55, 0.58],
        [0.78, 0.74, 0.66],
        [0.48, 0.30, 0.24],
        [0.66, 0.56, 0.40],
        [0.42, 0.46, 0.50],
        [0.80, 0.78, 0.72],
        [0.58, 0.36, 0.28],
        [0.50, 0.52, 0.44],
    ]
)
CAR_PALETTE = np.array(
    [
        [0.75, 0.1, 0.1],
        [0.1, 0.2, 0.6],
        [0.85, 0.85, 0.85],
        [0.12, 0.12, 0.12],
        [0.5, 0.5, 0.52],
        [0.1, 0.4, 0.2],
        [0.8, 0.6, 0.1],
        [0.35, 0.2, 0.1],
        [0.2, 0.5, 0.7],
        [0.6, 0.6, 0.4],
    ]
)


@dataclass
class Prim:
    """One analytic primitive (world meters, y down); its local x axis is lateral, z along the road."""

    type: int  # BOX, CYL or SPH
    s: float  # arc length of its anchor on the path (m): the scene is sorted by it
    c: tuple[float, float, float]  # center (m)
    yaw: float  # heading (rad) of the local z axis
    mat: int  # M_*
    color: np.ndarray  # (3,) base RGB in [0, 1]
    half: tuple[float, float, float] = (1.0, 1.0, 1.0)  # box half-sizes: lateral, vertical, along (m)
    r: float = 1.0  # cylinder / sphere radius (m)
    y: tuple[float, float] = (0.0, 0.0)  # cylinder extent (y_top, y_bottom) (m)
    side: float = 1.0  # +1: right of the road, -1: left (cylinders / spheres: where the texture seam faces)
    extra: dict = field(default_factory=dict)  # buildings: window / brick parameters (_BUILDING_KEYS, win_col)
    obj: int = 0  # object id (>= 1: a vehicle of traffic.py; 0: scenery without an id)
    moving: bool = False  # part of an object that moves in the world (placed per frame)
    cs: tuple[float, float] = field(init=False)  # (cos, sin) of the yaw

    def __post_init__(self) -> None:
        self.cs = (math.cos(self.yaw), math.sin(self.yaw))


class _Builder:
    """Collects primitives placed by arc length ``s`` and lateral offset ``d`` (m) along the path."""

    def __init__(self, path: RoadPath) -> None:
        self.path = path
        self.prims: list[Prim] = []

    def box(self, s, d, half, y_top, y_bot, mat, color, extra=None, yaw_off=0.0) -> None:
        """Box with lateral / along half-sizes ``half`` (m) spanning ``y_top .. y_bot`` (m, y down)."""
        x, z, th = self.path.place(s, d)
        cy = 0.5 * (y_top + y_bot)
        half3 = (half[0], 0.5 * (y_bot - y_top), half[1])
        self.prims.append(Prim(BOX, s, (x, cy, z), th + yaw_off, mat, color, half=half3, extra=extra or {}))

    def cyl(self, s, d, r, y_top, y_bot, mat, color, side) -> None:
        """Vertical cylinder of radius ``r`` (m) spanning ``y_top .. y_bot`` (m)."""
        x, z, th = self.path.place(s, d)
        c = (x, 0.5 * (y_top + y_bot), z)
        self.prims.append(Prim(CYL, s, c, th, mat, color, r=r, y=(y_top, y_bot), side=side))

    def sph(self, s, d, r, y_c, mat, color, side) -> None:
        """Sphere of radius ``r`` (m) centered at height ``y_c`` (m)."""
        x, z, th = self.path.place(s, d)
        self.prims.append(Prim(SPH, s, (x, y_c, z), th, mat, color, r=r, side=side))


def _add_buildings(
    b: _Builder,
    rng: np.random.Generator,
    side: float,
    front: float,
    ground: float,
    h: float,
    s_end: float,
    size: tuple[tuple[float, float], ...] = ((8.0, 28.0), (8.0, 18.0), (0.3, 3.0), (5.0, 26.0)),
    gap: float = 0.15,
    shop: bool = False,
    clear: Clear | None = None,
) -> None:
    """Building blocks behind the sidewalk (``front`` m from the path), with alleys and the odd hedge.

    ``size``: ranges (m) of the length, depth, setback and height; ``gap``: chance of an alley before a block;
    ``shop``: shop windows on the ground floor; ``clear(s0, s1, d)``: False where nothing may stand (v2)."""
    s = -BEHIND - rng.uniform(0, 10)
    while s < s_end:
        if rng.random() < gap:
            s += rng.uniform(3.0, 12.0)  # an alley / open lot
        length = rng.uniform(*size[0])
        depth = rng.uniform(*size[1])
        setback = rng.uniform(*size[2])
        tall = rng.uniform(*size[3])
        color = np.clip(_FACADE_PALETTE[rng.integers(len(_FACADE_PALETTE))] * rng.uniform(0.85, 1.15, 3), 0, 1)
        extra = dict(
            win_sp=rng.uniform(2.2, 4.0),
            win_w=rng.uniform(0.9, 1.6),
            floor=rng.uniform(2.9, 3.6),
            win_h=rng.uniform(1.1, 1.7),
            win_col=np.array([0.12, 0.16, 0.22]) * rng.uniform(0.7, 1.6),
            brick=bool(rng.random() < 0.5),
            uoff=rng.uniform(0, 100),
            has_windows=bool(rng.random() < 0.85),
        )
        if shop and extra["has_windows"]:
            extra["has_windows"] = 2.0  # windows, and shop windows on the ground floor (shading._facade)
        dc = side * (front + setback + 0.5 * depth)
        if clear is not None and not clear(s, s + length, dc + side * 0.5 * depth):
            s += length
            continue
        b.box(s + 0.5 * length, dc, (0.5 * depth, 0.5 * length), ground - tall, h + 0.5, M_BUILDING, color, extra)
        if rng.random() < 0.25 and setback > 1.3:  # hedge in front
            b.box(
                s + 0.5 * length,
                side * (front + 0.5 * setback),
                (0.3, 0.5 * length - 0.5),
                ground - rng.uniform(0.6, 1.1),
                h + 0.2,
                M_HEDGE,
                np.array([0.18, 0.36, 0.12]),
            )
        s += length


def _add_street_lights(
    b: _Builder,
    rng: np.random.Generator,
    side: float,
    curb_d: float,
    ground: float,
    h: float,
    s_end: float,
    spacing: tuple[float, float] = (18.0, 35.0),
    clear: Clear | None = None,
) -> None:
    """Street lights on the curb side of the sidewalk: a pole (cylinder) and an arm over the road (box), every
    ``spacing`` m (range); ``clear`` as in :func:`_add_buildings`."""
    s = -BEHIND + rng.uniform(0, 20)
    while s < s_end:
        d = side * (abs(curb_d) + 0.45)
        tall = rng.uniform(5.5, 8.0)
        if clear is not None and not clear(s - 1.0, s + 1.0, d):
            s += rng.uniform(*spacing)
            continue
        b.cyl(s, d, rng.uniform(0.07, 0.11), ground - tall, h + 0.5, M_POLE, np.array([0.45, 0.46, 0.48]), side)
        b.box(s, d - side * 0.8, (0.9, 0.07), ground - tall, ground - tall + 0.16, M_POLE, np.array([0.45, 0.46, 0.48]))
        s += rng.uniform(*spacing)


def _add_trees(
    b: _Builder,
    rng: np.random.Generator,
    side: float,
    curb_d: float,
    walk: float,
    ground: float,
    h: float,
    s_end: float,
    p: float = 0.7,
    spacing: tuple[float, float] = (7.0, 16.0),
    clear: Clear | None = None,
) -> None:
    """Trees on the sidewalk: a trunk (cylinder) under a crown (sphere); a tree every ``spacing`` m (range) with
    probability ``p``; ``clear`` as in :func:`_add_buildings`."""
    s = -BEHIND + rng.uniform(0, 10)
    while s < s_end:
        if rng.random() < p:
            d = side * (abs(curb_d) + walk * rng.uniform(0.35, 0.65))
            trunk = rng.uniform(1.8, 3.2)
            r = rng.uniform(1.3, 2.6)
            if clear is not None and not clear(s - r, s + r, d + side * r):
                s += rng.uniform(*spacing)
                continue
            b.cyl(
                s,
                d,
                rng.uniform(0.12, 0.22),
                ground - trunk - r * 0.8,
                h + 0.5,
                M_TRUNK,
                np.array([0.30, 0.21, 0.13]) * rng.uniform(0.8, 1.2),
                side,
            )
            green = np.array([rng.uniform(0.12, 0.3), rng.uniform(0.3, 0.5), rng.uniform(0.08, 0.18)])
            b.sph(s, d, r, ground - trunk - r, M_CROWN, green, side)
        s += rng.uniform(*spacing)


def _add_parked_cars(b: _Builder, rng: np.random.Generator, side: float, curb_d: float, h: float, s_end: float) -> None:
    """Cars parked along the curb (on the road plane): a body box and a cabin box, with gaps."""
    s = -BEHIND + rng.uniform(0, 5)
    while s < s_end:
        length, width = rng.uniform(3.9, 4.9), rng.uniform(1.65, 1.9)
        if rng.random() < 0.6:
            d = side * (abs(curb_d) - 0.25 - 0.5 * width)
            color = np.clip(CAR_PALETTE[rng.integers(len(CAR_PALETTE))] * rng.uniform(0.85, 1.15), 0, 1)
            sc = s + 0.5 * length
            body_top = h - rng.uniform(0.85, 1.0)
            b.box(sc, d, (0.5 * width, 0.5 * length), body_top, h - 0.28, M_CAR, color)
            cabin_len = length * rng.uniform(0.45, 0.6)
            b.box(
                sc - 0.1 * length,
                d,
                (0.45 * width, 0.5 * cabin_len),
                body_top - rng.uniform(0.4, 0.55),
                body_top,
                M_CABIN,
                color,
            )
        s += length + rng.uniform(0.8, 6.0)


def build_scene(
    rng: np.random.Generator, path: RoadPath, layout: Layout, height: float, length: float, preset: Preset | None = None
) -> Scene:
    """Objects on both sides of the road over ``[-BEHIND, length + AHEAD]`` m of arc length (camera ``height`` m
    above the road; draws from ``rng`` in a fixed order: right side, then left). With a v2 ``preset``
    (:func:`~dlnet_cli.synth.scenery.preset`), the preset's scene type places them from its own generator
    (``rng`` untouched) and adds its ground patches to ``layout``."""
    if preset is not None:
        b = _Builder(path)
        preset.populate(b, layout, height, length)
        return Scene(b.prims)
    L = layout
    h, ground = height, height - L.curb  # road plane, sidewalk plane (y, down)
    s_end = length + AHEAD
    b = _Builder(path)
    for side in (1.0, -1.0):
        curb_d = L.d_right if side > 0 else L.d_left
        walk = L.walk_right if side > 0 else L.walk_left
        _add_buildings(b, rng, side, abs(curb_d) + walk, ground, h, s_end)
        _add_street_lights(b, rng, side, curb_d, ground, h, s_end)
        _add_trees(b, rng, side, curb_d, walk, ground, h, s_end)
        if L.parking_right if side > 0 else L.parking_left:
            _add_parked_cars(b, rng, side, curb_d, h, s_end)
    return Scene(b.prims)


def _bounding_corners(prims: list[Prim]) -> np.ndarray:
    """World corners ``(N, 8, 3)`` (m) of each primitive's oriented bounding box, indexed ``4 x + 2 y + z``."""
    corners = []
    for p in prims:
        if p.type == BOX:
            hx, hy, hz = p.half
        elif p.type == CYL:
            hx = hz = p.r
            hy = 0.5 * (p.y[1] - p.y[0])
        else:
            hx = hy = hz = p.r
        c, sn = math.cos(p.yaw), math.sin(p.yaw)
        nx, nz, tx, tz = c, -sn, sn, c  # local x (lateral) and z (along) axes in world x, z
        cc = []
        for a in (-1, 1):
            for b in (-1, 1):
                for e in (-1, 1):
                    cc.append((p.c[0] + a * hx * nx + e * hz * tx, p.c[1] + b * hy, p.c[2] + a * hx * nz + e * hz * tz))
        corners.append(cc)
    return np.array(corners, dtype=np.float64).reshape(-1, 8, 3)


def _building_params(prims: list[Prim]) -> np.ndarray:
    """``(N, 10)`` float32: the _BUILDING_KEYS then the window RGB of buildings (zeros for the other prims)."""
    param = np.zeros((len(prims), 10))
    for j, p in enumerate(prims):
        if p.mat == M_BUILDING:
            e = p.extra
            param[j, :7] = [float(e[k]) for k in _BUILDING_KEYS]
            param[j, 7:] = e["win_col"]
    return param.astype(np.float32)


class Scene:
    """The primitives of a drive sorted by arc length, with per-primitive arrays (``N`` primitives).

    Attributes:
        prims: the :class:`Prim` list; ``s``: ``(N,)`` their arc lengths (m), ascending.
        corners: ``(N, 8, 3)`` float64 bounding-box corners (m), for culling and screen rectangles.
        center: ``(N, 3)`` float64 centers (m); ``cos``, ``sin``: ``(N,)`` float32 of the yaw.
        radius, y0, y1: ``(N,)`` float32 cylinder / sphere radius and cylinder y extent (m).
        half: ``(N, 3)`` float32 box half-sizes (m); ``type``, ``mat``: ``(N,)`` int64; ``side``: ``(N,)`` float32.
        color: ``(N, 3)`` float32 base RGB; ``param``: ``(N, 10)`` float32 building parameters.
        obj: ``(N,)`` int32 object ids (0: none); ``moving``: ``(N,)`` bool, parts of moving objects.
    """

    def __init__(self, prims: list[Prim]) -> None:
        prims.sort(key=lambda p: p.s)
        n = len(prims)
        self.prims = prims
        self.s = np.array([p.s for p in prims])
        self.corners = _bounding_corners(prims)
        self.center = np.array([p.c for p in prims], dtype=np.float64).reshape(n, 3)
        yaw = np.array([p.yaw for p in prims], dtype=np.float64)
        self.cos, self.sin = np.cos(yaw).astype(np.float32), np.sin(yaw).astype(np.float32)
        for p in prims:
            p.c = tuple(float(v) for v in p.c)
            p.half = tuple(float(v) for v in p.half)
        self.radius = np.array([p.r for p in prims], dtype=np.float32)
        self.y0 = np.array([p.y[0] for p in prims], dtype=np.float32)
        self.y1 = np.array([p.y[1] for p in prims], dtype=np.float32)
        self.color = np.array([p.color for p in prims], dtype=np.float32).reshape(n, 3)
        self.mat = np.array([p.mat for p in prims], dtype=np.int64)
        self.side = np.array([p.side for p in prims], dtype=np.float32)
        self.type = np.array([p.type for p in prims], dtype=np.int64)
        self.param = _building_params(prims)
        self.half = np.array([p.half for p in prims], dtype=np.float32).reshape(n, 3)
        self.obj = np.array([p.obj for p in prims], dtype=np.int32).reshape(n)
        self.moving = np.array([p.moving for p in prims], dtype=bool).reshape(n)

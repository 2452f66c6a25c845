"""Traffic: vehicles ahead in the ego lane, in the other lanes (same direction and oncoming) and parked at the curbs.

:func:`plan_traffic` draws the vehicles of a drive from its own generator (``default_rng([seed, TAG])``, never the
v1 stream): a lead vehicle in the ego lane 4-38 m ahead over the whole drive in most drives (its speed is the
camera's +- up to 3 m/s, chosen so that it stays in that range) with a platoon ahead of it at the same speed, a
platoon per other lane (moving at one speed per lane, so that they never collide, or a static queue), and parked
cars / vans where the layout has a parking strip. :class:`Traffic` merges the static vehicles into the world
:class:`~dlnet_cli.synth.scene.Scene` (replacing the v1 parked cars) and places the moving ones per frame.

A vehicle is a rigid :class:`~dlnet_cli.synth.vehicles.Model` whose center is at arc length ``s(t) = s0 + v t`` and
lateral offset ``d`` (m) on the path, heading along the path (``facing = +1``) or against it (``-1``). Each vehicle
has a unique object id ``>= 1`` (``Scene.obj``); parts of moving vehicles are flagged in ``Scene.moving``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dlnet_cli.synth.constants import BEHIND, ZFAR
from dlnet_cli.synth.layout import Layout
from dlnet_cli.synth.path import RoadPath
from dlnet_cli.synth.scene import BOX, M_CABIN, M_CAR, Prim, Scene
from dlnet_cli.synth.vehicles import CLASSES, Model, make

TAG = 0x7AFF  # the traffic generator: np.random.default_rng([seed, TAG])
LEAD_GAP = (4.0, 38.0)  # m: camera to the lead vehicle's rear, over the whole drive
LEAD_P = 0.88  # share of drives with a lead vehicle in that range
_MIX = {"lead": (0.62, 0.16, 0.11, 0.11), "lane": (0.58, 0.16, 0.13, 0.13), "park": (0.8, 0.2, 0.0, 0.0)}


@dataclass
class Vehicle:
    """One vehicle: object id ``vid``, its model, center arc length ``s0`` (m) at ``t = 0``, lateral offset ``d``
    (m), velocity ``v`` along the path (m/s; negative towards ``s = 0``; 0 = static) and ``facing`` (+1 / -1)."""

    vid: int
    model: Model
    s0: float
    d: float
    v: float = 0.0
    facing: float = 1.0

    @property
    def moving(self) -> bool:
        return self.v != 0.0


def lanes(layout: Layout) -> list[tuple[float, float]]:
    """Lane centers ``d`` (m) with their direction (+1 along the path, -1 oncoming): the layout's
    ``lane_centers`` / ``lane_dirs`` when it lists them, else the lanes between the curbs and parking strips
    (oncoming: left of the center line); the ego lane (``d = 0``) is always one."""
    listed = tuple(getattr(layout, "lane_centers", ()))
    if listed:
        out = [(float(c), float(s)) for c, s in zip(listed, layout.lane_dirs, strict=True)]
        return out if any(abs(c) < 1e-9 for c, _ in out) else [(0.0, 1.0), *out]
    w = layout.lane
    lo = layout.d_left + (2.0 if layout.parking_left else 0.0)
    hi = layout.d_right - (2.0 if layout.parking_right else 0.0)
    out = []
    for k in range(-8, 9):
        c = k * w
        if k == 0 or (c - 0.5 * w >= lo - 0.05 and c + 0.5 * w <= hi + 0.05):
            out.append((c, 1.0 if c > layout.center_line else -1.0))
    return out


def _model(rng: np.random.Generator, mix: str) -> Model:
    return make(CLASSES[int(rng.choice(len(CLASSES), p=_MIX[mix]))], rng)


def _jitter(rng: np.random.Generator, lane: float, width: float, most: float = 0.4) -> float:
    """A lateral offset (m, at most ``most``) within the lane that keeps the vehicle 0.15 m inside its edges."""
    return float(rng.uniform(-1.0, 1.0) * min(most, max(0.0, 0.5 * (lane - width) - 0.15)))


def _ego_lane(rng: np.random.Generator, out: list[Vehicle], lane: float, T: float, speed: float) -> None:
    """The lead vehicle (rear gap within LEAD_GAP over ``T`` s, in most drives) and a platoon ahead of it."""
    Tm = max(T, 1e-3)
    if rng.random() < LEAD_P:
        g0, (lo, hi) = rng.uniform(6.0, 30.0), LEAD_GAP
    else:
        g0, (lo, hi) = rng.uniform(45.0, 90.0), (5.0, 150.0)
    dv = rng.uniform(max(-3.0, (lo - g0) / Tm, -speed), min(3.0, (hi - g0) / Tm))
    v = speed + dv
    s_end = max(ZFAR, speed * T + ZFAR - v * T) + 20.0
    front = g0
    while front < s_end:
        m = _model(rng, "lead")
        out.append(Vehicle(0, m, front + 0.5 * m.length, _jitter(rng, lane, m.width, 0.3), v))
        front += m.length + rng.uniform(6.0, 20.0) + v * rng.uniform(0.5, 2.0)
        if rng.random() < 0.2:
            front += rng.uniform(30.0, 100.0)


def _lane(rng: np.random.Generator, out: list[Vehicle], layout: Layout, d: float, sense: float, T: float, speed: float):
    """A platoon at one speed (same direction: the camera's +- 4 m/s; oncoming: towards the camera) or a static
    queue (rarely on a highway), covering what the camera sees over the drive."""
    lane = layout.lane
    highway = getattr(layout, "scene", "street") == "highway"
    if rng.random() < (0.97 if highway else 0.8 if sense > 0 else 0.75):
        v = max(0.0, speed + rng.uniform(-4.0, 4.0)) if sense > 0 else -rng.uniform(0.6, 1.3) * max(speed, 6.0)
    else:
        v = 0.0
    length = speed * T
    s_lo = min(-BEHIND, length - BEHIND - v * T) - rng.uniform(0.0, 30.0)
    s_hi = max(ZFAR, length + ZFAR - v * T) + 20.0
    s = s_lo
    while s < s_hi:
        m = _model(rng, "lane")
        out.append(Vehicle(0, m, s + 0.5 * m.length, d + _jitter(rng, lane, m.width), v, sense))
        gap = rng.uniform(5.0, 15.0) + abs(v) * rng.uniform(0.6, 2.5) if v else rng.uniform(1.2, 4.0)
        s += m.length + gap + (rng.uniform(20.0, 120.0) if rng.random() < 0.2 else 0.0)


def _parked(rng: np.random.Generator, out: list[Vehicle], layout: Layout, side: float, s_end: float, cross) -> None:
    """Cars and vans along the curb on ``side`` (+1 right, -1 left), facing the traffic of that side, with gaps;
    none within 3 m of a cross street (``cross``: arc length intervals, m)."""
    curb = abs(layout.d_right if side > 0 else layout.d_left)
    edge = max(abs(c) + 0.5 * layout.lane for c, _ in lanes(layout) if c * side >= 0)  # the outer lane's edge
    s = -BEHIND + rng.uniform(0.0, 5.0)
    while s < s_end:
        m = _model(rng, "park")
        free = all(s + m.length < c0 - 3.0 or s > c1 + 3.0 for c0, c1 in cross)
        if rng.random() < 0.6 and m.width + 0.2 <= curb - edge + 0.1 and free:
            out.append(Vehicle(0, m, s + 0.5 * m.length, side * (curb - 0.22 - 0.5 * m.width), 0.0, side))
        s += m.length + rng.uniform(0.8, 6.0)


def plan_traffic(seed: int, layout: Layout, frames: int, fps: float, speed: float, cross=()) -> list[Vehicle]:
    """The vehicles of a drive of ``frames`` frames at ``fps`` Hz and ``speed`` m/s, ids ``1..N``; ``cross``: arc
    length intervals ``(s0, s1)`` (m) of cross streets, kept free of parked vehicles."""
    rng = np.random.default_rng([int(seed), TAG])
    T = (frames - 1) / fps
    out: list[Vehicle] = []
    _ego_lane(rng, out, layout.lane, T, speed)
    for d, sense in lanes(layout):
        if abs(d) > 1e-9:
            _lane(rng, out, layout, d, sense, T, speed)
    for side, on in ((1.0, layout.parking_right), (-1.0, layout.parking_left)):
        if on:
            _parked(rng, out, layout, side, speed * T + ZFAR + 20.0, cross)
    for k, veh in enumerate(out):
        veh.vid = k + 1
    return out


def vehicle_poses(path: RoadPath, s: np.ndarray, d: np.ndarray, facing: np.ndarray, length: np.ndarray):
    """World ``x, z`` (m) and yaw (rad) of rigid vehicles ``(V,)`` centered at arc length ``s``, lateral offset ``d``
    (m): the yaw follows the chord from the rear end to the front end on the lane (on a curve the ends stay on
    it and the middle sits half a sagitta inside; ``+ pi`` when facing against the path)."""

    def on_lane(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        px, pz, th = path.interp(q)
        return px + d * np.cos(th), pz - d * np.sin(th)

    xf, zf = on_lane(s + 0.5 * length)
    xr, zr = on_lane(s - 0.5 * length)
    xc, zc = on_lane(s)
    x, z = 0.5 * (0.5 * (xf + xr) + xc), 0.5 * (0.5 * (zf + zr) + zc)
    return x, z, np.arctan2(xf - xr, zf - zr) + np.where(facing < 0, math.pi, 0.0)


def _corners(center: np.ndarray, yaw: np.ndarray, half: np.ndarray) -> np.ndarray:
    """``(P, 8, 3)`` box corners indexed ``4 x + 2 y + z`` (as scene._bounding_corners), vectorised."""
    sg = np.array([[a, b, e] for a in (-1, 1) for b in (-1, 1) for e in (-1, 1)], np.float64)  # (8, 3)
    lx, ly, lz = (sg[None, :, k] * half[:, None, k] for k in range(3))
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return center[:, None, :] + np.stack([lx * c + lz * s, ly, -lx * s + lz * c], -1)


class _Parts:
    """The parts of a list of vehicles: per vehicle ``(V,)`` arrays, per part ``(P,)`` arrays (``owner``: the
    vehicle of each part; ``g`` the model rows, ``half`` the box half-sizes)."""

    def __init__(self, vehicles: list[Vehicle]) -> None:
        self.g = np.concatenate([v.model.geom for v in vehicles]).reshape(-1, 6)
        self.mat = np.concatenate([v.model.mat for v in vehicles]).astype(np.int64)
        self.color = np.concatenate([v.model.color for v in vehicles]).reshape(-1, 3)
        self.owner = np.repeat(np.arange(len(vehicles)), [len(v.model.mat) for v in vehicles])
        self.s0, self.v, self.d, self.facing, self.vid = (
            np.array([getattr(v, k) for v in vehicles], np.float64) for k in ("s0", "v", "d", "facing", "vid")
        )
        self.length = np.array([v.model.length for v in vehicles], np.float64)
        self.face = np.concatenate([v.model.face for v in vehicles])
        self.face_off = np.concatenate([v.model.face_off for v in vehicles])
        self.half = np.stack([self.g[:, 4], 0.5 * (self.g[:, 3] - self.g[:, 2]), self.g[:, 5]], 1)

    def place(self, path: RoadPath, height: float, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World centers ``(P, 3)`` (m) and yaws ``(P,)`` (rad) of the parts, the vehicles centered at arc lengths
        ``s`` ``(V,)`` (:func:`vehicle_poses`)."""
        x, z, yaw = (q[self.owner] for q in vehicle_poses(path, s, self.d, self.facing, self.length))
        c, sn = np.cos(yaw), np.sin(yaw)
        a, b = self.g[:, 0], self.g[:, 1]  # local lateral axis (c, -sn), along axis (sn, c) in world x, z
        return np.stack([x + a * c + b * sn, height - 0.5 * (self.g[:, 2] + self.g[:, 3]), z - a * sn + b * c], 1), yaw

    def prims(self, path: RoadPath, height: float, moving: bool) -> list[Prim]:
        """The parts as primitives at ``t = 0`` (moving ones all with ``s = 0``, so that their order is kept)."""
        center, yaw = self.place(path, height, self.s0)
        s = np.zeros(len(self.mat)) if moving else self.s0[self.owner] + self.facing[self.owner] * self.g[:, 1]
        out = []
        for j in range(len(self.mat)):
            half, c = tuple(self.half[j].tolist()), tuple(center[j].tolist())
            p = Prim(BOX, float(s[j]), c, float(yaw[j]), int(self.mat[j]), self.color[j], half=half)
            p.obj, p.moving = int(self.vid[self.owner[j]]), moving
            out.append(p)
        return out

    def scene(self, path: RoadPath, height: float, moving: bool) -> Scene:
        """The parts as a :class:`Scene` (in their order when ``moving``), with the face details of each part
        (``face``, ``face_off``: vehicles.Model) as per-primitive arrays."""
        sc = Scene(self.prims(path, height, moving))
        order = np.argsort(self.s0[self.owner] + self.facing[self.owner] * self.g[:, 1], kind="stable")
        order = np.arange(len(self.mat)) if moving else order  # Scene sorts its prims by s, stably
        sc.face, sc.face_off = self.face[order], self.face_off[order]
        return sc


def _per_prim(sc: Scene) -> dict[str, np.ndarray]:
    """The per-primitive array attributes of a scene (first axis: one entry per primitive)."""
    n = len(sc.prims)
    return {k: v for k, v in vars(sc).items() if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n}


def _stack(scenes: list[Scene], rows: list[np.ndarray]) -> Scene:
    """A scene of the rows ``rows[k]`` of ``scenes[k]``, in that order: the prims list and every per-primitive
    array of any of the scenes are gathered (zeros for the scenes without it), other attributes are shared."""
    out = object.__new__(Scene)
    out.__dict__.update({k: v for k, v in vars(scenes[0]).items() if k != "n_sorted"})
    out.prims = [sc.prims[i] for sc, r in zip(scenes, rows, strict=True) for i in r.tolist()]
    arrays = [_per_prim(sc) for sc in scenes]
    for key in dict.fromkeys(k for a in arrays for k in a):
        ref = next(a[key] for a in arrays if key in a)
        parts = [
            a[key][r] if key in a else np.zeros((r.size,) + ref.shape[1:], ref.dtype)
            for a, r in zip(arrays, rows, strict=True)
        ]
        setattr(out, key, np.concatenate(parts).astype(ref.dtype, copy=False))
    return out


class _FramePrims(Sequence):
    """``Scene.prims`` of one frame: the base scene's primitives, the moving ones (rows from ``ns`` on) placed
    at the frame's centers / yaws, made on access (ray casting reads a few)."""

    def __init__(self, base: list[Prim], ns: int, center: np.ndarray, yaw: np.ndarray, s: np.ndarray) -> None:
        self.base, self.ns, self.center, self.yaw, self.s = base, ns, center, yaw, s

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[j] for j in range(*k.indices(len(self)))]
        k = k + len(self) if k < 0 else k
        if k < self.ns:
            return self.base[k]
        j = k - self.ns
        p = copy.copy(self.base[k])
        p.c, p.yaw, p.s = tuple(self.center[j].tolist()), float(self.yaw[j]), float(self.s[j])
        p.cs = (math.cos(p.yaw), math.sin(p.yaw))
        return p


class Traffic:
    """The vehicles of a drive in its world: :attr:`base` is ``world`` without the v1 parked cars, with the
    static vehicles merged in (sorted by arc length) and the moving ones appended (``base.n_sorted`` rows are
    sorted); :meth:`scene_at` places the moving ones at a time."""

    def __init__(self, world: Scene, vehicles: list[Vehicle], path: RoadPath, height: float) -> None:
        self.vehicles, self.path, self.height = vehicles, path, height
        keep = np.flatnonzero(~np.isin(world.mat, (M_CAR, M_CABIN)))
        static = [v for v in vehicles if not v.moving]
        movers = [v for v in vehicles if v.moving]
        self._m = _Parts(movers) if movers else None
        scenes, rows = [world], [keep]
        for group, moving in ((static, False), (movers, True)):
            if group:
                scenes.append(_Parts(group).scene(path, height, moving))
                rows.append(np.arange(len(scenes[-1].prims)))
        n_static = len(keep) + (len(rows[1]) if static else 0)
        base = _stack(scenes, rows)
        order = np.argsort(base.s[:n_static], kind="stable")
        self.base = _stack([base], [np.concatenate([order, np.arange(n_static, len(base.prims))])])
        self.base.n_sorted = n_static
        face = getattr(self.base, "face", np.zeros(0))
        self._faces = np.flatnonzero(face)  # rows of face details (lamps, bumpers, plates)

    def scene_at(self, t: float, s_cam: float, o=None) -> Scene:
        """The scene at time ``t`` (s) for a camera at arc length ``s_cam`` (m) and world position ``o`` (3,):
        moving vehicles placed at ``s0 + v t``; those out of the camera's range, and the details on the faces the
        camera is behind (``o`` given), are culled (NaN bounding boxes: never drawn)."""
        m, base, ns = self._m, self.base, self.base.n_sorted
        if m is None and (o is None or self._faces.size == 0):
            return base
        sc = copy.copy(base)
        sc.corners = base.corners.copy()
        if m is not None:
            s = m.s0 + m.v * t
            center, yaw = m.place(self.path, self.height, s)
            live = ((s >= s_cam - BEHIND - 10.0) & (s <= s_cam + ZFAR + 30.0))[m.owner]
            s = s[m.owner] + m.facing[m.owner] * m.g[:, 1]
            sc.center, sc.s, sc.cos, sc.sin = base.center.copy(), base.s.copy(), base.cos.copy(), base.sin.copy()
            sc.center[ns:], sc.s[ns:], sc.cos[ns:], sc.sin[ns:] = center, s, np.cos(yaw), np.sin(yaw)
            sc.corners[ns:] = np.where(live[:, None, None], _corners(center, yaw, m.half), np.nan)
            sc.prims = _FramePrims(base.prims, ns, center, yaw, s)
        if o is not None and self._faces.size:
            f = self._faces
            rel = np.asarray(o, np.float64)[[0, 2]] - sc.center[f][:, [0, 2]]
            b_cam = rel[:, 0] * sc.sin[f] + rel[:, 1] * sc.cos[f]  # camera along the part's axis (m)
            hidden = base.face[f] * (b_cam + base.face_off[f]) < -0.01  # behind the face's plane
            sc.corners[f[hidden]] = np.nan
        return sc

    def lead_gap(self, t: float, s_cam: float) -> float:
        """Distance (m, along the path) from the camera to the rear of the nearest ego-lane vehicle ahead
        (``inf``: none)."""
        gaps = [
            v.s0 + v.v * t - 0.5 * v.model.length - s_cam
            for v in self.vehicles
            if abs(v.d) < 0.5 and v.facing > 0 and v.s0 + v.v * t > s_cam
        ]
        return min(gaps, default=math.inf)

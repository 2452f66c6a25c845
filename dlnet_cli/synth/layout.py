"""The road cross-section of a drive: lanes, curbs, sidewalks, lane markings, parking lanes and the ground beyond.

Lateral offsets ``d`` are meters from the path (+ = right of the camera path); the camera drives in the right
lane of a two-lane road (v1 ``street``; v2 scene types: any lane of its direction), so the left curb is farther
away than the right one. Beyond each curb the ground is a plane ``curb`` m above the road: ``walk_*`` m of
``walk_mat`` (a sidewalk, a grass verge), then ``far_mat``, with :class:`Patches` (driveways, cross streets,
fields) on top.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from dlnet_cli.synth.textures import band

if TYPE_CHECKING:
    from dlnet_cli.synth.scenery import Preset

# ground materials beyond the curbs (Layout.walk_mat / far_mat, Patches.mat)
G_PAVING, G_GRASS, G_FIELD, G_ASPHALT = range(4)
# center line styles (Layout.center_style)
CENTER_DASHED, CENTER_NONE, CENTER_DOUBLE = range(3)


class Patches:
    """Rectangles of ground material in path coordinates, per side: arc length ``[s0, s1)`` m and distance beyond
    the curb ``[d0, d1)`` m. Patches of one side never overlap in arc length (an added patch keeps only the arc
    length the earlier ones leave free), so a lookup is one binary search."""

    def __init__(self) -> None:
        self._rows: dict[float, list[tuple[float, float, float, float, int, int]]] = {1.0: [], -1.0: []}
        self._arr: dict[float, np.ndarray] = {}

    def add(self, side: float, s0: float, s1: float, d0: float, d1: float, mat: int, var: int = 0) -> None:
        """Add material ``mat`` (``G_*``, variant ``var``) over the part of ``[s0, s1)`` still free on ``side``."""
        pieces = [(s0, s1)]
        for r in self._rows[side]:
            pieces = [p for a, b in pieces for p in ((a, min(b, r[0])), (max(a, r[1]), b)) if p[1] - p[0] > 1e-6]
        self._rows[side].extend((a, b, d0, d1, mat, var) for a, b in pieces)
        self._arr.pop(side, None)

    def spans(self, side: float) -> np.ndarray:
        """``(P, 6)`` float64 rows ``s0, s1, d0, d1, mat, var`` of ``side`` (+1 right, -1 left), by ``s0``."""
        if side not in self._arr:
            rows = sorted(self._rows[side])
            self._arr[side] = np.array(rows, np.float64).reshape(-1, 6)
        return self._arr[side]

    def lookup(self, side: float, s: np.ndarray, dd: np.ndarray, fs: np.ndarray, fd: np.ndarray):
        """The patch nearest before each point ``(s, dd)`` (m, ``(N,)``) of ``side`` and its box-filtered coverage
        over the pixel footprint ``fs`` x ``fd`` (m). Returns ``(cover (N,) float32, mat (N,) int64, var (N,))``
        (``cover`` 0 where none)."""
        sp = self.spans(side)
        n = s.size
        if sp.shape[0] == 0 or n == 0:
            return np.zeros(n, np.float32), np.zeros(n, np.int64), np.zeros(n, np.int64)
        i = np.clip(np.searchsorted(sp[:, 0], s + 0.5 * fs, side="right") - 1, 0, len(sp) - 1)
        r = sp[i]
        cover = band(s, r[:, 0], r[:, 1], fs) * band(dd, r[:, 2], r[:, 3], fd)
        return cover.astype(np.float32), r[:, 4].astype(np.int64), r[:, 5].astype(np.int64)


@dataclass
class Layout:
    lane: float  # lane width (m)
    d_right: float  # right curb lateral offset (m, + = right of the camera path)
    d_left: float  # left curb (negative)
    curb: float  # curb height (m)
    walk_right: float  # sidewalk widths (m)
    walk_left: float
    center_line: float  # lateral offset of the center line
    edge_lines: tuple[float, ...]
    dash_period: float
    dash_len: float
    line_width: float
    yellow_center: bool
    parking_right: bool
    parking_left: bool
    # synth v2 (defaults: the v1 street)
    scene: str = "street"  # scene type (spec.SCENE_TYPES, never "mixed")
    lane_centers: tuple[float, ...] = ()  # lateral offsets of the lane centers (m)
    lane_dirs: tuple[int, ...] = ()  # per lane: +1 the camera's direction, -1 oncoming
    lane_lines: tuple[float, ...] = ()  # dashed white lines between lanes of one direction (m)
    center_style: int = CENTER_DASHED
    median: tuple[float, float] | None = None  # lateral extent (m) of a grass median at road level
    walk_mat: int = G_PAVING  # ground from the curb out to walk_right / walk_left m
    far_mat: int = G_PAVING  # ground beyond
    grass: tuple[float, float, float] = (0.24, 0.40, 0.13)  # grass RGB in [0, 1]
    patches: Patches = field(default_factory=Patches)

    def curb_at(self, side: float) -> float:
        """Lateral offset (m) of the curb on ``side`` (+1 right, -1 left)."""
        return self.d_right if side > 0 else self.d_left

    def parking_lanes(self) -> tuple[tuple[float, float], ...]:
        """Parking lanes as ``(d_center, side)``: lateral center (m) of a car parked 0.25 m off the curb, and the
        side (+1 right, -1 left); empty without parking."""
        out = []
        for side, on in ((1.0, self.parking_right), (-1.0, self.parking_left)):
            if on:
                out.append((side * (abs(self.curb_at(side)) - 1.1), side))
        return tuple(out)


def build_layout(rng: np.random.Generator, preset: Preset | None = None) -> Layout:
    """A random road cross-section: the v1 street from ``rng`` (fixed draw order) when ``preset`` is ``None``,
    else the preset's scene type from the preset's own generator (``rng`` untouched)."""
    if preset is not None:
        return _V2[preset.scene](preset.rng)
    lane = rng.uniform(3.0, 3.7)
    park_r, park_l = rng.random() < 0.7, rng.random() < 0.5
    d_right = lane / 2 + (rng.uniform(2.0, 2.5) if park_r else rng.uniform(0.3, 0.8))
    d_left = -1.5 * lane - (rng.uniform(2.0, 2.5) if park_l else rng.uniform(0.3, 0.8))
    return Layout(
        lane=lane,
        d_right=d_right,
        d_left=d_left,
        curb=rng.uniform(0.1, 0.18),
        walk_right=rng.uniform(2.0, 4.5),
        walk_left=rng.uniform(2.0, 4.5),
        center_line=-lane / 2,
        edge_lines=(lane / 2, -1.5 * lane),
        dash_period=rng.uniform(8.0, 14.0),
        dash_len=rng.uniform(2.5, 4.5),
        line_width=rng.uniform(0.1, 0.16),
        yellow_center=bool(rng.random() < 0.35),
        parking_right=park_r,
        parking_left=park_l,
        lane_centers=(0.0, -lane),
        lane_dirs=(1, -1),
    )


def _two_way(rng: np.random.Generator, scene: str, lane: float, n: int, k: int, park: tuple[bool, bool], **kw) -> dict:
    """Keyword arguments of a Layout for ``n`` lanes each way (the camera in lane ``k`` of its direction, 0 = the
    rightmost), parking lanes ``park`` (right, left) and no median."""
    right_edge = (k + 0.5) * lane
    center = right_edge - n * lane
    left_edge = center - n * lane
    pr, pl = (rng.uniform(2.0, 2.4) if p else rng.uniform(0.3, 0.7) for p in park)
    centers = tuple((k - j) * lane for j in range(n)) + tuple(center - (j + 0.5) * lane for j in range(n))
    dividers = tuple(right_edge - j * lane for j in range(1, n)) + tuple(center - j * lane for j in range(1, n))
    return (
        dict(
            scene=scene,
            lane=lane,
            d_right=right_edge + pr,
            d_left=left_edge - pl,
            center_line=center,
            edge_lines=(right_edge, left_edge),
            dash_period=rng.uniform(8.0, 14.0),
            dash_len=rng.uniform(2.5, 4.5),
            line_width=rng.uniform(0.1, 0.16),
            parking_right=park[0],
            parking_left=park[1],
            lane_centers=centers,
            lane_dirs=(1,) * n + (-1,) * n,
            lane_lines=dividers,
        )
        | kw
    )


def _city(rng: np.random.Generator) -> Layout:
    """Downtown: 1-2 lanes each way, parking lanes, narrow sidewalks (paving right up to the buildings)."""
    n = 1 + int(rng.random() < 0.4)
    park = (bool(rng.random() < 0.5), bool(rng.random() < 0.4))
    kw = _two_way(rng, "city", rng.uniform(3.0, 3.4), n, int(rng.integers(n)), park)
    style = CENTER_DOUBLE if n == 2 else CENTER_DASHED
    return Layout(
        **kw,
        curb=rng.uniform(0.12, 0.18),
        walk_right=rng.uniform(1.8, 3.2),
        walk_left=rng.uniform(1.8, 3.2),
        yellow_center=bool(rng.random() < 0.4),
        center_style=style,
    )


def _residential(rng: np.random.Generator) -> Layout:
    """Suburb: one lane each way, parking, a sidewalk then lawns (the houses' front yards)."""
    park = (bool(rng.random() < 0.7), bool(rng.random() < 0.6))
    kw = _two_way(rng, "residential", rng.uniform(2.8, 3.3), 1, 0, park)
    return Layout(
        **kw,
        curb=rng.uniform(0.1, 0.15),
        walk_right=rng.uniform(1.5, 2.2),
        walk_left=rng.uniform(1.5, 2.2),
        yellow_center=bool(rng.random() < 0.3),
        center_style=CENTER_NONE if rng.random() < 0.4 else CENTER_DASHED,
        far_mat=G_GRASS,
        grass=_grass(rng),
    )


def _highway(rng: np.random.Generator) -> Layout:
    """Motorway: 2-3 lanes each way, wide shoulders, a median (paved with a barrier, or grass), grass verges."""
    lane, n = rng.uniform(3.5, 3.75), int(rng.integers(2, 4))
    k = int(rng.integers(n))
    shoulder, inner = rng.uniform(2.5, 3.5), rng.uniform(0.8, 1.5)
    grass_median = bool(rng.random() < 0.4)
    median = rng.uniform(6.0, 12.0) if grass_median else rng.uniform(1.0, 2.0)
    right_edge = (k + 0.5) * lane
    inner_edge = right_edge - n * lane
    m_hi, m_lo = inner_edge - inner, inner_edge - inner - median
    far_inner = m_lo - inner
    left_edge = far_inner - n * lane
    centers = tuple((k - j) * lane for j in range(n)) + tuple(far_inner - (j + 0.5) * lane for j in range(n))
    dividers = tuple(right_edge - j * lane for j in range(1, n)) + tuple(far_inner - j * lane for j in range(1, n))
    return Layout(
        lane=lane,
        d_right=right_edge + shoulder,
        d_left=left_edge - rng.uniform(2.5, 3.5),
        curb=rng.uniform(0.03, 0.06),
        walk_right=rng.uniform(3.0, 6.0),
        walk_left=rng.uniform(3.0, 6.0),
        center_line=0.5 * (m_lo + m_hi),
        edge_lines=(right_edge, inner_edge, far_inner, left_edge),
        dash_period=rng.uniform(12.0, 18.0),
        dash_len=rng.uniform(3.0, 6.0),
        line_width=rng.uniform(0.15, 0.22),
        yellow_center=False,
        parking_right=False,
        parking_left=False,
        scene="highway",
        lane_centers=centers,
        lane_dirs=(1,) * n + (-1,) * n,
        lane_lines=dividers,
        center_style=CENTER_NONE,
        median=(m_lo, m_hi) if grass_median else None,
        walk_mat=G_GRASS,
        far_mat=G_GRASS,
        grass=_grass(rng),
    )


def _rural(rng: np.random.Generator) -> Layout:
    """Country road: one narrow lane each way, a low asphalt edge, grass verges, then meadows and fields."""
    kw = _two_way(rng, "rural", rng.uniform(2.6, 3.1), 1, 0, (False, False))
    edges = kw.pop("edge_lines")
    if rng.random() < 0.5:
        edges = ()  # no edge lines
    return Layout(
        **kw,
        edge_lines=edges,
        curb=rng.uniform(0.03, 0.07),
        walk_right=rng.uniform(1.0, 3.5),
        walk_left=rng.uniform(1.0, 3.5),
        yellow_center=bool(rng.random() < 0.2),
        center_style=CENTER_NONE if rng.random() < 0.35 else CENTER_DASHED,
        walk_mat=G_GRASS,
        far_mat=G_GRASS,
        grass=_grass(rng),
    )


def _grass(rng: np.random.Generator) -> tuple[float, float, float]:
    """A grass color (fresh green to dry olive)."""
    dry = 0.6 * rng.uniform(0.0, 1.0) ** 2  # (green stays the largest channel)
    return (0.2 + 0.22 * dry, rng.uniform(0.36, 0.44) - 0.04 * dry, 0.12 + 0.04 * dry)


_V2 = {"city": _city, "residential": _residential, "highway": _highway, "rural": _rural}

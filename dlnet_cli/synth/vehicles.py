"""Vehicle models made of boxes: car, van, truck with trailer, bus (and a plain box, for tests).

A :class:`Model` lists its parts in vehicle coordinates (meters): ``a`` lateral (+ = the vehicle's right), ``b``
along (+ = forward; the model spans ``b`` in ``[-length / 2, length / 2]``), ``y0 .. y1`` the height above the road
(up), ``hx`` / ``hz`` the lateral / along half-sizes. Every class has a body (``M_BODY``, per-vehicle color and
brightness), windows (``M_GLASS``: thin boxes 1 cm proud of the cabin), wheels (``M_WHEEL``: dark axle boxes with
lighter hubs), head / tail lights (``M_LAMP``) and bumpers (``M_BUMPER``, also the number plate).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dlnet_cli.synth.scene import CAR_PALETTE, M_BODY, M_BUMPER, M_GLASS, M_LAMP, M_WHEEL

CLASSES = ("car", "van", "truck", "bus")

# the v1 parked-car palette, plus white, silver and black
_PAINT = np.vstack([CAR_PALETTE, [[0.92, 0.92, 0.9], [0.66, 0.67, 0.7], [0.05, 0.06, 0.08]]])
_GLASS = np.array([0.07, 0.085, 0.11]) + 0.22 * np.array([0.55, 0.64, 0.78])  # dark, with a sky tint
_TIRE, _HUB = np.array([0.05, 0.05, 0.055]), np.array([0.5, 0.5, 0.52])
_TAIL, _HEAD, _PLATE = np.array([1.5, 0.12, 0.08]), np.array([1.3, 1.28, 1.15]), np.array([0.85, 0.85, 0.8])


@dataclass
class Model:
    """A vehicle's parts: ``geom`` ``(P, 6)`` rows ``a, b, y0, y1, hx, hz`` (m), ``mat`` ``(P,)`` int,
    ``color`` ``(P, 3)`` RGB; overall ``length`` / ``width`` / ``height`` (m) and the class name. ``face``
    ``(P,)``: +1 / -1 for details on the front / rear face (lamps, bumpers, plates: hidden whenever the camera is
    behind that face's plane, which lies ``face_off`` ``(P,)`` m behind the part's center along ``b``), else 0."""

    cls: str
    geom: np.ndarray
    mat: np.ndarray
    color: np.ndarray
    length: float
    width: float
    height: float
    face: np.ndarray
    face_off: np.ndarray


class _Parts:
    """Collects the boxes of one model."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.mats: list[int] = []
        self.cols: list[np.ndarray] = []
        self.faces: list[tuple[float, float]] = []

    def box(self, a: float, b: float, y0: float, y1: float, hx: float, hz: float, mat: int, col, face=None) -> None:
        """A box centered at lateral ``a`` / along ``b`` spanning heights ``y0 .. y1`` (m), half-sizes ``hx, hz``;
        ``face = (sense, b_face)``: a detail proud of the front (+1) / rear (-1) face at ``b_face``, inside the
        outline of that face (so that the body hides it from behind the face's plane)."""
        self.rows.append((a, b, y0, y1, hx, hz))
        self.mats.append(mat)
        self.cols.append(np.asarray(col, np.float64))
        self.faces.append((0.0, 0.0) if face is None else (float(face[0]), b - face[1]))

    def span(self, b0: float, b1: float, y0: float, y1: float, hx: float, mat: int, col, a: float = 0.0) -> None:
        """A box from ``b0`` to ``b1`` along (m)."""
        self.box(a, 0.5 * (b0 + b1), y0, y1, hx, 0.5 * abs(b1 - b0), mat, col)

    def wheels(self, bs: tuple[float, ...], r: float, hw: float, under: float) -> None:
        """Axles at ``bs`` (m along): a full-width dark box per axle (the wheels) and a hub; between them a dark
        underbody from the road up to ``under`` m (the shadowed space under the vehicle)."""
        self.span(min(bs), max(bs), 0.0, under, hw - 0.12, M_WHEEL, 1.3 * _TIRE)
        for b in bs:
            self.box(0.0, b, 0.0, 2 * r, hw + 0.01, r, M_WHEEL, _TIRE)
            self.box(0.0, b, 0.45 * r, 1.55 * r, hw + 0.02, 0.55 * r, M_WHEEL, _HUB)

    def lamps(self, b: float, sense: float, a: float, y0: float, y1: float, hx: float, col) -> None:
        """A pair of lamps at lateral ``+-a``, 2 cm proud of the face at ``b`` (``sense``: +1 front, -1 rear)."""
        for s in (-1.0, 1.0):
            self.box(s * a, b - sense * 0.015, y0, y1, hx, 0.035, M_LAMP, col, (sense, b))

    def end(self, b: float, sense: float, hw: float, y0: float, y1: float, col, plate_y: float) -> None:
        """A bumper ``y0 .. y1`` 4 cm proud of the face at ``b`` and a number plate at height ``plate_y`` (2 cm proud
        of the bumper or of the face)."""
        self.box(0.0, b - sense * 0.04, y0, y1, hw - 0.03, 0.08, M_BUMPER, col, (sense, b))
        proud = 0.06 if y0 <= plate_y <= y1 else 0.02
        self.box(0.0, b + sense * (proud - 0.03), plate_y, plate_y + 0.12, 0.26, 0.03, M_BUMPER, _PLATE, (sense, b))

    def done(self, cls: str, length: float, width: float, height: float) -> Model:
        geom = np.array(self.rows, np.float64).reshape(-1, 6)
        color = np.array(self.cols, np.float64).reshape(-1, 3)
        face = np.array(self.faces, np.float64).reshape(-1, 2)
        return Model(cls, geom, np.array(self.mats, np.int64), color, length, width, height, face[:, 0], face[:, 1])


def _paint(rng: np.random.Generator, dark: float = 0.7) -> np.ndarray:
    """A body color: a palette entry times a per-vehicle brightness."""
    return np.clip(_PAINT[rng.integers(len(_PAINT))] * rng.uniform(dark, 1.2), 0.0, 1.0)


def _bumper(rng: np.random.Generator, body: np.ndarray) -> np.ndarray:
    return body * 0.85 if rng.random() < 0.5 else np.array([0.1, 0.1, 0.11]) * rng.uniform(0.8, 1.6)


def car(rng: np.random.Generator) -> Model:
    """A car, about 4.5 x 1.8 x 1.5 m: body, cabin with windshield / rear / side windows and a B pillar."""
    L, W, H = rng.uniform(4.1, 4.9), rng.uniform(1.7, 1.88), rng.uniform(1.4, 1.56)
    hl, hw, body = 0.5 * L, 0.5 * W, rng.uniform(0.85, 0.95)
    col, r = _paint(rng), rng.uniform(0.3, 0.34)
    m = _Parts()
    m.span(-hl, hl, 0.2, body, hw, M_BODY, col)
    cl, cb = L * rng.uniform(0.45, 0.55), -L * rng.uniform(0.03, 0.09)
    chw = hw - 0.09
    m.box(0.0, cb, body, H, chw, 0.5 * cl, M_BODY, col)
    m.box(0.0, cb, body + 0.06, H - 0.07, chw + 0.01, 0.5 * cl - 0.13, M_GLASS, _GLASS)  # side windows
    m.box(0.0, cb, body + 0.06, H - 0.07, chw - 0.1, 0.5 * cl + 0.01, M_GLASS, _GLASS)  # windshield, rear window
    m.box(0.0, cb + 0.06 * cl, body + 0.05, H - 0.06, chw + 0.02, 0.05, M_BODY, col)  # B pillar
    m.wheels((hl - 0.85, -hl + 0.8), r, hw, 0.21)
    bump = _bumper(rng, col)
    m.end(-hl, -1.0, hw, 0.22, 0.48, bump, 0.52)
    m.end(hl, 1.0, hw, 0.22, 0.46, bump, 0.3)
    m.lamps(-hl, -1.0, hw - 0.24, body - 0.2, body - 0.05, 0.16, _TAIL)
    m.lamps(hl, 1.0, hw - 0.25, body - 0.22, body - 0.1, 0.17, _HEAD)
    return m.done("car", L, W, H)


def van(rng: np.random.Generator) -> Model:
    """A van, about 5 x 2 x 2.2 m: a short hood, a tall box with windshield, cab side windows and a rear window."""
    L, W, H = rng.uniform(4.8, 5.4), rng.uniform(1.9, 2.05), rng.uniform(2.0, 2.45)
    hl, hw, hood = 0.5 * L, 0.5 * W, rng.uniform(0.6, 0.95)
    col, r, belt = _paint(rng), rng.uniform(0.32, 0.36), 1.0
    m = _Parts()
    m.span(-hl, hl, 0.25, belt, hw, M_BODY, col)
    m.span(-hl, hl - hood, belt, H, hw - 0.03, M_BODY, col)
    top = belt + 0.62 * (H - belt)
    m.span(-hl - 0.01, hl - hood + 0.01, belt + 0.08, top, hw - 0.16, M_GLASS, _GLASS)  # windshield, rear window
    m.span(hl - hood - 1.35, hl - hood - 0.12, belt + 0.08, top, hw - 0.02, M_GLASS, _GLASS)  # cab side windows
    m.wheels((hl - 0.8, -hl + 0.95), r, hw, 0.26)
    bump = _bumper(rng, col)
    m.end(-hl, -1.0, hw, 0.25, 0.5, bump, 0.55)
    m.end(hl, 1.0, hw, 0.25, 0.5, bump, 0.32)
    m.lamps(-hl, -1.0, hw - 0.14, belt - 0.1, belt + 0.2, 0.1, _TAIL)
    m.lamps(hl, 1.0, hw - 0.25, belt - 0.25, belt - 0.1, 0.18, _HEAD)
    return m.done("van", L, W, H)


def truck(rng: np.random.Generator) -> Model:
    """A rigid truck of 7-8 m (cab and cargo box) pulling a 6-7.5 m trailer; about 2.5 m wide, 3.4-3.8 m tall."""
    Lt, Lr, gap = rng.uniform(7.0, 8.0), rng.uniform(6.0, 7.5), 0.7
    W, Hb, Hc, cab = rng.uniform(2.45, 2.55), rng.uniform(3.4, 3.8), rng.uniform(2.9, 3.15), rng.uniform(2.0, 2.3)
    L = Lt + gap + Lr
    hl, hw = 0.5 * L, 0.5 * W
    cab_col, box_col = _paint(rng, 0.8), _paint(rng, 0.85) if rng.random() < 0.5 else np.array([0.9, 0.9, 0.88])
    dark, r = np.array([0.1, 0.1, 0.1]), rng.uniform(0.48, 0.52)
    m = _Parts()
    f = hl  # the truck's front
    m.span(f - cab, f, 0.35, Hc, hw - 0.04, M_BODY, cab_col)
    m.span(f - 0.5 * cab, f + 0.01, 1.55, Hc - 0.25, hw - 0.22, M_GLASS, _GLASS)  # windshield
    m.span(f - 0.9 * cab, f - 0.3 * cab, 1.6, Hc - 0.3, hw - 0.03, M_GLASS, _GLASS)  # cab side windows
    m.span(f - Lt, f - cab - 0.12, 0.95, Hb, hw, M_BODY, box_col)  # cargo box
    m.span(-hl, -hl + Lr, 1.0, Hb, hw, M_BODY, box_col)  # trailer
    m.span(-hl + 0.3, f - 0.2, 0.45, 1.0, hw - 0.35, M_BUMPER, dark)  # chassis and drawbar
    m.wheels((f - 1.25, f - Lt + 1.5, -hl + 1.2, -hl + 2.3), r, hw, 0.46)
    m.end(f, 1.0, hw, 0.35, 0.75, dark, 0.78)
    m.box(0.0, -hl + 0.06, 0.45, 0.62, hw - 0.15, 0.06, M_BUMPER, dark)  # under-ride bar
    m.box(0.0, -hl - 0.01, 1.05, 1.17, 0.26, 0.03, M_BUMPER, _PLATE, (-1.0, -hl))
    m.lamps(-hl, -1.0, hw - 0.25, 1.05, 1.25, 0.18, _TAIL)
    m.lamps(f, 1.0, hw - 0.3, 0.8, 0.98, 0.18, _HEAD)
    return m.done("truck", L, W, Hb)


def bus(rng: np.random.Generator) -> Model:
    """A bus, about 12 x 2.5 x 3.2 m: a window band with pillars, a tall windshield, a door, a destination sign."""
    L, W, H = rng.uniform(11.5, 12.5), rng.uniform(2.48, 2.55), rng.uniform(3.0, 3.3)
    hl, hw, r = 0.5 * L, 0.5 * W, rng.uniform(0.48, 0.52)
    col = np.array([[0.85, 0.7, 0.1], [0.75, 0.12, 0.1], [0.15, 0.3, 0.65], [0.9, 0.9, 0.88], [0.2, 0.5, 0.3]])
    col = np.clip(col[rng.integers(len(col))] * rng.uniform(0.8, 1.1), 0, 1)
    m = _Parts()
    m.span(-hl, hl, 0.3, H, hw, M_BODY, col)
    m.span(-hl + 0.6, hl - 0.5, 1.15, H - 0.45, hw + 0.01, M_GLASS, _GLASS)  # window band
    m.span(-hl - 0.01, hl + 0.01, 0.95, H - 0.35, hw - 0.12, M_GLASS, _GLASS)  # windshield, rear window
    for b in np.linspace(-hl + 1.9, hl - 2.3, 5).tolist():  # window pillars
        m.box(0.0, b, 1.12, H - 0.42, hw + 0.02, 0.06, M_BODY, col)
    m.box(hw, hl - 1.35, 0.35, H - 0.45, 0.015, 0.55, M_GLASS, _GLASS)  # front door (right side)
    m.box(0.0, hl + 0.01, H - 0.33, H - 0.12, hw - 0.4, 0.02, M_LAMP, np.array([1.3, 0.75, 0.1]), (1.0, hl))  # sign
    m.wheels((hl - 2.6, -hl + 3.1), r, hw, 0.31)
    m.end(-hl, -1.0, hw, 0.3, 0.6, np.array([0.12, 0.12, 0.12]), 0.62)
    m.end(hl, 1.0, hw, 0.3, 0.58, np.array([0.12, 0.12, 0.12]), 0.62)
    m.lamps(-hl, -1.0, hw - 0.2, 0.75, 1.0, 0.14, _TAIL)
    m.lamps(hl, 1.0, hw - 0.3, 0.7, 0.85, 0.2, _HEAD)
    return m.done("bus", L, W, H)


def box_model(length: float, width: float, height: float, color=(0.6, 0.2, 0.2)) -> Model:
    """A single body box ``length x width x height`` (m) standing on the road (tests: its projection is exact)."""
    m = _Parts()
    m.span(-0.5 * length, 0.5 * length, 0.0, height, 0.5 * width, M_BODY, color)
    return m.done("box", length, width, height)


def make(cls: str, rng: np.random.Generator) -> Model:
    """A random model of class ``cls`` (one of :data:`CLASSES`)."""
    return {"car": car, "van": van, "truck": truck, "bus": bus}[cls](rng)


# per material (M_BODY, M_GLASS, M_WHEEL, M_LAMP, M_BUMPER): color = base * (offset + gain * noise channel)
_FINISH = np.array([[0.9, 0.2, 0], [0.8, 0.4, 1], [0.8, 0.4, 0], [0.94, 0.12, 0], [0.75, 0.5, 0]], np.float32)


def paint_vehicles(col: np.ndarray, mat: np.ndarray, base: np.ndarray, fine: np.ndarray, top: np.ndarray) -> None:
    """Set the colors ``col`` ``(N, 3)`` float32 of the vehicle parts among ``N`` hits (``mat`` in ``M_BODY ..
    M_BUMPER``), in place: smooth paint (roofs and hoods a little lighter), dark glass with a sky tint, rubber,
    bright lamps, plastic. ``base`` ``(N, 3)``: the part colors, ``fine`` ``(N, 3)``: footprint-filtered noise,
    ``top``: on a top face. A function of the surface only (object-anchored)."""
    vm = np.flatnonzero((mat >= M_BODY) & (mat <= M_BUMPER))
    if vm.size == 0:
        return
    m = mat[vm]
    f = _FINISH[m - M_BODY]
    grain = f[:, 0] + f[:, 1] * np.take_along_axis(fine[vm], f[:, 2:3].astype(np.int64), 1)[:, 0]
    c = base[vm] * grain[:, None]
    roof = top[vm] & (m == M_BODY)
    c[roof] = c[roof] * 0.92 + np.float32(0.06)
    col[vm] = c

"""Dashcam artefacts on the recorded image (:class:`Dashcam`): what consumer dashcam footage has that the world
does not - the car's hood at the lower edge, a burnt-in timestamp, the dashboard reflected in the windshield,
letterbox bars.

* **hood** (``--hood``): the bonnet filling the lower edge (a shallow arc, 18-26 % of the image height in the
  middle), painted in a per-seed colour with a vertical shading gradient and a bright highlight streak of its own.
  Fixed to the camera: it does not move with the scene. Drawn before the sensor (it gets the exposure, noise and
  JPEG of the frame).
* **overlay** (``--overlay``): a timestamp ``YYYY-MM-DD HH:MM:SS`` and a speed in white on an opaque dark box in
  the upper-left corner, burnt in after the sensor; the text changes every second (the box does not).
* **reflection** (``--reflection``): a fixed dashboard texture (smooth noise, vent slats, a bright edge) blended
  with a spatially varying opacity of at most :data:`REFLECTION_ALPHA` over the upper three quarters (the
  windshield): semi-transparent, the scene stays visible and moving through it, so it is *not* static.
* **letterbox** (``--letterbox``): constant black bars at the top and the bottom (8 % of the height each), last.

:meth:`Dashcam.static` is the ground truth of the pixels that do not move with the scene (hood, overlay box,
letterbox bars; not the reflection), in the recorded image's pixels (``gt/static/``). Each artefact draws from its
own random generator (``[seed, DASHCAM_TAG, n]``): switching one on leaves every other draw of the drive unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

DASHCAM_TAG = 0xDA5C
REFLECTION_ALPHA = 0.3
LETTERBOX = 0.08  # bar height as a fraction of the image height
_HOOD_COLOURS = ((40, 40, 44), (170, 172, 176), (120, 20, 24), (20, 40, 90), (220, 220, 215), (60, 70, 60))


@dataclass(frozen=True)
class DashcamSpec:
    """Which artefacts a drive's recorded image has (all off: the image as the camera records it)."""

    hood: bool = False
    overlay: bool = False
    reflection: bool = False
    letterbox: bool = False

    @property
    def any(self) -> bool:
        return self.hood or self.overlay or self.reflection or self.letterbox


class Dashcam:
    """The artefacts of one drive, ``size = (W, H)`` pixels, drawn per seed (see the module docstring)."""

    def __init__(self, seed: int, size: tuple[int, int], spec: DashcamSpec, speed: float = 10.0):
        self.spec, self.size, self.speed = spec, (int(size[0]), int(size[1])), float(speed)
        W, H = self.size
        self.text_scale = 0.0
        self.hood_mask = np.zeros((H, W), bool)
        self.hood_rgb = np.zeros((H, W, 3), np.float32)
        if spec.hood:
            self.hood_mask, self.hood_rgb = _hood(np.random.default_rng([seed, DASHCAM_TAG, 1]), W, H)
        self.reflection = _reflection(np.random.default_rng([seed, DASHCAM_TAG, 2]), W, H) if spec.reflection \
            else None
        self.box = self._overlay_box() if spec.overlay else None
        self.bar = max(1, int(round(LETTERBOX * H))) if spec.letterbox else 0

    def _overlay_box(self) -> tuple[int, int, int, int]:
        """``(x0, y0, x1, y1)`` of the timestamp's box in the upper-left corner (below a letterbox bar), sized to
        hold the widest text (font scale :attr:`text_scale`)."""
        W, H = self.size
        h = max(10, int(round(0.08 * H)))
        self.text_scale = s = (h - 4) / 22.0
        (tw, _), _ = cv2.getTextSize("2026-06-01 08:00:00 000KM/H", cv2.FONT_HERSHEY_SIMPLEX, s, _thickness(s))
        y0 = int(round(LETTERBOX * H)) + 2
        return 2, y0, min(W - 2, 2 + tw + 6), y0 + h

    def optics(self, img: np.ndarray) -> np.ndarray:
        """What the lens sees in front of the scene (before the sensor): the reflection, then the hood.
        ``(H, W, 3)`` uint8 -> uint8 (a copy when anything is drawn)."""
        if self.reflection is None and not self.spec.hood:
            return img
        x = img.astype(np.float32)
        if self.reflection is not None:
            tex, alpha = self.reflection
            x = x * (1.0 - alpha[..., None]) + tex * alpha[..., None]
        if self.spec.hood:
            x[self.hood_mask] = self.hood_rgb[self.hood_mask]
        return np.clip(x + 0.5, 0, 255).astype(np.uint8)

    def burn(self, img: np.ndarray, t: float) -> np.ndarray:
        """What the dashcam writes over the developed frame at time ``t`` (s): the overlay, then the letterbox."""
        if self.box is None and not self.bar:
            return img
        img = img.copy()
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            img[y0:y1, x0:x1] = (16, 16, 16)
            sec = int(t)
            text = f"2026-06-01 08:{12 + sec // 60 % 48:02d}:{sec % 60:02d} {self.speed * 3.6:.0f}KM/H"
            s = self.text_scale
            cv2.putText(img, text, (x0 + 3, y1 - max(2, (y1 - y0) // 4)), cv2.FONT_HERSHEY_SIMPLEX, s,
                        (235, 235, 235), _thickness(s), cv2.LINE_AA)
        if self.bar:
            img[: self.bar] = 0
            img[-self.bar :] = 0
        return img

    def static(self) -> np.ndarray:
        """``(H, W)`` bool ground truth of the static pixels: hood, overlay box, letterbox bars."""
        W, H = self.size
        m = self.hood_mask.copy()
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            m[y0:y1, x0:x1] = True
        if self.bar:
            m[: self.bar] = True
            m[-self.bar :] = True
        return m

    def meta(self) -> dict:
        """The ``meta.json`` entry."""
        W, H = self.size
        return {"hood": self.spec.hood, "overlay": self.spec.overlay, "reflection": self.spec.reflection,
                "letterbox": self.spec.letterbox, "letterbox_rows": self.bar,
                "overlay_box": list(self.box) if self.box is not None else None,
                "static_share": float(self.static().mean()),
                "static": "gt/static/NNNNNN.png (uint8 0 / 255) in the recorded image's pixels (frames/, video.mp4): "
                "hood, overlay box, letterbox bars; not the reflection"}


def _hood(rng: np.random.Generator, W: int, H: int) -> tuple[np.ndarray, np.ndarray]:
    """The hood's mask (H, W) bool and colour (H, W, 3) float32: an arc over the lower edge, shaded, with a
    highlight streak."""
    top = rng.uniform(0.18, 0.26) * H  # height in the middle
    side = rng.uniform(0.3, 0.6) * top  # height at the image's sides
    bend = rng.uniform(-0.08, 0.08) * W  # the hood's middle need not be the image's
    x = (np.arange(W) - (W / 2 + bend)) / (W / 2)
    height = side + (top - side) * np.clip(1.0 - x**2, 0.0, 1.0)
    rows = np.arange(H)[:, None]
    mask = rows >= (H - height)[None, :]
    base = np.asarray(_HOOD_COLOURS[int(rng.integers(len(_HOOD_COLOURS)))], np.float32)
    depth = np.clip((rows - (H - height)[None, :]) / max(top, 1.0), 0.0, 1.0)  # 0 at the hood's edge, 1 below
    shade = 1.05 - 0.45 * depth  # lit edge, darker toward the windshield's base
    streak_x = rng.uniform(-0.5, 0.5)
    streak = np.exp(-(((x - streak_x) / 0.12) ** 2))[None, :] * np.exp(-(((depth - 0.35) / 0.2) ** 2))
    rgb = base[None, None] * shade[..., None] + 110.0 * streak[..., None]
    rgb = cv2.GaussianBlur(rgb.astype(np.float32), (0, 0), 0.8)
    return mask, np.clip(rgb, 0, 255).astype(np.float32)


def _reflection(rng: np.random.Generator, W: int, H: int) -> tuple[np.ndarray, np.ndarray]:
    """The dashboard's reflection: texture (H, W, 3) float32 0..255 and opacity (H, W) float32 in
    [0, :data:`REFLECTION_ALPHA`] over the upper three quarters."""
    noise = cv2.resize(rng.uniform(0, 1, (max(2, H // 16), max(2, W // 16))).astype(np.float32), (W, H),
                       interpolation=cv2.INTER_CUBIC)
    tex = (60.0 + 120.0 * noise)[..., None] * np.asarray([1.0, 0.97, 0.92], np.float32)
    v0 = int(rng.uniform(0.35, 0.5) * H)  # vent slats
    for k in range(6):
        x0 = int((0.15 + 0.1 * k + rng.uniform(-0.02, 0.02)) * W)
        cv2.rectangle(tex, (x0, v0), (x0 + max(2, W // 40), v0 + max(3, H // 10)), (215, 215, 205), -1)
    edge = int(rng.uniform(0.15, 0.25) * H)  # the dashboard's bright edge
    cv2.line(tex, (0, edge + H // 12), (W - 1, edge), (240, 240, 230), max(1, H // 60))
    tex = cv2.GaussianBlur(tex.astype(np.float32), (0, 0), 1.2)
    rows = np.arange(H, dtype=np.float32)[:, None] / H
    cols = np.arange(W, dtype=np.float32)[None, :] / W
    alpha = REFLECTION_ALPHA * np.clip(1.0 - rows / 0.75, 0.0, 1.0) ** 0.5 * (0.6 + 0.4 * np.sin(np.pi * cols))
    return np.clip(tex, 0, 255).astype(np.float32), alpha.astype(np.float32)


def _thickness(scale: float) -> int:
    return max(1, int(round(scale * 1.5)))

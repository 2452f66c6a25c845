"""Pinhole camera intrinsics and their exact update under crop and resize: the one K convention of the package.

Pixel convention: pixel centers sit at integer coordinates (OpenCV's K, ``cv2.resize`` and
:func:`dlnet_cli.geometry.projection.pixel_grid` all use it): a point projects to ``u = fx * x / z + cx`` and pixel
``i`` covers ``[i - 0.5, i + 0.5]``. Cropping at ``(x0, y0)`` shifts the principal point by the crop origin; resizing
by ``(sx, sy)`` maps a pixel coordinate ``u`` to ``(u + 0.5) * sx - 0.5``, so ``fx' = fx * sx`` and
``cx' = (cx + 0.5) * sx - 0.5`` (likewise y). Both are exact: a 3D point lands on the same image content.
:func:`scale_intrinsics` is that rule for K matrices (numpy or torch, batched); :meth:`Intrinsics.resize` uses it.

>>> K = np.array([[40.0, 0.0, 19.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])  # centre of a 40x24 image
>>> scale_intrinsics(K, 0.5, 0.5)[:2, 2].tolist()  # centre of the 20x12 image
[9.5, 5.5]
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from dlnet_cli.errors import DlnetError


class IntrinsicsGuessWarning(UserWarning):
    """Issued when intrinsics are guessed (from a field of view) instead of read from a calibration."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels.

    Attributes:
        fx, fy: focal lengths (pixels).
        cx, cy: principal point (pixels, continuous coordinates, see the module docstring).
        width, height: image size that K refers to (pixels), ``None`` when unknown.
        dist: OpenCV distortion coefficients ``k1 k2 p1 p2 [k3 ...]`` or ``None`` (no distortion).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None
    dist: tuple[float, ...] | None = None

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - K is the standard name
        """The (3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64)

    @property
    def size(self) -> tuple[int, int] | None:
        """``(width, height)`` or ``None`` when unknown."""
        if self.width is None or self.height is None:
            return None
        return (self.width, self.height)

    @property
    def has_distortion(self) -> bool:
        """True when there are non-zero distortion coefficients."""
        return self.dist is not None and any(d != 0.0 for d in self.dist)

    def crop(self, x0: int, y0: int, width: int, height: int) -> Intrinsics:
        """Intrinsics of the crop ``image[y0:y0+height, x0:x0+width]`` (exact: ``cx -= x0``, ``cy -= y0``)."""
        if width <= 0 or height <= 0:
            raise ValueError(f"crop size must be positive, got {width}x{height}")
        if self.size is not None and (x0 < 0 or y0 < 0 or x0 + width > self.width or y0 + height > self.height):
            raise ValueError(f"crop ({x0}, {y0}, {width}x{height}) leaves the {self.width}x{self.height} image")
        return replace(self, cx=self.cx - x0, cy=self.cy - y0, width=int(width), height=int(height))

    def resize(self, width: int, height: int) -> Intrinsics:
        """Intrinsics after resizing the whole image to ``width x height`` (exact, as ``cv2.resize`` samples).

        With ``sx = width / self.width``: ``fx' = fx * sx`` and ``cx' = (cx + 0.5) * sx - 0.5`` (pixel centers at
        integer coordinates); likewise y. The current size must be known.
        """
        if self.size is None:
            raise ValueError("resize needs the image size that K refers to (use with_size first)")
        if width <= 0 or height <= 0:
            raise ValueError(f"resize size must be positive, got {width}x{height}")
        K = scale_intrinsics(self.K, width / self.width, height / self.height)
        return replace(self, fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
                       width=int(width), height=int(height))

    def with_size(self, width: int, height: int) -> Intrinsics:
        """Declare the image size K refers to (no rescaling); DlnetError if the principal point lies outside it."""
        if width <= 0 or height <= 0:
            raise DlnetError(f"image size must be positive, got {width}x{height}")
        _check_principal_point(self.cx, self.cy, width, height, "intrinsics")
        return replace(self, width=int(width), height=int(height))

    def describe(self) -> str:
        """A short human-readable summary (one line)."""
        size = f" for {self.width}x{self.height}" if self.size else ""
        dist = " + distortion" if self.has_distortion else ""
        return f"fx={self.fx:.2f} fy={self.fy:.2f} cx={self.cx:.2f} cy={self.cy:.2f}{size}{dist}"

    def to_dict(self) -> dict:
        """JSON-friendly dict (for run metadata)."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
            "dist": list(self.dist) if self.dist is not None else None,
        }


def _check_principal_point(cx: float, cy: float, width: int, height: int, where: str) -> None:
    if not (0.0 <= cx <= width and 0.0 <= cy <= height):
        raise DlnetError(
            f"{where}: principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} image "
            "(is the file for another resolution?)"
        )


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> Intrinsics:
    """Guess intrinsics from the horizontal field of view: ``fx = fy = (width / 2) / tan(hfov / 2)``, centered.

    Always issues an :class:`IntrinsicsGuessWarning` (``warnings.warn``): metric results depend on K, so a guess
    should be replaced by a calibration (``dlnet calibrate``) or the camera's data sheet.
    """
    if width <= 0 or height <= 0:
        raise DlnetError(f"image size must be positive, got {width}x{height}")
    if not (math.isfinite(hfov_deg) and 0.0 < hfov_deg < 180.0):
        raise DlnetError(f"horizontal field of view must be between 0 and 180 degrees, got {hfov_deg:g}")
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    warnings.warn(
        f"no intrinsics given: guessing K from a {hfov_deg:g} degree horizontal field of view (fx = fy = {f:.1f} px); "
        "pass --intrinsics for accurate metric results",
        IntrinsicsGuessWarning,
        stacklevel=2,
    )
    return Intrinsics(fx=f, fy=f, cx=width / 2.0, cy=height / 2.0, width=int(width), height=int(height))


def scale_intrinsics(K, sx: float, sy: float):
    """K ``(..., 3, 3)`` (numpy array or torch tensor, any batch shape) of an image resized by ``(sx, sy)``.

    ``fx' = fx * sx``, ``cx' = (cx + 0.5) * sx - 0.5`` and likewise y (pixel centers at integer coordinates, as
    ``cv2.resize`` and ``F.interpolate(..., align_corners=False)`` sample); the last row stays ``0 0 1``.
    Returns a new array of K's type; K is not modified.
    """
    out = K * 1.0  # a copy, numpy or torch alike
    out[..., 0, 0] = K[..., 0, 0] * sx
    out[..., 0, 1] = K[..., 0, 1] * sx
    out[..., 1, 1] = K[..., 1, 1] * sy
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out

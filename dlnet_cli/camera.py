"""Pinhole camera intrinsics: loading, validation, exact update under crop / resize, a field-of-view guess.

Pixel convention: pixel centers sit at integer coordinates (OpenCV's K, ``cv2.resize`` and
:func:`dlnet_cli.geometry.pixel_grid` all use it): a point projects to ``u = fx * x / z + cx`` and pixel ``i`` covers
``[i - 0.5, i + 0.5]``. Cropping at ``(x0, y0)`` shifts the principal point by the crop origin; resizing by
``(sx, sy)`` maps a pixel coordinate ``u`` to ``(u + 0.5) * sx - 0.5``, so ``fx' = fx * sx`` and
``cx' = (cx + 0.5) * sx - 0.5`` (likewise y). Both are exact: a 3D point lands on the same image content.

Intrinsics files (``--intrinsics``), parsed by :func:`load_intrinsics`:

* a 3x3 K: three rows of three numbers (whitespace or comma separated, ``#`` comments allowed), or
* one line ``fx fy cx cy``,
* either optionally followed by a line ``dist k1 k2 p1 p2 [k3]`` (OpenCV order; :func:`write_intrinsics` and
  ``dlnet calibrate`` write this form);
* a KITTI raw ``calib_cam_to_cam.txt`` (``P_rect_02``, image size from ``S_rect_02``);
* a KITTI object ``calib/*.txt`` (``P2``).
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.userfiles import read_text

if TYPE_CHECKING:
    import torch

__all__ = [
    "CalibrationResult",
    "calibrate_chessboard",
    "parse_pattern",
    "resolve_intrinsics",
    "Intrinsics",
    "IntrinsicsGuessWarning",
    "intrinsics_from_fov",
    "load_intrinsics",
    "undistort_maps",
    "write_intrinsics",
]

_KEY_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:(.*)$")
_SPLIT_RE = re.compile(r"[,\s]+")
_DIST_LENGTHS = (4, 5, 8, 12, 14)  # the lengths OpenCV accepts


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
        sx = width / self.width
        sy = height / self.height
        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=int(width),
            height=int(height),
        )

    def with_size(self, width: int, height: int) -> Intrinsics:
        """Declare the image size K refers to (no rescaling); DlnetError if the principal point lies outside it."""
        if width <= 0 or height <= 0:
            raise DlnetError(f"image size must be positive, got {width}x{height}")
        _check_principal_point(self.cx, self.cy, width, height, "intrinsics")
        return replace(self, width=int(width), height=int(height))

    def to_torch(self, batch: int = 1, dtype: torch.dtype | None = None, device: torch.device | str | None = None):
        """K as a ``(batch, 3, 3)`` tensor (default float32)."""
        import torch

        K = torch.as_tensor(self.K, dtype=dtype or torch.float32, device=device)
        return K.unsqueeze(0).expand(batch, 3, 3).clone()

    def scaled_to(self, width: int, height: int) -> Intrinsics:
        """Like :meth:`resize`, but a no-op when the size already matches."""
        if self.size == (width, height):
            return self
        return self.resize(width, height)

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


def _parse_numbers(text: str, path: Path, line_no: int) -> list[float]:
    values = []
    for token in _SPLIT_RE.split(text.strip()):
        if not token:
            continue
        try:
            values.append(float(token))
        except ValueError:
            raise DlnetError(f"intrinsics file {path}: line {line_no}: {token!r} is not a number") from None
    return values


def _validate(path: Path, K: np.ndarray, dist: tuple[float, ...] | None) -> None:
    where = f"intrinsics file {path}"
    if not np.all(np.isfinite(K)):
        raise DlnetError(f"{where}: K contains NaN or infinite values")
    if dist is not None and not all(math.isfinite(d) for d in dist):
        raise DlnetError(f"{where}: distortion coefficients contain NaN or infinite values")
    if K[2, 0] != 0.0 or K[2, 1] != 0.0 or K[2, 2] != 1.0:
        raise DlnetError(f"{where}: the last row of K must be 0 0 1, got {' '.join(f'{v:g}' for v in K[2])}")
    if K[1, 0] != 0.0:
        raise DlnetError(f"{where}: K[1][0] must be 0, got {K[1, 0]:g}")
    if K[0, 0] <= 0.0 or K[1, 1] <= 0.0:
        raise DlnetError(f"{where}: focal lengths must be positive, got fx={K[0, 0]:g} fy={K[1, 1]:g}")
    if K[0, 2] < 0.0 or K[1, 2] < 0.0:
        raise DlnetError(f"{where}: principal point must be non-negative, got cx={K[0, 2]:g} cy={K[1, 2]:g}")
    if K[0, 1] != 0.0:
        warnings.warn(f"{where}: skew K[0][1]={K[0, 1]:g} is ignored", stacklevel=3)


def _parse_key_value(path: Path, lines: list[tuple[int, str]]) -> tuple[np.ndarray, tuple[int, int] | None]:
    """KITTI calibration files: ``key: values`` lines. Returns (K (3,3), size or None)."""
    entries: dict[str, tuple[int, str]] = {}
    for line_no, line in lines:
        m = _KEY_RE.match(line)
        if m:
            entries[m.group(1)] = (line_no, m.group(2))
    for key, size_key in (("P_rect_02", "S_rect_02"), ("P2", None)):
        if key in entries:
            line_no, text = entries[key]
            values = _parse_numbers(text, path, line_no)
            if len(values) != 12:
                raise DlnetError(
                    f"intrinsics file {path}: line {line_no}: {key} must hold 12 numbers (3x4), found {len(values)}"
                )
            P = np.asarray(values, dtype=np.float64).reshape(3, 4)
            size = None
            if size_key and size_key in entries:
                s_line, s_text = entries[size_key]
                s = _parse_numbers(s_text, path, s_line)
                if len(s) != 2 or not all(math.isfinite(v) and v > 0 and v == round(v) for v in s):
                    raise DlnetError(f"intrinsics file {path}: line {s_line}: {size_key} must be 'width height'")
                size = (int(s[0]), int(s[1]))
            return P[:, :3].copy(), size
    raise DlnetError(
        f"intrinsics file {path}: a 'key: value' calibration file needs P_rect_02 (KITTI raw calib_cam_to_cam.txt) "
        "or P2 (KITTI object calib), found neither"
    )


def _parse_plain(path: Path, lines: list[tuple[int, str]]) -> tuple[np.ndarray, tuple[float, ...] | None]:
    """3x3 K or ``fx fy cx cy``, optionally followed by ``dist ...``. Returns (K (3,3), dist or None)."""
    rows: list[tuple[int, list[float]]] = []
    dist: tuple[float, ...] | None = None
    for line_no, line in lines:
        head = line.split(maxsplit=1)
        if head and head[0].lower().rstrip(":") == "dist":
            if dist is not None:
                raise DlnetError(f"intrinsics file {path}: line {line_no}: a second 'dist' line")
            values = _parse_numbers(head[1] if len(head) > 1 else "", path, line_no)
            if len(values) not in _DIST_LENGTHS:
                raise DlnetError(
                    f"intrinsics file {path}: line {line_no}: 'dist' needs k1 k2 p1 p2 [k3] "
                    f"(4 or 5 numbers), found {len(values)}"
                )
            dist = tuple(values)
            continue
        if dist is not None:
            raise DlnetError(f"intrinsics file {path}: line {line_no}: the 'dist' line must come last")
        rows.append((line_no, _parse_numbers(line, path, line_no)))
    counts = [len(r) for _, r in rows]
    if counts == [4]:
        fx, fy, cx, cy = rows[0][1]
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)
    elif counts == [3, 3, 3]:
        K = np.asarray([r for _, r in rows], dtype=np.float64)
    else:
        found = "no numbers" if not rows else f"{len(rows)} row(s) of {'/'.join(str(c) for c in counts)} numbers"
        raise DlnetError(
            f"intrinsics file {path}: expected a 3x3 K (3 rows of 3 numbers) or one line 'fx fy cx cy', found {found}"
        )
    return K, dist


def load_intrinsics(path: str | Path, image_size: tuple[int, int] | None = None) -> Intrinsics:
    """Read and validate an intrinsics file (formats in the module docstring).

    Args:
        path: the file.
        image_size: ``(width, height)`` of the images K is meant for, if known: the principal point must lie inside
            it, and it becomes the returned size. A file that states its own size (KITTI ``S_rect_02``) must agree.

    Raises:
        DlnetError: one line naming the file and what is wrong (missing, empty, wrong shape, not a number, NaN/inf,
            non-positive focal length, last row not ``0 0 1``, principal point outside the image).
    """
    path = Path(path)
    text = read_text(path, "intrinsics file")
    lines = []
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if line:
            lines.append((i, line))
    if not lines:
        raise DlnetError(f"intrinsics file {path} is empty")

    size: tuple[int, int] | None = None
    dist: tuple[float, ...] | None = None
    if any((m := _KEY_RE.match(line)) and m.group(1).lower() != "dist" for _, line in lines):
        K, size = _parse_key_value(path, lines)
    else:
        K, dist = _parse_plain(path, lines)
    _validate(path, K, dist)
    if image_size is not None:
        w, h = int(image_size[0]), int(image_size[1])
        if size is not None and size != (w, h):
            raise DlnetError(f"intrinsics file {path} is for {size[0]}x{size[1]} images, but the images are {w}x{h}")
        size = (w, h)
    if size is not None:
        _check_principal_point(K[0, 2], K[1, 2], size[0], size[1], f"intrinsics file {path}")
    return Intrinsics(
        fx=float(K[0, 0]),
        fy=float(K[1, 1]),
        cx=float(K[0, 2]),
        cy=float(K[1, 2]),
        width=size[0] if size else None,
        height=size[1] if size else None,
        dist=dist,
    )


def resolve_intrinsics(
    path: str | Path | None, image_size: tuple[int, int], fov_deg: float | None = None
) -> Intrinsics:
    """The intrinsics a command uses for images of ``image_size = (width, height)`` (the video's native size).

    With ``path``: :func:`load_intrinsics` (validated against ``image_size``). Without: the field-of-view guess
    (:func:`intrinsics_from_fov`, which warns); DlnetError if ``fov_deg`` is None too.
    """
    if path is not None:
        return load_intrinsics(path, image_size)
    if fov_deg is None:
        raise DlnetError("no camera intrinsics: pass --intrinsics K.txt (see `dlnet calibrate`) or --fov DEGREES")
    return intrinsics_from_fov(image_size[0], image_size[1], fov_deg)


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


def format_intrinsics(intr: Intrinsics) -> str:
    """The text :func:`write_intrinsics` writes: the 3x3 K, then ``dist ...`` if there are coefficients."""
    K = intr.K
    lines = []
    if intr.size is not None:
        lines.append(f"# camera matrix K (pixels) for {intr.width}x{intr.height} images")
    lines += [" ".join(repr(float(v)) for v in row) for row in K]
    if intr.dist is not None:
        lines.append("dist " + " ".join(repr(float(v)) for v in intr.dist))
    return "\n".join(lines) + "\n"


def write_intrinsics(path: str | Path, intr: Intrinsics) -> None:
    """Write ``intr`` atomically as the 3x3 matrix, then an optional line ``dist k1 k2 p1 p2 [k3]``.

    The image size, when known, goes into a ``#`` comment (informative; the loader ignores comments).
    """
    from dlnet_cli.outputs import write_text

    write_text(path, format_intrinsics(intr))


def undistort_maps(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
    """Maps for ``cv2.remap`` that undistort images of ``intr``'s size (compute once per video).

    Uses ``cv2.getOptimalNewCameraMatrix(alpha=0)`` (only valid pixels kept, same image size) and
    ``cv2.initUndistortRectifyMap`` (fixed-point maps, ``CV_16SC2``). Apply with
    ``cv2.remap(img, map1, map2, cv2.INTER_LINEAR)``.

    Returns:
        map1 (H, W, 2) int16, map2 (H, W) uint16, and the intrinsics of the undistorted images (``dist=None``).
    """
    import cv2

    if intr.size is None:
        raise DlnetError("undistortion needs the image size that K refers to")
    w, h = intr.size
    dist = np.asarray(intr.dist if intr.dist is not None else (0.0, 0.0, 0.0, 0.0), dtype=np.float64)
    new_K, _roi = cv2.getOptimalNewCameraMatrix(intr.K, dist, (w, h), 0, (w, h))
    map1, map2 = cv2.initUndistortRectifyMap(intr.K, dist, None, new_K, (w, h), cv2.CV_16SC2)
    new_intr = Intrinsics(
        fx=float(new_K[0, 0]), fy=float(new_K[1, 1]), cx=float(new_K[0, 2]), cy=float(new_K[1, 2]), width=w, height=h
    )
    return map1, map2, new_intr


# ------------------------------------------------------------------------------------------- chessboard calibration

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
_PATTERN_RE = re.compile(r"^\s*(\d+)\s*[xX*,]\s*(\d+)\s*$")


def parse_pattern(text: str) -> tuple[int, int]:
    """``"9x6"`` -> ``(9, 6)``: inner corners per row x per column; DlnetError if malformed or below 2x2."""
    m = _PATTERN_RE.match(str(text))
    if not m:
        raise DlnetError(f"chessboard pattern {text!r} must look like 9x6 (inner corners per row x per column)")
    cols, rows = int(m.group(1)), int(m.group(2))
    if cols < 2 or rows < 2:
        raise DlnetError(f"chessboard pattern {text!r} needs at least 2x2 inner corners")
    return cols, rows


@dataclass(frozen=True)
class CalibrationResult:
    """Outcome of :func:`calibrate_chessboard`.

    Attributes:
        intrinsics: K and distortion for ``image_size``.
        rms: RMS reprojection error over all corners (pixels).
        image_size: ``(width, height)`` of the images used.
        used: the images whose corners went into the calibration, with their own RMS error (pixels).
        rejected: the images left out, with the reason.
    """

    intrinsics: Intrinsics
    rms: float
    image_size: tuple[int, int]
    used: tuple[tuple[Path, float], ...]
    rejected: tuple[tuple[Path, str], ...]


def calibrate_chessboard(
    images: list[Path] | tuple[Path, ...],
    pattern: tuple[int, int],
    square: float = 0.025,
    min_images: int = 3,
    on_image=None,
) -> CalibrationResult:
    """Calibrate a camera from chessboard photos with OpenCV.

    Images whose size differs from the most common size are rejected (K is only valid for one size), as are images
    where ``cv2.findChessboardCorners`` finds no board. Corners are refined with ``cv2.cornerSubPix`` (large images are
    searched downscaled to at most 1600 px, then refined at full resolution); ``cv2.calibrateCamera`` estimates K and
    ``k1 k2 p1 p2 k3``.

    Args:
        images: image files.
        pattern: inner corners ``(per row, per column)``, e.g. ``(9, 6)``.
        square: square size in meters (only scales the board poses; K does not depend on it).
        min_images: fewest usable images accepted.
        on_image: optional callback ``f(path)`` after each image (progress).

    Raises:
        DlnetError: no images, or fewer than ``min_images`` usable ones.
    """
    from collections import Counter

    import cv2

    if not images:
        raise DlnetError("no calibration images given")
    if not (square > 0 and math.isfinite(square)):
        raise DlnetError(f"chessboard square size must be positive, got {square:g}")
    cols, rows = pattern
    grays: list[tuple[Path, np.ndarray]] = []
    rejected: list[tuple[Path, str]] = []
    for p in images:
        p = Path(p)
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) if p.is_file() else None
        if gray is None:
            rejected.append((p, "not a readable image" if p.exists() else "file does not exist"))
            if on_image:
                on_image(p)
        else:
            grays.append((p, gray))
    if not grays:
        raise DlnetError(f"none of the {len(images)} calibration images could be read")
    sizes = Counter((g.shape[1], g.shape[0]) for _, g in grays)
    first_size = (grays[0][1].shape[1], grays[0][1].shape[0])
    best = max(sizes.values())
    size = first_size if sizes[first_size] == best else sizes.most_common(1)[0][0]

    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    used: list[Path] = []
    corners_all: list[np.ndarray] = []
    for p, gray in grays:
        w, h = gray.shape[1], gray.shape[0]
        if (w, h) != size:
            rejected.append((p, f"size {w}x{h} differs from the other images' {size[0]}x{size[1]}"))
        else:
            scale = min(1.0, 1600.0 / max(w, h))
            small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            found, corners = cv2.findChessboardCorners(small, (cols, rows), flags)
            if not found:
                rejected.append((p, f"no {cols}x{rows} chessboard found"))
            else:
                if scale != 1.0:  # OpenCV pixel centers at integer coordinates
                    corners = (corners + 0.5) / scale - 0.5
                corners = cv2.cornerSubPix(gray, corners.astype(np.float32), (11, 11), (-1, -1), criteria)
                used.append(p)
                corners_all.append(corners)
        if on_image:
            on_image(p)
    if len(used) < min_images:
        raise DlnetError(
            f"only {len(used)} of {len(images)} images are usable for calibration (need at least {min_images}); "
            f"check --pattern {cols}x{rows} (inner corners)"
        )
    objs = [obj] * len(used)
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(objs, corners_all, size, None, None)
    except cv2.error as exc:
        raise DlnetError(f"OpenCV calibration failed: {' '.join(str(exc).split())}") from None
    per_image = []
    for p, corners, rvec, tvec in zip(used, corners_all, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - corners.reshape(-1, 2)) ** 2, axis=1))))
        per_image.append((p, err))
    intr = Intrinsics(
        fx=float(K[0, 0]),
        fy=float(K[1, 1]),
        cx=float(K[0, 2]),
        cy=float(K[1, 2]),
        width=size[0],
        height=size[1],
        dist=tuple(float(d) for d in np.asarray(dist).reshape(-1)),
    )
    if not (np.all(np.isfinite(K)) and intr.fx > 0 and intr.fy > 0):
        raise DlnetError("OpenCV calibration did not converge (non-finite or non-positive focal length)")
    return CalibrationResult(
        intrinsics=intr, rms=float(rms), image_size=size, used=tuple(per_image), rejected=tuple(rejected)
    )

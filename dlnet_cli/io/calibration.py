"""Camera calibration from chessboard photos with OpenCV (``findChessboardCorners``, ``cornerSubPix``,
``calibrateCamera``): K and ``k1 k2 p1 p2 k3`` for the photos' resolution, per-photo errors and rejections.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics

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
    import cv2

    if not images:
        raise DlnetError("no calibration images given")
    if not (square > 0 and math.isfinite(square)):
        raise DlnetError(f"chessboard square size must be positive, got {square:g}")
    grays, rejected = _read_grays(images, on_image)
    size = _common_size(grays)
    used, corners_all = _find_corners(grays, size, pattern, rejected, on_image)
    cols, rows = pattern
    if len(used) < min_images:
        raise DlnetError(
            f"only {len(used)} of {len(images)} images are usable for calibration (need at least {min_images}); "
            f"check --pattern {cols}x{rows} (inner corners)"
        )
    obj = _board_points(pattern, square)
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera([obj] * len(used), corners_all, size, None, None)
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


def _read_grays(images, on_image) -> tuple[list[tuple[Path, np.ndarray]], list[tuple[Path, str]]]:
    """The readable images as grayscale ``(H, W)`` uint8, and the rejected ones with the reason."""
    import cv2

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
    return grays, rejected


def _common_size(grays: list[tuple[Path, np.ndarray]]) -> tuple[int, int]:
    """The most common ``(width, height)`` (the first image's on a tie): K is valid for one size only."""
    sizes = Counter((g.shape[1], g.shape[0]) for _, g in grays)
    first_size = (grays[0][1].shape[1], grays[0][1].shape[0])
    return first_size if sizes[first_size] == max(sizes.values()) else sizes.most_common(1)[0][0]


def _board_points(pattern: tuple[int, int], square: float) -> np.ndarray:
    """The board's inner corners ``(cols * rows, 3)`` float32 in meters, z = 0."""
    cols, rows = pattern
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    return obj


def _find_corners(grays, size, pattern, rejected, on_image) -> tuple[list[Path], list[np.ndarray]]:
    """Sub-pixel chessboard corners ``(cols * rows, 1, 2)`` of every image of ``size`` where a board is found (large
    images searched downscaled to at most 1600 px, refined at full resolution); the others go to ``rejected``."""
    import cv2

    cols, rows = pattern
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
    return used, corners_all

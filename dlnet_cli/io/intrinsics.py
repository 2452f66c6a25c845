"""Intrinsics files: reading, validating and writing K (and distortion) for the camera of a video.

The geometry of K (the pixel convention, crop and resize) is :mod:`dlnet_cli.geometry.camera`.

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
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics, _check_principal_point, intrinsics_from_fov
from dlnet_cli.io.userfiles import read_text

if TYPE_CHECKING:
    pass

_KEY_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*:(.*)$")
_SPLIT_RE = re.compile(r"[,\s]+")
_DIST_LENGTHS = (4, 5, 8, 12, 14)  # the lengths OpenCV accepts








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
    from dlnet_cli.io.atomic import write_text

    write_text(path, format_intrinsics(intr))




# ------------------------------------------------------------------------------------------- chessboard calibration








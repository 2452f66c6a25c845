"""Image files: the one list of image extensions, the one natural sort, the one reader, and the PNG writer.

Every command lists image folders with :func:`list_images` (natural order: ``2.png`` before ``10.png``), so training,
inference and evaluation see the same frames in the same order.

>>> sorted(["10.png", "2.png", "1.png"], key=natural_key)
['1.png', '2.png', '10.png']
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import write_bytes

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str | Path) -> list[str | int]:
    """Sort key of a file name: digit runs compare as numbers (``frame2`` < ``frame10``)."""
    text = name.name if isinstance(name, Path) else str(name)
    return [int(t) if t.isdigit() else t for t in _DIGITS.split(text)]


def is_image(path: Path) -> bool:
    """True for a file whose suffix is one of :data:`IMAGE_EXTENSIONS` (case-insensitive)."""
    return path.suffix.lower() in IMAGE_EXTENSIONS


def list_images(folder: str | Path, what: str = "image") -> list[Path]:
    """The image files of ``folder`` in natural order; DlnetError if it is missing or unreadable (an empty list is
    the caller's to judge)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DlnetError(f"{what} folder {folder} does not exist")
    try:
        return sorted((p for p in folder.iterdir() if p.is_file() and is_image(p)), key=natural_key)
    except OSError as exc:
        raise DlnetError(f"cannot list folder {folder}: {exc.strerror or exc}") from None


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image file as RGB uint8 ``(H, W, 3)``; DlnetError when missing, empty or not an image."""
    import cv2

    path = Path(path)
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError as exc:
        raise DlnetError(f"cannot read image {path}: {exc.strerror or exc}") from None
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise DlnetError(f"cannot read image {path} (empty, corrupt or not an image)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _encode_image(path: Path, img: np.ndarray) -> bytes:
    import cv2

    ext = path.suffix.lower() or ".png"
    ok, buf = cv2.imencode(ext, img)
    if not ok:
        raise DlnetError(f"cannot encode an image as {ext} for {path}")
    return buf.tobytes()


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """Write an image: RGB ``(H, W, 3)``, RGBA ``(H, W, 4)`` or gray ``(H, W)``, uint8 or uint16.

    The format follows the suffix (``.png`` lossless; ``.jpg`` also works).
    """
    import cv2

    path = Path(path)
    img = np.asarray(rgb)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"write_png expects uint8 or uint16, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGBA2BGRA)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim != 2:
        raise ValueError(f"write_png expects (H,W), (H,W,3) or (H,W,4), got {img.shape}")
    write_bytes(path, _encode_image(path, np.ascontiguousarray(img)))

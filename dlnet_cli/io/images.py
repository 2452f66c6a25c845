"""TODO docstring."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import write_bytes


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

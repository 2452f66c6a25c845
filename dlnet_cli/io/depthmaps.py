"""Depth map files: colormapped PNG (magma of inverse depth, near = bright, invalid = black), 16-bit PNG
(``uint16(depth * 256)``, 0 = invalid: the KITTI convention), float32 NPY; and reading ground-truth depth files
(``.npy`` meters, 16-bit ``.png`` divided by a scale).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import atomic_path, write_bytes
from dlnet_cli.io.images import _encode_image, write_png

_MAGMA_LUT: np.ndarray | None = None


def _magma_lut() -> np.ndarray:
    """(256, 3) uint8 RGB magma colormap."""
    global _MAGMA_LUT
    if _MAGMA_LUT is None:
        import cv2

        bgr = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(256, 1), cv2.COLORMAP_MAGMA)
        _MAGMA_LUT = np.ascontiguousarray(bgr[:, 0, ::-1])
    return _MAGMA_LUT


def colorize_depth(
    depth: np.ndarray, vmin: float | None = None, vmax: float | None = None, percentile: float = 95.0
) -> np.ndarray:
    """Magma-colored depth, near = bright.

    Colors inverse depth. The bright end is ``1 / vmin`` (default: the ``percentile``-th percentile of the valid
    inverse depths, robust to a few very near pixels), the dark end ``1 / vmax`` (default: the smallest valid inverse
    depth). Invalid pixels (0, negative, non-finite) are black.

    Args:
        depth: (H, W) depth, any unit.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    d, valid = _depth_map(depth, "colorize_depth expects (H, W)")
    out = np.zeros((*d.shape, 3), dtype=np.uint8)
    if not valid.any():
        return out
    inv = 1.0 / d[valid]
    hi = 1.0 / vmin if vmin is not None and vmin > 0 else float(np.percentile(inv, percentile))
    lo = 1.0 / vmax if vmax is not None and vmax > 0 else float(inv.min())
    if not hi > lo:
        hi = lo + max(abs(lo) * 1e-6, 1e-12)
    t = np.clip((inv - lo) / (hi - lo), 0.0, 1.0)
    out[valid] = _magma_lut()[np.round(t * 255.0).astype(np.intp)]
    return out


def _depth_map(depth: np.ndarray, message: str) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) or (1, H, W) depth -> (float64 (H, W) depth, valid mask: finite and > 0); ValueError otherwise."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim == 3 and d.shape[0] == 1:
        d = d[0]
    if d.ndim != 2:
        raise ValueError(f"{message}, got {d.shape}")
    return d, np.isfinite(d) & (d > 0)


def write_depth_color_png(
    path: str | Path, depth: np.ndarray, vmin: float | None = None, vmax: float | None = None
) -> None:
    """Write ``colorize_depth(depth, vmin, vmax)`` as a PNG (depth (H, W))."""
    write_png(path, colorize_depth(depth, vmin=vmin, vmax=vmax))


def depth_to_png16(depth: np.ndarray, scale: float = 256.0) -> np.ndarray:
    """(H, W) depth in meters -> uint16 ``round(depth * scale)``; invalid -> 0; valid clipped to [1, 65535]."""
    d, valid = _depth_map(depth, "depth must be (H, W)")
    out = np.zeros(d.shape, dtype=np.uint16)
    out[valid] = np.clip(np.round(d[valid] * scale), 1, 65535).astype(np.uint16)
    return out


def write_depth_png16(path: str | Path, depth: np.ndarray) -> None:
    """Write (H, W) depth in meters as a 16-bit PNG: ``depth * 256``, 0 = invalid, clipped at 65535 (255.996 m)."""
    path = Path(path)
    write_bytes(path, _encode_image(path.with_suffix(".png"), depth_to_png16(depth)))


def read_depth_png16(path: str | Path, scale: float = 256.0) -> np.ndarray:
    """Read a 16-bit depth PNG -> (H, W) float32 ``value / scale`` (0 stays 0 = invalid)."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"depth file {path} does not exist")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DlnetError(f"depth file {path} is not a readable image")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise DlnetError(f"depth file {path} is not a 16-bit single-channel PNG ({img.dtype}, shape {img.shape})")
    return (img.astype(np.float32) / np.float32(scale)).astype(np.float32)


def write_npy(path: str | Path, array: np.ndarray) -> None:
    """Write an array as ``.npy`` (dtype kept; depth maps are float32 meters)."""
    arr = np.asarray(array)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.save(f, arr, allow_pickle=False)


def read_depth_file(path: str | Path, scale: float = 256.0) -> np.ndarray:
    """A ground-truth depth file -> ``(H, W)`` float32 meters, 0 = invalid.

    ``.npy``: float meters (non-finite / negative -> 0); ``.png``: 16-bit, ``value / scale`` (``256`` KITTI,
    ``1000`` for 7-Scenes millimeters).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DlnetError(f"cannot read ground-truth depth {path}: {exc}") from exc
        arr = np.squeeze(arr)
        if arr.ndim != 2:
            raise DlnetError(f"ground-truth depth {path} must be a 2-D array, got shape {arr.shape}")
        arr = arr.astype(np.float32)
        arr[~np.isfinite(arr) | (arr < 0)] = 0.0
        return arr
    if suffix == ".png":
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DlnetError(f"cannot read ground-truth depth {path}")
        if img.dtype != np.uint16 or img.ndim != 2:
            raise DlnetError(f"ground-truth depth {path} is not a single-channel 16-bit PNG")
        return (img.astype(np.float32) / float(scale)).astype(np.float32)
    raise DlnetError(f"unsupported ground-truth depth file {path} (use .npy meters or 16-bit .png)")

"""Preprocessing of input frames to the model's input, the one path of every command (depth, reconstruct, eval,
train), and its inverse for the outputs.

Preprocessing (:class:`Preprocessor`), in this order:

1. **Undistort** (only when the intrinsics carry distortion coefficients): one ``cv2.remap`` with maps computed once
   per video (:func:`undistort_maps`); K becomes the undistorted camera's.
2. **Crop** to the model's aspect ratio (width / height). Default: the widest crop of that aspect, centred
   horizontally; vertically the band is placed at ``crop_v`` (0 = top, 1 = bottom, default 0.5 = centred), which
   for a 16:9 dashcam drops the sky band at the top and the bonnet at the bottom in equal parts (a 1280x720 video
   for a 416x128 model keeps rows 163-556). ``crop=(x0, y0, w, h)`` (CLI ``--crop x0,y0,w,h``) chooses the box;
   ``no_crop`` (``--no-crop``) squashes the whole frame instead (anisotropic K).
3. **Resize** to the model's resolution (``cv2.INTER_AREA`` when shrinking, linear when enlarging).

K follows exactly (:meth:`Intrinsics.crop`, :meth:`Intrinsics.resize`). :meth:`Preprocessor.uncrop` maps a
model-resolution depth map back to the input frame's resolution (pixels outside the crop = 0 = invalid).
"""

from __future__ import annotations

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics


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


def parse_crop(text: str) -> tuple[int, int, int, int]:
    """Parse ``x0,y0,w,h`` (pixels of the input frame)."""
    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        values = tuple(int(p) for p in parts)
    except ValueError:
        raise DlnetError(f"--crop must be x0,y0,w,h in whole pixels, got {text!r}") from None
    if len(values) != 4:
        raise DlnetError(f"--crop must be x0,y0,w,h (4 numbers), got {text!r}")
    return values  # type: ignore[return-value]


def default_crop(width: int, height: int, aspect: float, crop_v: float = 0.5) -> tuple[int, int, int, int]:
    """The largest ``aspect`` (w/h) box in a ``width x height`` frame: centred horizontally, vertical band at
    ``crop_v`` (0 top, 0.5 centre, 1 bottom). Returns ``(x0, y0, w, h)``."""
    if width / height > aspect:  # too wide: crop the sides
        w = min(width, max(1, round(height * aspect)))
        return ((width - w) // 2, 0, w, height)
    h = min(height, max(1, round(width / aspect)))
    y0 = int(round((height - h) * min(max(crop_v, 0.0), 1.0)))
    return (0, y0, width, h)


class Preprocessor:
    """Undistort (optional), crop and resize input frames to the model's ``out_size``; K follows exactly.

    Args:
        in_size: input frame ``(width, height)``.
        out_size: model input ``(width, height)``.
        intrinsics: K of the input frames (any size; rescaled to ``in_size``), or None (depth without metric needs).
        crop: ``(x0, y0, w, h)`` box in input pixels, or None for :func:`default_crop`.
        no_crop: squash the whole (undistorted) frame instead of cropping.
        crop_v: vertical placement of the default band (see :func:`default_crop`).

    Attributes:
        box: the crop ``(x0, y0, w, h)``; ``K_in``: input (undistorted) intrinsics or None; ``K``: model-resolution
        intrinsics or None.
    """

    def __init__(
        self,
        in_size: tuple[int, int],
        out_size: tuple[int, int],
        intrinsics: Intrinsics | None = None,
        crop: tuple[int, int, int, int] | None = None,
        no_crop: bool = False,
        crop_v: float = 0.5,
    ):
        W, H = in_size
        w, h = out_size
        self.in_size = (int(W), int(H))
        self.out_size = (int(w), int(h))
        self.maps: tuple[np.ndarray, np.ndarray] | None = None
        K_in = None
        if intrinsics is not None:
            K_in = intrinsics if intrinsics.size == (W, H) else _rescale(intrinsics, W, H)
            if K_in.has_distortion:
                map1, map2, K_in = undistort_maps(K_in)
                self.maps = (map1, map2)
            elif K_in.dist is not None:
                K_in = Intrinsics(K_in.fx, K_in.fy, K_in.cx, K_in.cy, K_in.width, K_in.height, None)
        if no_crop:
            if crop is not None:
                raise DlnetError("--crop and --no-crop exclude each other")
            box = (0, 0, W, H)
        elif crop is not None:
            x0, y0, cw, ch = crop
            if cw <= 0 or ch <= 0 or x0 < 0 or y0 < 0 or x0 + cw > W or y0 + ch > H:
                raise DlnetError(f"--crop {x0},{y0},{cw},{ch} does not fit inside the {W}x{H} frame")
            box = (int(x0), int(y0), int(cw), int(ch))
        else:
            box = default_crop(W, H, w / h, crop_v)
        self.box = box
        self.K_in = K_in
        self.K = K_in.crop(*box).resize(w, h) if K_in is not None else None

    def with_box(self, box: tuple[int, int, int, int]) -> Preprocessor:
        """A copy that crops ``box`` ``(x0, y0, w, h)`` (input pixels, after undistortion) instead; K follows."""
        import copy

        out = copy.copy(self)
        out.box = tuple(int(v) for v in box)  # type: ignore[assignment]
        w, h = self.out_size
        out.K = self.K_in.crop(*out.box).resize(w, h) if self.K_in is not None else None
        return out

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 input frame -> (h, w, 3) uint8 model input."""
        if rgb.shape[1] != self.in_size[0] or rgb.shape[0] != self.in_size[1]:
            raise DlnetError(f"frame is {rgb.shape[1]}x{rgb.shape[0]}, expected {self.in_size[0]}x{self.in_size[1]}")
        if self.maps is not None:
            rgb = cv2.remap(rgb, self.maps[0], self.maps[1], cv2.INTER_LINEAR)
        x0, y0, cw, ch = self.box
        crop = rgb[y0 : y0 + ch, x0 : x0 + cw]
        w, h = self.out_size
        if (cw, ch) == (w, h):
            return np.ascontiguousarray(crop)
        interp = cv2.INTER_AREA if cw >= w and ch >= h else cv2.INTER_LINEAR
        return cv2.resize(crop, (w, h), interpolation=interp)

    def undistort(self, rgb: np.ndarray) -> np.ndarray:
        """The full input frame after undistortion (identity without distortion)."""
        if self.maps is None:
            return rgb
        return cv2.remap(rgb, self.maps[0], self.maps[1], cv2.INTER_LINEAR)

    def depth_to_model(self, depth: np.ndarray) -> np.ndarray:
        """Ground-truth depth ``(H, W)`` float32 meters at the input resolution (0 = invalid) -> ``(h, w)`` at the
        model's, by the same undistortion, crop and resize as the image but nearest-neighbour (invalid stays 0)."""
        depth = np.asarray(depth, dtype=np.float32)
        if self.maps is not None:
            depth = cv2.remap(depth, self.maps[0], self.maps[1], cv2.INTER_NEAREST)
        x0, y0, cw, ch = self.box
        depth = depth[y0 : y0 + ch, x0 : x0 + cw]
        if (cw, ch) != self.out_size:
            depth = cv2.resize(depth, self.out_size, interpolation=cv2.INTER_NEAREST)
        return np.ascontiguousarray(depth)

    def uncrop(self, depth: np.ndarray) -> np.ndarray:
        """Model-resolution depth (h, w) -> input-resolution depth (H, W), 0 outside the crop.

        Nearest-neighbour resizing keeps depth edges sharp (no invented in-between depths); values are unchanged.
        """
        W, H = self.in_size
        x0, y0, cw, ch = self.box
        out = np.zeros((H, W), dtype=np.float32)
        d = depth.astype(np.float32)
        out[y0 : y0 + ch, x0 : x0 + cw] = cv2.resize(d, (cw, ch), interpolation=cv2.INTER_NEAREST)
        return out

    def to_dict(self) -> dict:
        return {
            "input_size": list(self.in_size),
            "model_size": list(self.out_size),
            "crop": list(self.box),
            "undistorted": self.maps is not None,
        }


def _rescale(intr: Intrinsics, W: int, H: int) -> Intrinsics:
    """Intrinsics for ``W x H`` frames: K of unknown size is taken as is (with its principal point checked); K of
    another size is rescaled when the aspect ratio matches, else an error."""
    if intr.size is None:
        return intr.with_size(W, H)
    iw, ih = intr.size
    if abs(iw / ih - W / H) > 0.01:
        raise DlnetError(f"the intrinsics are for {iw}x{ih} images, but the input is {W}x{H} (another aspect ratio)")
    return intr.resize(W, H)

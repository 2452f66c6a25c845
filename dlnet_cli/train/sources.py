"""Training sequences: random-access frames at the training resolution, with intrinsics and maybe GT depth.

Not the streaming sources of :mod:`dlnet_cli.io.frames` (what inference commands read frame after frame): a
:class:`TrainSequence` is indexed by frame number, in any order, from any DataLoader worker.
:func:`open_sequence` picks one from a path:

* a video file (``.mp4 .avi .mov .mkv .m4v .webm .mpg .mpeg``): :class:`VideoSequence`, decoded with OpenCV *inside
  each DataLoader worker* (each worker decodes forward from its current position, seeks only when it must, and keeps
  a bounded cache of preprocessed frames); intrinsics from ``--intrinsics`` or a ``K.txt`` beside it;
* an image folder (:func:`dlnet_cli.io.images.list_images`: the image extensions, natural order); intrinsics from
  ``--intrinsics`` or ``K.txt`` / ``camera-intrinsics.txt`` / ``intrinsics.txt`` inside it;
* a ``dlnet synth`` drive folder (``frames/``, ``K.txt``, ``gt/depth/*.npy``: ground-truth depth for validation and
  ``--depth-supervision``; synth v2 adds ``gt/sky/*.png`` and ``gt/moving/*.png``, uint8 masks, 255 = sky / a pixel
  of a moving vehicle, for ``--sky-supervision`` and the photometric loss's moving-object mask);
* a 7-Scenes-style folder (``frame-XXXXXX.color.jpg`` + ``frame-XXXXXX.depth.png`` in millimetres, 0 or 65535 = no
  measurement, ``camera-intrinsics.txt`` in the folder or its parent).

The last three are :class:`ImageSequence` (KITTI raw drives too, see :func:`dlnet_cli.train.dataset.kitti_dataset`).
Every frame is preprocessed exactly as at inference (:class:`dlnet_cli.inference.preprocess.Preprocessor`):
undistorted when K has distortion coefficients, cropped to the training aspect ratio (default box), resized to
``width x height``; K follows exactly (``Intrinsics.crop`` then ``Intrinsics.resize``), and GT depth and masks go
through ``Preprocessor.depth_to_model`` (nearest neighbour). ``frame_stride`` s keeps every s-th frame of a sequence,
so frame i of the sequence is frame i * s of the original.

Lens distortion (a ``dist`` line in K.txt): the frames are undistorted as at inference (one ``cv2.remap``; the
undistorted camera is ``cv2.getOptimalNewCameraMatrix(alpha=0)``'s,
:func:`~dlnet_cli.inference.preprocess.undistort_maps`).
Ground truth registered with the distorted frames (7-Scenes, image folders) goes through the same remap. A synth
drive's ground truth is rendered for that undistorted image itself (``dlnet_cli.synth.camera``: ``gt/`` refers to
the image the tool's undistortion makes from ``frames/`` and K.txt, ``gt_undistorted``): it is only cropped and
resized like the frames, never remapped.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.images import IMAGE_EXTENSIONS, list_images, natural_key, read_rgb
from dlnet_cli.io.intrinsics import load_intrinsics

VIDEO_EXTS = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg"}
INTRINSICS_NAMES = ("K.txt", "camera-intrinsics.txt", "intrinsics.txt")


#: ground truth of a synth drive: gt/<kind>/<frame stem><ext>
GT_KINDS = {"depth": ".npy", "sky": ".png", "moving": ".png"}


def _per_frame(folder: Path, files: list[Path], ext: str) -> list[Path] | None:
    """``folder/<stem><ext>`` for every frame file, or None unless every one exists."""
    if not folder.is_dir():
        return None
    out = [folder / (f.stem + ext) for f in files]
    return out if all(p.is_file() for p in out) else None


def _image_size(path: Path) -> tuple[int, int]:
    img = read_rgb(path)
    return img.shape[1], img.shape[0]


def _find_intrinsics(folder: Path, explicit: Path | None, what: str, search_parent: bool = False) -> Path:
    if explicit is not None:
        return explicit
    for d in [folder, folder.parent] if search_parent else [folder]:
        for name in INTRINSICS_NAMES:
            if (d / name).is_file():
                return d / name
    raise DlnetError(f"no intrinsics for {what}: pass --intrinsics K.txt (or put a K.txt in {folder})")


# --------------------------------------------------------------------------------------------- sequences
class TrainSequence:
    """A sequence of frames at the training resolution (after ``frame_stride``), with intrinsics and maybe GT depth."""

    name: str
    intrinsics: Intrinsics  # at the training size
    has_depth: bool = False
    has_sky: bool = False
    has_moving: bool = False

    def __len__(self) -> int:
        raise NotImplementedError

    def frame(self, i: int) -> np.ndarray:
        """Frame i (after stride) as (H,W,3) uint8 RGB at the training size."""
        raise NotImplementedError

    def depth(self, i: int) -> np.ndarray | None:
        """Ground-truth depth of frame i (H,W) float32 metres, 0 = invalid; None without GT."""
        return None

    def sky(self, i: int) -> np.ndarray | None:
        """Sky mask of frame i (H,W) bool (True = sky) at the training size; None without one."""
        return None

    def moving(self, i: int) -> np.ndarray | None:
        """Moving-object mask of frame i (H,W) bool (True = a pixel of a moving vehicle); None without one."""
        return None


class ImageSequence(TrainSequence):
    """Frames from a list of image files (image folders, synth drives, 7-Scenes, KITTI drives), all of the first
    one's size; GT depth from ``depth_files`` (``.npy`` metres, or 16-bit PNG times ``depth_scale``); sky and
    moving-object masks from ``sky_files`` / ``moving_files`` (uint8 PNG, > 127 = set), one per frame.

    gt_undistorted: the GT (depth and masks) is for the frames *after* undistortion (the synth convention), not for
    the recorded (distorted) frames: cropped and resized, not remapped (see the module docstring).
    """

    def __init__(
        self,
        name: str,
        files: list[Path],
        intr_path: Path,
        size: tuple[int, int],
        depth_files: list[Path] | None = None,
        depth_scale: float = 1.0,
        sky_files: list[Path] | None = None,
        moving_files: list[Path] | None = None,
        gt_undistorted: bool = False,
    ):
        self.name = name
        self.files = files
        self.pre = Preprocessor(_image_size(files[0]), size, load_intrinsics(intr_path))
        self.intrinsics = self.pre.K
        self.depth_files = depth_files
        self.depth_scale = depth_scale
        self.sky_files = sky_files
        self.moving_files = moving_files
        self.has_depth = depth_files is not None
        self.has_sky = sky_files is not None
        self.has_moving = moving_files is not None
        self.gt_undistorted = gt_undistorted

    def __len__(self) -> int:
        return len(self.files)

    def frame(self, i: int) -> np.ndarray:
        rgb = read_rgb(self.files[i])
        if (rgb.shape[1], rgb.shape[0]) != self.pre.in_size:
            raise DlnetError(
                f"{self.files[i]} is {rgb.shape[1]}x{rgb.shape[0]}, but the sequence's first frame is "
                f"{self.pre.in_size[0]}x{self.pre.in_size[1]}"
            )
        return self.pre(rgb)

    def depth(self, i: int) -> np.ndarray | None:
        if self.depth_files is None:
            return None
        p = self.depth_files[i]
        if p.suffix == ".npy":
            d = np.load(p).astype(np.float32)
        else:
            d = cv2.imread(str(p), cv2.IMREAD_ANYDEPTH)
            if d is None:
                raise DlnetError(f"cannot read depth image {p}")
            d = d.astype(np.float32)
            d[d >= 65535] = 0  # 7-Scenes marks missing depth with 65535 in some releases
            d *= self.depth_scale
        d[~np.isfinite(d)] = 0
        return self._gt_to_model(d)

    def sky(self, i: int) -> np.ndarray | None:
        return None if self.sky_files is None else self._mask(self.sky_files[i])

    def moving(self, i: int) -> np.ndarray | None:
        return None if self.moving_files is None else self._mask(self.moving_files[i])

    def _mask(self, path: Path) -> np.ndarray:
        """A uint8 mask PNG (> 127 = set) at the input resolution -> (H,W) bool at the training size."""
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise DlnetError(f"cannot read mask image {path}")
        if (m.shape[1], m.shape[0]) != self.pre.in_size:
            raise DlnetError(
                f"{path} is {m.shape[1]}x{m.shape[0]}, but the frames are {self.pre.in_size[0]}x{self.pre.in_size[1]}"
            )
        return self._gt_to_model((m > 127).astype(np.float32)) > 0.5

    def _gt_to_model(self, gt: np.ndarray) -> np.ndarray:
        """GT (H,W) float32 at the input resolution -> the training size (nearest neighbour; 0 stays 0)."""
        if not self.gt_undistorted or self.pre.maps is None:
            return self.pre.depth_to_model(gt)
        x0, y0, cw, ch = self.pre.box
        gt = gt[y0 : y0 + ch, x0 : x0 + cw]
        if (cw, ch) != self.pre.out_size:
            gt = cv2.resize(gt, self.pre.out_size, interpolation=cv2.INTER_NEAREST)
        return np.ascontiguousarray(gt)


class VideoSequence(TrainSequence):
    """Frames of a video file, decoded lazily in whichever process reads them (DataLoader workers).

    Each process keeps its own ``cv2.VideoCapture`` and an LRU cache of preprocessed frames (``cache_mb`` per process);
    reads go forward from the current position (grabbing skipped frames) and seek only when going back or far ahead.
    """

    def __init__(self, path: Path, intr_path: Path, size: tuple[int, int], stride: int = 1, cache_mb: float = 1024):
        self.name = str(path)
        self.path = path
        self.stride = stride
        cap = cv2.VideoCapture(str(path))
        try:
            ok, bgr = cap.read() if cap.isOpened() else (False, None)
            if not ok or bgr is None:
                raise DlnetError(f"cannot read video {path} (not a video, or a codec OpenCV lacks)")
            h, w = bgr.shape[:2]
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            count = self._verify_count(cap, count)
        finally:
            cap.release()
        self.native_frames = count
        self.pre = Preprocessor((w, h), size, load_intrinsics(intr_path))
        self.intrinsics = self.pre.K
        self.cache_frames = max(8, int(cache_mb * 2**20 / (size[0] * size[1] * 3)))
        self._reset()

    @staticmethod
    def _verify_count(cap: cv2.VideoCapture, count: int) -> int:
        """The container's frame count, corrected by decoding when the last frame is not where it claims."""
        if count > 1:
            cap.set(cv2.CAP_PROP_POS_FRAMES, count - 1)
            if cap.grab() and not cap.grab():
                return count
        cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        n = 0
        while cap.grab():
            n += 1
        return n

    def _reset(self) -> None:
        self._pid: int | None = None
        self._cap: cv2.VideoCapture | None = None
        self._pos = 0  # native index of the next frame the capture returns
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        d["_cap"] = None
        d["_pid"] = None
        d["_cache"] = OrderedDict()
        return d

    def __len__(self) -> int:
        return (self.native_frames + self.stride - 1) // self.stride

    def _capture(self) -> cv2.VideoCapture:
        if self._cap is None or self._pid != os.getpid():
            self._cap = cv2.VideoCapture(str(self.path))
            self._pid = os.getpid()
            self._pos = 0
            self._cache = OrderedDict()
        return self._cap

    def _store(self, i: int, img: np.ndarray) -> None:
        self._cache[i] = img
        self._cache.move_to_end(i)
        while len(self._cache) > self.cache_frames:
            self._cache.popitem(last=False)

    def frame(self, i: int) -> np.ndarray:
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        cap = self._capture()
        want = i * self.stride
        if want < self._pos or want - self._pos > 64 + 2 * self.stride:
            cap.set(cv2.CAP_PROP_POS_FRAMES, want)
            self._pos = want
        while self._pos <= want:
            if not cap.grab():
                raise DlnetError(f"video {self.path}: cannot decode frame {self._pos}")
            pos = self._pos
            self._pos += 1
            if pos % self.stride == 0 and (pos == want or pos // self.stride not in self._cache):
                ok, bgr = cap.retrieve()
                if not ok:
                    raise DlnetError(f"video {self.path}: cannot decode frame {pos}")
                self._store(pos // self.stride, self.pre(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
        return self._cache[i]


def open_sequence(
    path: str | Path, size: tuple[int, int], intrinsics: str | Path | None = None, frame_stride: int = 1
) -> TrainSequence:
    """Open a video file, image folder, synth drive folder or 7-Scenes folder as a :class:`TrainSequence`.

    size: training (width, height). DlnetError on a missing path, an unreadable video, missing intrinsics.
    """
    path = Path(path)
    explicit = Path(intrinsics) if intrinsics is not None else None
    s = int(frame_stride)
    if s < 1:
        raise DlnetError(f"--frame-stride must be >= 1, got {frame_stride}")
    if not path.exists():
        raise DlnetError(f"training data {path} does not exist")
    if path.is_file():
        if path.suffix.lower() not in VIDEO_EXTS:
            raise DlnetError(f"{path} is not a video file ({', '.join(sorted(VIDEO_EXTS))}) or a folder")
        intr = _find_intrinsics(path.parent, explicit, f"video {path}")
        return VideoSequence(path, intr, size, stride=s)
    # synth drive: frames/ + K.txt + gt/depth
    if (path / "frames").is_dir():
        files = list_images(path / "frames")[::s]
        if not files:
            raise DlnetError(f"{path / 'frames'} holds no images")
        gt = {kind: _per_frame(path / "gt" / kind, files, ext) for kind, ext in GT_KINDS.items()}
        intr = _find_intrinsics(path, explicit, f"drive {path}")
        return ImageSequence(
            str(path), files, intr, size, gt["depth"], 1.0, gt["sky"], gt["moving"], gt_undistorted=True
        )
    # 7-Scenes: frame-XXXXXX.color.jpg (+ .depth.png)
    colors = sorted(path.glob("frame-*.color.*"), key=natural_key)
    if colors:
        colors = colors[::s]
        depth_files = [p.with_name(p.name.split(".color.")[0] + ".depth.png") for p in colors]
        if not all(p.is_file() for p in depth_files):
            depth_files = None
        intr = _find_intrinsics(path, explicit, f"folder {path}", search_parent=True)
        return ImageSequence(str(path), colors, intr, size, depth_files, depth_scale=1e-3)
    files = list_images(path)[::s]
    if not files:
        raise DlnetError(f"{path} holds no images ({', '.join(IMAGE_EXTENSIONS)}) and no video")
    intr = _find_intrinsics(path, explicit, f"image folder {path}")
    return ImageSequence(str(path), files, intr, size)

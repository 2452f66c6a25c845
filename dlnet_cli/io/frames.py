"""Streaming frame sources: video files, image folders and single images, one frame at a time.

Frame sources read one frame at a time (constant memory whatever the video length) and yield :class:`Frame`
objects (RGB uint8, timestamp in seconds, index, name) one by one or in batches (:func:`batched`).

* **Video files** (anything OpenCV's ``VideoCapture`` decodes): timestamps from ``CAP_PROP_POS_MSEC``, falling back to
  ``index / fps`` when the container gives none; names are the zero-padded frame index (``000042``).
* **Image folders** (``.png .jpg .jpeg .bmp .tif .tiff .webp``, natural order: ``2.png`` before ``10.png``):
  timestamps ``index / fps`` (``fps`` option, default 10); names are the file name stems, so outputs line up
  with ground truth files. A folder is one camera's sequence (every image the first one's size) unless opened with
  ``one_size=False``: a folder of unrelated photos, each its own size.
* **A single image** (depth only): one frame, named after its stem.

Preprocessing to the model's input is :mod:`dlnet_cli.inference.preprocess`'s job.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.images import IMAGE_EXTENSIONS, is_image, list_images, read_rgb

# FFmpeg's own log lines ("moov atom not found", ...) would break the one-line error contract; our messages say it
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


@dataclass
class Frame:
    """One decoded frame.

    Attributes:
        index: frame index in the input (0-based, counting every frame even when ``every`` skips some).
        time: seconds from the start of the input.
        name: output file stem (``000042`` for videos, the image file's stem for folders).
        rgb: (H, W, 3) uint8 RGB.
    """

    index: int
    time: float
    name: str
    rgb: np.ndarray


class FrameSource:
    """Base class: ``width``, ``height``, ``fps``, ``num_frames`` (frames this source will yield, after ``every``
    and ``max_frames``; an estimate for videos whose container misreports it) and iteration over :class:`Frame`."""

    path: Path
    width: int
    height: int
    fps: float
    num_frames: int
    kind: str

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.kind} {self.path} ({self.width}x{self.height}, {self.num_frames} frames at {self.fps:g} fps)"


def _limit(n: int, every: int, max_frames: int | None) -> int:
    n = (n + every - 1) // every if n > 0 else 0
    return min(n, max_frames) if max_frames is not None else n


class ImageFolderSource(FrameSource):
    """Sorted image files of a folder (or one image file), timestamps ``index / fps``; ``width`` and ``height`` are
    the first image's. ``one_size``: another size is an error (a sequence); else each image keeps its own (photos)."""

    kind = "image folder"

    def __init__(
        self,
        path: Path,
        files: list[Path],
        fps: float,
        every: int = 1,
        max_frames: int | None = None,
        one_size: bool = True,
    ):
        self.path = path
        self.files = files
        self.fps = float(fps)
        self.every = every
        self.max_frames = max_frames
        self.one_size = one_size
        first = read_rgb(files[0])
        self.height, self.width = first.shape[:2]
        self.num_frames = _limit(len(files), every, max_frames)

    def __iter__(self) -> Iterator[Frame]:
        count = 0
        for index in range(0, len(self.files), self.every):
            if self.max_frames is not None and count >= self.max_frames:
                return
            f = self.files[index]
            rgb = read_rgb(f)
            if self.one_size and rgb.shape[:2] != (self.height, self.width):
                raise DlnetError(
                    f"image {f} is {rgb.shape[1]}x{rgb.shape[0]}, but the first image is {self.width}x{self.height}"
                )
            count += 1
            yield Frame(index=index, time=index / self.fps, name=f.stem, rgb=rgb)


class ArraySource(FrameSource):
    """In-memory frames (a sequence of (H, W, 3) uint8 RGB arrays, or a callable ``i -> rgb`` with ``count``), for
    the Python API and tests; timestamps ``index / fps``."""

    kind = "frames"

    def __init__(self, frames, fps: float = 10.0, count: int | None = None, name: str = "<frames>"):
        self.frames = frames
        self.path = Path(name)
        self.fps = float(fps)
        self.every = 1
        self.num_frames = int(count if count is not None else len(frames))
        first = self._get(0)
        self.height, self.width = first.shape[:2]

    def _get(self, i: int) -> np.ndarray:
        return self.frames(i) if callable(self.frames) else self.frames[i]

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.num_frames):
            yield Frame(index=i, time=i / self.fps, name=f"{i:06d}", rgb=self._get(i))


class VideoSource(FrameSource):
    """A video file decoded with OpenCV, one frame at a time."""

    kind = "video"

    def __init__(self, path: Path, fps: float | None = None, every: int = 1, max_frames: int | None = None):
        self.path = path
        self.every = every
        self.max_frames = max_frames
        cap = self._open()
        try:
            ok, bgr = cap.read()
            if not ok or bgr is None:
                raise DlnetError(f"cannot decode any frame of {path} (empty or not a video)")
            self.height, self.width = bgr.shape[:2]
            native = cap.get(cv2.CAP_PROP_FPS)
            self.native_fps = float(native) if native and math.isfinite(native) and native > 0 else None
            self.fps = float(fps) if fps else (self.native_fps or 10.0)
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
            if count <= 0:  # unknown: count by grabbing (no decode)
                count = 1
                while cap.grab():
                    count += 1
            self.total_frames = count
        finally:
            cap.release()
        self.num_frames = _limit(self.total_frames, every, max_frames)

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise DlnetError(f"cannot open {self.path} as a video (unreadable or unsupported format)")
        return cap

    def __iter__(self) -> Iterator[Frame]:
        cap = self._open()
        try:
            index = 0
            count = 0
            use_msec = self.native_fps is not None
            while self.max_frames is None or count < self.max_frames:
                if index % self.every:
                    if not cap.grab():
                        return
                    index += 1
                    continue
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    return
                t = index / self.fps
                if use_msec:
                    msec = cap.get(cv2.CAP_PROP_POS_MSEC)
                    # some backends report the time *after* the frame or 0 throughout: only trust increasing values
                    if msec is not None and math.isfinite(msec) and (index == 0 or msec > 0):
                        t = msec / 1000.0
                yield Frame(index=index, time=t, name=f"{index:06d}", rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                count += 1
                index += 1
        finally:
            cap.release()


def open_source(
    path: str | Path,
    fps: float | None = None,
    every: int = 1,
    max_frames: int | None = None,
    min_frames: int = 3,
    allow_single_image: bool = False,
    one_size: bool = True,
) -> FrameSource:
    """Open a video file, an image folder or (``allow_single_image``) one image, validated up front.

    Args:
        path: the input.
        fps: frame rate for image folders (default 10) or to override a video's.
        every: keep every ``every``-th frame (indices and timestamps stay those of the input).
        max_frames: stop after this many kept frames.
        min_frames: fewer kept frames is an error (3 for anything that needs 3-frame snippets).
        allow_single_image: accept one image file (a one-frame source).
        one_size: an image folder's images must all have the first one's size (a sequence); False for a folder of
            unrelated photos.

    Raises:
        DlnetError: missing, unreadable, empty or non-video input, mismatched image sizes, too few frames.
    """
    path = Path(path)
    if every < 1:
        raise DlnetError(f"--every must be >= 1, got {every}")
    if max_frames is not None and max_frames < 1:
        raise DlnetError(f"--max-frames must be >= 1, got {max_frames}")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise DlnetError(f"--fps must be positive, got {fps}")
    if not path.exists():
        raise DlnetError(f"input {path} does not exist")
    src: FrameSource
    if path.is_dir():
        files = list_images(path, "input")
        if not files:
            raise DlnetError(f"folder {path} holds no images ({', '.join(IMAGE_EXTENSIONS)})")
        src = ImageFolderSource(path, files, fps or 10.0, every, max_frames, one_size)
    elif path.is_file():
        try:
            with open(path, "rb") as fh:
                head = fh.read(1)
        except OSError as exc:
            raise DlnetError(f"cannot read input {path}: {exc.strerror or exc}") from None
        if not head:
            raise DlnetError(f"input {path} is empty")
        if is_image(path):
            if not allow_single_image:
                raise DlnetError(f"input {path} is a single image; this command needs a video or an image folder")
            src = ImageFolderSource(path, [path], fps or 10.0, 1, None)
        else:
            src = VideoSource(path, fps, every, max_frames)
    else:
        raise DlnetError(f"input {path} is neither a file nor a folder")
    if src.num_frames < min_frames:
        raise DlnetError(
            f"input {path} has {src.num_frames} usable frame(s); at least {min_frames} are needed"
            + (" (3-frame snippets for the pose network)" if min_frames >= 3 else "")
        )
    return src


def batched(frames: Iterable[Frame], size: int) -> Iterator[list[Frame]]:
    """Group frames into lists of at most ``size``."""
    batch: list[Frame] = []
    for f in frames:
        batch.append(f)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch

"""MP4 writing with OpenCV (``mp4v``: OpenCV's wheels have no H.264 encoder), atomic like every output: frames go
to a temporary file that is renamed on close, and removed on abort or when the writer is dropped unclosed.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import _discard, _temp_path


class VideoWriter:
    """Atomic MP4 (``mp4v``) writer: frames go to a temporary file that replaces ``path`` on :meth:`close`.

    Usage::

        with VideoWriter("out.mp4", fps=10) as vw:
            vw.write(rgb)  # (H, W, 3) uint8 RGB; the size comes from ``size`` or the first frame

    Leaving the ``with`` block through an exception discards the partial file. Closing with no frames written
    raises :class:`DlnetError`.
    """

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int] | None = None) -> None:
        if not (fps > 0 and np.isfinite(fps)):
            raise DlnetError(f"video frame rate must be positive, got {fps}")
        self.path = Path(path)
        self.fps = float(fps)
        self.size = (int(size[0]), int(size[1])) if size is not None else None
        self.frames = 0
        self._writer = None
        self._tmp: Path | None = None
        self._closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DlnetError(f"cannot create folder {self.path.parent}: {exc.strerror or exc}") from None
        if self.size is not None:
            self._open()

    def _open(self) -> None:
        import cv2

        self._tmp = _temp_path(self.path)
        writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size)
        if not writer.isOpened():
            writer.release()
            _discard(self._tmp)
            raise DlnetError(f"OpenCV cannot open a video writer for {self.path} (mp4v, {self.size[0]}x{self.size[1]})")
        self._writer = writer

    def write(self, rgb: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 RGB frame."""
        import cv2

        if self._closed:
            raise ValueError("VideoWriter is closed")
        frame = np.asarray(rgb)
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"video frames must be (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
        if self.size is None:
            self.size = (frame.shape[1], frame.shape[0])
            self._open()
        if (frame.shape[1], frame.shape[0]) != self.size:
            raise ValueError(f"frame is {frame.shape[1]}x{frame.shape[0]}, the video is {self.size[0]}x{self.size[1]}")
        self._writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))
        self.frames += 1

    def abort(self) -> None:
        """Discard everything written so far (``path`` is left untouched)."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._tmp is not None:
            _discard(self._tmp)
        self._closed = True

    def close(self) -> None:
        """Finish the file and move it onto ``path``."""
        if self._closed:
            return
        if self.frames == 0:
            self.abort()
            raise DlnetError(f"no frames were written to {self.path}")
        self._writer.release()
        self._writer = None
        self._closed = True
        try:
            os.replace(self._tmp, self.path)
        except OSError as exc:
            _discard(self._tmp)
            raise DlnetError(f"cannot write {self.path}: {exc.strerror or exc}") from None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        else:
            self.close()

    def __del__(self) -> None:  # an unclosed writer leaves no temp file behind
        try:
            if not self._closed:
                self.abort()
        except Exception:
            pass

"""The user's video at the network resolution, in memory: :func:`load_video` -> :class:`VideoFrames`, and
:class:`ArraySequence`, the :class:`~dlnet_cli.train.sources.TrainSequence` the trainer's snippet dataset reads.

Frames are preprocessed exactly as at inference (the command's :class:`~dlnet_cli.inference.preprocess.Preprocessor`:
undistortion, crop, resize; K follows). A long video is not held whole: only the frames of at most
``max_snippets`` evenly spaced candidate snippets (each with up to ``max_stride`` neighbours either side) are kept,
so memory stays bounded (416x128: 160 kB a frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.frames import FrameSource, open_source
from dlnet_cli.train.sources import TrainSequence

TARGET_RATE_HZ = 10.0  # snippets of a faster video take every round(fps / 10)-th frame (KITTI's 10 Hz)


class ArraySequence(TrainSequence):
    """Frames (and optionally GT depth) held in memory, indexed by position.

    frames: position -> (h, w, 3) uint8 at the training size; intrinsics at that size; depth: position -> (h, w)
    float32 meters (0 = invalid) or None.
    """

    def __init__(
        self,
        name: str,
        frames: dict[int, np.ndarray],
        intrinsics: Intrinsics,
        depth: dict[int, np.ndarray] | None = None,
    ):
        self.name = name
        self.frames = frames
        self.intrinsics = intrinsics
        self._depth = depth
        self.has_depth = depth is not None
        self._len = max(frames) + 1 if frames else 0

    def __len__(self) -> int:
        return self._len

    def frame(self, i: int) -> np.ndarray:
        return self.frames[i]

    def depth(self, i: int) -> np.ndarray | None:
        return None if self._depth is None else self._depth[i]


@dataclass
class VideoFrames:
    """The kept frames of a video: ``sequence`` (positions = frame order in the input), ``times`` position ->
    seconds, ``indices`` position -> input frame index, ``count`` frames in the input, ``base_stride`` the frame
    step of a snippet (``round(fps / 10)``, >= 1), ``targets`` the candidate snippet middles (positions)."""

    sequence: ArraySequence
    times: dict[int, float]
    indices: dict[int, int]
    count: int
    fps: float
    base_stride: int
    targets: list[int]
    path: str


def video_size(video: VideoFrames) -> tuple[int, int]:
    """(width, height) of the kept frames (the network resolution)."""
    h, w = next(iter(video.sequence.frames.values())).shape[:2]
    return w, h


def base_stride(fps: float) -> int:
    """Frames between the frames of a snippet: about 1/10 s (1 for 10 fps, 3 for 30 fps)."""
    return max(1, int(round(fps / TARGET_RATE_HZ)))


def candidate_targets(count: int, stride: int, max_stride: int, max_snippets: int) -> list[int]:
    """Up to ``max_snippets`` evenly spaced snippet middles p with p +- stride inside [0, count)."""
    lo, hi = stride, count - 1 - stride
    if hi < lo:
        return []
    allp = list(range(lo, hi + 1))
    if len(allp) <= max_snippets:
        return allp
    pick = np.round(np.linspace(0, len(allp) - 1, max_snippets)).astype(int)
    return [allp[i] for i in sorted(set(pick.tolist()))]


def needed_positions(targets: list[int], stride: int, max_stride: int, count: int) -> set[int]:
    """Every frame a candidate snippet may use: p + k * stride for |k| <= max_stride, inside [0, count)."""
    need: set[int] = set()
    for p in targets:
        for k in range(-max_stride, max_stride + 1):
            q = p + k * stride
            if 0 <= q < count:
                need.add(q)
    return need


def open_video(path: str | Path, fps: float | None = None, max_frames: int | None = None) -> FrameSource:
    """The input as a frame source of every frame (``--every`` does not thin the adaptation's snippets);
    fewer than 3 frames is a one-line error."""
    src = open_source(path, fps=fps, every=1, max_frames=max_frames, min_frames=1)
    if src.num_frames < 3:
        raise DlnetError(f"--adapt needs a video of at least 3 frames (3-frame snippets); {path} has {src.num_frames}")
    return src


def load_video(source: FrameSource, pre: Preprocessor, max_stride: int, max_snippets: int) -> VideoFrames:
    """Read ``source`` once, keeping the preprocessed frames the candidate snippets need (see the module doc)."""
    if pre.K is None:
        raise DlnetError("--adapt needs the camera intrinsics: pass --intrinsics K.txt (or --fov DEG to guess)")
    count = int(source.num_frames)
    s = min(base_stride(source.fps), max(1, (count - 1) // 2))
    targets = candidate_targets(count, s, max_stride, max_snippets)
    need = needed_positions(targets, s, max_stride, count)
    frames: dict[int, np.ndarray] = {}
    times: dict[int, float] = {}
    indices: dict[int, int] = {}
    n = 0
    for pos, fr in enumerate(source):
        n = pos + 1
        if pos in need:
            frames[pos], times[pos], indices[pos] = pre(fr.rgb), float(fr.time), int(fr.index)
    if n < 3:
        raise DlnetError(f"--adapt needs a video of at least 3 frames (3-frame snippets); {source.path} has {n}")
    if n < count:  # the container promised more frames than it decoded
        targets = [p for p in targets if p + s < n]
    seq = ArraySequence(str(source.path), frames, pre.K)
    return VideoFrames(seq, times, indices, n, float(source.fps), s, targets, str(source.path))

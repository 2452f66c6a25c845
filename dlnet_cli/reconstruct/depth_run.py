"""``dlnet depth``: the depth run over a frame source (:func:`run_depth`) and its outputs, one writer per kind.

Per frame, at the input frame's resolution (0 outside the crop), named after the frame: ``color/NAME.png`` (magma,
near = bright), ``png16/NAME.png`` (depth x 256), ``npy/NAME.npy`` (float32) - :class:`DepthFiles`; ``depth.mp4``
(input | colored depth, :class:`DepthVideo`); then ``preview_depth.png`` (contact sheet) and ``run.json`` (the
summary, :func:`depth_summary`).

A folder of unrelated photos (a :class:`~dlnet_cli.reconstruct.stream.PreprocessorPerSize`) is processed photo by
photo at each one's own size; in ``run.json`` the photos of another size than the first (whose preprocessing is
``"preprocessing"``) carry their own ``size`` and ``crop``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from dlnet_cli.errors import DlnetError
from dlnet_cli.inference.predictor import DepthProvider, PoseProvider
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.atomic import check_output_dir, write_json
from dlnet_cli.io.depthmaps import colorize_depth, write_depth_color_png, write_depth_png16, write_npy
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.video_writer import VideoWriter
from dlnet_cli.reconstruct.overlap import NetworkGate, feed, single_threaded_opencv
from dlnet_cli.reconstruct.previews import ContactSheet
from dlnet_cli.reconstruct.run_info import meta_common, scale_summary, stream_timings, with_gps_coverage
from dlnet_cli.reconstruct.stream import (
    FrameResult,
    PreprocessorPerSize,
    ScaleConfig,
    StreamStats,
    stream_frames,
)

DEPTH_FORMATS = ("png", "png16", "npy", "mp4")


@dataclass
class DepthRunOptions:
    """``overlap``: frames decoded + preprocessed ahead and written behind the network, in helper threads
    (:mod:`dlnet_cli.reconstruct.overlap`; same outputs); False = ``--no-overlap``, all in one thread."""

    formats: tuple[str, ...] = ("png", "npy")
    batch_size: int = 8
    preview_tiles: int = 8
    overlap: bool = True


class DepthFiles:
    """One depth file per frame and format (``png`` -> ``color/``, ``png16`` -> ``png16/``, ``npy`` -> ``npy/``)."""

    KINDS: dict[str, tuple[str, str, Callable[[Path, np.ndarray], None]]] = {
        "png": ("color", ".png", write_depth_color_png),
        "png16": ("png16", ".png", write_depth_png16),
        "npy": ("npy", ".npy", write_npy),
    }

    def __init__(self, out: Path, formats: tuple[str, ...]):
        self.writers = [self.KINDS[f] for f in self.KINDS if f in formats]
        self.out = out

    def write(self, name: str, depth: np.ndarray) -> None:
        for folder, ext, write in self.writers:
            write(self.out / folder / f"{name}{ext}", depth)


def _side_by_side(left: np.ndarray, right: np.ndarray, max_height: int = 480) -> np.ndarray:
    img = np.concatenate([left, right], axis=1)
    h = img.shape[0]
    if h > max_height:
        w = int(round(img.shape[1] * max_height / h))
        img = cv2.resize(img, (w - w % 2, max_height), interpolation=cv2.INTER_AREA)
    if img.shape[0] % 2 or img.shape[1] % 2:
        img = img[: img.shape[0] - img.shape[0] % 2, : img.shape[1] - img.shape[1] % 2]
    return np.ascontiguousarray(img)


def _fit(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``img`` scaled to fit inside ``size`` (width, height), centred on black."""
    w, h = size
    s = min(w / img.shape[1], h / img.shape[0])
    nw, nh = max(1, min(w, round(img.shape[1] * s))), max(1, min(h, round(img.shape[0] * s)))
    canvas = np.zeros((h, w, 3), np.uint8)
    x0, y0 = (w - nw) // 2, (h - nh) // 2
    canvas[y0 : y0 + nh, x0 : x0 + nw] = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
    return canvas


class DepthVideo:
    """``depth.mp4``: the (undistorted) input frame beside its colored depth; frames of another size than the first
    (photos) are fitted into the first one's. Atomic: :meth:`close` keeps it, :meth:`abort` removes it."""

    def __init__(self, path: Path, fps: float):
        self.video = VideoWriter(path, fps=fps)

    def write(self, rgb: np.ndarray, depth: np.ndarray) -> None:
        img = _side_by_side(rgb, colorize_depth(depth))
        size = self.video.size
        if size is not None and (img.shape[1], img.shape[0]) != size:
            img = _fit(img, size)
        self.video.write(img)

    def close(self) -> None:
        """Finish the file (discarded when no frame was written)."""
        if self.video.frames:
            self.video.close()
        else:
            self.video.abort()

    def abort(self) -> None:
        self.video.abort()


class DepthOutputs:
    """Everything a depth run writes per frame, plus the contact sheet and the per-frame summary records."""

    def __init__(self, out: Path, opts: DepthRunOptions, source: FrameSource):
        self.out = out
        self.files = DepthFiles(out, opts.formats)
        fps = source.fps / max(1, getattr(source, "every", 1))
        self.video = DepthVideo(out / "depth.mp4", fps) if "mp4" in opts.formats else None
        self.sheet = ContactSheet(source.num_frames, opts.preview_tiles)
        self.size = (source.width, source.height)
        self.per_frame: list[dict] = []

    def add(self, res: FrameResult) -> None:
        """Write one finished frame's outputs."""
        full = res.pre.uncrop(res.depth)
        name = res.frame.name
        self.files.write(name, full)
        if self.video is not None:
            self.video.write(res.pre.undistort(res.frame.rgb), full)
        self.sheet.add(res.position, res.rgb, res.depth, name)
        record = {"index": res.frame.index, "name": name, "time": res.frame.time, "scale": res.scale}
        if res.pre.in_size != self.size:  # a photo of its own size
            record.update(size=list(res.pre.in_size), crop=list(res.pre.box))
        self.per_frame.append(record)

    def close_video(self) -> None:
        if self.video is not None:
            self.video.close()

    def write_preview(self) -> None:
        """The contact sheet, when any frame was done."""
        if self.per_frame:
            self.sheet.write(self.out / "preview_depth.png")

    def abort(self) -> None:
        if self.video is not None:
            self.video.abort()


def run_depth(
    source: FrameSource,
    pre: Preprocessor | PreprocessorPerSize,
    depth_provider: DepthProvider,
    out: str | Path,
    scale: ScaleConfig,
    pose_provider: PoseProvider | None = None,
    options: DepthRunOptions | None = None,
    meta: dict | None = None,
    warnings: list[str] | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> dict:
    """``dlnet depth``: the depth files of every frame of ``source`` (see the module docstring) into ``out``.
    Returns the run summary (also in run.json).

    Ctrl-C stops after the current frame; everything written so far is complete and run.json says
    ``"interrupted": true``; the KeyboardInterrupt is then re-raised.
    """
    opts = options or DepthRunOptions()
    out = check_output_dir(out)
    warnings = with_gps_coverage(warnings, scale, source)
    bad = [f for f in opts.formats if f not in DEPTH_FORMATS]
    if bad:
        raise DlnetError(f"unknown --format {','.join(bad)} (choose from {','.join(DEPTH_FORMATS)})")
    outputs = DepthOutputs(out, opts, source)
    stats = StreamStats()
    t_start = time.perf_counter()
    gate = NetworkGate.for_threads(torch.get_num_threads()) if opts.overlap else None
    try:
        with single_threaded_opencv(opts.overlap):
            frames = stream_frames(source, pre, depth_provider, pose_provider, scale, opts.batch_size,
                                   keep_input="mp4" in opts.formats, stats=stats, prefetch=2 if opts.overlap else 0,
                                   gate=gate)
            progress = (lambda res: on_frame(res.position + 1)) if on_frame is not None else None
            interrupted, write_wait = feed(frames, outputs.add, opts.overlap, progress, 16, "dlnet-write", gate)
    except BaseException:
        outputs.abort()
        raise
    outputs.close_video()
    elapsed = time.perf_counter() - t_start
    if stats.scale_missing:
        warnings.append(f"no valid scale for {len(stats.scale_missing)} frame(s); their depth is in relative units")
    outputs.write_preview()
    first = pre.first if isinstance(pre, PreprocessorPerSize) else pre
    timings = {**stream_timings(stats, elapsed), "preprocess_s": stats.time_preprocess,
               "input_wait_s": stats.time_wait, "write_wait_s": write_wait, "overlap": opts.overlap}
    summary = depth_summary(source, first, meta, opts, scale, outputs.per_frame, interrupted, timings, warnings)
    write_json(out / "run.json", summary)
    if interrupted:
        raise KeyboardInterrupt
    return summary


def depth_summary(
    source: FrameSource,
    pre: Preprocessor,
    meta: dict | None,
    opts: DepthRunOptions,
    scale: ScaleConfig,
    per_frame: list[dict],
    interrupted: bool,
    run_timings: dict,
    warnings: list[str],
) -> dict:
    """The run.json of a depth run."""
    return {
        **meta_common(source, pre, meta),
        "command": "depth",
        "formats": list(opts.formats),
        "units": "meters" if scale.mode != "none" else "relative",
        "scale": {**scale_summary([p["scale"] for p in per_frame], scale.mode), "window": scale.window},
        "frames": len(per_frame),
        "interrupted": interrupted,
        "timings": run_timings,
        "warnings": warnings,
        "per_frame": per_frame,
    }

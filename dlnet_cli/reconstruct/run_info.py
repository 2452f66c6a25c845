"""The parts of ``run.json`` that ``dlnet depth`` and ``dlnet reconstruct`` share: tool, weights and input
metadata, preprocessing and intrinsics (:func:`meta_common`), the scale summary, the timings, and the GPS coverage
warning (:func:`with_gps_coverage`, using :func:`last_time`, the timestamp of the last frame a source will yield).
"""

from __future__ import annotations

import numpy as np

from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.gps import check_coverage
from dlnet_cli.reconstruct.stream import ScaleConfig, StreamStats


def scale_summary(per_frame: list[float], mode: str) -> dict:
    """Mode and units of the scale; with a scale source also the median, min and max of the per-frame scales."""
    arr = np.asarray(per_frame, dtype=np.float64)
    if mode == "none" or not len(arr):
        return {"mode": mode, "units": "relative"}
    return {
        "mode": mode,
        "units": "meters",
        "median": float(np.median(arr)),
        "min": float(arr.min()),
        "max": float(arr.max()),
    }


def meta_common(source: FrameSource, pre: Preprocessor, meta: dict | None) -> dict:
    """Tool and version, the caller's ``meta`` (weights, model config), the input, preprocessing and intrinsics."""
    from dlnet_cli import __version__

    return {
        "tool": "dlnet",
        "version": __version__,
        **(meta or {}),
        "input": {"path": str(source.path), "kind": source.kind, "size": [source.width, source.height],
                  "fps": source.fps},
        "preprocessing": pre.to_dict(),
        "intrinsics_input": pre.K_in.to_dict() if pre.K_in is not None else None,
        "intrinsics_model": pre.K.to_dict() if pre.K is not None else None,
    }


def with_gps_coverage(warnings: list[str] | None, scale: ScaleConfig, source: FrameSource) -> list[str]:
    """The warnings plus, for GPS scaling not checked yet, the GPS file's coverage of the video (error if none)."""
    warnings = list(warnings or [])
    if scale.mode == "gps" and not scale.coverage_checked:
        w = check_coverage(scale.track, 0.0, last_time(source))
        if w:
            warnings.append(w)
    return warnings


def stream_timings(stats: StreamStats, elapsed: float) -> dict:
    """Seconds in total, reading and in the networks; frames per second."""
    return {
        "total_s": elapsed,
        "read_s": stats.time_read,
        "depth_net_s": stats.time_depth,
        "pose_net_s": stats.time_pose,
        "frames_per_s": stats.frames / elapsed if elapsed > 0 else None,
    }


def last_time(source: FrameSource) -> float:
    """Timestamp (s) of the last frame ``source`` yields (after ``every`` and ``max_frames``)."""
    every = getattr(source, "every", 1)
    total = getattr(source, "total_frames", None) or len(getattr(source, "files", [])) or source.num_frames
    last = min(total - 1, (source.num_frames - 1) * every)
    return last / source.fps

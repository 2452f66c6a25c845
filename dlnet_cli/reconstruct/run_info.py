"""TODO docstring."""

from __future__ import annotations

import numpy as np

from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.gps import check_coverage
from dlnet_cli.reconstruct.stream import StreamStats


def _scale_summary(per_frame: list[float], mode: str) -> dict:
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


def _meta_common(source: FrameSource, pre: Preprocessor, meta: dict | None) -> dict:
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


def _with_gps_coverage(warnings: list[str] | None, scale, source) -> list[str]:
    """The warnings plus, for GPS scaling not checked yet, the GPS file's coverage of the video (error if none)."""
    warnings = list(warnings or [])
    if scale.mode == "gps" and not scale.coverage_checked:
        w = check_coverage(scale.track, 0.0, _last_time(source))
        if w:
            warnings.append(w)
    return warnings


def _timings(stats: StreamStats, elapsed: float) -> dict:
    return {
        "total_s": elapsed,
        "read_s": stats.time_read,
        "depth_net_s": stats.time_depth,
        "pose_net_s": stats.time_pose,
        "frames_per_s": stats.frames / elapsed if elapsed > 0 else None,
    }


def _last_time(source: FrameSource) -> float:
    every = getattr(source, "every", 1)
    total = getattr(source, "total_frames", None) or len(getattr(source, "files", [])) or source.num_frames
    last = min(total - 1, (source.num_frames - 1) * every)
    return last / source.fps

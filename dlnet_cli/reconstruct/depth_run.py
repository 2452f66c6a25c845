"""TODO docstring."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.inference.predictor import DepthProvider, PoseProvider
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.atomic import check_output_dir
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.reconstruct.run_info import _meta_common, _scale_summary, _timings, _with_gps_coverage
from dlnet_cli.reconstruct.stream import ScaleConfig, StreamStats, stream_frames

DEPTH_FORMATS = ("png", "png16", "npy", "mp4")


def _side_by_side(left: np.ndarray, right: np.ndarray, max_height: int = 480) -> np.ndarray:
    import cv2

    img = np.concatenate([left, right], axis=1)
    h = img.shape[0]
    if h > max_height:
        w = int(round(img.shape[1] * max_height / h))
        img = cv2.resize(img, (w - w % 2, max_height), interpolation=cv2.INTER_AREA)
    if img.shape[0] % 2 or img.shape[1] % 2:
        img = img[: img.shape[0] - img.shape[0] % 2, : img.shape[1] - img.shape[1] % 2]
    return np.ascontiguousarray(img)


@dataclass
class DepthRunOptions:
    formats: tuple[str, ...] = ("png", "npy")
    batch_size: int = 8
    preview_tiles: int = 8


def run_depth(
    source: FrameSource,
    pre: Preprocessor,
    depth_provider: DepthProvider,
    out: str | Path,
    scale: ScaleConfig,
    pose_provider: PoseProvider | None = None,
    options: DepthRunOptions | None = None,
    meta: dict | None = None,
    warnings: list[str] | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> dict:
    """``dlnet depth``: depth maps at the input frames' resolution (0 outside the crop), one file per frame and
    format, named after the frame (``color/NAME.png``, ``png16/NAME.png``, ``npy/NAME.npy``), ``depth.mp4`` (input |
    colored depth), ``preview_depth.png`` and ``run.json``. Returns the run summary (also in run.json).

    Ctrl-C stops after the current frame; everything written so far is complete and run.json says
    ``"interrupted": true``; the KeyboardInterrupt is then re-raised.
    """
    from dlnet_cli.io.atomic import write_json
    from dlnet_cli.io.depthmaps import colorize_depth, write_depth_color_png, write_depth_png16, write_npy
    from dlnet_cli.io.video_writer import VideoWriter
    from dlnet_cli.reconstruct.previews import ContactSheet

    opts = options or DepthRunOptions()
    out = check_output_dir(out)
    warnings = _with_gps_coverage(warnings, scale, source)
    bad = [f for f in opts.formats if f not in DEPTH_FORMATS]
    if bad:
        raise DlnetError(f"unknown --format {','.join(bad)} (choose from {','.join(DEPTH_FORMATS)})")
    units = "meters" if scale.mode != "none" else "relative"
    sheet = ContactSheet(source.num_frames, opts.preview_tiles)
    video = VideoWriter(out / "depth.mp4", fps=source.fps / max(1, getattr(source, "every", 1))) \
        if "mp4" in opts.formats else None
    stats = StreamStats()
    per_frame: list[dict] = []
    t_start = time.perf_counter()
    interrupted = False
    try:
        for res in stream_frames(source, pre, depth_provider, pose_provider, scale, opts.batch_size,
                                 keep_input="mp4" in opts.formats, stats=stats):
            full = pre.uncrop(res.depth)
            name = res.frame.name
            if "png" in opts.formats:
                write_depth_color_png(out / "color" / f"{name}.png", full)
            if "png16" in opts.formats:
                write_depth_png16(out / "png16" / f"{name}.png", full)
            if "npy" in opts.formats:
                write_npy(out / "npy" / f"{name}.npy", full)
            if video is not None:
                video.write(_side_by_side(pre.undistort(res.frame.rgb), colorize_depth(full)))
            sheet.add(res.position, res.rgb, res.depth, res.frame.name)
            per_frame.append({"index": res.frame.index, "name": name, "time": res.frame.time, "scale": res.scale})
            if on_frame is not None:
                on_frame(res.position + 1)
    except KeyboardInterrupt:
        interrupted = True
    except BaseException:
        if video is not None:
            video.abort()
        raise
    if video is not None:
        if video.frames:
            video.close()
        else:
            video.abort()
    elapsed = time.perf_counter() - t_start
    if stats.scale_missing:
        warnings.append(f"no valid scale for {len(stats.scale_missing)} frame(s); their depth is in relative units")
    if per_frame:
        sheet.write(out / "preview_depth.png")
    summary = {
        **_meta_common(source, pre, meta),
        "command": "depth",
        "formats": list(opts.formats),
        "units": units,
        "scale": {**_scale_summary([p["scale"] for p in per_frame], scale.mode), "window": scale.window},
        "frames": len(per_frame),
        "interrupted": interrupted,
        "timings": _timings(stats, elapsed),
        "warnings": warnings,
        "per_frame": per_frame,
    }
    write_json(out / "run.json", summary)
    if interrupted:
        raise KeyboardInterrupt
    return summary

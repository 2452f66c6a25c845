"""TODO docstring."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.se3 import average_poses, invert_se3
from dlnet_cli.inference.predictor import DepthProvider, PoseProvider
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.frames import Frame, FrameSource, batched
from dlnet_cli.io.gps import GpsTrack
from dlnet_cli.reconstruct.scale import ScaleSmoother, gps_raw_scale, ground_plane_raw_scale


@dataclass
class ScaleConfig:
    """Scale source: ``mode`` "gps" (``track``), "road" (``camera_height`` m, needs K) or "none" (relative units);
    ``window`` frames of the running median; ``min_speed`` m/s below which GPS steps hold the scale."""

    mode: str = "none"
    track: GpsTrack | None = None
    camera_height: float | None = None
    window: int = 9
    min_speed: float = 0.5
    coverage_checked: bool = False  # the GPS coverage warning is already in the run's warnings


@dataclass
class FrameResult:
    """One finished frame: ``position`` in the stream, the input ``frame`` (with its RGB when kept), the model input
    ``rgb`` (h, w, 3) uint8, ``depth`` (h, w) float32 times ``scale``, the camera-to-world ``pose`` (4, 4) (None
    without a pose provider) and ``raw_scale`` (the frame's unsmoothed value, None when it had none)."""

    position: int
    frame: Frame
    rgb: np.ndarray
    depth: np.ndarray
    scale: float
    raw_scale: float | None
    pose: np.ndarray | None


@dataclass
class _Rec:
    frame: Frame
    rgb: np.ndarray
    depth: np.ndarray
    raw: float | None = None
    raw_done: bool = False
    scale: float | None = None


@dataclass
class StreamStats:
    frames: int = 0
    scale_missing: list[int] = field(default_factory=list)
    time_depth: float = 0.0
    time_pose: float = 0.0
    time_read: float = 0.0


def stream_frames(
    source: FrameSource,
    pre: Preprocessor,
    depth_provider: DepthProvider,
    pose_provider: PoseProvider | None,
    scale: ScaleConfig,
    batch_size: int = 8,
    keep_input: bool = False,
    stats: StreamStats | None = None,
) -> Iterator[FrameResult]:
    """Run the providers over ``source`` and yield finished frames in order (see the module docstring).

    ``scale.mode == "gps"`` needs a pose provider; ``"road"`` needs ``pre.K``.
    """
    stats = stats if stats is not None else StreamStats()
    if scale.mode == "gps" and pose_provider is None:
        raise DlnetError("GPS scaling needs a pose network")
    if scale.mode == "road" and pre.K is None:
        raise DlnetError("flat-road scaling needs intrinsics (--intrinsics)")
    smoother = ScaleSmoother(scale.window if scale.mode != "none" else 1)
    K = pre.K.K if pre.K is not None else None
    recs: dict[int, _Rec] = {}
    imgs: dict[int, np.ndarray] = {}  # model-resolution frames still needed by a snippet
    next_snip = [1]
    snippets: dict[int, np.ndarray] = {}  # centre -> (2, 4, 4)
    steps: dict[int, np.ndarray] = {}  # j -> T_{j+1,j}
    scales: list[float] = []  # finalized smoothed scales, in order (index = position)
    n_loaded = 0
    n_emitted = 0
    pose = np.eye(4)
    prev_step_scale: float | None = None

    def raw_value(j: int, final: bool) -> tuple[bool, float | None]:
        r = recs[j]
        if scale.mode == "none":
            return True, 1.0
        if scale.mode == "road":
            return True, ground_plane_raw_scale(r.depth, K, scale.camera_height)
        if j in steps:
            nxt = recs.get(j + 1)
            if nxt is None:
                return True, None
            norm = float(np.linalg.norm(steps[j][:3, 3]))
            return True, gps_raw_scale(scale.track, r.frame.time, nxt.frame.time, norm, scale.min_speed)
        if final and j == n_loaded - 1:
            return True, None  # the last frame has no forward step
        return False, None

    def advance(final: bool) -> Iterator[FrameResult]:
        nonlocal n_emitted, pose, prev_step_scale
        # 1. snippet poses for centres whose neighbours are loaded (in order)
        if pose_provider is not None:
            todo = list(range(max(1, next_snip[0]), n_loaded - 1))
            for chunk in (todo[i : i + batch_size] for i in range(0, len(todo), batch_size)):
                batch = np.stack([np.stack([imgs[c - 1], imgs[c], imgs[c + 1]]) for c in chunk])
                t0 = time.perf_counter()
                out = np.asarray(pose_provider(batch, chunk), dtype=np.float64)
                stats.time_pose += time.perf_counter() - t0
                for c, T in zip(chunk, out, strict=True):
                    snippets[c] = T
                    imgs.pop(c - 1, None)  # frame c-1 is in no later snippet
                next_snip[0] = chunk[-1] + 1
            # 2. steps j -> j+1: forward pose of snippet j, inverted backward pose of snippet j+1
            for j in range(max(0, n_emitted - 1), n_loaded - 1):
                if j in steps:
                    continue
                need_next = j + 1 <= n_loaded - 2 or not final  # snippet j+1 exists (or may still come)
                if need_next and j + 1 not in snippets:
                    continue
                if j >= 1 and j not in snippets:
                    continue
                est = []
                if j >= 1:
                    est.append(snippets[j][1])
                if j + 1 in snippets:
                    est.append(invert_se3(snippets[j + 1][0]))
                if est:
                    steps[j] = average_poses(est)
        # 3. raw scales (in order) -> smoother
        for j in range(len(smoother.raw), n_loaded):
            done, raw = raw_value(j, final)
            if not done:
                break
            recs[j].raw, recs[j].raw_done = raw, True
            scales.extend(smoother.push(raw))
        if final:
            scales.extend(smoother.finish())
        # 4. emit frames whose scale is final and whose incoming step is known
        while n_emitted < len(scales):
            j = n_emitted
            if pose_provider is not None and j > 0 and (j - 1) not in steps:
                break
            s = scales[j]
            if not math.isfinite(s):
                stats.scale_missing.append(j)
                s = 1.0
            if pose_provider is not None and j > 0:
                rel = invert_se3(steps.pop(j - 1))  # T_{j-1,j}
                rel[:3, 3] *= prev_step_scale
                pose = pose @ rel
            prev_step_scale = s
            r = recs.pop(j)
            snippets.pop(j - 1, None)
            yield FrameResult(
                position=j,
                frame=r.frame,
                rgb=r.rgb,
                depth=r.depth * np.float32(s),
                scale=s,
                raw_scale=r.raw,
                pose=pose.copy() if pose_provider is not None else None,
            )
            n_emitted += 1
            stats.frames += 1

    it = iter(source)
    t_read = time.perf_counter()
    for batch in batched(it, batch_size):
        stats.time_read += time.perf_counter() - t_read
        model_in = np.stack([pre(f.rgb) for f in batch])
        positions = list(range(n_loaded, n_loaded + len(batch)))
        t0 = time.perf_counter()
        depth = np.asarray(depth_provider(model_in, positions), dtype=np.float32)
        stats.time_depth += time.perf_counter() - t0
        for p, f, im, d in zip(positions, batch, model_in, depth, strict=True):
            if not keep_input:
                f = Frame(f.index, f.time, f.name, np.zeros((0, 0, 3), np.uint8))
            recs[p] = _Rec(frame=f, rgb=im, depth=d)
            if pose_provider is not None:
                imgs[p] = im
        n_loaded += len(batch)
        yield from advance(final=False)
        t_read = time.perf_counter()
    if pose_provider is not None and n_loaded < 3:
        raise DlnetError(f"the input has {n_loaded} frame(s); at least 3 are needed for the pose network")
    yield from advance(final=True)

"""The depth and reconstruct pipelines: frames -> depth / pose providers -> scale -> fusion -> outputs, streaming.

Providers (so tests can inject ground truth and check the geometry alone):

* a **depth provider** maps model-resolution frames ``(B, h, w, 3)`` uint8 and their stream positions to depth
  ``(B, h, w)`` float32 (relative units; 0 = invalid) - :class:`NetworkDepth` wraps a loaded model;
* a **pose provider** maps 3-frame snippets ``(B, 3, h, w, 3)`` uint8 (frames ``t-1, t, t+1``) and the centre
  positions ``t`` to ``(B, 2, 4, 4)``: ``[:, 0] = T_{t-1,t}`` (= T(t -> t-1), maps points of frame t into frame t-1)
  and ``[:, 1] = T_{t+1,t}`` - :class:`NetworkPose` wraps the pose network (batched, ``torch.inference_mode``).

How the snippet poses become a trajectory: the motion of step ``t -> t+1`` (``T_{t+1,t}``) has two estimates, the
forward pose of snippet ``t`` and the inverted backward pose of snippet ``t+1`` (``T_{t,t+1}^-1``); the step uses
their average (rotation: the chordal L2 mean, scipy ``Rotation.mean``; translation: arithmetic mean). The first step
(0 -> 1) only has snippet 1's backward pose and the last step (n-2 -> n-1) only snippet n-2's forward pose, so every
frame gets a pose from snippets of its own neighbourhood. Camera-to-world poses chain
``P_{t+1} = P_t @ inv(T_{t+1,t})`` with the step's translation times the frame's scale ``s_t``; ``P_0 = I``
(world = first camera).

Streaming: frames are read in batches, each frame is kept only until its scale is final (the scale window's
look-ahead, ``window // 2`` frames, plus the snippet neighbours), so memory does not grow with the video length.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.gps import GpsTrack, check_coverage
from dlnet_cli.scale import ScaleSmoother, gps_raw_scale, ground_plane_raw_scale
from dlnet_cli.video import Frame, FrameSource, Preprocessor, batched

__all__ = [
    "DepthProvider",
    "DepthRunOptions",
    "FrameResult",
    "GroundTruthDepth",
    "GroundTruthPoses",
    "NetworkDepth",
    "NetworkPose",
    "PoseProvider",
    "ReconstructOptions",
    "ScaleConfig",
    "average_poses",
    "check_output_dir",
    "run_depth",
    "run_reconstruct",
    "stream_frames",
]

DEPTH_FORMATS = ("png", "png16", "npy", "mp4")


class DepthProvider(Protocol):
    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        """(B, h, w, 3) uint8 -> (B, h, w) float32 depth (relative units, 0 = invalid)."""


class PoseProvider(Protocol):
    def __call__(self, snippets: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        """(B, 3, h, w, 3) uint8 frames (t-1, t, t+1) -> (B, 2, 4, 4): [:, 0] = T_{t-1,t}, [:, 1] = T_{t+1,t}."""


# ------------------------------------------------------------------------------------------------------ providers


def _to_tensor(images: np.ndarray):
    import torch

    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
    return x.float().div_(255.0)


class NetworkDepth:
    """Depth provider wrapping a loaded model's depth network (scale-0 sigmoid disparity -> depth, relative units
    via ``disp_to_depth(min_depth, max_depth)`` of the model config)."""

    def __init__(self, model: Any, device: str = "cpu"):
        from dlnet_cli.models.build import disp_to_depth

        self.net = model.depth_net.to(device).eval()
        self.cfg = model.cfg
        self.device = device
        self._disp_to_depth = disp_to_depth

    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        import torch

        with torch.inference_mode():
            x = _to_tensor(images).to(self.device)
            disp = self.net(x)[0]
            _, depth = self._disp_to_depth(disp, self.cfg.min_depth, self.cfg.max_depth)
            return depth[:, 0].float().cpu().numpy()


class NetworkPose:
    """Pose provider wrapping a loaded model's pose network.

    Snippet networks: ``pose_net(cat(I_{t-1}, I_t, I_{t+1}))`` -> ``(B, 2, 6)`` axis-angle + translation,
    ``[0] = T(t -> t-1)``, ``[1] = T(t -> t+1)``, turned into 4x4 with ``pose_from_axis_angle``. Pairwise networks
    (``pose_input="pairwise"``), as in training: ``T(t -> t+1) = net(I_t, I_{t+1})`` and
    ``T(t -> t-1) = net(I_{t-1}, I_t)^-1``.
    """

    def __init__(self, model: Any, device: str = "cpu"):
        if model.pose_net is None:
            raise DlnetError("the weights hold no pose network (depth-only weights); reconstruct and --gps need one")
        self.net = model.pose_net.to(device).eval()
        self.cfg = model.cfg
        self.device = device

    def __call__(self, snippets: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        import torch

        from dlnet_cli.geometry import pose_from_axis_angle

        B = snippets.shape[0]
        with torch.inference_mode():
            prev, mid, nxt = (_to_tensor(snippets[:, i]).to(self.device) for i in range(3))
            if getattr(self.cfg, "pose_input", "snippet") == "pairwise":
                # as in training (Monodepth2): net(I_a, I_b) = T(a -> b) in temporal order, the previous one inverted
                a = self.net(torch.cat([prev, mid], 1)).reshape(B, 6).double()
                b = self.net(torch.cat([mid, nxt], 1)).reshape(B, 6).double()
                T = torch.stack([pose_from_axis_angle(a[:, :3], a[:, 3:], invert=True),
                                 pose_from_axis_angle(b[:, :3], b[:, 3:])], 1)
            else:
                out = self.net(torch.cat([prev, mid, nxt], 1)).reshape(B * 2, 6).double()  # (B, 2, 6)
                T = pose_from_axis_angle(out[:, :3], out[:, 3:])
            return T.reshape(B, 2, 4, 4).cpu().numpy()


class GroundTruthDepth:
    """Depth provider from a callable ``depth_of(position) -> (h, w)`` (e.g. a synthetic drive's GT), times
    ``factor`` (to simulate an unknown scale)."""

    def __init__(self, depth_of: Callable[[int], np.ndarray], factor: float = 1.0):
        self.depth_of = depth_of
        self.factor = factor

    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        return np.stack([np.asarray(self.depth_of(p), np.float32) * np.float32(self.factor) for p in positions])


class GroundTruthPoses:
    """Pose provider from GT camera-to-world poses ``(N, 4, 4)`` (indexed by stream position); translations times
    ``factor``."""

    def __init__(self, poses: np.ndarray, factor: float = 1.0):
        self.poses = np.asarray(poses, dtype=np.float64)
        self.factor = factor

    def _rel(self, a: int, b: int) -> np.ndarray:
        T = np.linalg.inv(self.poses[a]) @ self.poses[b]  # T_a_b
        T[:3, 3] *= self.factor
        return T

    def __call__(self, snippets: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        return np.stack([np.stack([self._rel(t - 1, t), self._rel(t + 1, t)]) for t in positions])


# ------------------------------------------------------------------------------------------------------ pose math


def invert_se3(T: np.ndarray) -> np.ndarray:
    """Inverse of a 4x4 rigid transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def average_poses(poses: Sequence[np.ndarray]) -> np.ndarray:
    """Mean of 4x4 rigid transforms: chordal L2 mean rotation, arithmetic mean translation."""
    if len(poses) == 1:
        return np.array(poses[0], dtype=np.float64)
    from scipy.spatial.transform import Rotation

    P = np.asarray(poses, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(P[:, :3, :3]).mean().as_matrix()
    out[:3, 3] = P[:, :3, 3].mean(axis=0)
    return out


# ---------------------------------------------------------------------------------------------------- streaming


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


# -------------------------------------------------------------------------------------------------------- outputs


def check_output_dir(out: str | Path, create: bool = True) -> Path:
    """Check that ``out`` is (or can be created as) a writable folder; create it when ``create``.

    Without ``create`` nothing is written: the nearest existing parent must be a writable folder.
    """
    import os
    import tempfile

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DlnetError(f"output {out} exists and is not a folder")
    if not create:
        parent = out
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise DlnetError(f"output folder {out} is not writable ({parent} is not a writable folder)")
        return out
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out, prefix=".dlnet-write-test-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise DlnetError(f"output folder {out} is not writable: {exc.strerror or exc}") from None
    return out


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
    from dlnet_cli import outputs
    from dlnet_cli.previews import ContactSheet

    opts = options or DepthRunOptions()
    out = check_output_dir(out)
    warnings = _with_gps_coverage(warnings, scale, source)
    bad = [f for f in opts.formats if f not in DEPTH_FORMATS]
    if bad:
        raise DlnetError(f"unknown --format {','.join(bad)} (choose from {','.join(DEPTH_FORMATS)})")
    units = "meters" if scale.mode != "none" else "relative"
    sheet = ContactSheet(source.num_frames, opts.preview_tiles)
    video = outputs.VideoWriter(out / "depth.mp4", fps=source.fps / max(1, getattr(source, "every", 1))) \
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
                outputs.write_depth_color_png(out / "color" / f"{name}.png", full)
            if "png16" in opts.formats:
                outputs.write_depth_png16(out / "png16" / f"{name}.png", full)
            if "npy" in opts.formats:
                outputs.write_npy(out / "npy" / f"{name}.npy", full)
            if video is not None:
                video.write(_side_by_side(pre.undistort(res.frame.rgb), outputs.colorize_depth(full)))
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
    outputs.write_json(out / "run.json", summary)
    if interrupted:
        raise KeyboardInterrupt
    return summary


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


@dataclass
class ReconstructOptions:
    """``voxel`` (m), ``max_depth`` (m) of fused points, fuse every ``every``-th frame, ``mesh`` (TSDF),
    ``edge_ratio`` of the flying-pixel filter, ``batch_size`` of the networks, ``keep_radius`` of the in-memory
    voxel map (default: the farthest a point within ``max_depth`` can be, along the image corner's ray, + 2 m + 4
    voxels; voxels farther from the current camera are final and spilled to disk)."""

    voxel: float = 0.1
    max_depth: float = 40.0
    every: int = 1
    mesh: bool = False
    edge_ratio: float = 0.25
    batch_size: int = 8
    keep_radius: float | None = None
    preview_tiles: int = 8


def run_reconstruct(
    source: FrameSource,
    pre: Preprocessor,
    depth_provider: DepthProvider,
    pose_provider: PoseProvider,
    out: str | Path,
    scale: ScaleConfig,
    options: ReconstructOptions | None = None,
    gt_poses: np.ndarray | None = None,
    gt_timestamps: np.ndarray | None = None,
    meta: dict | None = None,
    warnings: list[str] | None = None,
    on_frame: Callable[[int], None] | None = None,
) -> dict:
    """``dlnet reconstruct``: trajectory + fused colored cloud (+ TSDF mesh) of ``source`` into ``out``.

    Writes ``cloud.ply``, ``trajectory_tum.txt``, ``trajectory_kitti.txt``, ``trajectory.ply``, ``preview_bev.png``,
    ``preview_depth.png``, (``mesh.ply``) and ``run.json`` at the end, each atomically; nothing is written when the
    run fails. Ctrl-C stops reading, writes the outputs for the frames done so far (``"interrupted": true`` in
    run.json), then re-raises KeyboardInterrupt.

    ``gt_poses`` (M, 4, 4) camera-to-world: matched to frames by input index (KITTI files, ``gt_timestamps`` None)
    or by timestamps (TUM); the ATE (Sim(3)- and SE(3)-aligned, metrics.ate) goes into run.json.
    """
    from dlnet_cli import outputs
    from dlnet_cli.fusion import TsdfMesher, VoxelFusion, backproject_np, transform_np, valid_depth_mask
    from dlnet_cli.previews import ContactSheet, write_bev_preview, write_trajectory_ply

    opts = options or ReconstructOptions()
    if opts.every < 1:
        raise DlnetError(f"--every must be >= 1, got {opts.every}")
    if not (opts.max_depth > 0):
        raise DlnetError(f"--max-depth must be positive, got {opts.max_depth}")
    if pre.K is None:
        raise DlnetError("reconstruct needs intrinsics (--intrinsics K.txt)")
    out = check_output_dir(out)
    warnings = _with_gps_coverage(warnings, scale, source)
    if scale.mode == "none":
        warnings.append("no scale source (--gps or --camera-height): depth, trajectory and cloud are in relative units")
    K = pre.K.K
    w, h = pre.out_size
    # farthest a fused point can be from its camera: max depth along the image corner's ray
    corner = math.sqrt(1.0 + (max(K[0, 2], w - K[0, 2]) / K[0, 0]) ** 2 + (max(K[1, 2], h - K[1, 2]) / K[1, 1]) ** 2)
    keep_radius = opts.keep_radius if opts.keep_radius is not None else opts.max_depth * corner + 2.0 + 4 * opts.voxel
    fusion = VoxelFusion(opts.voxel, keep_radius=keep_radius, spill_dir=out)
    mesher = TsdfMesher(opts.voxel, opts.max_depth, K, (w, h)) if opts.mesh else None
    sheet = ContactSheet(source.num_frames, opts.preview_tiles)
    stats = StreamStats()
    poses: list[np.ndarray] = []
    stamps: list[float] = []
    indices: list[int] = []
    per_frame_scale: list[float] = []
    raw_scales: list[float | None] = []
    fused_frames = 0
    t_start = time.perf_counter()
    t_fuse = 0.0
    interrupted = False
    try:
        try:
            for res in stream_frames(source, pre, depth_provider, pose_provider, scale, opts.batch_size, stats=stats):
                poses.append(res.pose)
                stamps.append(res.frame.time)
                indices.append(res.frame.index)
                per_frame_scale.append(res.scale)
                raw_scales.append(res.raw_scale)
                if res.position % opts.every == 0:
                    t0 = time.perf_counter()
                    mask = valid_depth_mask(res.depth, opts.max_depth, edge_ratio=opts.edge_ratio)
                    pts, idx = backproject_np(res.depth, K, mask)
                    fusion.add(transform_np(res.pose, pts), res.rgb.reshape(-1, 3)[idx], position=res.pose[:3, 3])
                    if mesher is not None:
                        mesher.integrate(res.rgb, np.where(mask, res.depth, 0.0).astype(np.float32), res.pose)
                    fused_frames += 1
                    t_fuse += time.perf_counter() - t0
                sheet.add(res.position, res.rgb, res.depth, res.frame.name)
                if on_frame is not None:
                    on_frame(res.position + 1)
        except KeyboardInterrupt:
            interrupted = True
        if len(poses) < 2:
            if interrupted:
                raise KeyboardInterrupt
            raise DlnetError("no frames were reconstructed")
        elapsed = time.perf_counter() - t_start
        P = np.stack(poses)
        T = np.asarray(stamps)
        t0 = time.perf_counter()
        n_points = fusion.write_ply(out / "cloud.ply")
        outputs.write_trajectory_tum(out / "trajectory_tum.txt", T, P)
        outputs.write_trajectory_kitti(out / "trajectory_kitti.txt", P)
        write_trajectory_ply(out / "trajectory.ply", P)
        write_bev_preview(out / "preview_bev.png", fusion, P, metric=scale.mode != "none")
        sheet.write(out / "preview_depth.png")
        mesh_info = None
        if mesher is not None:
            got = mesher.write(out / "mesh.ply")
            if got is None:
                warnings.append("the TSDF mesh is empty (no valid depth within --max-depth): no mesh.ply written")
            else:
                mesh_info = {"file": "mesh.ply", "vertices": got[0], "triangles": got[1]}
        t_write = time.perf_counter() - t0
    finally:
        fusion.close()
    if stats.scale_missing:
        warnings.append(f"no valid scale for {len(stats.scale_missing)} frame(s); they use relative units")
    if fusion.dropped_out_of_range:
        warnings.append(f"{fusion.dropped_out_of_range} points outside the voxel grid's range were dropped")
    ate_info = _ate(P, T, np.asarray(indices), gt_poses, gt_timestamps, warnings) if gt_poses is not None else None
    length = float(np.sum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)))
    summary = {
        **_meta_common(source, pre, meta),
        "command": "reconstruct",
        "units": "meters" if scale.mode != "none" else "relative",
        "scale": {
            **_scale_summary(per_frame_scale, scale.mode),
            "window": scale.window,
            "camera_height": scale.camera_height,
            "gps": scale.track.path if scale.track is not None else None,
            "per_frame": per_frame_scale,
            "raw_per_frame": raw_scales,
        },
        "frames": len(P),
        "fused_frames": fused_frames,
        "interrupted": interrupted,
        "options": {"voxel": opts.voxel, "max_depth": opts.max_depth, "every": opts.every, "mesh": opts.mesh,
                    "edge_ratio": opts.edge_ratio, "keep_radius": keep_radius},
        "snippet_poses": "step t->t+1 = mean of snippet t's forward pose and snippet t+1's inverted backward pose; "
        "first step from snippet 1 only, last from snippet n-2 only",
        "cloud": {"file": "cloud.ply", "points": n_points, "points_in": fusion.points_in},
        "mesh": mesh_info,
        "trajectory": {"length": length, "files": ["trajectory_tum.txt", "trajectory_kitti.txt", "trajectory.ply"]},
        "ate": ate_info,
        "timings": {**_timings(stats, elapsed), "fusion_s": t_fuse, "write_s": t_write},
        "warnings": warnings,
    }
    outputs.write_json(out / "run.json", summary)
    if interrupted:
        raise KeyboardInterrupt
    return summary


def _ate(
    P: np.ndarray, T: np.ndarray, idx: np.ndarray, gt: np.ndarray, gt_t: np.ndarray | None, warnings: list[str]
) -> dict | None:
    from dlnet_cli.metrics import associate_timestamps, ate

    if gt_t is None:  # KITTI: one pose per input frame
        ok = idx < len(gt)
        if not ok.all():
            warnings.append(f"--gt-poses has {len(gt)} poses; {int((~ok).sum())} frame(s) have none")
        est, ref = P[ok], gt[idx[ok]]
    else:
        ie, ig = associate_timestamps(T, gt_t, max_diff=0.02)
        est, ref = P[ie], gt[ig]
    if len(est) < 3:
        warnings.append("--gt-poses matches fewer than 3 frames: no ATE")
        return None
    # express the GT relative to its first matched pose (world = first camera) for the unaligned comparison
    ref = np.linalg.inv(ref[0]) @ ref
    est = np.linalg.inv(est[0]) @ est
    sim3 = ate(est, ref, "sim3")
    se3 = ate(est, ref, "se3")
    return {"matched": len(est), "sim3_rmse": sim3.rmse, "sim3_scale": sim3.scale, "se3_rmse": se3.rmse,
            "sim3": sim3.stats, "se3": se3.stats}


# ---------------------------------------------------------------------------------------------------------- setup


@dataclass
class Setup:
    """Everything a run needs, validated before any output is written."""

    source: FrameSource
    pre: Preprocessor
    depth_provider: DepthProvider
    pose_provider: PoseProvider | None
    scale: ScaleConfig
    meta: dict
    warnings: list[str]


def prepare(
    input_path: str | Path,
    weights: str | Path | None = None,
    intrinsics: str | Path | None = None,
    fov: float | None = None,
    gps: str | Path | None = None,
    camera_height: float | None = None,
    crop: str | None = None,
    no_crop: bool = False,
    every: int = 1,
    max_frames: int | None = None,
    fps: float | None = None,
    need_pose: bool = False,
    need_intrinsics: bool = False,
    min_frames: int = 3,
    allow_single_image: bool = False,
    device: str = "cpu",
    scale_window: int = 9,
    out: str | Path | None = None,
) -> Setup:
    """Open and validate the input, intrinsics, GPS file and weights; build the providers (CLI entry point).

    Raises:
        DlnetError: any problem with the inputs (one line).
    """
    import warnings as _warnings

    from dlnet_cli.camera import intrinsics_from_fov, load_intrinsics
    from dlnet_cli.gps import load_gps
    from dlnet_cli.video import open_source, parse_crop

    notes: list[str] = []
    if gps is not None and camera_height is not None:
        raise DlnetError("--gps and --camera-height exclude each other (choose one scale source)")
    if camera_height is not None and not (math.isfinite(camera_height) and camera_height > 0):
        raise DlnetError(f"--camera-height must be positive meters, got {camera_height}")
    mode = "gps" if gps is not None else "road" if camera_height is not None else "none"
    need_pose = need_pose or mode == "gps"
    if need_pose:
        min_frames = max(min_frames, 3)
    source = open_source(input_path, fps=fps, every=every, max_frames=max_frames, min_frames=min_frames,
                         allow_single_image=allow_single_image)
    intr = None
    if intrinsics is not None:
        intr = load_intrinsics(intrinsics, image_size=None)
    elif fov is not None:
        with _warnings.catch_warnings(record=True) as caught:
            _warnings.simplefilter("always")
            intr = intrinsics_from_fov(source.width, source.height, fov)
        notes += [str(w.message) for w in caught]
    elif need_intrinsics or mode == "road":
        what = "reconstruct" if need_intrinsics else "--camera-height"
        raise DlnetError(f"{what} needs the camera intrinsics: pass --intrinsics K.txt (or --fov DEG to guess)")
    track = load_gps(gps) if gps is not None else None
    if track is not None:
        w = check_coverage(track, 0.0, _last_time(source))
        if w:
            notes.append(w)
    crop_box = parse_crop(crop) if crop is not None else None
    if crop_box is not None and no_crop:
        raise DlnetError("--crop and --no-crop exclude each other")
    if out is not None:
        check_output_dir(out, create=False)
    from dlnet_cli.weights import default_weights_path, load_weights  # imports torch: after the cheap checks

    wpath = Path(weights) if weights is not None else default_weights_path()
    model = load_weights(wpath, device=device)
    if need_pose and model.pose_net is None:
        raise DlnetError(f"{wpath} holds no pose network (depth-only weights); this run needs one")
    cfg = model.cfg
    pre = Preprocessor(
        (source.width, source.height),
        (cfg.width, cfg.height),
        intr,
        crop=crop_box,
        no_crop=no_crop,
    )
    if pre.maps is not None:
        notes.append("frames are undistorted (intrinsics carry distortion coefficients); depth refers to the "
                     "undistorted image")
    meta = {
        "weights": {"path": str(wpath), "sha256": model.sha256, "metadata": model.metadata},
        "model_config": cfg.to_dict(),
    }
    return Setup(
        source=source,
        pre=pre,
        depth_provider=NetworkDepth(model, device),
        pose_provider=NetworkPose(model, device) if need_pose else None,
        scale=ScaleConfig(mode=mode, track=track, camera_height=camera_height, window=scale_window,
                          coverage_checked=True),
        meta=meta,
        warnings=notes,
    )


def load_gt_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """``--gt-poses``: a TUM file (8 columns; matched by timestamps) or KITTI file (12 columns; one pose per input
    frame) -> (poses (N, 4, 4), timestamps or None)."""
    from dlnet_cli import outputs

    if outputs.trajectory_format(path) == "tum":
        t, P = outputs.read_trajectory_tum(path)
        return P, t
    return outputs.read_trajectory_kitti(path), None

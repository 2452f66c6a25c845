"""``dlnet reconstruct``: the reconstruction run over a frame source (:func:`run_reconstruct`).

Every frame's depth and pose come from :func:`~dlnet_cli.reconstruct.stream.stream_frames`; a
:class:`Reconstruction` collects the trajectory, fuses the points of every ``every``-th frame
(:class:`~dlnet_cli.reconstruct.fusion.VoxelFusion`, optional TSDF mesh) and writes the outputs at the end:
``cloud.ply``, ``trajectory_tum.txt``, ``trajectory_kitti.txt``, ``trajectory.ply``, ``preview_bev.png``,
``preview_depth.png``, (``mesh.ply``) and ``run.json`` (:func:`reconstruct_summary`, with the ATE against
``--gt-poses`` when given); optional frame sinks (:func:`frame_sinks`) add ``frames/`` (``--save-frames``,
:mod:`~dlnet_cli.reconstruct.saved_frames`) and a Rerun recording (``--rerun``,
:mod:`~dlnet_cli.reconstruct.rerun_log`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.projection import backproject_np
from dlnet_cli.geometry.se3_numpy import transform_np
from dlnet_cli.inference.predictor import DepthProvider, PoseProvider
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.atomic import check_output_dir, write_json
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.trajectories import write_trajectory_kitti, write_trajectory_tum
from dlnet_cli.masks.sky import sky_mask
from dlnet_cli.reconstruct.fusion import SKY_DEPTH_FRACTION, TsdfMesher, VoxelFusion, sky_depth, valid_depth_mask
from dlnet_cli.reconstruct.georef_run import GeorefStage
from dlnet_cli.reconstruct.overlap import NetworkGate, feed, single_threaded_opencv
from dlnet_cli.reconstruct.pose_refiner import refinement_summary, road_summary
from dlnet_cli.reconstruct.pose_stride import stride_summary
from dlnet_cli.reconstruct.previews import ContactSheet, write_bev_preview, write_trajectory_ply
from dlnet_cli.reconstruct.run_info import meta_common, scale_summary, stream_timings, with_gps_coverage
from dlnet_cli.reconstruct.scale import gate_diagnosis
from dlnet_cli.reconstruct.static_region import StaticRegion, prepare_static
from dlnet_cli.reconstruct.stream import FrameResult, ScaleConfig, StreamStats, stream_frames

SNIPPET_POSES = ("step t->t+1 = mean of snippet t's forward pose and snippet t+1's inverted backward pose; "
                 "first step from snippet 1 only, last from snippet n-2 only")
PREFETCH_BATCHES = 2  # with overlap: batches decoded + preprocessed ahead of the networks
FUSION_QUEUE = 16  # with overlap: finished frames waiting for the fusion / writing thread


@dataclass
class ReconstructOptions:
    """``voxel`` (m), ``max_depth`` (m) of fused points, fuse every ``every``-th frame, ``mesh`` (TSDF),
    ``edge_ratio`` of the flying-pixel filter, ``batch_size`` of the networks, ``keep_radius`` of the in-memory
    voxel map (default: the farthest a point within ``max_depth`` can be, along the image corner's ray, + 2 m + 4
    voxels; voxels farther from the current camera are final and spilled to disk), ``sky_fraction``: pixels predicted
    at >= this fraction of the model's max depth (its own units) are sky and stay out of the cloud and mesh (0 = off;
    :func:`~dlnet_cli.reconstruct.fusion.sky_depth`); ``overlap``: decoding + preprocessing of the next frames and
    fusion / writing of the finished ones run in helper threads beside the networks (:mod:`.overlap`; same
    outputs; False = ``--no-overlap``, all in one thread)."""

    voxel: float = 0.1
    max_depth: float = 40.0
    every: int = 1
    mesh: bool = False
    edge_ratio: float = 0.25
    batch_size: int = 8
    keep_radius: float | None = None
    preview_tiles: int = 8
    save_frames: bool = False  # --save-frames: frames/ for the exporters (saved_frames.py)
    rerun: str | Path | None = None  # --rerun FILE.rrd (rerun_log.py)
    rerun_points: bool = False  # --rerun-points: each frame's points too
    refine_poses: bool = True  # --no-refine-poses: the pose network's steps as they are (pose_refiner.py)
    sky_fraction: float = SKY_DEPTH_FRACTION
    sky_mask: bool = True  # --no-sky-mask: only the network's far-depth cut keeps sky out (masks/sky.py)
    overlap: bool = True
    static_mask: bool = True  # --no-static-mask: no static region (masks/static.py)
    mask: str | Path | None = None  # --mask FILE.png: the user's (white = use)
    pose_stride: int | None = None  # --pose-stride N (None: auto, ~10 steps/s from the fps; pose_stride.py)


def default_keep_radius(opts: ReconstructOptions, K: np.ndarray, size: tuple[int, int]) -> float:
    """The in-memory radius of the voxel map: the farthest a fused point can be from its camera (``max_depth``
    along the image corner's ray) + 2 m + 4 voxels."""
    w, h = size
    corner = math.sqrt(1.0 + (max(K[0, 2], w - K[0, 2]) / K[0, 0]) ** 2 + (max(K[1, 2], h - K[1, 2]) / K[1, 1]) ** 2)
    return opts.max_depth * corner + 2.0 + 4 * opts.voxel


class Reconstruction:
    """What a reconstruct run collects frame by frame (trajectory, scales, fused cloud, mesh, contact sheet) and
    writes at the end. :meth:`close` deletes the fusion's spill file. ``model_max_depth``: the depth network's
    max depth (relative units) for the sky cut (None: no sky cut, e.g. ground-truth depth)."""

    def __init__(
        self,
        source: FrameSource,
        pre: Preprocessor,
        opts: ReconstructOptions,
        out: Path,
        model_max_depth: float | None = None,
    ):
        self.opts = opts
        self.model_max_depth = model_max_depth
        self.K = pre.K.K
        self.keep_radius = opts.keep_radius if opts.keep_radius is not None else default_keep_radius(
            opts, self.K, pre.out_size)
        self.fusion = VoxelFusion(opts.voxel, keep_radius=self.keep_radius, spill_dir=out)
        self.mesher = TsdfMesher(opts.voxel, opts.max_depth, self.K, pre.out_size) if opts.mesh else None
        self.sheet = ContactSheet(source.num_frames, opts.preview_tiles)
        self.poses: list[np.ndarray] = []
        self.stamps: list[float] = []
        self.indices: list[int] = []
        self.scales: list[float] = []
        self.raw_scales: list[float | None] = []
        self.roads: list = []  # RoadEstimate | None per frame
        self.refinement: dict | None = None
        self.pose_stride = 1
        self.static = StaticRegion("off")
        self.fused_frames = 0
        self.sky_share_sum = 0.0  # the fused frames' sky-mask shares, summed
        self.time_fuse = 0.0
        self.time_outputs = 0.0  # contact sheet and frame sinks (--save-frames, --rerun)
        self.sinks = frame_sinks(pre, opts, out)

    def add(self, res: FrameResult) -> None:
        """Record one finished frame; fuse its points when its position is a multiple of ``every``."""
        self.poses.append(res.pose)
        self.stamps.append(res.frame.time)
        self.indices.append(res.frame.index)
        self.scales.append(res.scale)
        self.raw_scales.append(res.raw_scale)
        self.roads.append(res.road)
        if res.position % self.opts.every == 0:
            t0 = time.perf_counter()
            self.fuse(res)
            self.time_fuse += time.perf_counter() - t0
        t0 = time.perf_counter()
        self.sheet.add(res.position, res.rgb, res.depth, res.frame.name)
        for sink in self.sinks.values():
            sink.add(res)
        self.time_outputs += time.perf_counter() - t0

    def fuse(self, res: FrameResult) -> None:
        """The frame's valid pixels, back-projected and moved to the world, into the voxel map (and the TSDF)."""
        far = sky_depth(self.model_max_depth, res.scale, self.opts.sky_fraction)
        mask = valid_depth_mask(res.depth, self.opts.max_depth, edge_ratio=self.opts.edge_ratio, far_depth=far)
        if self.static.model is not None:
            mask &= ~self.static.model
        if self.opts.sky_mask:
            res.sky = sky_mask(res.rgb, horizon_row=float(self.K[1, 2]))  # a level camera's horizon: row cy
            mask &= ~res.sky
            self.sky_share_sum += float(res.sky.mean())
        pts, idx = backproject_np(res.depth, self.K, mask)
        self.fusion.add(transform_np(res.pose, pts), res.rgb.reshape(-1, 3)[idx], position=res.pose[:3, 3])
        if self.mesher is not None:
            self.mesher.integrate(res.rgb, np.where(mask, res.depth, 0.0).astype(np.float32), res.pose)
        self.fused_frames += 1

    def sky_share(self) -> float | None:
        """Mean share of the fused frames' pixels that the sky mask took out (None: mask off, or nothing fused)."""
        return round(self.sky_share_sum / self.fused_frames, 4) if self.opts.sky_mask and self.fused_frames else None

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera-to-world poses (N, 4, 4) and timestamps (N,)."""
        return np.stack(self.poses), np.asarray(self.stamps)

    def write(self, out: Path, metric: bool, warnings: list[str]) -> dict:
        """Write the cloud, trajectories, previews and mesh; returns ``points``, ``mesh`` (run.json) and
        ``write_s``."""
        t0 = time.perf_counter()
        P, T = self.trajectory()
        n_points = self.fusion.write_ply(out / "cloud.ply")
        write_trajectory_tum(out / "trajectory_tum.txt", T, P)
        write_trajectory_kitti(out / "trajectory_kitti.txt", P)
        write_trajectory_ply(out / "trajectory.ply", P)
        write_bev_preview(out / "preview_bev.png", self.fusion, P, metric=metric)
        self.sheet.write(out / "preview_depth.png")
        self.static.write(out)  # static_mask.png (static_region.py)
        mesh_info = None
        if self.mesher is not None:
            got = self.mesher.write(out / "mesh.ply")
            if got is None:
                warnings.append("the TSDF mesh is empty (no valid depth within --max-depth): no mesh.ply written")
            else:
                mesh_info = {"file": "mesh.ply", "vertices": got[0], "triangles": got[1]}
        exports = {name: sink.finish(self.fusion, P) for name, sink in self.sinks.items()}
        return {"points": n_points, "mesh": mesh_info, "exports": exports, "write_s": time.perf_counter() - t0}

    def close(self) -> None:
        self.fusion.close()
        for sink in self.sinks.values():
            sink.close()


def frame_sinks(pre: Preprocessor, opts: ReconstructOptions, out: Path) -> dict:
    """The optional per-frame writers, by run.json key: ``saved_frames`` (--save-frames) and ``rerun`` (--rerun).
    Each has ``add(res)``, ``finish(fusion, poses) -> dict`` (its run.json entry) and ``close()``."""
    sinks = {}
    if opts.rerun is not None:  # first: it fails when the extra is missing
        from dlnet_cli.reconstruct.rerun_log import RerunLogger

        sinks["rerun"] = RerunLogger(opts.rerun, pre, opts.rerun_points, opts.max_depth, opts.edge_ratio)
    if opts.save_frames:
        from dlnet_cli.reconstruct.saved_frames import FrameSaver

        sinks["saved_frames"] = FrameSaver(pre, out, opts.every)
    return sinks


def _check_options(opts: ReconstructOptions, pre: Preprocessor) -> None:
    if opts.every < 1:
        raise DlnetError(f"--every must be >= 1, got {opts.every}")
    if not (opts.max_depth > 0):
        raise DlnetError(f"--max-depth must be positive, got {opts.max_depth}")
    if pre.K is None:
        raise DlnetError("reconstruct needs intrinsics (--intrinsics K.txt)")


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
    or by timestamps (TUM); the ATE (Sim(3)- and SE(3)-aligned, :func:`dlnet_cli.evaluate.trajectory_metrics.ate`)
    goes into run.json.
    """
    opts = options or ReconstructOptions()
    _check_options(opts, pre)
    out = check_output_dir(out)
    warnings = with_gps_coverage(warnings, scale, source)
    if scale.mode == "none":
        warnings.append("no scale source (--gps or --camera-height): depth, trajectory and cloud are in relative units")
    model_max_depth = getattr(getattr(depth_provider, "cfg", None), "max_depth", None)  # network providers only
    pre, static = prepare_static(source, pre, opts.static_mask, opts.mask)  # letterbox crop, K follows
    rec = Reconstruction(source, pre, opts, out, model_max_depth)
    rec.static = static
    geo = GeorefStage.create(scale.track, source, rec.add, warnings)  # GPS positions: fused poses (georef_run.py)
    stats = StreamStats()
    gate = NetworkGate.for_threads(torch.get_num_threads()) if opts.overlap else None
    t_start = time.perf_counter()
    try:
        with single_threaded_opencv(opts.overlap):
            frames = stream_frames(source, pre, depth_provider, pose_provider, scale, opts.batch_size,
                                   keep_input=opts.save_frames, stats=stats,
                                   refine=static.refine_options(pre) if opts.refine_poses else None,
                                   prefetch=PREFETCH_BATCHES if opts.overlap else 0, gate=gate,
                                   pose_stride=opts.pose_stride, static=static.model)
            progress = (lambda res: on_frame(res.position + 1)) if on_frame is not None else None
            interrupted, fusion_wait = feed(frames, geo.add if geo is not None else rec.add, opts.overlap, progress,
                                            FUSION_QUEUE, "dlnet-fuse", gate)
        if geo is not None:
            geo.finish()  # the frames still in the fusion's window
        if len(rec.poses) < 2:
            if interrupted:
                raise KeyboardInterrupt
            raise DlnetError("no frames were reconstructed")
        elapsed = time.perf_counter() - t_start
        written = rec.write(out, scale.mode != "none", warnings)
        written["georef"] = geo.write(out, *rec.trajectory(), np.asarray(rec.indices), rec.fusion) if (
            geo is not None and geo.ok) else None
    finally:
        rec.close()
    rec.refinement = refinement_summary(stats.refiner, len(rec.poses))
    rec.pose_stride = stats.pose_stride
    diagnosis = gate_diagnosis([r.reason for r in rec.roads if r is not None])
    if diagnosis is not None:  # under 30 % of the frames through the road gate: the likely cause, one line
        warnings.append(diagnosis)
    if stats.scale_missing:
        warnings.append(f"no valid scale for {len(stats.scale_missing)} frame(s); they use relative units")
    if rec.fusion.dropped_out_of_range:
        warnings.append(f"{rec.fusion.dropped_out_of_range} points outside the voxel grid's range were dropped")
    P, T = rec.trajectory()
    ate_info = _ate(P, T, np.asarray(rec.indices), gt_poses, gt_timestamps, warnings) if gt_poses is not None else None
    run_timings = {**stream_timings(stats, elapsed), "preprocess_s": stats.time_preprocess,
                   "input_wait_s": stats.time_wait, "fusion_s": rec.time_fuse, "frame_outputs_s": rec.time_outputs,
                   "fusion_wait_s": fusion_wait, "write_s": written["write_s"], "overlap": opts.overlap,
                   "overlap_paused_by_networks": gate is not None and gate.enabled}
    if geo is not None and geo.fusion.failed:
        warnings.append(geo.fusion.failed)
    summary = reconstruct_summary(source, pre, meta, scale, rec, written, ate_info, interrupted, run_timings, warnings)
    summary["gps_fusion"] = geo.summary(written["georef"]) if geo is not None else None
    write_json(out / "run.json", summary)
    if interrupted:
        raise KeyboardInterrupt
    return summary


def reconstruct_summary(
    source: FrameSource,
    pre: Preprocessor,
    meta: dict | None,
    scale: ScaleConfig,
    rec: Reconstruction,
    written: dict,
    ate_info: dict | None,
    interrupted: bool,
    run_timings: dict,
    warnings: list[str],
) -> dict:
    """The run.json of a reconstruct run."""
    P = rec.trajectory()[0]
    opts = rec.opts
    return {
        **meta_common(source, pre, meta),
        "command": "reconstruct",
        "units": "meters" if scale.mode != "none" else "relative",
        "scale": {
            **scale_summary(rec.scales, scale.mode),
            "window": scale.window,
            "camera_height": scale.camera_height,
            "gps": scale.track.path if scale.track is not None else None,
            "per_frame": rec.scales,
            "raw_per_frame": rec.raw_scales,
            "road": road_summary(rec.scales, rec.roads, scale.mode),
        },
        "frames": len(P),
        "fused_frames": rec.fused_frames,
        "interrupted": interrupted,
        "options": {"voxel": opts.voxel, "max_depth": opts.max_depth, "every": opts.every, "mesh": opts.mesh,
                    "edge_ratio": opts.edge_ratio, "keep_radius": rec.keep_radius,
                    "sky_depth_relative": sky_depth(rec.model_max_depth, 1.0, opts.sky_fraction),
                    "sky_mask": opts.sky_mask},
        "sky_mask_share": rec.sky_share(),
        "snippet_poses": SNIPPET_POSES,
        "pose_stride": stride_summary(opts.pose_stride, rec.pose_stride, source.fps),
        "static_mask": rec.static.summary(),
        "refinement": rec.refinement,
        "cloud": {"file": "cloud.ply", "points": written["points"], "points_in": rec.fusion.points_in},
        "mesh": written["mesh"],
        "trajectory": {"length": float(np.sum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1))),
                       "files": ["trajectory_tum.txt", "trajectory_kitti.txt", "trajectory.ply"]},
        "ate": ate_info,
        **written.get("exports", {}),
        "timings": run_timings,
        "warnings": warnings,
    }


def _ate(
    P: np.ndarray, T: np.ndarray, idx: np.ndarray, gt: np.ndarray, gt_t: np.ndarray | None, warnings: list[str]
) -> dict | None:
    from dlnet_cli.evaluate.trajectory_metrics import associate_timestamps, ate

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

"""The function ``dlnet reconstruct`` runs (:func:`reconstruct_video`, one :class:`ReconstructRequest` -> run.json's
summary), shared with ``dlnet fleet``, whose Ray tasks run it once per video: one pipeline for both commands."""

from __future__ import annotations

import sys
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext

from dlnet_cli.reconstruct.request import ReconstructRequest

SCALE_WINDOW = 9  # frames of the scale's running median: follows a per-frame scale (the depth's, refinement's)
PROVEN_SCALE_WINDOW = 101  # after a refit to proven step lengths: about one scale for 10 s at 10 frames/s (the
# turn of kitti-odometry-turn, --no-refine-poses: Sim(3) ATE 0.575 m with 9, 0.437 with 101; training drives 30,
# 32, 33: 1.020 -> 0.711, 0.410 -> 0.0995, 0.768 -> 0.101; with refinement the steps follow the depth: 9 stays)

Progress = Callable[[int], AbstractContextManager[Callable[[int], None] | None]]


def check_request(req: ReconstructRequest) -> None:
    """One-line errors for bad option values before anything runs."""
    from dlnet_cli.errors import DlnetError

    if not (req.voxel > 0):
        raise DlnetError(f"--voxel must be positive, got {req.voxel}")
    if not (req.max_depth > 0):
        raise DlnetError(f"--max-depth must be positive, got {req.max_depth}")
    if req.rerun_points and req.rerun is None:
        raise DlnetError("--rerun-points needs --rerun FILE.rrd")
    if req.rerun is not None:
        from dlnet_cli.reconstruct.rerun_log import import_rerun

        import_rerun()  # a missing extra is an error before anything runs
    from dlnet_cli.reconstruct.pose_stride import parse_pose_stride

    parse_pose_stride(req.pose_stride)
    if req.mask is not None and req.no_static_mask:
        raise DlnetError("--mask and --no-static-mask exclude each other")
    if req.mask is not None and not req.mask.is_file():
        raise DlnetError(f"--mask {req.mask} does not exist")
    if req.adapt:
        from dlnet_cli.adapt.options import check_minutes

        check_minutes(req.adapt_minutes)


def reconstruct_video(req: ReconstructRequest, progress: Progress | None = None) -> dict:
    """Run ``dlnet reconstruct`` for ``req`` into ``req.out`` and return run.json's summary (which records
    ``req.record()`` under ``request``). ``progress(total_frames)``: a context manager yielding ``update(done)``.
    One status line goes to stderr. Raises DlnetError (bad input) or KeyboardInterrupt (after writing what the
    frames done so far give, ``"interrupted": true``)."""
    from dlnet_cli.cli._setup import prepare
    from dlnet_cli.io.trajectories import load_gt_poses
    from dlnet_cli.reconstruct.pose_stride import parse_pose_stride
    from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct

    check_request(req)
    record = req.record()
    gt = load_gt_poses(req.gt_poses) if req.gt_poses is not None else (None, None)
    kwargs = dict(intrinsics=req.intrinsics, fov=req.fov, gps=req.gps, gps_offset=req.gps_offset,
                  camera_height=req.camera_height, crop=req.crop, no_crop=req.no_crop, every=1,
                  max_frames=req.max_frames, fps=req.fps, need_pose=True, need_intrinsics=True, min_frames=3,
                  device=req.device, scale_window=req.scale_window or SCALE_WINDOW, out=req.out, backend=req.backend,
                  precision=req.precision, threads=req.threads, scale_check=True)
    setup = prepare(req.input, weights=req.weights, **kwargs)
    if req.adapt:  # adapt into OUT/adapt, then run with its weights (adapted, or the starting ones if reverted)
        from dlnet_cli.adapt.run import adapt_before_run

        res = adapt_before_run(req.input, req.out, setup.pre, req.weights, setup.scale.track, req.adapt_minutes,
                               fps=req.fps, max_frames=req.max_frames, device=req.device)
        sys.stderr.write(f"dlnet: {res.line()}\n")
        if res.interrupted:
            raise KeyboardInterrupt
        if req.scale_window is None and req.no_refine_poses and res.proven_lengths:  # the network's steps
            kwargs["scale_window"] = PROVEN_SCALE_WINDOW
        setup = prepare(req.input, weights=res.weights, **kwargs)
        setup.meta["adapt"] = {"run": str(req.out / "adapt"), **res.summary["guard"]}
    setup.meta["request"] = record
    src = setup.source
    sys.stderr.write(f"dlnet: {src.describe()}; {_scale_note(req, setup.scale.mode)}\n")
    opts = ReconstructOptions(voxel=req.voxel, max_depth=req.max_depth, every=req.every, mesh=req.mesh)
    opts.save_frames, opts.rerun, opts.rerun_points = req.save_frames, req.rerun, req.rerun_points
    opts.refine_poses = not req.no_refine_poses
    opts.pose_stride = parse_pose_stride(req.pose_stride)
    opts.overlap = not req.no_overlap
    opts.sky_mask = not req.no_sky_mask
    opts.static_mask, opts.mask = not req.no_static_mask, req.mask
    with (progress(src.num_frames) if progress is not None else nullcontext()) as update:
        return run_reconstruct(src, setup.pre, setup.depth_provider, setup.pose_provider, req.out, setup.scale, opts,
                               gt_poses=gt[0], gt_timestamps=gt[1], meta=setup.meta, warnings=setup.warnings,
                               on_frame=update)


def _scale_note(req: ReconstructRequest, mode: str) -> str:
    """What sets the scale, for the status line."""
    if mode == "gps":
        check = f", road-plane check at {req.camera_height} m" if req.camera_height is not None else ""
        return f"metric scale from GPS ({req.gps}){check}"
    if mode == "road":
        return f"metric scale from a {req.camera_height} m camera height"
    return "no scale source: RELATIVE units (pass --gps or --camera-height for meters)"

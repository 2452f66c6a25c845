"""`dlnet reconstruct`: trajectory and fused colored point cloud of a drive."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from dlnet_cli.cli._common import BackendOption, PrecisionOption, ThreadsOption

HELP = "Camera trajectory and fused colored 3D point cloud (optional TSDF mesh) of a video or image folder."
SCALE_WINDOW = 9  # frames of the scale's running median: follows a per-frame scale (the depth's, refinement's)
PROVEN_SCALE_WINDOW = 101  # after a refit to proven step lengths: about one scale for 10 s at 10 frames/s (the
# turn of kitti-odometry-turn, --no-refine-poses: Sim(3) ATE 0.575 m with 9, 0.437 with 101; training drives 30,
# 32, 33: 1.020 -> 0.711, 0.410 -> 0.0995, 0.768 -> 0.101; with refinement the steps follow the depth: 9 stays)


def command(
    input: Path = typer.Argument(..., help="Video file or image folder (at least 3 frames).", show_default=False),
    out: Path = typer.Option(Path("reconstruction"), "--out", "-o", help="Output folder (created if needed)."),
    intrinsics: Path | None = typer.Option(None, "--intrinsics", "-K",
                                           help="Intrinsics file (3x3 K, 'fx fy cx cy', optional 'dist' line, KITTI "
                                           "calib) for the input's native resolution. Required unless --fov."),
    fov: float | None = typer.Option(None, "--fov", help="Guess K from this horizontal field of view (degrees; "
                                     "metric results then depend on the guess)."),
    gps: Path | None = typer.Option(None, "--gps", help="GPS file (CSV time,speed or time,lat,lon; GPX; NMEA $GPRMC): "
                                    "metric scale from speed x dt per step."),
    camera_height: float | None = typer.Option(None, "--camera-height",
                                               help="Camera height above the road (m, e.g. 1.65): metric scale from "
                                               "the road plane (with --gps: a check beside the GPS scale)."),
    no_refine_poses: bool = typer.Option(False, "--no-refine-poses", help="Use the pose network's steps as they "
                                         "are (default: photometric refinement, essential-matrix fallback)."),
    voxel: float = typer.Option(0.1, "--voxel", help="Voxel size of the fused cloud (m)."),
    max_depth: float = typer.Option(40.0, "--max-depth", help="Ignore points farther than this (m)."),
    every: int = typer.Option(1, "--every", min=1, help="Fuse the points of every N-th frame (poses use all)."),
    mesh: bool = typer.Option(False, "--mesh", help="Also write mesh.ply (TSDF fusion)."),
    save_frames: bool = typer.Option(False, "--save-frames", help="Keep frames/ for `dlnet export`: the fused frames "
                                     "undistorted and cropped at native resolution, their K, their depth."),
    rerun: Path | None = typer.Option(None, "--rerun", help="Also write a Rerun recording (e.g. run.rrd): images, "
                                      "depth, cameras, fused cloud, path. Needs `pip install 'dlnet-cli[rerun]'`."),
    rerun_points: bool = typer.Option(False, "--rerun-points", help="With --rerun: each frame's points too."),
    gt_poses: Path | None = typer.Option(None, "--gt-poses", help="Ground-truth trajectory (TUM or KITTI) for the "
                                         "ATE in run.json."),
    weights: Path | None = typer.Option(None, "--weights", "-w",
                                        help="Weights file (.safetensors); default: the bundled LL 416x128 model."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="Stop after M frames."),
    crop: str | None = typer.Option(None, "--crop", help="Crop box x0,y0,w,h (input pixels)."),
    no_crop: bool = typer.Option(False, "--no-crop", help="Squash the whole frame to the model's size."),
    fps: float | None = typer.Option(None, "--fps", help="Frame rate of an image folder (default 10)."),
    scale_window: int | None = typer.Option(None, "--scale-window", min=1, show_default=False,
                                            help="Frames of the running median of the scale (default 9; 101 with "
                                            "--adapt --no-refine-poses when the refit proved the step lengths)."),
    device: str = typer.Option("cpu", "--device", help="Torch device (cpu, cuda)."),
    adapt: bool = typer.Option(False, "--adapt", help="First adapt the networks to INPUT (self-supervised, guarded: "
                               "see `dlnet adapt`) into OUT/adapt, then reconstruct with the adapted weights."),
    adapt_minutes: float = typer.Option(5.0, "--adapt-minutes", help="Wall-clock minutes of --adapt's optimisation."),
    backend: BackendOption = "torch",
    precision: PrecisionOption = "fp32",
    threads: ThreadsOption = None,
    no_overlap: bool = typer.Option(False, "--no-overlap", help="Run decoding, the networks and fusion / writing "
                                    "one after the other in one thread (default: decoding and fusion overlap the "
                                    "networks in helper threads; same outputs)."),
) -> None:
    """Depth and pose for every frame, the trajectory (TUM + KITTI), a fused colored cloud (cloud.ply), previews
    and run.json in OUT. Metric with --gps or --camera-height, else relative units.

    Example: [bold]dlnet reconstruct drive.mp4 -K K.txt --gps gps.csv --voxel 0.1 -o recon[/]
    """
    from dlnet_cli.cli._common import print_warnings, progress_bar
    from dlnet_cli.cli._setup import prepare
    from dlnet_cli.io.trajectories import load_gt_poses
    from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct

    _check_options(voxel, max_depth, rerun, rerun_points, adapt_minutes if adapt else None)
    gt = load_gt_poses(gt_poses) if gt_poses is not None else (None, None)
    kwargs = dict(intrinsics=intrinsics, fov=fov, gps=gps, camera_height=camera_height, crop=crop, no_crop=no_crop,
                  every=1, max_frames=max_frames, fps=fps, need_pose=True, need_intrinsics=True, min_frames=3,
                  device=device, scale_window=scale_window or SCALE_WINDOW, out=out, backend=backend,
                  precision=precision,
                  threads=threads, scale_check=True)
    setup = prepare(input, weights=weights, **kwargs)
    if adapt:  # adapt into OUT/adapt, then run with its weights (adapted, or the starting ones if the guard reverted)
        from dlnet_cli.adapt.run import adapt_before_run

        res = adapt_before_run(input, out, setup.pre, weights, setup.scale.track, adapt_minutes, fps=fps,
                               max_frames=max_frames, device=device)
        sys.stderr.write(f"dlnet: {res.line()}\n")
        if res.interrupted:
            raise KeyboardInterrupt
        if scale_window is None and no_refine_poses and res.proven_lengths:  # the network's steps: one scale
            kwargs["scale_window"] = PROVEN_SCALE_WINDOW
        setup = prepare(input, weights=res.weights, **kwargs)
        setup.meta["adapt"] = {"run": str(out / "adapt"), **res.summary["guard"]}
    src = setup.source
    mode = setup.scale.mode
    scale_note = {"gps": f"metric scale from GPS ({gps})" + (f", road-plane check at {camera_height} m" if
                         camera_height is not None else ""), "road": f"metric scale from a {camera_height} m camera "
                  "height", "none": "no scale source: RELATIVE units (pass --gps or --camera-height for meters)"}[mode]
    sys.stderr.write(f"dlnet: {src.describe()}; {scale_note}\n")
    opts = ReconstructOptions(voxel=voxel, max_depth=max_depth, every=every, mesh=mesh)
    opts.save_frames, opts.rerun, opts.rerun_points = save_frames, rerun, rerun_points
    opts.refine_poses = not no_refine_poses
    opts.overlap = not no_overlap
    with progress_bar(src.num_frames, "reconstruct") as update:
        summary = run_reconstruct(src, setup.pre, setup.depth_provider, setup.pose_provider, out, setup.scale, opts,
                                  gt_poses=gt[0], gt_timestamps=gt[1], meta=setup.meta, warnings=setup.warnings,
                                  on_frame=update)
    print_warnings(summary["warnings"])
    unit = "m" if summary["units"] == "meters" else "relative units"
    line = (f"reconstructed {summary['frames']} frames: path {summary['trajectory']['length']:.2f} {unit}, "
            f"{summary['cloud']['points']} points in {out}/cloud.ply; "
            f"{summary['timings']['frames_per_s'] or 0:.1f} frames/s")
    if summary.get("ate"):
        line += f"; ATE {summary['ate']['se3_rmse']:.3f} (SE3) / {summary['ate']['sim3_rmse']:.3f} (Sim3)"
    typer.echo(line)
    if summary.get("saved_frames"):
        sf = summary["saved_frames"]
        typer.echo(f"saved {sf['count']} frames ({sf['size'][0]}x{sf['size'][1]}) in {out}/frames: "
                   f"`dlnet export colmap|nerfstudio {out} OUT_DIR`")
    if summary.get("rerun"):
        typer.echo(f"Rerun recording {rerun}: open it with `rerun {rerun}`")


def _check_options(voxel: float, max_depth: float, rerun, rerun_points: bool, adapt_minutes: float | None) -> None:
    """One-line errors for bad option values before anything runs (``adapt_minutes`` None: no ``--adapt``)."""
    from dlnet_cli.errors import DlnetError

    if not (voxel > 0):
        raise DlnetError(f"--voxel must be positive, got {voxel}")
    if not (max_depth > 0):
        raise DlnetError(f"--max-depth must be positive, got {max_depth}")
    if rerun_points and rerun is None:
        raise DlnetError("--rerun-points needs --rerun FILE.rrd")
    if rerun is not None:
        from dlnet_cli.reconstruct.rerun_log import import_rerun

        import_rerun()  # a missing extra is an error before anything runs
    if adapt_minutes is not None:
        from dlnet_cli.adapt.options import check_minutes

        check_minutes(adapt_minutes)

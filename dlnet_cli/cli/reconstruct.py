"""`dlnet reconstruct`: trajectory and fused colored point cloud of a drive."""

from __future__ import annotations

from pathlib import Path

import typer

from dlnet_cli.cli._common import BackendOption, PrecisionOption, ThreadsOption

HELP = "Camera trajectory and fused colored 3D point cloud (optional TSDF mesh) of a video or image folder."


def command(
    input: Path = typer.Argument(..., help="Video file or image folder (at least 3 frames).", show_default=False),
    out: Path = typer.Option(Path("reconstruction"), "--out", "-o", help="Output folder (created if needed)."),
    intrinsics: Path | None = typer.Option(None, "--intrinsics", "-K",
                                           help="Intrinsics file (3x3 K, 'fx fy cx cy', optional 'dist' line, KITTI "
                                           "calib) for the input's native resolution. Required unless --fov."),
    fov: float | None = typer.Option(None, "--fov", help="Guess K from this horizontal field of view (degrees; "
                                     "metric results then depend on the guess)."),
    gps: Path | None = typer.Option(None, "--gps", help="GPS file (CSV time,speed or time,lat,lon[,alt][,speed]; GPX; "
                                    "NMEA RMC/GGA): metric scale from speed x dt per step; with positions, fused "
                                    "with the trajectory: trajectory.geojson, trajectory_enu.txt, cloud.laz "
                                    "(docs/gps.md)."),
    gps_offset: float = typer.Option(0.0, "--gps-offset", help="Seconds added to the GPS file's times (to align "
                                     "absolute GPX/NMEA times with the video)."),
    camera_height: float | None = typer.Option(None, "--camera-height",
                                               help="Camera height above the road (m, e.g. 1.65): metric scale from "
                                               "the road plane (with --gps: a check beside the GPS scale)."),
    pose_stride: str = typer.Option("auto", "--pose-stride", help="Chain the poses of every N-th frame (auto: "
                                    "max(1, round(fps / 10)), ~10 steps/s: 3 at 30 fps, 6 at 60; 1: every frame); "
                                    "the frames between get interpolated poses."),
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
    mask: Path | None = typer.Option(None, "--mask", help="Your own static mask: a PNG the size of the video, white = "
                                     "use, black = leave out (hood, dashboard, overlays); default: found from the "
                                     "video (static_mask.png)."),
    no_static_mask: bool = typer.Option(False, "--no-static-mask", help="Use every pixel (no static mask, no "
                                        "letterbox crop)."),
    no_sky_mask: bool = typer.Option(False, "--no-sky-mask", help="Keep out of the cloud only the sky the network "
                                     "puts far (default: also the smooth blue region above the horizon "
                                     "that touches the top border; with --save-frames in frames/sky/)."),
    no_overlap: bool = typer.Option(False, "--no-overlap", help="Run decoding, the networks and fusion / writing "
                                    "one after the other in one thread (default: decoding and fusion overlap the "
                                    "networks in helper threads; same outputs)."),
) -> None:
    """Depth and pose for every frame, the trajectory (TUM + KITTI), a fused colored cloud (cloud.ply), previews
    and run.json in OUT. Metric with --gps or --camera-height, else relative units.

    Example: [bold]dlnet reconstruct drive.mp4 -K K.txt --gps gps.csv --voxel 0.1 -o recon[/]
    """
    from dlnet_cli.cli._common import print_warnings, progress_bar
    from dlnet_cli.cli._reconstruct import reconstruct_video
    from dlnet_cli.reconstruct.request import ReconstructRequest

    req = ReconstructRequest(
        input=input, out=out, intrinsics=intrinsics, fov=fov, gps=gps, gps_offset=gps_offset,
        camera_height=camera_height, no_refine_poses=no_refine_poses, pose_stride=pose_stride, voxel=voxel,
        max_depth=max_depth, every=every,
        mesh=mesh, save_frames=save_frames, rerun=rerun, rerun_points=rerun_points, gt_poses=gt_poses,
        weights=weights, max_frames=max_frames, crop=crop, no_crop=no_crop, fps=fps, scale_window=scale_window,
        device=device, adapt=adapt, adapt_minutes=adapt_minutes, backend=backend, precision=precision,
        threads=threads, no_sky_mask=no_sky_mask, no_overlap=no_overlap, mask=mask, no_static_mask=no_static_mask)
    summary = reconstruct_video(req, progress=lambda total: progress_bar(total, "reconstruct"))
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


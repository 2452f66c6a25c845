"""`dlnet depth`: depth maps of every frame of a video or image folder."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from dlnet_cli.cli._common import BackendOption, PrecisionOption, ThreadsOption

HELP = "Depth maps (colored PNG, 16-bit PNG, NPY, MP4) of a video or image folder; metric with --gps/--camera-height."


def command(
    input: Path = typer.Argument(..., help="Video file (mp4, avi, ...), image folder, or a single image.",
                                 show_default=False),
    out: Path = typer.Option(Path("depth_out"), "--out", "-o", help="Output folder (created if needed)."),
    weights: Path | None = typer.Option(None, "--weights", "-w",
                                        help="Weights file (.safetensors); default: the bundled LL 416x128 model."),
    formats: str = typer.Option("png,npy", "--format", "-f",
                                help="Comma-separated outputs: [bold]png[/] (magma, near = bright), [bold]png16[/] "
                                "(depth x 256, KITTI convention), [bold]npy[/] (float32), [bold]mp4[/] "
                                "(image | depth)."),
    every: int = typer.Option(1, "--every", min=1, help="Process every N-th frame (names keep the input index)."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="Stop after M processed frames."),
    gps: Path | None = typer.Option(None, "--gps", help="GPS file (CSV time,speed or time,lat,lon; GPX; NMEA) for "
                                    "metric depth via the pose network's translation."),
    camera_height: float | None = typer.Option(None, "--camera-height",
                                               help="Camera height above the road in meters: metric depth from the "
                                               "fitted ground plane (needs --intrinsics or --fov)."),
    intrinsics: Path | None = typer.Option(None, "--intrinsics", "-K",
                                           help="Intrinsics file (3x3 K, 'fx fy cx cy', optional 'dist' line, KITTI "
                                           "calib) for the input's native resolution."),
    fov: float | None = typer.Option(None, "--fov", help="Guess K from this horizontal field of view (degrees)."),
    crop: str | None = typer.Option(None, "--crop", help="Crop box x0,y0,w,h (input pixels) instead of the default "
                                    "(model aspect, centred)."),
    no_crop: bool = typer.Option(False, "--no-crop", help="Squash the whole frame to the model's size (no crop)."),
    fps: float | None = typer.Option(None, "--fps", help="Frame rate of an image folder (default 10) or to override "
                                     "a video's."),
    device: str = typer.Option("cpu", "--device", help="Torch device (cpu, cuda)."),
    adapt: bool = typer.Option(False, "--adapt", help="First adapt the networks to INPUT (self-supervised, guarded: "
                               "see `dlnet adapt`; needs -K or --fov) into OUT/adapt, then use the adapted weights."),
    adapt_minutes: float = typer.Option(5.0, "--adapt-minutes", help="Wall-clock minutes of --adapt's optimisation."),
    backend: BackendOption = "torch",
    precision: PrecisionOption = "fp32",
    threads: ThreadsOption = None,
    no_overlap: bool = typer.Option(False, "--no-overlap", help="Decode, run the network and write one after the "
                                    "other in one thread (default: decoding and writing overlap the network in "
                                    "helper threads; same outputs)."),
) -> None:
    """Predict a depth map for every frame; files are named after the frame index (videos: 000042) or the input
    image's name, at the input's resolution (pixels outside the crop are 0).

    Depth is in relative units unless --gps or --camera-height gives the scale (run.json says which).

    A folder of photos of different sizes: each at its own size (not with -K, --fov, --gps, --camera-height).

    Example: [bold]dlnet depth drive.mp4 -o depth --format png,png16,mp4 --gps drive_gps.csv[/]
    """
    from dlnet_cli.cli._common import print_warnings, progress_bar
    from dlnet_cli.cli._setup import prepare
    from dlnet_cli.errors import DlnetError
    from dlnet_cli.reconstruct.depth_run import DEPTH_FORMATS, DepthRunOptions, run_depth

    fmts = tuple(f.strip().lower() for f in formats.split(",") if f.strip())
    bad = [f for f in fmts if f not in DEPTH_FORMATS]
    if bad or not fmts:
        raise DlnetError(f"--format {formats!r}: choose from {','.join(DEPTH_FORMATS)}")
    if adapt:
        from dlnet_cli.adapt.options import check_minutes

        check_minutes(adapt_minutes)
    kwargs = dict(intrinsics=intrinsics, fov=fov, gps=gps, camera_height=camera_height, crop=crop, no_crop=no_crop,
                  every=every, max_frames=max_frames, fps=fps, min_frames=1, allow_single_image=True, photos=True,
                  device=device, out=out, backend=backend, precision=precision, threads=threads)
    setup = prepare(input, weights=weights, **kwargs)
    if adapt:  # adapt into OUT/adapt, then run with its weights (adapted, or the starting ones if the guard reverted)
        from dlnet_cli.adapt.run import adapt_before_run

        res = adapt_before_run(input, out, setup.pre, weights, setup.scale.track, adapt_minutes, fps=fps,
                               max_frames=None if max_frames is None else max_frames * every, device=device)
        sys.stderr.write(f"dlnet: {res.line()}\n")
        if res.interrupted:
            raise KeyboardInterrupt
        setup = prepare(input, weights=res.weights, **kwargs)
        setup.meta["adapt"] = {"run": str(out / "adapt"), **res.summary["guard"]}
    src = setup.source
    sys.stderr.write(f"dlnet: {src.describe()}; model {setup.meta['model_config']['variant']} "
                     f"{setup.pre.out_size[0]}x{setup.pre.out_size[1]}, crop {setup.pre.box}\n")
    with progress_bar(src.num_frames, "depth") as update:
        summary = run_depth(src, setup.photos or setup.pre, setup.depth_provider, out, setup.scale, setup.pose_provider,
                            DepthRunOptions(formats=fmts, overlap=not no_overlap), meta=setup.meta,
                            warnings=setup.warnings, on_frame=update)
    print_warnings(summary["warnings"])
    units = summary["units"]
    note = "" if units == "meters" else " (relative units: pass --gps or --camera-height for meters)"
    fps_done = summary["timings"]["frames_per_s"] or 0.0
    typer.echo(f"wrote depth of {summary['frames']} frames to {out} in {units}{note}; {fps_done:.1f} frames/s")

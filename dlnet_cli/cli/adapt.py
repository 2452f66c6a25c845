"""`dlnet adapt`: fine-tune the depth and pose networks on one video (self-supervised, with replay and a guard)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from dlnet_cli.adapt.options import AdaptOptions

D = AdaptOptions()  # the defaults (one home: the options dataclass)
HELP = "Adapt the networks to your own video (self-supervised, replay, held-out guard): a weights file for it."


def command(
    input: Path = typer.Argument(..., help="Video file or image folder (at least 3 frames).", show_default=False),
    out: Path = typer.Option(
        Path("adapt_out"), "--out", "-o", help="Run folder: weights.safetensors, run.json, log.jsonl, loss.png."
    ),
    intrinsics: Path | None = typer.Option(
        None, "--intrinsics", "-K", help="Intrinsics file for the input's native resolution. Required unless --fov."
    ),
    fov: float | None = typer.Option(None, "--fov", help="Guess K from this horizontal field of view (degrees)."),
    gps: Path | None = typer.Option(
        None,
        "--gps",
        help="GPS file: skips snippets below 0.5 m/s and supervises the "
        "pose network's translation with speed x dt (metric for this camera).",
    ),
    weights: Path | None = typer.Option(None, "--weights", "-w", help="Starting weights (default: the bundled model)."),
    minutes: float = typer.Option(
        D.minutes,
        "--minutes",
        "--adapt-minutes",
        "-m",
        help="Wall-clock minutes of optimisation (the guard and the writing come on top).",
    ),
    lr: float = typer.Option(D.lr, "--lr", help="Adam learning rate."),
    video_batch: int = typer.Option(D.video_per_batch, "--video-batch", help="Video snippets per batch."),
    replay_batch: int = typer.Option(
        D.replay_per_batch, "--replay-batch", help="Synthetic replay snippets (GT depth) per batch; 0 = no replay."
    ),
    depth_supervision: float = typer.Option(
        D.depth_supervision, "--depth-supervision", help="Weight of the scale-invariant log loss on the replay samples."
    ),
    no_frozen_mask: bool = typer.Option(
        False,
        "--no-frozen-mask",
        help="Do not leave out the pixels the starting networks' auto-mask drops (cars driving with the camera).",
    ),
    outlier_mask: float = typer.Option(
        D.outlier_mask,
        "--outlier-mask",
        help="Ignore pixels whose reprojection error exceeds K x the image's median (moving objects); 0 = off.",
    ),
    sparse_depth: float = typer.Option(
        D.sparse_depth,
        "--sparse-depth",
        help="Weight of the scale-invariant loss against the sparse depth triangulated from the video's feature "
        "tracks (static parts only); 0 = off.",
    ),
    pose_lr: float = typer.Option(
        D.pose_lr, "--pose-lr", help="The pose network's learning rate as a multiple of --lr."
    ),
    no_pose_head: bool = typer.Option(
        False,
        "--no-pose-head",
        help="Do not fit the pose net's last layer to the two-view poses (and GPS steps) before the first step.",
    ),
    no_pose_refit: bool = typer.Option(
        False,
        "--no-pose-refit",
        help="Do not fit that layer again after the last step on every snippet the trajectory uses (kept only "
        "if their photometric error does not rise).",
    ),
    pose_geometry: float = typer.Option(
        D.pose_geometry,
        "--pose-geometry",
        help="Weight of the loss of the pose net's rotation and translation direction against the two-view "
        "geometry of the video's feature tracks (where the pose head was fitted to it); 0 = off, and no fit.",
    ),
    l2sp: float = typer.Option(D.l2sp, "--l2sp", help="Weight of the L2 pull towards the starting weights."),
    velocity: float = typer.Option(D.velocity, "--velocity", help="Weight of the GPS velocity loss (with --gps)."),
    min_motion: float = typer.Option(
        D.min_motion,
        "--min-motion",
        help="Photometric motion test: skip snippets whose "
        "neighbours move less than this (about pixels at half resolution).",
    ),
    forget_tolerance: float = typer.Option(
        D.forget_tolerance,
        "--forget-tolerance",
        help="Guard: revert when the AbsRel of a "
        "held-out synthetic drive rises by more than this fraction (inf = off).",
    ),
    keep_rejected: bool = typer.Option(
        False,
        "--keep-rejected",
        help="Also write networks the guard rejected to "
        "OUT/rejected.safetensors (for inspection; OUT/weights.safetensors stays the "
        "starting weights).",
    ),
    max_steps: int | None = typer.Option(None, "--max-steps", min=1, help="Stop after this many steps as well."),
    seed: int = typer.Option(D.seed, "--seed", help="Seed of data order and augmentation."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="Use the first M frames only."),
    crop: str | None = typer.Option(None, "--crop", help="Crop box x0,y0,w,h (input pixels), as for depth."),
    no_crop: bool = typer.Option(False, "--no-crop", help="Squash the whole frame to the model's size."),
    fps: float | None = typer.Option(None, "--fps", help="Frame rate of an image folder (default 10)."),
    device: str = typer.Option("cpu", "--device", help="Torch device (cpu, cuda)."),
    threads: int | None = typer.Option(
        None,
        "--threads",
        min=1,
        help="CPU threads (default: all cores; 1 is faster on a machine other jobs keep busy).",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Fine-tune the bundled (or --weights) depth and pose networks on INPUT itself for --minutes of wall clock,
    through the trainer's losses: snippets without ego-motion skipped, moving objects masked (auto-mask + residual
    outlier mask), synthetic replay with GT depth in every batch, sparse depth triangulated from the video's
    feature tracks, the pose net fitted to the tracks' two-view poses where it disagrees with them (before the
    first step, and again after the last on every snippet the trajectory uses), GPS velocity loss with --gps. A
    guard holds out a few snippets and keeps the adapted weights only if their photometric error fell and the
    AbsRel of a held-out synthetic drive rose by at most --forget-tolerance; otherwise OUT holds the starting
    weights, and run.json and stderr say so.

    Example: [bold]dlnet adapt drive.mp4 -K K.txt -o adapted && dlnet depth drive.mp4 -w adapted/weights.safetensors[/]
    """
    from dlnet_cli.adapt.options import check_minutes
    from dlnet_cli.adapt.run import AdaptRequest, run_adaptation
    from dlnet_cli.errors import DlnetError
    from dlnet_cli.inference.preprocess import parse_crop

    check_minutes(minutes)
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    opts = AdaptOptions(
        minutes=minutes,
        max_steps=max_steps,
        video_per_batch=video_batch,
        replay_per_batch=replay_batch,
        lr=lr,
        depth_supervision=depth_supervision,
        outlier_mask=outlier_mask,
        frozen_mask=not no_frozen_mask,
        sparse_depth=sparse_depth,
        pose_geometry=pose_geometry,
        pose_lr=pose_lr,
        pose_head=not no_pose_head,
        pose_refit=not no_pose_refit,
        l2sp=l2sp,
        velocity=velocity,
        min_motion=min_motion,
        forget_tolerance=forget_tolerance,
        seed=seed,
    ).check()
    if crop is not None and no_crop:
        raise DlnetError("--crop and --no-crop exclude each other")
    intr = _intrinsics(input, intrinsics, fov, fps)
    track = _gps(gps, input, fps, max_frames)
    req = AdaptRequest(
        input=input,
        out=out,
        intrinsics=intr,
        crop=parse_crop(crop) if crop else None,
        no_crop=no_crop,
        fps=fps,
        max_frames=max_frames,
        gps=track,
        weights=weights,
        device=device,
        options=opts,
        progress=not quiet,
        keep_rejected=keep_rejected,
    )
    result = run_adaptation(req)
    sys.stderr.write(f"dlnet: {result.line()}\n")
    if result.interrupted:
        raise typer.Exit(130)


def _intrinsics(input: Path, path: Path | None, fov: float | None, fps: float | None):
    """The intrinsics file, else the ``--fov`` guess (its warning on stderr); one of them is required."""
    import warnings

    from dlnet_cli.errors import DlnetError
    from dlnet_cli.geometry.camera import intrinsics_from_fov
    from dlnet_cli.io.intrinsics import load_intrinsics

    if path is not None:
        return load_intrinsics(path)
    if fov is None:
        raise DlnetError("dlnet adapt needs the camera intrinsics: pass --intrinsics K.txt (or --fov DEG to guess)")
    from dlnet_cli.adapt.video import open_video

    src = open_video(input, fps)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        intr = intrinsics_from_fov(src.width, src.height, fov)
    for w in caught:
        sys.stderr.write(f"dlnet: warning: {w.message}\n")
    return intr


def _gps(path: Path | None, input: Path, fps: float | None, max_frames: int | None):
    """The GPS track, checked against the input's time span (a partial cover is a warning)."""
    if path is None:
        return None
    from dlnet_cli.adapt.video import open_video
    from dlnet_cli.io.gps import check_coverage, load_gps

    track = load_gps(path)
    src = open_video(input, fps, max_frames)
    w = check_coverage(track, 0.0, max(0, src.num_frames - 1) / src.fps)
    if w:
        sys.stderr.write(f"dlnet: warning: {w}\n")
    return track

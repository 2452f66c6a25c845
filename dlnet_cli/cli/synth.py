"""`dlnet synth`: render a procedural drive with exact ground truth."""

from __future__ import annotations

from pathlib import Path

import typer

HELP = "Render a synthetic drive (video, frames, K, GPS) with exact ground-truth depth and poses."


def command(
    out: Path = typer.Argument(..., help="Output folder (created; existing files in it are replaced)."),
    frames: int = typer.Option(60, "--frames", help="Number of frames (>= 1)."),
    seed: int = typer.Option(0, "--seed", help="Scene seed. Seeds >= 1000 are reserved for evaluation."),
    fps: float = typer.Option(10.0, "--fps", help="Frame rate (Hz)."),
    speed: float = typer.Option(10.0, "--speed", help="Camera speed (m/s), constant."),
    height: float = typer.Option(1.65, "--height", help="Camera height above the road (m)."),
    size: str = typer.Option("832x256", "--size", help="Image size WIDTHxHEIGHT (pixels)."),
) -> None:
    """Render a procedural road scene seen by a forward-moving camera, with exact per-pixel depth.

    Writes into OUT: [bold]video.mp4[/bold], [bold]frames/NNNNNN.png[/bold] (lossless), [bold]K.txt[/bold],
    [bold]gps.csv[/bold] (time,speed), [bold]gt/depth/NNNNNN.npy[/bold] (float32 m, 0 = sky),
    [bold]gt/poses_kitti.txt[/bold], [bold]gt/poses_tum.txt[/bold] (camera-to-world, world = first camera) and
    [bold]meta.json[/bold]. Same seed, same drive.
    """
    from rich.console import Console

    from dlnet_cli.cli._common import parse_size
    from dlnet_cli.synth import EVAL_SEED_MIN, render_drive

    wh = parse_size(size)
    path = render_drive(out, frames=frames, seed=seed, fps=fps, speed=speed, height=height, size=wh)
    note = " (evaluation seed: do not train on it)" if seed >= EVAL_SEED_MIN else ""
    Console(stderr=True).print(f"synth: wrote {frames} frames {wh[0]}x{wh[1]} seed {seed}{note} to {path}")

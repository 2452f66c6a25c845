"""Benchmark `dlnet_cli.synth`: frames per second of ``SynthDrive.render_frame`` (the clean render, the ground truth
and the recorded image) for the v1 street and every v2 scene type (everything on), and of the full writer.

Usage: ``python benchmarks/bench_synth.py [--frames 30] [--seeds 3] [--size 416x128] [--scenes street,city,...]
[--ablations] [--write]``

Prints a table with the CPU model, wall-clock and CPU (process) time per frame; on a shared machine the CPU column
is the one that measures the renderer (wall time includes waiting for other processes). ``--ablations`` adds the
``mixed`` world with one feature off at a time (its cost), ``--write`` times ``render_drive`` (PNG, NPY, MP4).
The drive's construction (scene, shadow map, lens maps) is not timed: it is paid once per drive.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import tempfile
import time

from rich.console import Console
from rich.table import Table

from dlnet_cli.cli._common import parse_size
from dlnet_cli.synth import SynthDrive, render_drive
from dlnet_cli.synth.spec import SCENE_TYPES, WorldSpec

FEATURES = ("traffic", "camera", "distortion", "sensor", "light")


def cpu_model() -> str:
    """The CPU's model name (``lscpu``), or ``unknown``."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    names = [line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")]
    return names[0] if names else "unknown"


def time_render(spec: WorldSpec, seeds: list[int], frames: int, size: tuple[int, int]) -> tuple[float, float]:
    """Mean wall and CPU seconds per ``render_frame`` over ``frames`` frames of each seed (after one warm-up)."""
    wall = cpu = 0.0
    for seed in seeds:
        drive = SynthDrive(seed=seed, frames=frames, size=size, spec=spec)
        drive.render_frame(0)  # warm-up (lazy traffic, caches)
        w0, c0 = time.perf_counter(), time.process_time()
        for i in range(frames):
            drive.render_frame(i)
        wall, cpu = wall + time.perf_counter() - w0, cpu + time.process_time() - c0
    n = frames * len(seeds)
    return wall / n, cpu / n


def _row(table: Table, size: str, what: str, wall: float, cpu: float) -> None:
    table.add_row(size, what, f"{wall * 1e3:.1f}", f"{1 / wall:.1f}", f"{cpu * 1e3:.1f}", f"{1 / cpu:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seeds", default="3", help="comma-separated seeds (the mean over them)")
    ap.add_argument("--size", default="416x128")
    ap.add_argument("--scenes", default=",".join(SCENE_TYPES))
    ap.add_argument("--ablations", action="store_true", help="also mixed with each feature off")
    ap.add_argument("--write", action="store_true", help="also time render_drive (PNG, NPY, MP4 writing)")
    args = ap.parse_args()
    size = parse_size(args.size)
    seeds = [int(s) for s in args.seeds.split(",")]
    title = f"dlnet synth {args.size}, seeds {args.seeds}, {args.frames} frames, CPU: {cpu_model()}"
    table = Table(title=title)
    for col in ("size", "world", "wall ms/frame", "wall fps", "cpu ms/frame", "cpu fps"):
        table.add_column(col, justify="right")
    runs = [(scene, WorldSpec.v2(scene)) for scene in args.scenes.split(",")]  # type: ignore[arg-type]
    if args.ablations:
        runs += [(f"mixed, no {f}", dataclasses.replace(WorldSpec.v2("mixed"), **{f: False})) for f in FEATURES]
    for name, spec in runs:
        _row(table, args.size, name, *time_render(spec, seeds, args.frames, size))
        if args.write:
            with tempfile.TemporaryDirectory() as tmp:
                w0, c0 = time.perf_counter(), time.process_time()
                for seed in seeds:
                    render_drive(tmp, frames=args.frames, seed=seed, size=size, progress=False, spec=spec)
                n = args.frames * len(seeds)
                _row(
                    table,
                    args.size,
                    f"{name} render_drive",
                    (time.perf_counter() - w0) / n,
                    (time.process_time() - c0) / n,
                )
    Console().print(table)


if __name__ == "__main__":
    main()

"""Benchmark `dlnet_cli.synth`: frames per second of SynthDrive.render (and of the full writer) per image size.

Usage: ``python benchmarks/bench_synth.py [--frames 30] [--seed 3] [--sizes 416x128,832x256] [--write]``

Prints a table with wall-clock and CPU (process) time per frame; on a shared machine the CPU column is the one that
measures the renderer (wall time includes waiting for other processes).
"""

from __future__ import annotations

import argparse
import tempfile
import time

from rich.console import Console
from rich.table import Table

from dlnet_cli.cli._common import parse_size
from dlnet_cli.synth import SynthDrive, render_drive


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--sizes", default="416x128,832x256")
    ap.add_argument("--write", action="store_true", help="also time render_drive (PNG, NPY, MP4 writing)")
    args = ap.parse_args()
    table = Table(title=f"dlnet synth, seed {args.seed}, {args.frames} frames")
    for col in ("size", "what", "wall ms/frame", "wall fps", "cpu ms/frame", "cpu fps"):
        table.add_column(col, justify="right")
    for text in args.sizes.split(","):
        size = parse_size(text)
        drive = SynthDrive(seed=args.seed, frames=args.frames, size=size)
        drive.render(0)  # warm-up
        w0, c0 = time.perf_counter(), time.process_time()
        for i in range(args.frames):
            drive.render(i)
        wall, cpu = (time.perf_counter() - w0) / args.frames, (time.process_time() - c0) / args.frames
        table.add_row(text, "render", f"{wall * 1e3:.1f}", f"{1 / wall:.1f}", f"{cpu * 1e3:.1f}", f"{1 / cpu:.1f}")
        if args.write:
            with tempfile.TemporaryDirectory() as tmp:
                w0, c0 = time.perf_counter(), time.process_time()
                render_drive(tmp, frames=args.frames, seed=args.seed, size=size, progress=False)
                wall, cpu = (time.perf_counter() - w0) / args.frames, (time.process_time() - c0) / args.frames
            table.add_row(
                text, "render_drive", f"{wall * 1e3:.1f}", f"{1 / wall:.1f}", f"{cpu * 1e3:.1f}", f"{1 / cpu:.1f}"
            )
    Console().print(table)


if __name__ == "__main__":
    main()

"""Benchmark of `dlnet fleet` (not a test): videos per minute on one machine against a shell loop of
`dlnet reconstruct`, and what a cluster would do, on paper, from the measured per-video cost.

Usage::

    python benchmarks/bench_fleet.py                         # 8 drives x 30 frames (the issue's configuration)
    python benchmarks/bench_fleet.py --drives 3 --frames 8   # a reduced run (a loaded machine)

Renders ``--drives`` synthetic drives (``dlnet synth``, 416x128, seeds 2000.., cached in ``--work``), then runs, each
as a fresh process so that start-up is counted (Python, torch, and for the fleet ``ray.init`` and the cluster's
start):

* ``loop``: ``for d in drives: dlnet reconstruct d/video.mp4 -K d/K.txt --gps d/gps.csv --threads 2 -o ...``;
* ``fleet 1 x 2``: ``dlnet fleet DRIVES -o ... --threads-per-video 2 --num-cpus 2 --force`` (one video at a time);
* ``fleet 2 x 1``: the same with ``--threads-per-video 1`` (two at a time).

Prints a table (wall s, videos/min, ratio to the loop) naming the CPU (``lscpu``), and the extrapolation to
``--nodes`` machines of ``--cores`` cores for ``--videos`` drives of ``--minutes`` minutes at 10 frames/s from the
measured per-frame cost at 2 threads and the per-video start-up cost (an estimate: it assumes the per-core speed of
this machine and perfect packing, and ignores the shared file system).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

DLNET = [sys.executable, "-m", "dlnet_cli"]


def cpu_name() -> str:
    """``lscpu``'s model name and CPU count."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown CPU"
    fields = dict(line.split(":", 1) for line in out.splitlines() if ":" in line)
    return f"{fields.get('Model name', '?').strip()}, {fields.get('CPU(s)', '?').strip()} CPUs"


def render(work: Path, n: int, frames: int) -> Path:
    """``n`` drives in ``work/drives_F/dI`` (cached)."""
    root = work / f"drives_{frames}"
    for i in range(n):
        d = root / f"d{i}"
        if not (d / "video.mp4").is_file():
            subprocess.run([*DLNET, "synth", str(d), "--frames", str(frames), "--size", "416x128", "--seed",
                            str(2000 + i)], check=True, capture_output=True)
            shutil.rmtree(d / "gt", ignore_errors=True)
    for extra in sorted(root.glob("d*")):  # a cached folder may hold more drives than asked for
        if int(extra.name[1:]) >= n:
            shutil.rmtree(extra)
    return root


def timed(cmd: list[str]) -> float:
    """Wall seconds of ``cmd`` (its output discarded; a failure stops the benchmark)."""
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def run_loop(drives: list[Path], out: Path, weights: list[str]) -> tuple[float, list[dict]]:
    """The shell loop: one ``dlnet reconstruct --threads 2`` process per drive; wall s and the run.json files."""
    t0 = time.perf_counter()
    runs = []
    for d in drives:
        o = out / d.name
        subprocess.run([*DLNET, "reconstruct", str(d / "video.mp4"), "-K", str(d / "K.txt"), "--gps",
                        str(d / "gps.csv"), "--threads", "2", "-o", str(o), *weights], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        runs.append(json.loads((o / "run.json").read_text()))
    return time.perf_counter() - t0, runs


def extrapolate(runs: list[dict], loop_s: float, args) -> str:
    """The cluster estimate from the loop's per-frame cost (2 threads) and per-video start-up."""
    frames = sum(r["frames"] for r in runs)
    net_s = sum(r["timings"]["total_s"] for r in runs)
    per_frame = net_s / frames
    startup = max(0.0, (loop_s - net_s) / len(runs))
    video_frames = args.minutes * 60 * 10
    per_video = video_frames * per_frame + startup
    slots = args.nodes * (args.cores // 2)
    waves = math.ceil(args.videos / slots)
    total = waves * per_video
    return (f"on paper: {args.nodes} nodes x {args.cores} cores = {slots} videos at a time (2 threads each); "
            f"a {args.minutes:g}-minute drive at 10 frames/s = {video_frames:.0f} frames x {per_frame * 1000:.0f} "
            f"ms + {startup:.1f} s start-up = {per_video / 60:.1f} min; {args.videos} drives in {waves} waves = "
            f"{total / 3600:.2f} h ({args.videos / (total / 60):.1f} videos/min)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=8)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--weights", default=None, help="weights file (default: the bundled model)")
    ap.add_argument("--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "dlnet_bench_fleet")
    ap.add_argument("--nodes", type=int, default=10)
    ap.add_argument("--cores", type=int, default=16)
    ap.add_argument("--videos", type=int, default=1000)
    ap.add_argument("--minutes", type=float, default=1.0)
    args = ap.parse_args()
    weights = ["-w", args.weights] if args.weights else []
    root = render(args.work, args.drives, args.frames)
    drives = sorted(root.glob("d*"))
    out = args.work / "out"
    shutil.rmtree(out, ignore_errors=True)
    loop_s, runs = run_loop(drives, out / "loop", weights)
    rows = [("loop: dlnet reconstruct --threads 2", loop_s)]
    for threads in (2, 1):
        cmd = [*DLNET, "fleet", str(root), "-o", str(out / f"fleet_{threads}"), "--threads-per-video", str(threads),
               "--num-cpus", "2", "--force", *weights]
        wall = timed(cmd)
        report = json.loads((out / f"fleet_{threads}" / "fleet.json").read_text())
        assert report["counts"]["done"] == len(drives), report["counts"]
        rows.append((f"fleet {2 // threads} x {threads} (--threads-per-video {threads})", wall))
    print(f"dlnet fleet benchmark: {len(drives)} drives x {args.frames} frames (416x128), {cpu_name()}")
    print(f"{'configuration':<45} {'wall s':>8} {'videos/min':>11} {'vs loop':>8}")
    for name, wall in rows:
        print(f"{name:<45} {wall:8.1f} {len(drives) / wall * 60:11.2f} {loop_s / wall:8.2f}")
    print(extrapolate(runs, loop_s, args))


if __name__ == "__main__":
    main()

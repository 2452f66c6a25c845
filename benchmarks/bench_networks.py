"""The README's network table: LL vs CC (Monodepth2) depth and pose nets on this CPU, same-run interleaved timings.

    python benchmarks/bench_networks.py [--threads 2] [--runs 20] [--batch-runs 5] [--bf16-runs 3] [--variant LL]

Prints a Markdown table: fp32 batch 1, fp32 batch 12 and bf16 batch 1 (CPU autocast) rows for the depth and pose
networks, with the median latency of the variant, of the CC baseline and their ratio.
"""

from __future__ import annotations

import argparse
import platform

import torch

from dlnet_cli.models.benchmark import bench_networks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="LL")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--batch-runs", type=int, default=5, help="timed runs for batch 12")
    ap.add_argument("--bf16-runs", type=int, default=3, help="timed runs for bf16 (slow without hardware bf16)")
    args = ap.parse_args()
    settings = [("fp32", 1, args.runs), ("fp32", 12, args.batch_runs), ("bf16", 1, args.bf16_runs)]
    rows = []
    first = None
    for dtype, batch, runs in settings:
        r = bench_networks(args.variant, args.threads, batch, dtype, runs)
        first = first or r
        for net in ("depth", "pose"):
            err = r.get(f"{net}.bf16_max_abs_err")
            rows.append(
                f"| {net} | {dtype} | {batch} | {r[f'{net}.ms']:.1f} | {r[f'{net}.baseline_ms']:.1f} | "
                f"**{r[f'{net}.ratio']:.2f}** | {r[f'{net}.fps']:.1f} | {r[f'{net}.baseline_fps']:.1f} | "
                f"{'' if err is None else f'{err:.1e}'} |"
            )
    assert first is not None
    v = args.variant
    print(f"CPU: {platform.processor() or platform.machine()}, {args.threads} threads, torch {torch.__version__}, "
          f"{first['resolution']}; median of {args.runs} interleaved runs ({args.batch_runs} at batch 12, "
          f"{args.bf16_runs} in bf16)\n")
    print(f"| network | params {v} / CC | fp32 MB {v} / CC | GMACs {v} / CC |")
    print("|---|---|---|---|")
    for net in ("depth", "pose"):
        print(f"| {net} | {first[f'{net}.params']:,} / {first[f'{net}.baseline_params']:,} | "
              f"{first[f'{net}.mb']:.2f} / {first[f'{net}.baseline_mb']:.2f} | "
              f"{first[f'{net}.macs'] / 1e9:.3f} / {first[f'{net}.baseline_macs'] / 1e9:.3f} |")
    print(f"\nMACs: {first['mac_counter']}.\n")
    print(f"| network | dtype | batch | {v} ms | CC ms | {v}/CC | {v} frames/s | CC frames/s | bf16 max abs err |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()

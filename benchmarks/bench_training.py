"""Training throughput (samples/s) of LL vs CC, measured in the same run and interleaved.

One "sample" is a 3-frame snippet: depth net on the target frame, pose net on the snippet, the full paper loss at
scales {0, 3}, backward and an Adam step (``Trainer.train_step``; data loading is excluded: batches are pre-made
random snippets with a realistic K). Configurations are interleaved round-robin (``--rounds``) so that load changes
on a shared machine hit all of them alike; the median time per step is reported.

    .venv/bin/python benchmarks/bench_training.py --size 416x128 --batch 6 --rounds 3 --steps 3
    .venv/bin/python benchmarks/bench_training.py --variants LL --fused both --amp both

Options: ``--fused on|off|both`` (the exact fused soft split, ``ModelConfig.fused_soft_split``),
``--amp none|bf16|both`` (autocast of the network forward passes), ``--threads N`` (torch threads),
``--json PATH`` (write the results).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch


class _RandomSnippets(torch.utils.data.Dataset):
    """Stand-in dataset: only its length matters to the Trainer (batches are fed directly)."""

    def __init__(self, n: int):
        self.n = n
        self.snippets = list(range(n))
        self.sequences: list = []

    def __len__(self) -> int:
        return self.n

    @property
    def has_depth(self) -> bool:
        return False


def make_batch(B: int, W: int, H: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(B, 3, H, W + 8, generator=g)
    frames = torch.stack([base[..., i * 4 : i * 4 + W] for i in range(3)], 1)  # a horizontal pan
    K = torch.tensor([[0.58 * W, 0, W / 2], [0, 0.58 * W, H / 2], [0, 0, 1.0]]).expand(B, 3, 3).contiguous()
    return {"frames": frames, "inputs": frames, "K": K, "depth": torch.zeros(B, 1, H, W),
            "has_depth": torch.zeros(B, dtype=torch.bool)}


def main() -> None:
    from dlnet_cli.config import ModelConfig, TrainConfig
    from dlnet_cli.train.trainer import Trainer

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="416x128")
    ap.add_argument("--batch", type=int, default=6)
    ap.add_argument("--variants", default="LL,CC")
    ap.add_argument("--fused", choices=["on", "off", "both"], default="on")
    ap.add_argument("--amp", choices=["none", "bf16", "both"], default="none")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per configuration per round")
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    W, H = (int(v) for v in args.size.lower().split("x"))
    fused = {"on": [True], "off": [False], "both": [True, False]}[args.fused]
    amps = {"none": ["none"], "bf16": ["bf16"], "both": ["none", "bf16"]}[args.amp]
    configs = []
    for v in args.variants.split(","):
        for f in fused if v.strip().upper() != "CC" else [True]:  # CC has no soft split
            for a in amps:
                configs.append((v.strip().upper(), f, a))
    batch = make_batch(args.batch, W, H)
    tmp = Path(tempfile.mkdtemp(prefix="dlnet-bench-"))
    trainers = {}
    for v, f, a in configs:
        mcfg = ModelConfig(variant=v, width=W, height=H, fused_soft_split=f)
        tcfg = TrainConfig(batch=args.batch, amp=a)
        tr = Trainer(mcfg, tcfg, _RandomSnippets(args.batch), tmp / f"{v}{f}{a}", device=args.device)
        for _ in range(args.warmup):
            tr.train_step(batch)
        trainers[(v, f, a)] = tr
    times: dict[tuple, list[float]] = {c: [] for c in configs}
    for _ in range(args.rounds):
        for c in configs:
            tr = trainers[c]
            for _ in range(args.steps):
                if args.device.startswith("cuda"):
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
                tr.train_step(batch)
                if args.device.startswith("cuda"):
                    torch.cuda.synchronize()
                times[c].append(time.perf_counter() - t0)
    rows = []
    for c in configs:
        med = statistics.median(times[c])
        rows.append({"variant": c[0], "fused_soft_split": c[1], "amp": c[2], "batch": args.batch, "size": f"{W}x{H}",
                     "median_step_s": round(med, 4), "samples_per_s": round(args.batch / med, 3),
                     "steps_timed": len(times[c])})
    print(f"training throughput, {W}x{H}, batch {args.batch}, torch threads {torch.get_num_threads()}, "
          f"{args.rounds} interleaved rounds x {args.steps} steps")
    for r in rows:
        print(f"  {r['variant']}  fused={str(r['fused_soft_split']):5}  amp={r['amp']:4}  "
              f"{r['median_step_s']:.3f} s/step  {r['samples_per_s']:.2f} samples/s")
    by = {(r["variant"], r["fused_soft_split"], r["amp"]): r["samples_per_s"] for r in rows}
    if ("LL", True, "none") in by and ("CC", True, "none") in by:
        print(f"  LL / CC = {by[('LL', True, 'none')] / by[('CC', True, 'none')]:.2f}x")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()

"""Where the depth nets' CPU time goes, and the lowest LL/CC latency ratio this machine allows.

    python benchmarks/bench_depth_floor.py [--threads 2] [--runs 20] [--variant LL] [--compile]

For the variant's and the CC (Monodepth2) depth nets at 416x128, batch 1, fp32, it prints:

* the machine's measured fp32 multiply-accumulate rate (a 2048^3 sgemm through MKL and the same product as a 1x1
  oneDNN convolution: the two libraries behind every conv / Linear of both nets), and each net's thop MACs divided
  by it (the time the MACs take at that rate);
* the median wall latency (interleaved runs) and a profiler split of each net's time: conv + matmul kernels
  (``mkldnn_convolution``, ``addmm``, ``mm``, ``bmm``), the fused attention kernel
  (``scaled_dot_product_flash_attention``), everything else (element-wise ops, norms, pooling, copies, dispatch);
* the ratio the variant would reach if everything but its conv/matmul and attention kernels were free, against the
  CC net's measured latency (a floor for any exact fp32 speed-up that keeps these kernels);
* with ``--compile``: both nets through ``torch.compile`` (inductor, freezing: weight prepacking, fused element-wise
  loops), compile seconds and latency (minutes of compiling on 2 cores).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections import defaultdict

import torch
import torch.nn.functional as F
from torch.profiler import ProfilerActivity, profile

from dlnet_cli.config import ModelConfig
from dlnet_cli.models.benchmark import interleaved_ms, median_ms, timed_runner
from dlnet_cli.models.build import build_depth_net
from dlnet_cli.models.complexity import count_macs

GEMM_OPS = {"aten::mkldnn_convolution", "aten::addmm", "aten::mm", "aten::bmm", "aten::baddbmm"}
ATTENTION_OPS = {"aten::_scaled_dot_product_flash_attention_for_cpu"}


@torch.inference_mode()
def peak_gmacs(runs: int = 10) -> dict[str, float]:
    """Measured fp32 GMAC/s of a 2048^3 product through MKL (sgemm) and oneDNN (1x1 convolution)."""
    n = 2048
    a = torch.randn(n, n)
    x = torch.randn(1, n, 1, n).contiguous(memory_format=torch.channels_last)
    w = torch.randn(n, n, 1, 1)
    macs = n**3
    return {
        "sgemm (MKL)": macs / median_ms(lambda: a @ a, runs) / 1e6,
        "1x1 conv (oneDNN)": macs / median_ms(lambda: F.conv2d(x, w), runs) / 1e6,
    }


def median_pair_ms(a, b, x: torch.Tensor, runs: int) -> tuple[float, float]:
    """Median latency (ms) of ``a(x)`` and ``b(x)`` over ``runs`` interleaved runs."""
    ta, tb = interleaved_ms(timed_runner(a, x), timed_runner(b, x), runs)
    return statistics.median(ta), statistics.median(tb)


@torch.inference_mode()
def split_ms(net, x: torch.Tensor, runs: int = 10) -> dict[str, float]:
    """Profiler self CPU time per forward (ms): conv + matmul kernels, attention kernel, the rest."""
    for _ in range(3):
        net(x)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(runs):
            net(x)
    out: dict[str, float] = defaultdict(float)
    for ev in prof.key_averages():
        cls = "conv+matmul" if ev.key in GEMM_OPS else "attention" if ev.key in ATTENTION_OPS else "rest"
        out[cls] += ev.self_cpu_time_total / 1e3 / runs
    return dict(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="LL", choices=["LL", "CL"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--compile", action="store_true", help="also time both nets through torch.compile (slow)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    v = args.variant
    nets = {v: build_depth_net(ModelConfig(variant=v)).eval(), "CC": build_depth_net(ModelConfig(variant="CC")).eval()}
    x = torch.rand(1, 3, 128, 416)

    peaks = peak_gmacs()
    peak = max(peaks.values())
    macs = {k: count_macs(n, x) for k, n in nets.items()}
    ms_v, ms_cc = median_pair_ms(nets[v], nets["CC"], x, args.runs)
    wall = {v: ms_v, "CC": ms_cc}
    split = {k: split_ms(n, x) for k, n in nets.items()}

    print(f"CPU: {platform.processor() or platform.machine()}, {args.threads} threads, torch {torch.__version__}, "
          f"416x128, batch 1, fp32\n")
    print("| product | GMAC/s |\n|---|---|")
    for name, g in peaks.items():
        print(f"| 2048^3 {name} | {g:.1f} |")
    print(f"\n| net | GMACs (thop) | MACs at {peak:.1f} GMAC/s, ms | median ms | profiler: conv+matmul ms | "
          "attention ms | rest ms |")
    print("|---|---|---|---|---|---|---|")
    for k in nets:
        s = split[k]
        print(f"| {k} | {macs[k] / 1e9:.3f} | {macs[k] / peak / 1e6:.1f} | {wall[k]:.1f} | "
              f"{s.get('conv+matmul', 0):.1f} | {s.get('attention', 0):.1f} | {s.get('rest', 0):.1f} |")
    kernels = split[v].get("conv+matmul", 0) + split[v].get("attention", 0)
    print(f"\n{v}/CC measured: {wall[v] / wall['CC']:.2f}. {v} with everything but its conv/matmul and attention "
          f"kernels free: {kernels:.1f} ms, {kernels / wall['CC']:.2f} of CC. MAC ratio: {macs[v] / macs['CC']:.2f}.")

    if args.compile:
        import torch._inductor.config as inductor_config

        inductor_config.freezing = True
        compiled = {}
        print("\n| net | torch.compile s | eager median ms | compiled median ms |\n|---|---|---|---|")
        with torch.no_grad():
            for k, n in nets.items():
                t0 = time.perf_counter()
                c = torch.compile(n, dynamic=False)
                c(x)
                secs = time.perf_counter() - t0
                compiled[k] = c
                eager_ms = median_ms(lambda n=n: n(x), args.runs)
                print(f"| {k} | {secs:.0f} | {eager_ms:.1f} | {median_ms(lambda c=c: c(x), args.runs):.1f} |")
            cv, cc = median_pair_ms(compiled[v], compiled["CC"], x, args.runs)
        print(f"\ncompiled {v}/CC (interleaved): {cv:.1f} / {cc:.1f} ms = {cv / cc:.2f}")


if __name__ == "__main__":
    main()

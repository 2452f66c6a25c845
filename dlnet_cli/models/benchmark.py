"""Network benchmark behind ``dlnet bench``: size, MACs and CPU latency against the CC (Monodepth2) baseline.

The variant and the baseline are timed in the same process with interleaved runs (A B B A ...), so that machine
noise hits both alike; the ratio of the medians is the number to quote.
"""

from __future__ import annotations

import contextlib
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn

from dlnet_cli.config import ModelConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.models.build import build_depth_net, build_pose_net
from dlnet_cli.models.complexity import MAC_COUNTER, count_macs, count_params, fp32_mb


def _autocast(dtype: str):
    if dtype == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def timed_runner(net: nn.Module, x: torch.Tensor, dtype: str = "fp32") -> Callable[[], float]:
    """A callable that runs ``net(x)`` once (inference mode, bf16 autocast for ``dtype="bf16"``) and returns ms."""

    def run() -> float:
        with torch.inference_mode(), _autocast(dtype):
            t0 = time.perf_counter()
            net(x)
            return (time.perf_counter() - t0) * 1e3

    return run


def median_ms(fn: Callable[[], object], runs: int, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``runs`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)


def interleaved_ms(run_a: Callable[[], float], run_b: Callable[[], float], runs: int, warmup: int = 3
                   ) -> tuple[list[float], list[float]]:
    """Latencies (ms, as the runners return them) of ``runs`` interleaved calls A B B A A B ..., after warm-up."""
    for _ in range(warmup):
        run_a(), run_b()
    ta: list[float] = []
    tb: list[float] = []
    for i in range(runs):
        if i % 2 == 0:
            ta.append(run_a())
            tb.append(run_b())
        else:
            tb.append(run_b())
            ta.append(run_a())
    return ta, tb


def _max_err(a, b) -> float:
    if isinstance(a, dict):
        return max(float((a[k].float() - b[k].float()).abs().max()) for k in a)
    return float((a.float() - b.float()).abs().max())


def bench_networks(
    variant: str = "LL",
    threads: int = 2,
    batch: int = 1,
    dtype: str = "fp32",
    runs: int = 20,
    warmup: int = 3,
    height: int = 128,
    width: int = 416,
    baseline: str = "CC",
    progress: Callable[[str], None] | None = None,
) -> dict[str, object]:
    """Benchmark the depth and pose networks of ``variant`` against ``baseline``; flat dotted-key dict.

    Keys per network ``depth`` / ``pose``: ``.params``, ``.mb`` (fp32, 10^6 bytes), ``.macs`` (batch 1),
    ``.ms`` / ``.min_ms`` / ``.fps`` (median / min latency per forward of the batch, frames per second),
    ``.baseline_*`` likewise, ``.ratio`` (median variant / median baseline), ``.min_ratio``; with bf16 also
    ``.bf16_max_abs_err`` (disparity / pose vs fp32 on the same input).
    """
    if dtype not in ("fp32", "bf16"):
        raise DlnetError(f"--dtype must be fp32 or bf16, got {dtype!r}")
    if threads < 1 or batch < 1 or runs < 1:
        raise DlnetError("--threads, --batch and --runs must be at least 1")
    old_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        cfg = ModelConfig(variant=variant, height=height, width=width)  # type: ignore[arg-type]
        base_cfg = ModelConfig(variant=baseline, height=height, width=width)  # type: ignore[arg-type]
        nets = {
            "depth": (build_depth_net(cfg).eval(), build_depth_net(base_cfg).eval(), 3),
            "pose": (build_pose_net(cfg).eval(), build_pose_net(base_cfg).eval(), 9),
        }
        result: dict[str, object] = {
            "variant": variant, "baseline": baseline, "resolution": f"{width}x{height}", "threads": threads,
            "batch": batch, "dtype": dtype, "runs": runs, "mac_counter": MAC_COUNTER, "torch": torch.__version__,
        }
        for name, (net, base, ch) in nets.items():
            if progress:
                progress(f"{name}: timing {variant} vs {baseline}")
            x = torch.rand(batch, ch, height, width)
            x1 = x[:1]
            for key, m in (("", net), ("baseline_", base)):
                result[f"{name}.{key}params"] = count_params(m)
                result[f"{name}.{key}mb"] = round(fp32_mb(m), 3)
                result[f"{name}.{key}macs"] = count_macs(m, x1)
            if dtype == "bf16":
                with torch.inference_mode():
                    ref = net(x1)
                    with _autocast("bf16"):
                        low = net(x1)
                result[f"{name}.bf16_max_abs_err"] = _max_err(ref, low)
            ta, tb = interleaved_ms(timed_runner(net, x, dtype), timed_runner(base, x, dtype), runs, warmup)
            ma, mb = statistics.median(ta), statistics.median(tb)
            result.update({
                f"{name}.ms": round(ma, 2), f"{name}.min_ms": round(min(ta), 2),
                f"{name}.fps": round(batch * 1e3 / ma, 1),
                f"{name}.baseline_ms": round(mb, 2), f"{name}.baseline_min_ms": round(min(tb), 2),
                f"{name}.baseline_fps": round(batch * 1e3 / mb, 1),
                f"{name}.ratio": round(ma / mb, 3), f"{name}.min_ratio": round(min(ta) / min(tb), 3),
            })
        return result
    finally:
        torch.set_num_threads(old_threads)

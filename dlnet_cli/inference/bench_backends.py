"""``dlnet bench --backend all``: depth / pose latency per backend and precision, the variant / CC ratio (same run,
interleaved) and the max abs error against eager PyTorch fp32 on the same input.

The networks are random-init (seed 0); their exports are cached like real weights' (key ``random-init-seed0``).
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from typing import Any

from dlnet_cli.errors import DlnetError


def combos(backend: str, precision: str | None, flags: set[str] | None = None) -> list[tuple[str, str]]:
    """The ``(backend, precision)`` pairs to time: ``all`` = every installed runtime at fp32, int8
    (onnxruntime, openvino) and bf16 (where the CPU has it); else the one backend at ``precision`` (default fp32)."""
    from dlnet_cli.inference.backends import cpu_has_bf16, resolve_backend, runtime_available

    if backend != "all":
        p = precision or "fp32"
        return [(resolve_backend(backend, p), p)]
    out = [("torch", "fp32")]
    bf16 = cpu_has_bf16(flags)
    if bf16:
        out.append(("torch", "bf16"))
    if runtime_available("onnxruntime"):
        out += [("onnxruntime", "fp32"), ("onnxruntime", "int8")]
    if runtime_available("openvino"):
        out += [("openvino", "fp32"), ("openvino", "int8")] + ([("openvino", "bf16")] if bf16 else [])
    if precision:
        out = [c for c in out if c[1] == precision]
    return out


def _random_model(variant: str, height: int, width: int) -> Any:
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import LoadedModel

    torch.manual_seed(0)
    cfg = ModelConfig(variant=variant, height=height, width=width)  # type: ignore[arg-type]
    model = LoadedModel(cfg, build_depth_net(cfg).eval(), build_pose_net(cfg).eval())
    model.sha256 = "random-init-seed0000"
    return model


def _out(y: Any) -> Any:
    return y[0] if isinstance(y, dict) else y


def bench_backends(
    variant: str = "LL",
    backend: str = "all",
    precision: str | None = None,
    threads: int = 2,
    batch: int = 1,
    runs: int = 20,
    height: int = 128,
    width: int = 416,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per ``(backend, precision)``: ``depth_ms`` / ``pose_ms`` (median), ``depth_ratio`` / ``pose_ratio``
    (median variant / median CC, same backend, interleaved), ``depth_err`` / ``pose_err`` (max abs vs eager fp32:
    disparity, axis-angle + translation)."""
    import torch

    from dlnet_cli.inference.backends import make_net
    from dlnet_cli.models.benchmark import interleaved_ms

    if threads < 1 or batch < 1 or runs < 1:
        raise DlnetError("--threads, --batch and --runs must be at least 1")
    torch.set_num_threads(threads)
    models = {v: _random_model(v, height, width) for v in dict.fromkeys((variant, "CC"))}
    inputs = {"depth": torch.rand(batch, 3, height, width), "pose": torch.rand(batch, 9, height, width)}
    with torch.inference_mode():
        ref = {k: _out((models[variant].depth_net if k == "depth" else models[variant].pose_net)(x))
               for k, x in inputs.items()}
    rows = []
    for be, prec in combos(backend, precision):
        if progress:
            progress(f"{be} {prec}: preparing and timing {variant} vs CC")
        row: dict[str, Any] = {"backend": be, "precision": prec, "threads": threads, "batch": batch}
        for kind, x in inputs.items():
            nets = {v: make_net(m, kind, be, prec, threads) for v, m in models.items()}

            def timer(net: Any, x: Any = x) -> Callable[[], float]:
                def run() -> float:
                    import time

                    with torch.inference_mode():
                        t0 = time.perf_counter()
                        net(x)
                        return (time.perf_counter() - t0) * 1e3
                return run

            ta, tb = interleaved_ms(timer(nets[variant]), timer(nets["CC"]), runs)
            with torch.inference_mode():
                err = float((_out(nets[variant](x)).float() - ref[kind]).abs().max())
            row.update({f"{kind}_ms": round(statistics.median(ta), 2), f"{kind}_cc_ms": round(statistics.median(tb), 2),
                        f"{kind}_ratio": round(statistics.median(ta) / statistics.median(tb), 3),
                        f"{kind}_err": err})
        rows.append(row)
    return rows

"""`dlnet bench`: size, MACs and CPU latency of the depth and pose networks against the CC baseline."""

from __future__ import annotations

import json

import typer

from dlnet_cli.cli._common import BackendOption, PrecisionOption

HELP = "Benchmark the depth and pose networks: size, MACs, CPU latency vs the CC (Monodepth2) baseline."


def command(
    variant: str = typer.Option("LL", "--variant", help="Network variant to benchmark: [bold]LL[/], CL or CC."),
    threads: int = typer.Option(2, "--threads", min=1, help="torch CPU threads."),
    batch: int = typer.Option(1, "--batch", min=1, help="Images (snippets) per forward pass."),
    runs: int = typer.Option(20, "--runs", min=1, help="Timed runs per network after warm-up (interleaved)."),
    height: int = typer.Option(128, "--height", min=32, help="Model input height (multiple of 32)."),
    width: int = typer.Option(416, "--width", min=32, help="Model input width (multiple of 32)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object with flat dotted keys."),
    backend: BackendOption = "torch",
    precision: PrecisionOption = "fp32",
) -> None:
    """Measure parameters, fp32 MB, thop-style MACs and median / min latency of the depth and pose networks.

    The CC baseline (Monodepth2's ResNet-18 networks) is timed in the same run, interleaved with the variant,
    and the ratio of the median latencies is reported.
    """
    from rich.console import Console
    from rich.table import Table

    from dlnet_cli.errors import DlnetError
    from dlnet_cli.models.benchmark import bench_networks

    variant = variant.upper()
    if variant not in ("LL", "CL", "CC"):
        raise DlnetError(f"--variant must be LL, CL or CC, got {variant!r}")
    dtype = precision.lower()
    if backend.lower() != "torch" or dtype == "int8":
        _bench_backends(variant, backend.lower(), dtype, threads, batch, runs, height, width, as_json)
        return
    console = Console(stderr=True)
    progress = None if as_json else (lambda msg: console.print(f"[dim]{msg}[/]"))
    r = bench_networks(variant, threads, batch, dtype.lower(), runs, height=height, width=width, progress=progress)
    if as_json:
        typer.echo(json.dumps(r))
        return
    table = Table(title=f"dlnet bench: {variant} vs {r['baseline']} at {r['resolution']}, batch {batch}, {dtype}, "
                        f"{threads} threads, {runs} runs")
    for col in ("network", "params", "fp32 MB", "GMACs", "median ms", "min ms", "frames/s", "ratio"):
        table.add_column(col, justify="right" if col != "network" else "left")
    for name in ("depth", "pose"):
        for key, label, ratio in (("", f"{name} {variant}", r[f"{name}.ratio"]), ("baseline_", f"{name} CC", None)):
            table.add_row(label, f"{r[f'{name}.{key}params']:,}", f"{r[f'{name}.{key}mb']:.2f}",
                          f"{r[f'{name}.{key}macs'] / 1e9:.3f}", f"{r[f'{name}.{key}ms']:.1f}",
                          f"{r[f'{name}.{key}min_ms']:.1f}", f"{r[f'{name}.{key}fps']:.1f}",
                          f"{ratio:.2f}" if ratio is not None else "1")
    out = Console()
    if not out.is_terminal:
        out = Console(width=120)
    out.print(table)
    out.print(f"MACs: {r['mac_counter']}. Ratio = median {variant} latency / median CC latency (same run).")
    if dtype.lower() == "bf16":
        out.print(f"bf16 max abs error vs fp32: depth {r['depth.bf16_max_abs_err']:.2e} (disparity), "
                  f"pose {r['pose.bf16_max_abs_err']:.2e}")


def _bench_backends(variant: str, backend: str, precision: str, threads: int, batch: int, runs: int, height: int,
                    width: int, as_json: bool) -> None:
    """``--backend all|onnxruntime|openvino`` (or int8): one table row per backend and precision."""
    from rich.console import Console
    from rich.table import Table

    from dlnet_cli.inference.backends import cpu_flags
    from dlnet_cli.inference.bench_backends import bench_backends

    console = Console(stderr=True)
    progress = None if as_json else (lambda msg: console.print(f"[dim]{msg}[/]"))
    prec = None if backend == "all" and precision == "fp32" else precision
    rows = bench_backends(variant, backend, prec, threads, batch, runs, height, width, progress)
    if as_json:
        typer.echo(json.dumps(rows))
        return
    isa = "/".join(f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "avx512_vnni") if f in cpu_flags())
    table = Table(title=f"dlnet bench: {variant} at {width}x{height}, batch {batch}, {threads} threads, {runs} runs "
                        f"({isa or 'no AVX2'})")
    for col in ("backend", "precision", "depth ms", "pose ms", "depth/CC", "pose/CC", "depth err", "pose err"):
        table.add_column(col, justify="left" if col in ("backend", "precision") else "right")
    for r in rows:
        table.add_row(r["backend"], r["precision"], f"{r['depth_ms']:.1f}", f"{r['pose_ms']:.1f}",
                      f"{r['depth_ratio']:.2f}", f"{r['pose_ratio']:.2f}", f"{r['depth_err']:.1e}",
                      f"{r['pose_err']:.1e}")
    Console(width=120).print(table)
    typer.echo("err = max abs vs eager PyTorch fp32 on the same input (disparity; pose axis-angle + translation); "
               "ratio = median latency / CC's, same backend, interleaved.")

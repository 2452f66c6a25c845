"""Helpers shared by the command modules: option parsing, the progress bar, warnings on stderr (no math here)."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Annotated

import typer

from dlnet_cli.errors import DlnetError

# --backend / --precision / --threads, declared once for depth, reconstruct, eval depth and bench
# (checked by dlnet_cli.inference.backends.choose; DLNET_BACKEND / DLNET_PRECISION set the defaults)
BackendOption = Annotated[str, typer.Option(
    "--backend", envvar="DLNET_BACKEND", show_envvar=False,
    help="Inference runtime: [bold]torch[/] (default: fastest measured, see README), auto (onnxruntime when "
    "installed, else torch; says which), onnxruntime, "
    "openvino (pip install 'dlnet-cli[openvino]'); bench: also [bold]all[/].")]
PrecisionOption = Annotated[str, typer.Option(
    "--precision", "--dtype", envvar="DLNET_PRECISION", show_envvar=False,
    help="fp32 (default: the same numbers on every CPU), bf16 (only on CPUs with avx512_bf16 / AMX; torch, "
    "openvino) or int8 (static quantisation calibrated on synthetic frames; onnxruntime, openvino).")]
ThreadsOption = Annotated[int | None, typer.Option(
    "--threads", min=1, help="CPU threads of the networks (default: the runtime's, all cores).")]


def parse_size(text: str, example: str = "832x256") -> tuple[int, int]:
    """Parse a ``--size`` value ``WxH`` (e.g. ``832x256``) into ``(width, height)`` pixels.

    ``DlnetError`` naming ``--size`` (with ``example`` as the hint) unless both are integers in [16, 4096].

    >>> parse_size("832x256"), parse_size("416X128")
    ((832, 256), (416, 128))
    """
    parts = str(text).lower().replace(" ", "").split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise DlnetError(f"--size must look like WIDTHxHEIGHT (e.g. {example}), got {text!r}")
    w, h = int(parts[0]), int(parts[1])
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise DlnetError(f"--size {w}x{h}: width and height must be between 16 and 4096 pixels")
    return w, h


@contextmanager
def progress_bar(total: int, description: str) -> Iterator[Callable[[int], None]]:
    """A rich progress bar with frames/s on stderr (shown on a terminal, or when ``DLNET_PROGRESS`` is set);
    yields ``update(done)``."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[fps]} frames/s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=False,
        disable=not console.is_terminal and not os.environ.get("DLNET_PROGRESS"),
    ) as prog:
        task = prog.add_task(description, total=total, fps="-")

        def update(done: int) -> None:
            t = prog.tasks[0]
            speed = t.finished_speed or t.speed
            prog.update(task, completed=done, fps=f"{speed:.1f}" if speed else "-")

        yield update


def print_warnings(warnings: list[str]) -> None:
    """Each warning as one ``dlnet: warning:`` line on stderr."""
    for w in warnings:
        sys.stderr.write(f"dlnet: warning: {' '.join(str(w).split())}\n")

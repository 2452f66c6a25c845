"""`dlnet eval depth` and `dlnet eval trajectory`."""

from __future__ import annotations

import typer

from dlnet_cli.cli._common import not_available

HELP = "Depth metrics (Eigen / Make3D protocol) and trajectory error against ground truth (not available yet)."

app = typer.Typer(no_args_is_help=True, help=HELP)


@app.command("depth")
def depth() -> None:
    """Not available yet."""
    not_available("eval depth", "not implemented")


@app.command("trajectory")
def trajectory() -> None:
    """Not available yet."""
    not_available("eval trajectory", "not implemented")

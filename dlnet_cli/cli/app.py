"""The ``dlnet`` Typer app: registers every command, handles ``--version`` / ``--debug`` and user errors."""

from __future__ import annotations

import os
import sys

import typer

from dlnet_cli import __version__
from dlnet_cli.errors import DlnetError

app = typer.Typer(
    name="dlnet",
    help="Dashcam video to metric depth maps, camera trajectories and colored 3D point clouds (DLNet).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

_state = {"debug": False}


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dlnet {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
) -> None:
    """Dashcam video to metric depth maps, camera trajectories and colored 3D point clouds (DLNet)."""
    _state["debug"] = debug or bool(os.environ.get("DLNET_DEBUG"))


def _register() -> None:
    # Imported here so that `dlnet --help` lists every command and each module stays independent.
    from dlnet_cli.cli import adapt, bench, calibrate, depth, evaluate, export, fleet, reconstruct, synth, train

    app.command("depth", short_help=depth.HELP)(depth.command)
    app.command("reconstruct", short_help=reconstruct.HELP)(reconstruct.command)
    app.command("fleet", short_help=fleet.HELP)(fleet.command)
    app.command("adapt", short_help=adapt.HELP)(adapt.command)
    app.command("train", short_help=train.HELP)(train.command)
    app.add_typer(evaluate.app, name="eval", help=evaluate.HELP, short_help=evaluate.HELP)
    app.add_typer(export.app, name="export", help=export.HELP, short_help=export.HELP)
    app.command("bench", short_help=bench.HELP)(bench.command)
    app.command("calibrate", short_help=calibrate.HELP)(calibrate.command)
    app.command("synth", short_help=synth.HELP)(synth.command)


_register()


def error_line(message: str) -> None:
    """Print one error line on stderr."""
    text = " ".join(str(message).split())
    sys.stderr.write(f"dlnet: error: {text}\n")


def main() -> None:
    """Console entry point: user errors become one line on stderr and exit code 2."""
    try:
        app(prog_name="dlnet")
    except DlnetError as exc:
        if _state["debug"]:
            raise
        error_line(str(exc))
        sys.exit(2)
    except KeyboardInterrupt:
        sys.stderr.write("dlnet: interrupted\n")
        sys.exit(130)
    except Exception as exc:  # a bug, not a user error: say so in one line unless --debug
        if _state["debug"]:
            raise
        error_line(f"internal error: {type(exc).__name__}: {exc} (run `dlnet --debug ...` for the traceback)")
        sys.exit(1)

"""The CLI skeleton: version, help listing every command, one-line user errors."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from dlnet_cli import __version__
from dlnet_cli.cli.app import app

COMMANDS = ["depth", "reconstruct", "fleet", "train", "eval", "export", "bench", "calibrate", "synth"]


def test_version() -> None:
    result = CliRunner().invoke(app, ["--version"])
    assert result.exit_code == 0
    assert __version__ in result.output


def test_help_lists_every_command() -> None:
    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0
    for name in COMMANDS:
        assert name in result.output


def test_python_m_entry_point_runs() -> None:
    proc = subprocess.run([sys.executable, "-m", "dlnet_cli", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"dlnet {__version__}"

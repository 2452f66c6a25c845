"""`dlnet train`."""

from __future__ import annotations

from dlnet_cli.cli._common import not_available

HELP = "train (not available yet)."


def command() -> None:
    """Not available yet."""
    not_available("train", "not implemented")

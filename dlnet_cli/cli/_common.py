"""Helpers shared by the command modules (no math here)."""

from __future__ import annotations

from dlnet_cli.errors import DlnetError


def not_available(command: str, issue: str) -> None:
    """Refuse a command whose implementation has not landed yet (no fake output)."""
    raise DlnetError(f"`dlnet {command}` is not available yet in this version ({issue}).")

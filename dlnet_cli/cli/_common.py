"""Helpers shared by the command modules (option parsing; no math here)."""

from __future__ import annotations

from dlnet_cli.errors import DlnetError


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

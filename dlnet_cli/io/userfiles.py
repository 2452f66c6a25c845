"""Reading the user's text files (intrinsics, GPS, trajectories) with one-line errors."""

from __future__ import annotations

from pathlib import Path

from dlnet_cli.errors import DlnetError


def read_text(path: str | Path, what: str) -> str:
    """The text of ``path`` (UTF-8, a BOM is dropped); ``what`` names the file in errors, e.g. "GPS file".

    Raises:
        DlnetError: the file is missing, a folder, not text, or unreadable.

    >>> read_text("/no/such/K.txt", "intrinsics file")
    Traceback (most recent call last):
    ...
    dlnet_cli.errors.DlnetError: intrinsics file /no/such/K.txt does not exist
    """
    path = Path(path)
    if not path.exists():
        raise DlnetError(f"{what} {path} does not exist")
    if not path.is_file():
        raise DlnetError(f"{what} {path} is not a file")
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise DlnetError(f"{what} {path} is not a text file") from None
    except OSError as exc:
        raise DlnetError(f"cannot read {what} {path}: {exc.strerror or exc}") from None

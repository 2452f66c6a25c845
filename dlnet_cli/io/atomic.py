"""Atomic output: every file is written to a temporary file in the destination folder (same suffix, so OpenCV /
Open3D pick the format from the name), then moved over the destination with ``os.replace``: a reader never sees a
half-written file, and a failed or interrupted write leaves nothing behind. Parent folders are created as needed.
Also text and JSON writers (numpy values and dataclasses serialised) and the output-folder check of the commands.
"""

from __future__ import annotations

import dataclasses
import json
import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError


def check_output_dir(out: str | Path, create: bool = True) -> Path:
    """Check that ``out`` is (or can be created as) a writable folder; create it when ``create``.

    Without ``create`` nothing is written: the nearest existing parent must be a writable folder.
    """
    import os
    import tempfile

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DlnetError(f"output {out} exists and is not a folder")
    if not create:
        parent = out
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
            raise DlnetError(f"output folder {out} is not writable ({parent} is not a writable folder)")
        return out
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=out, prefix=".dlnet-write-test-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise DlnetError(f"output folder {out} is not writable: {exc.strerror or exc}") from None
    return out


def _temp_path(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp-{uuid.uuid4().hex[:12]}{path.suffix}")


def _discard(tmp: Path) -> None:
    try:
        tmp.unlink()
    except FileNotFoundError:
        pass
    except OSError:  # pragma: no cover - best effort cleanup
        pass


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); on success move it onto ``path``, on error delete it.

    The body must create the file at the yielded path. ``OSError`` (permission denied, disk full, ...) becomes a
    one-line :class:`DlnetError` naming ``path``.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DlnetError(f"cannot create folder {path.parent}: {exc.strerror or exc}") from None
    if path.is_dir():
        raise DlnetError(f"cannot write {path}: it is a folder")
    tmp = _temp_path(path)
    try:
        yield tmp
        if not tmp.exists():
            raise DlnetError(f"cannot write {path}: nothing was written")
        os.replace(tmp, path)
    except OSError as exc:
        _discard(tmp)
        raise DlnetError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        _discard(tmp)
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, set | frozenset | tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_json(path: str | Path, obj) -> None:
    """Write ``obj`` as JSON (indent 2, trailing newline); numpy values, paths and dataclasses are converted."""
    write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")

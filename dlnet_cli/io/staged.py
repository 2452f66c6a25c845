"""Atomic output folders: a folder is written as a whole into a temporary folder beside its destination, then renamed
onto it (:class:`StagedDir`, :func:`atomic_dir`). A reader never sees a half-written folder; a failed or interrupted
write leaves nothing behind (the temporary folder is deleted). ``dlnet export`` writes its exports this way, and
``dlnet reconstruct --save-frames`` its ``frames/`` folder.

>>> import tempfile
>>> root = Path(tempfile.mkdtemp())
>>> with atomic_dir(root / "out") as tmp:
...     _ = (tmp / "a.txt").write_text("x")
>>> sorted(p.name for p in root.iterdir()), (root / "out" / "a.txt").read_text()
(['out'], 'x')
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from dlnet_cli.errors import DlnetError


def check_new_dir(path: str | Path, force: bool = False) -> Path:
    """``path`` as an output folder to be replaced as a whole: DlnetError when it is a file, or a non-empty folder
    without ``force``; its parent must be (or become) a writable folder. Writes nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise DlnetError(f"output {path} exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise DlnetError(f"output folder {path} exists and is not empty (pass --force to replace it)")
    parent = path.resolve().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise DlnetError(f"output folder {path} is not writable ({parent} is not a writable folder)")
    return path


class StagedDir:
    """A temporary folder ``tmp`` beside ``path`` that :meth:`commit` renames onto ``path`` (replacing what is
    there) and :meth:`discard` deletes (both idempotent; ``commit`` after ``discard`` is an error)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{uuid.uuid4().hex[:12]}")
        try:
            self.tmp.mkdir(parents=True)
        except OSError as exc:
            raise DlnetError(f"cannot create folder {self.tmp}: {exc.strerror or exc}") from None
        self.state = "open"

    def commit(self) -> Path:
        """Move the staged folder onto ``path`` (an existing folder there is moved aside, then deleted)."""
        if self.state == "committed":
            return self.path
        if self.state != "open":
            raise RuntimeError("commit after discard")
        old = None
        try:
            if self.path.is_dir() and any(self.path.iterdir()):
                old = self.path.with_name(f".{self.path.name}.old-{uuid.uuid4().hex[:12]}")
                os.replace(self.path, old)
            os.replace(self.tmp, self.path)  # onto nothing or an empty folder
        except OSError as exc:
            if old is not None and not self.path.exists():
                os.replace(old, self.path)
            self.discard()
            raise DlnetError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self.state = "committed"
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.path

    def discard(self) -> None:
        """Delete the staged folder (nothing happens after :meth:`commit`)."""
        if self.state == "open":
            shutil.rmtree(self.tmp, ignore_errors=True)
            self.state = "discarded"


@contextmanager
def atomic_dir(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; on success it becomes ``path``, on any error (or Ctrl-C) it
    is deleted. :func:`check_new_dir` first: a non-empty ``path`` needs ``force`` (it is then replaced whole).
    ``OSError`` in the body becomes a one-line DlnetError naming ``path``."""
    path = check_new_dir(path, force)
    staged = StagedDir(path)
    try:
        yield staged.tmp
        staged.commit()
    except OSError as exc:  # disk full, permission denied, ...: one line naming the output
        raise DlnetError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        staged.discard()

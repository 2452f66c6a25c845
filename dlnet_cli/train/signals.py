"""Stopping a run cleanly: SIGINT (Ctrl-C) and SIGTERM (``kill``) become a flag the training loop reads.

The loop finishes the current step, writes a checkpoint and stops (``dlnet train`` then exits with 130 and says how
to ``--resume``); a second Ctrl-C aborts at once (``KeyboardInterrupt``). ``kill -9`` loses the steps since the last
checkpoint (``--checkpoint-every``), nothing else. DataLoader workers ignore both signals (see
:mod:`dlnet_cli.train.loader`), so a Ctrl-C delivered to the whole process group stops only the main process's loop.
"""

from __future__ import annotations

import signal
import threading
from typing import Any


class StopSignal:
    """Context manager: while active (main thread only), SIGINT / SIGTERM set :attr:`reason` (``"SIGINT"`` or
    ``"SIGTERM"``) instead of interrupting; a second SIGINT raises ``KeyboardInterrupt``. The previous handlers are
    restored on exit."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopSignal:
        if threading.current_thread() is not threading.main_thread():
            return self  # signal handlers can only be set from the main thread
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.reason is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.reason = signal.Signals(signum).name

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

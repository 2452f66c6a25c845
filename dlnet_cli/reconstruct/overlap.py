"""Overlap of the stages of ``dlnet reconstruct`` and ``dlnet depth``: while the networks run on the frames of
batch t, a background thread decodes and preprocesses batch t+1 (:class:`Prefetcher`) and another fuses and writes
the finished frames of batch t-1, in order (:class:`OrderedWorker`, fed by :func:`feed`). ``--no-overlap`` runs
the same code serially; the outputs are identical byte for byte (the helpers only move *where* a frame's work runs,
never its order or its arithmetic).

Thread budget (``--threads N``): the networks keep their N intra-op threads (``torch.set_num_threads``, main
thread). The helper threads add no compute pool of their own: they run no torch, OpenCV's pool is set to one
thread for the run (:func:`single_threaded_opencv`; OpenCV's pthreads pool is process-wide, so this also covers
the main thread, whose only OpenCV work, the pose refiner, already runs on one thread), numpy's BLAS sees only
3x3 transforms (one thread), and Open3D (the TSDF mesh) and FFmpeg's decoder run as they do serially. Decoding,
OpenCV, numpy and Open3D release the GIL in their kernels, so a helper thread uses a core beside the main thread.
When the networks' threads cover every core (N >= the cores this process may use), the helpers pause while a
network runs (:class:`NetworkGate`) and work while the main thread is on one core: the pose refiner (one thread)
and the stream's Python; measured on a 2-core machine, a helper running beside 2 network threads slowed the
depth network by about as much as it saved. With fewer network threads than cores they also run beside the
networks, on a core the networks leave free.

Errors: an exception in a helper thread (a corrupt frame, a full disk) is re-raised in the main thread as the same
object (a :class:`~dlnet_cli.errors.DlnetError` keeps its one-line message) at the next hand-over; :meth:`close`
stops and joins the thread on every path (error, Ctrl-C, early exit), so no thread outlives the run.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import closing, contextmanager
from typing import Generic, TypeVar

T = TypeVar("T")

_POLL_S = 0.05  # how often a blocked hand-over looks at the stop flag / the other side's error
_DONE = object()


class _Raised:
    """An exception of the producer thread, carried through the queue to the consumer."""

    def __init__(self, exc: BaseException):
        self.exc = exc


@contextmanager
def single_threaded_opencv(enabled: bool = True) -> Iterator[None]:
    """OpenCV's (process-wide) thread pool at one thread inside the block (restored after); no-op when not
    ``enabled``."""
    if not enabled:
        yield
        return
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(n)


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


class NetworkGate:
    """Pauses the helper threads while a network runs on every core: the main thread wraps each network call in
    :meth:`networks`; a helper calls :meth:`wait` before each item (an item already started finishes).
    ``enabled`` False: never pauses. :func:`for_threads` enables it when ``threads`` >= :func:`available_cores`."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self._idle = threading.Event()
        self._idle.set()

    @classmethod
    def for_threads(cls, threads: int) -> NetworkGate:
        return cls(threads >= available_cores())

    @contextmanager
    def networks(self) -> Iterator[None]:
        """The block runs a network: helpers wait until it ends."""
        if not self.enabled:
            yield
            return
        self._idle.clear()
        try:
            yield
        finally:
            self._idle.set()

    def wait(self, stop: threading.Event) -> None:
        """Return once no network runs (or ``stop`` is set)."""
        while self.enabled and not self._idle.wait(_POLL_S):
            if stop.is_set():
                return


class Prefetcher(Generic[T]):
    """Iterates ``items`` in a background thread, at most ``depth`` items ahead of the consumer.

    Iterating the prefetcher yields the items in order; an exception of ``items`` is re-raised (same object) when
    the consumer reaches it. :meth:`close` (also on leaving the ``with`` block or the iteration) stops the thread,
    closes ``items`` in it (a generator's ``finally`` runs, e.g. a video is released) and joins it. ``busy_s``: the
    thread's seconds producing; ``wait_s``: the consumer's seconds waiting for an item.
    """

    def __init__(self, items: Iterable[T], depth: int = 2, name: str = "dlnet-prefetch",
                 gate: NetworkGate | None = None):
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self._items = items
        self._gate = gate
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self.busy_s = 0.0
        self.wait_s = 0.0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _run(self) -> None:
        it = iter(self._items)
        end: object = _DONE
        try:
            while not self._stop.is_set():
                if self._gate is not None:
                    self._gate.wait(self._stop)
                t0 = time.perf_counter()
                try:
                    item = next(it)
                except StopIteration:
                    break
                finally:
                    self.busy_s += time.perf_counter() - t0
                if not self._put(item):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, re-raised there
            end = _Raised(exc)
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                try:
                    close()
                except BaseException as exc:  # noqa: BLE001
                    end = end if isinstance(end, _Raised) else _Raised(exc)
        self._put(end)

    def __iter__(self) -> Iterator[T]:
        try:
            while True:
                t0 = time.perf_counter()
                item = self._get()
                self.wait_s += time.perf_counter() - t0
                if item is _DONE:
                    return
                if isinstance(item, _Raised):
                    raise item.exc
                yield item
        finally:
            self.close()

    def _get(self) -> object:
        while True:
            try:
                return self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                if not self._thread.is_alive() and self._queue.empty():
                    return _DONE  # stopped (closed) without an end marker
                continue

    def close(self) -> None:
        """Stop the thread (the items it read ahead are dropped) and join it."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()

    def __enter__(self) -> Prefetcher[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class OrderedWorker(Generic[T]):
    """Runs ``fn(item)`` for every :meth:`submit`-ted item, in submission order, in one background thread; at most
    ``depth`` items wait.

    The first exception of ``fn`` stops the worker (later items are dropped) and is re-raised (same object) by the
    next :meth:`submit` or by :meth:`drain`. :meth:`drain` waits until every item is done and joins the thread;
    :meth:`close` (also on leaving the ``with`` block) drops what still waits and joins. ``busy_s``: seconds in
    ``fn``; ``wait_s``: the submitter's seconds blocked on a full queue or in :meth:`drain`.
    """

    def __init__(self, fn: Callable[[T], None], depth: int = 16, name: str = "dlnet-writer",
                 gate: NetworkGate | None = None):
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self._fn = fn
        self._gate = gate
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.busy_s = 0.0
        self.wait_s = 0.0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                if self._stop.is_set():
                    return
                continue
            if item is _DONE or self._stop.is_set():
                return
            if self._gate is not None:
                self._gate.wait(self._stop)
            t0 = time.perf_counter()
            try:
                self._fn(item)
            except BaseException as exc:  # noqa: BLE001 - handed to the submitter, re-raised there
                self.error = exc
                self._stop.set()
                return
            finally:
                self.busy_s += time.perf_counter() - t0

    def _raise_error(self) -> None:
        if self.error is not None:
            raise self.error

    def _put(self, item: object) -> None:
        t0 = time.perf_counter()
        try:
            while True:
                self._raise_error()
                if self._stop.is_set():
                    raise RuntimeError("the worker is closed")
                try:
                    self._queue.put(item, timeout=_POLL_S)
                    return
                except queue.Full:
                    continue
        finally:
            self.wait_s += time.perf_counter() - t0

    def submit(self, item: T) -> None:
        """Queue ``item`` (blocks while ``depth`` items wait); raises the worker's error, if it had one."""
        self._put(item)

    def drain(self) -> None:
        """Wait until every submitted item is done, join the thread; raises the worker's error, if it had one."""
        if self._thread.is_alive() and not self._stop.is_set():
            self._put(_DONE)
        t0 = time.perf_counter()
        self._thread.join()
        self.wait_s += time.perf_counter() - t0
        self._raise_error()

    def close(self) -> None:
        """Drop the items still waiting and join the thread (no error is raised)."""
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()

    def __enter__(self) -> OrderedWorker[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def feed(
    items: Iterator[T],
    add: Callable[[T], None],
    overlap: bool,
    after: Callable[[T], None] | None = None,
    depth: int = 16,
    name: str = "dlnet-write",
    gate: NetworkGate | None = None,
) -> tuple[bool, float]:
    """``add(item)`` for every item of ``items`` in order (with ``overlap``: in an :class:`OrderedWorker` thread,
    paused by ``gate``, drained before returning), then ``after(item)`` in this thread (e.g. a progress bar), until
    the end or Ctrl-C.

    Returns ``(interrupted, seconds this thread waited for the worker)``. Ctrl-C: the items already handed over are
    still added (as in the serial run, where each item is added when it comes); a second Ctrl-C while draining
    lets the item in progress finish and drops the rest. Any other error of ``items`` or ``add`` propagates, with
    the worker (and, through closing ``items``, a prefetch thread) joined."""
    worker = OrderedWorker(add, depth=depth, name=name, gate=gate) if overlap else None
    hand = worker.submit if worker is not None else add
    interrupted = False
    try:
        with closing(items):  # a generator's finally runs now (joins its prefetch thread), also when ``hand`` raises
            try:
                for item in items:
                    hand(item)
                    if after is not None:
                        after(item)
            except KeyboardInterrupt:
                interrupted = True
        if worker is not None:
            try:
                worker.drain()
            except KeyboardInterrupt:
                interrupted = True
    finally:
        if worker is not None:
            worker.close()
    return interrupted, worker.wait_s if worker is not None else 0.0

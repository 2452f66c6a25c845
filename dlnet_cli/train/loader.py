"""The training DataLoader and the life of its worker processes.

Workers (``--workers``, default 2; video decoding happens there) are *spawned*, not forked: a forked worker can
inherit OpenCV's / OpenMP's thread-pool locks mid-use and deadlock (seen with cv2 after a resume); spawned workers
start clean, and once: they are persistent, one set for the whole run. Each ignores SIGINT and SIGTERM
(:func:`worker_init`), so that a Ctrl-C or a ``kill`` of the whole process group reaches only the main process,
which finishes its step and checkpoints (see :mod:`dlnet_cli.train.signals`).

Because they ignore SIGTERM, the workers must be stopped explicitly: :func:`shutdown_workers`, which
:meth:`Trainer.fit <dlnet_cli.train.trainer.Trainer.fit>` calls when it returns or raises. PyTorch itself stops
them only when the loader's iterator is garbage collected, and any leftover reference to it (the local of a frame
that a traceback in a reference cycle keeps alive, e.g. after a library's first import during a checkpoint) keeps
it alive past the program's last statement; at exit ``multiprocessing`` then SIGTERMs the workers, which ignore it,
and joins them: forever (a resumed ``dlnet train`` hung that way after printing its last line).
"""

from __future__ import annotations

import signal

import torch
from torch.utils.data import DataLoader, Dataset, Sampler


def worker_init(_: int) -> None:
    """DataLoader worker setup (spawned processes): one thread each for torch and OpenCV; ignore SIGINT/SIGTERM
    sent to the whole process group, so that the main process can finish its step and checkpoint."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    torch.set_num_threads(1)
    import cv2

    cv2.setNumThreads(1)


def make_loader(
    dataset: Dataset, sampler: Sampler, batch: int, workers: int, seed: int, pin_memory: bool = False
) -> DataLoader:
    """Batches of ``batch`` samples in the sampler's order (incomplete batches dropped), loaded in the main process
    (``workers`` 0) or by ``workers`` persistent spawned processes."""
    multi = workers > 0
    return DataLoader(
        dataset,
        batch_size=batch,
        sampler=sampler,
        num_workers=workers,
        drop_last=True,
        pin_memory=pin_memory,
        persistent_workers=multi,
        worker_init_fn=worker_init if multi else None,
        multiprocessing_context="spawn" if multi else None,
        generator=torch.Generator().manual_seed(seed),
        prefetch_factor=4 if multi else None,
    )


def shutdown_workers(loader: DataLoader | None) -> None:
    """Stop the worker processes of a loader made by :func:`make_loader` now (a no-op without workers, or when they
    are stopped already); the loader starts new ones if it is iterated again."""
    iterator = getattr(loader, "_iterator", None)  # persistent workers: the loader's one multi-process iterator
    if iterator is None:
        return
    # PyTorch has no public call for this; ``_shutdown_workers`` is what the iterator's ``__del__`` runs (idempotent:
    # it tells the workers to exit, joins them, and terminates any that do not)
    iterator._shutdown_workers()
    loader._iterator = None

"""The progress bar of ``dlnet train`` (rich): steps done of the run's total, loss, samples/s, time left."""

from __future__ import annotations

import math


class TrainProgress:
    """Context manager: a rich progress bar (rank 0, when enabled) showing loss and samples/s; a no-op otherwise.

    ``total``: the steps the run will end at; ``done``: steps already done (a resumed run starts there). Call it
    with ``(step, loss, samples_per_s)`` after each step.
    """

    def __init__(self, enabled: bool, total: int, done: int):
        self.enabled, self.total, self.done = enabled, total, done
        self._p = None

    def __enter__(self) -> TrainProgress:
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._p = Progress(
                TextColumn("[bold]train"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("loss {task.fields[loss]:.4f}"),
                TextColumn("{task.fields[sps]:.2f} samples/s"),
                TimeRemainingColumn(),
            )
            self._p.__enter__()
            self._task = self._p.add_task("train", total=self.total, completed=self.done, loss=math.nan, sps=0.0)
        return self

    def __call__(self, step: int, loss: float, sps: float) -> None:
        if self._p is not None:
            self._p.update(self._task, completed=step, loss=loss, sps=sps)

    def __exit__(self, *exc) -> None:
        if self._p is not None:
            self._p.__exit__(*exc)

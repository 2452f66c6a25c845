"""The adaptation loop: mixed batches (:class:`MixedBatches`) through :meth:`Trainer.train_step
<dlnet_cli.train.trainer.Trainer.train_step>` until the wall-clock budget (:func:`run_loop`), with a progress bar
(:class:`AdaptProgress`) and one ``log.jsonl`` line per step (:func:`dlnet_cli.train.curves.append_log`).

Every batch holds ``video_per_batch`` snippets of the video and ``replay_per_batch`` of the replay drives, each
drawn without replacement from its own permutation (seeded by (seed, which, pass)), augmented as in training, plus
``step_m`` (B, 2): the meters between the target and each source frame (GPS / replay speed; NaN when unknown).
The video's ``loss_mask`` / ``sparse_depth`` maps, when its items carry them, are filled for the replay items with
ones (used whole) / zeros (no sparse point).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import default_collate

from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.errors import DlnetError
from dlnet_cli.train.curves import append_log
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.trainer import Trainer

NAN2 = (math.nan, math.nan)


class MixedBatches:
    """Endless mixed batches (see the module doc). ``video_steps``: target position -> GPS meters (prev, next);
    ``replay_step_m``: meters per frame of each replay drive."""

    def __init__(
        self,
        video: SnippetDataset,
        replay: SnippetDataset | None,
        n_video: int,
        n_replay: int,
        seed: int,
        video_steps: dict[int, tuple[float, float]] | None = None,
        replay_step_m: list[float] | None = None,
    ):
        self.parts = [(video, n_video)] + ([(replay, n_replay)] if replay is not None and n_replay > 0 else [])
        self.seed = seed
        self.video_steps = video_steps or {}
        self.replay_step_m = replay_step_m or []
        self.passes = [0] * len(self.parts)
        self.orders: list[list[int]] = [[] for _ in self.parts]

    def _next_index(self, k: int) -> tuple[int, int]:
        """(pass, index) of the next sample of part k."""
        if not self.orders[k]:
            rng = np.random.default_rng((self.seed, k, self.passes[k]))
            self.orders[k] = rng.permutation(len(self.parts[k][0])).tolist()[::-1]
            self.passes[k] += 1
        return self.passes[k] - 1, self.orders[k].pop()

    def _steps(self, k: int, ds: SnippetDataset, idx: int) -> tuple[float, float]:
        sn = ds.snippets[idx]
        if k == 0:
            return self.video_steps.get(sn.target, NAN2)
        step = self.replay_step_m[sn.sequence] if sn.sequence < len(self.replay_step_m) else math.nan
        return step * (sn.target - sn.prev), step * (sn.next - sn.target)

    def __iter__(self) -> MixedBatches:
        return self

    def __next__(self) -> dict[str, torch.Tensor]:
        items, steps = [], []
        for k, (ds, n) in enumerate(self.parts):
            for _ in range(n):
                epoch, idx = self._next_index(k)
                items.append(ds[(epoch, idx)])
                steps.append(self._steps(k, ds, idx))
        # the video's frozen mask, sparse depth and two-view poses: replay samples are used whole and have no
        # sparse points or two-view poses
        for key, fill in (("loss_mask", 1.0), ("sparse_depth", 0.0)):
            if any(key in it for it in items):
                for it in items:
                    it.setdefault(key, torch.full_like(it["frames"][1, :1], fill))
        if any("two_view_pose" in it for it in items):
            for it in items:
                it.setdefault("two_view_pose", torch.zeros(2, 13))
        batch = default_collate(items)
        batch["step_m"] = torch.tensor(steps, dtype=torch.float32)
        return batch


class AdaptProgress:
    """A rich bar of the wall-clock budget on stderr (shown on a terminal or with ``DLNET_PROGRESS``): steps, loss,
    samples/s. Call it with ``(elapsed_s, step, loss, samples_per_s)``."""

    def __init__(self, enabled: bool, budget_s: float):
        self.enabled, self.budget_s = enabled, budget_s
        self._p = None

    def __enter__(self) -> AdaptProgress:
        if not self.enabled:
            return self
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        console = Console(stderr=True)
        if not console.is_terminal and not os.environ.get("DLNET_PROGRESS"):
            return self
        self._p = Progress(
            TextColumn("[bold]adapt"),
            BarColumn(),
            TimeElapsedColumn(),
            TextColumn(
                "of {task.fields[budget]}; step {task.fields[step]}, loss {task.fields[loss]}, "
                "{task.fields[sps]} samples/s"
            ),
            console=console,
        )
        self._p.__enter__()
        self._task = self._p.add_task(
            "adapt", total=self.budget_s, budget=f"{self.budget_s / 60:g} min", step=0, loss="-", sps="-"
        )
        return self

    def __call__(self, elapsed: float, step: int, loss: float, sps: float) -> None:
        if self._p is not None:
            self._p.update(
                self._task, completed=min(elapsed, self.budget_s), step=step, loss=f"{loss:.4f}", sps=f"{sps:.2f}"
            )

    def __exit__(self, *exc) -> None:
        if self._p is not None:
            self._p.__exit__(*exc)


@dataclass
class LoopResult:
    """Steps and samples done, seconds, why it stopped (``time_budget``, ``max_steps``, ``interrupted``,
    ``non_finite``), the failure message if any, the training loss of the first / last steps (means of 10)."""

    steps: int = 0
    samples: int = 0
    seconds: float = 0.0
    reason: str = "time_budget"
    failure: str | None = None
    losses: list[float] = field(default_factory=list)

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict:
        first = float(np.mean(self.losses[:10])) if self.losses else None
        last = float(np.mean(self.losses[-10:])) if self.losses else None
        return {
            "steps": self.steps,
            "samples": self.samples,
            "seconds": round(self.seconds, 2),
            "samples_per_s": round(self.samples_per_s, 3),
            "stop_reason": self.reason,
            "failure": self.failure,
            "train_loss_first_10": first,
            "train_loss_last_10": last,
        }


def warmup_lr(trainer: Trainer, steps: int) -> None:
    """Every parameter group's learning rate at ``min(1, (step + 1) / steps)`` of its initial one: Adam's first
    updates move every weight by about the full rate whatever its gradient, which would undo the closed-form starts
    (metric scale, pose head) before the moments settle."""
    f = min(1.0, (trainer.step + 1) / steps) if steps > 0 else 1.0
    for g in trainer.optimizer.param_groups:
        g["lr"] = g.setdefault("initial_lr", g["lr"]) * f


def _step(trainer: Trainer, batch: dict[str, torch.Tensor], res: LoopResult, t0: float, log: Path | None) -> float:
    """One step and its bookkeeping; returns the loss (the trainer's DlnetError on a non-finite loss propagates)."""
    terms = trainer.train_step(batch)
    trainer.step += 1
    res.steps += 1
    res.samples += int(batch["frames"].shape[0])
    res.seconds = time.monotonic() - t0
    loss = terms.pop("total")
    res.losses.append(loss)
    if log is not None:
        rec = {"step": trainer.step, "loss": loss, **terms, "time_s": round(res.seconds, 2)}
        append_log(log, {**rec, "samples_per_s": round(res.samples_per_s, 3)})
    return loss


def run_loop(
    trainer: Trainer, batches: MixedBatches, opts: AdaptOptions, log: Path | None, progress: bool = False
) -> LoopResult:
    """Train on ``batches`` until ``opts.minutes`` of wall clock (or ``opts.max_steps``), a non-finite loss or
    Ctrl-C (the caller still runs the guard on whatever state the networks are in)."""
    budget = opts.minutes * 60.0
    res = LoopResult()
    t0 = time.monotonic()
    with AdaptProgress(progress, budget) as bar:
        try:
            while True:
                warmup_lr(trainer, opts.warmup_steps)
                loss = _step(trainer, next(batches), res, t0, log)
                bar(res.seconds, res.steps, loss, res.samples_per_s)
                if opts.max_steps is not None and res.steps >= opts.max_steps:
                    res.reason = "max_steps"
                    break
                if res.seconds >= budget:
                    break
        except DlnetError as exc:  # the trainer's "the loss became nan": stop, the guard reverts
            res.reason, res.failure = "non_finite", str(exc)
        except KeyboardInterrupt:
            res.reason = "interrupted"
    res.seconds = time.monotonic() - t0
    return res

"""The control of :meth:`Trainer.fit <dlnet_cli.train.trainer.Trainer.fit>`: epochs, logging, validation,
checkpoints, stopping.

Each step is logged (``log.jsonl``, :mod:`~dlnet_cli.train.curves`) and shown (:mod:`~dlnet_cli.train.progress`);
the model is validated before the first step of a run, after each epoch and every ``val_every`` steps; a checkpoint
is written every ``checkpoint_every`` steps and when the loop stops: at the end of the epochs, at ``max_steps``, at
the time budget (``time_budget_min``, counted from this call), or after the step during which SIGINT / SIGTERM came
(:mod:`~dlnet_cli.train.signals`). With several processes all ranks agree on the step to stop at.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
import torch.distributed as dist

from dlnet_cli.train.curves import append_log, trim_log, update_plot
from dlnet_cli.train.progress import TrainProgress
from dlnet_cli.train.signals import StopSignal

if TYPE_CHECKING:
    from dlnet_cli.train.trainer import Trainer


@dataclass
class FitResult:
    """What :meth:`Trainer.fit` did: final ``step`` and ``epoch``, why it stopped (``finished``, ``max_steps``,
    ``time_budget``, ``SIGINT``/``SIGTERM``), the last checkpoint folder, the last validation metrics."""

    step: int
    epoch: int
    reason: str
    checkpoint: Path | None
    val: dict[str, Any] | None = None
    samples_per_s: float = 0.0
    history: list[dict[str, Any]] = field(default_factory=list)
    rank: int = 0


class FitLoop:
    """One :meth:`Trainer.fit` call: :meth:`run` drives the trainer and keeps the bookkeeping (clocks, samples/s,
    validation history, why it stops)."""

    def __init__(self, trainer: Trainer, on_step: Callable[[Trainer, dict[str, float]], None] | None = None):
        self.tr = trainer
        self.cfg = trainer.cfg
        self.on_step = on_step
        self.budget_s = self.cfg.time_budget_min * 60 if self.cfg.time_budget_min else None
        self.history: list[dict[str, Any]] = []
        self.reason = "finished"
        self.sps = 0.0
        self.last_saved = -1  # step of the last checkpoint this call wrote
        # start of the training time: of this call (the time budget), not yet in elapsed_s, of the samples/s window
        self.t_begin = self.t_segment = self.t_rate = time.monotonic()
        self.n_rate = 0  # samples since t_rate
        self.signals = StopSignal()
        self.bar = TrainProgress(trainer.progress, self.total_steps, trainer.step)

    @property
    def total_steps(self) -> int:
        """The step the run ends at when nothing stops it earlier."""
        total = self.cfg.epochs * self.tr.steps_per_epoch
        return total if self.cfg.max_steps is None else min(total, self.cfg.max_steps)

    def run(self) -> FitResult:
        """Train, checkpoint, return; the trainer's DataLoader workers are stopped however this ends."""
        tr = self.tr
        self._prepare_run_folder()
        tr.stop_reason = None
        if tr.step == 0 and tr.epoch == 0:
            self._validate()  # the "before" point of the validation curve
        self.t_begin = self.t_segment = self.t_rate = time.monotonic()
        try:
            with self.signals, self.bar:
                while tr.epoch < self.cfg.epochs and self.reason == "finished":
                    if self.cfg.max_steps is not None and tr.step >= self.cfg.max_steps:
                        self.reason = "max_steps"
                        break
                    self._run_epoch()
                ckpt = self._final_checkpoint()
        finally:
            tr.release_loader()
        if tr.info.is_main:
            update_plot(tr.out / "log.jsonl", tr.out / "loss.png")
        self._barrier()
        return FitResult(tr.step, tr.epoch, self.reason, ckpt, tr.last_val, self.sps, self.history, tr.info.rank)

    def _prepare_run_folder(self) -> None:
        tr = self.tr
        if tr.info.is_main:
            tr.out.mkdir(parents=True, exist_ok=True)
            trim_log(tr.out / "log.jsonl", tr.step)  # an interrupted run may have logged past its checkpoint
            tr.write_run_info()
        self._barrier()

    def _run_epoch(self) -> None:
        """Steps from the current position to the end of the epoch, or until :attr:`reason` says stop."""
        tr = self.tr
        tr.sampler.set_epoch(tr.epoch)
        tr.sampler.start_batch = tr.batch_in_epoch
        batches = iter(tr.loader())
        while self.reason == "finished":
            try:
                batch = next(batches)
            except StopIteration:
                return
            except RuntimeError:
                if not self.signals.reason:
                    raise
                self.reason = self.signals.reason  # a worker went down with the same signal: checkpoint and stop
                tr.release_loader()
                return
            self._step(batch)

    def _step(self, batch: dict[str, torch.Tensor]) -> None:
        """One step and what follows it: log, progress, epoch end / validation, callback, stop decision, checkpoint."""
        tr, cfg = self.tr, self.cfg
        terms = tr.train_step(batch)
        tr.step += 1
        tr.batch_in_epoch += 1
        rec = self._record(terms)
        self._log(rec)
        self.bar(tr.step, rec["loss"], self.sps)
        if tr.batch_in_epoch >= tr.steps_per_epoch:
            tr.epoch += 1
            tr.batch_in_epoch = 0
            tr.scheduler.step()
            self._validate()
        elif cfg.val_every and tr.step % cfg.val_every == 0:
            self._validate()
        if self.on_step is not None:
            self.on_step(tr, rec)
        stop = self._stop_wanted()
        if self._agree(stop is not None):
            self.reason = stop or "stopped_by_other_rank"
        if cfg.checkpoint_every and tr.step % cfg.checkpoint_every == 0 and self.reason == "finished":
            self._add_elapsed()
            tr.save_checkpoint()
            self.last_saved = tr.step

    def _record(self, terms: dict[str, float]) -> dict[str, Any]:
        """The log line of the step just done (samples/s over windows of at least 2 s)."""
        tr = self.tr
        self.n_rate += tr.local_batch * tr.info.world_size
        now = time.monotonic()
        if now - self.t_rate >= 2.0 or self.sps == 0.0:
            self.sps = self.n_rate / max(now - self.t_rate, 1e-9)
            self.t_rate, self.n_rate = now, 0
        return {
            "step": tr.step,
            "epoch": tr.epoch,
            "lr": tr.optimizer.param_groups[0]["lr"],
            "loss": terms.pop("total"),
            **terms,
            "samples_per_s": round(self.sps, 3),
            "time_s": round(tr.elapsed_s + now - self.t_segment, 2),
        }

    def _stop_wanted(self) -> str | None:
        """Why this rank wants to stop after the current step (a signal, ``trainer.stop_reason``, ``max_steps``, the
        time budget), or None."""
        tr = self.tr
        if self.signals.reason or tr.stop_reason:
            return self.signals.reason or tr.stop_reason
        if self.cfg.max_steps is not None and tr.step >= self.cfg.max_steps:
            return "max_steps"
        if self.budget_s is not None and time.monotonic() - self.t_begin >= self.budget_s:
            return "time_budget"
        return None

    def _add_elapsed(self) -> None:
        """Add the training time since the last call to the trainer's ``elapsed_s`` (kept in checkpoints)."""
        now = time.monotonic()
        self.tr.elapsed_s += now - self.t_segment
        self.t_segment = now

    def _final_checkpoint(self) -> Path:
        """The checkpoint of the current step: written now unless the last periodic one was of this step."""
        self._add_elapsed()
        if self.last_saved != self.tr.step:
            return self.tr.save_checkpoint()
        return self.tr.out / "checkpoints" / f"step-{self.tr.step:08d}"

    # ------------------------------------------------------------------ rank 0 / all ranks
    def _log(self, record: dict[str, Any]) -> None:
        if self.tr.info.is_main:
            append_log(self.tr.out / "log.jsonl", record)

    def _validate(self) -> None:
        tr = self.tr
        if tr.info.is_main:
            val = tr.evaluate()
            if val is not None:
                tr.last_val = val
                rec = {"step": tr.step, "epoch": tr.epoch, "val": val}
                self.history.append(rec)
                self._log(rec)
        self._barrier()

    def _barrier(self) -> None:
        if self.tr.info.distributed:
            dist.barrier()

    def _agree(self, flag: bool) -> bool:
        """True on every rank if it is True on any (so that all processes stop at the same step)."""
        tr = self.tr
        if not tr.info.distributed:
            return flag
        t = torch.tensor([1.0 if flag else 0.0], device=tr.device if tr.device.type == "cuda" else "cpu")
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item() > 0)

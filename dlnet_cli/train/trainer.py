"""Self-supervised training (``dlnet train``): the loop, the schedule, checkpoints with exact resume, and DDP.

Recipe (the paper's defaults in :class:`~dlnet_cli.config.TrainConfig`): Adam (lr 1e-4, default betas), the learning
rate x0.1 every 15 epochs (``StepLR`` stepped per epoch), 25 epochs, batch 12; the loss of :mod:`dlnet_cli.losses`.

Run folder (``--out``)::

    weights.safetensors               latest weights (dlnet weights format: every command loads it)
    checkpoints/step-00000500/        one folder per checkpoint (the last ``keep`` are kept), written as a temp
        weights.safetensors           folder and renamed, so a checkpoint is either complete or absent
        training_state.safetensors    optimizer moments + RNG states (tensors)
        state.json                    step, epoch, index in the epoch, optimizer hyper-parameters, scheduler,
                                      python/numpy RNG, configs, active loss terms, data description
    run.json                          model + train config, active loss terms, data, device, world size
    log.jsonl                         one line per step (loss terms, lr, samples/s) and per validation
    loss.png                          training loss and validation AbsRel / delta1 curves

No pickles: tensors go to safetensors, everything else to JSON. Exact resume: the order of the data is a function
of (seed, epoch) only (``DistributedSampler`` permutation; a resumed epoch skips the batches already done), every
random augmentation of a sample is a function of (seed, epoch, index) (:mod:`dlnet_cli.data`), the auto-mask
tie-break noise of step n is a function of (seed, n), and the optimizer, scheduler and RNG states are restored, so
an interrupted and resumed run ends with the same weights as an uninterrupted one (bit-identical on CPU).

SIGINT (Ctrl-C) and SIGTERM (``kill``) finish the current step, write a checkpoint and stop; a second Ctrl-C aborts.
``kill -9`` loses the steps since the last checkpoint (``--checkpoint-every``), nothing else.

Distributed: started by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment), each process trains on
``batch / world_size`` samples of a ``DistributedSampler`` shard with both networks in ``DistributedDataParallel``
(NCCL on GPUs, gloo on CPUs); rank 0 alone validates, logs and writes checkpoints; all ranks stop at the same step.
"""

from __future__ import annotations

import json
import random
import shutil
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader

from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.se3 import pose_from_axis_angle
from dlnet_cli.train.checkpoints import (
    STATE_FORMAT,
    STATE_VERSION,
    _write_checkpoint_dir,
    load_optimizer_state,
    optimizer_state,
    read_checkpoint_meta,
    rng_state,
    set_rng_state,
)
from dlnet_cli.train.curves import plot_curves
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.distributed import DistInfo, EpochSampler, _worker_init
from dlnet_cli.train.losses import LossWeights, total_loss
from dlnet_cli.train.progress import _progress


class _StopSignal:
    """SIGINT / SIGTERM -> a flag the loop checks after each step (second SIGINT: KeyboardInterrupt)."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _StopSignal:
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self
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


# --------------------------------------------------------------------------------------------- the trainer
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


class Trainer:
    """Holds the networks, optimizer, schedule and data position; :meth:`fit` runs the loop.

    Small pieces: :meth:`train_step` (one optimisation step on a batch), :meth:`evaluate` (validation metrics),
    :meth:`save_checkpoint` / :meth:`load_checkpoint`.
    """

    def __init__(
        self,
        model_cfg: ModelConfig,
        train_cfg: TrainConfig,
        dataset: SnippetDataset,
        out_dir: str | Path,
        val_dataset: SnippetDataset | None = None,
        device: str | torch.device = "cpu",
        workers: int = 0,
        info: DistInfo | None = None,
        progress: bool = False,
        keep: int = 2,
        val_max: int = 64,
        data_desc: dict[str, Any] | None = None,
    ):
        from dlnet_cli.models.build import build_depth_net, build_pose_net

        self.model_cfg = model_cfg
        self.cfg = train_cfg
        self.info = info or DistInfo()
        self.device = torch.device(device)
        self.out = Path(out_dir)
        self.dataset = dataset
        self.val_dataset = val_dataset
        self.workers = int(workers)
        self.progress = progress and self.info.is_main
        self.keep = keep
        self.val_max = val_max
        self.weights = LossWeights.from_train_config(train_cfg)
        if train_cfg.batch % self.info.world_size:
            raise DlnetError(f"--batch {train_cfg.batch} is not divisible by the {self.info.world_size} processes")
        self.local_batch = train_cfg.batch // self.info.world_size
        self.data_desc = dict(data_desc or {})
        self.data_desc["snippets"] = len(dataset)
        if train_cfg.amp not in ("none", "bf16"):
            raise DlnetError(f"unknown --amp {train_cfg.amp!r} (choose none or bf16)")

        torch.manual_seed(train_cfg.seed)
        np.random.seed(train_cfg.seed % 2**32)
        random.seed(train_cfg.seed)
        self.depth_net = build_depth_net(model_cfg).to(self.device)
        self.pose_net = build_pose_net(model_cfg).to(self.device)
        self.params = list(self.depth_net.parameters()) + list(self.pose_net.parameters())
        self.optimizer = torch.optim.Adam(self.params, lr=train_cfg.lr)
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=train_cfg.lr_step_epochs, gamma=train_cfg.lr_gamma
        )
        self.sampler = EpochSampler(dataset, self.info, train_cfg.seed, self.local_batch)
        if self.sampler.batches_per_epoch < 1:
            raise DlnetError(
                f"{len(dataset)} snippet(s) are fewer than one batch of {train_cfg.batch}: lower --batch or add data"
            )
        self.depth_ddp: nn.Module = self.depth_net
        self.pose_ddp: nn.Module = self.pose_net
        if self.info.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.depth_ddp = DDP(self.depth_net, device_ids=ids)
            self.pose_ddp = DDP(self.pose_net, device_ids=ids)
        self.step = 0
        self.epoch = 0
        self.batch_in_epoch = 0
        self.elapsed_s = 0.0
        self.last_val: dict[str, Any] | None = None
        self._loader: DataLoader | None = None

    # ------------------------------------------------------------------ pieces
    @property
    def steps_per_epoch(self) -> int:
        return self.sampler.batches_per_epoch

    def loader(self) -> DataLoader:
        if self._loader is None:
            self._loader = DataLoader(
                self.dataset,
                batch_size=self.local_batch,
                sampler=self.sampler,
                num_workers=self.workers,
                drop_last=True,
                pin_memory=self.device.type == "cuda",
                persistent_workers=self.workers > 0,
                worker_init_fn=_worker_init if self.workers > 0 else None,
                # spawn, not fork: a forked worker can inherit OpenCV's / OpenMP's thread-pool locks mid-use and
                # deadlock (seen with cv2 after a resume); spawned workers start clean (once: they are persistent)
                multiprocessing_context="spawn" if self.workers > 0 else None,
                generator=torch.Generator().manual_seed(self.cfg.seed),
                prefetch_factor=4 if self.workers > 0 else None,
            )
        return self._loader

    def _poses(self, inputs: torch.Tensor) -> list[torch.Tensor]:
        """Relative poses T_src_tgt (B,4,4) of frames t-1 and t+1 from the network inputs (B,3,3,H,W)."""
        B = inputs.shape[0]
        if self.model_cfg.pose_input == "snippet":
            out = self.pose_ddp(inputs.reshape(B, 9, *inputs.shape[-2:])).float()
            return [pose_from_axis_angle(out[:, i, :3], out[:, i, 3:]) for i in range(2)]
        # pairwise (Monodepth2): net(I_a, I_b) = T(a -> b); frames in temporal order, the previous one inverted
        pair = torch.cat([torch.cat([inputs[:, 0], inputs[:, 1]], 1), torch.cat([inputs[:, 1], inputs[:, 2]], 1)])
        out = self.pose_ddp(pair).float()[:, 0]
        prev = pose_from_axis_angle(out[:B, :3], out[:B, 3:], invert=True)
        nxt = pose_from_axis_angle(out[B:, :3], out[B:, 3:])
        return [prev, nxt]

    def _noise(self, B: int, H: int, W: int) -> torch.Tensor | None:
        if not self.weights.automask:
            return None
        g = torch.Generator().manual_seed(self.cfg.seed * 1_000_003 + self.step)
        return (torch.randn((B, 2, H, W), generator=g) * 1e-5).to(self.device)

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Forward both networks on a batch and return the paper's loss and its terms."""
        dev = self.device
        frames = batch["frames"].to(dev, non_blocking=True)
        inputs = batch["inputs"].to(dev, non_blocking=True)
        K = batch["K"].to(dev, non_blocking=True)
        B, _, _, H, W = frames.shape
        amp = torch.autocast(dev.type, dtype=torch.bfloat16, enabled=self.cfg.amp == "bf16")
        with amp:
            disps = self.depth_ddp(inputs[:, 1])
            poses = self._poses(inputs)
        disps = {s: d.float() for s, d in disps.items()}
        gt = has = None
        if self.weights.depth_supervision > 0:
            gt = batch["depth"].to(dev, non_blocking=True)
            has = batch["has_depth"].to(dev)
        return total_loss(
            disps, poses, frames, K, self.weights, self.model_cfg.min_depth, self.model_cfg.max_depth,
            gt_depth=gt, has_gt=has, noise=self._noise(B, H, W),
        )

    def train_step(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One optimisation step; returns the loss terms as floats."""
        self.depth_net.train()
        self.pose_net.train()
        loss, terms = self.compute_loss(batch)
        if not torch.isfinite(loss):
            raise DlnetError(f"the loss became {float(loss)} at step {self.step}: lower --lr")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {k: float(v) for k, v in terms.items()}

    @torch.no_grad()
    def evaluate(self) -> dict[str, Any] | None:
        """Median-scaled depth metrics of frame t on up to ``val_max`` evenly spaced validation snippets with GT
        (``metrics.evaluate_depth_frame``, no crop, depths capped at 80 m); None without validation data."""
        from dlnet_cli.evaluate.depth_metrics import DepthAccumulator, evaluate_depth_frame
        from dlnet_cli.inference.predictor import predict_depth

        ds = self.val_dataset
        if ds is None or not ds.has_depth:
            return None
        idx = [i for i, s in enumerate(ds.snippets) if ds.sources[s.source].has_depth]
        if len(idx) > self.val_max:
            idx = [idx[round(j * (len(idx) - 1) / (self.val_max - 1))] for j in range(self.val_max)]
        self.depth_net.eval()
        acc = DepthAccumulator()
        for start in range(0, len(idx), max(1, self.local_batch)):
            items = [ds[i] for i in idx[start : start + max(1, self.local_batch)]]
            x = torch.stack([it["frames"][1] for it in items]).to(self.device)
            with torch.no_grad():
                depth = predict_depth(self.depth_net, self.model_cfg, x, amp_bf16=self.cfg.amp == "bf16")
            for it, d in zip(items, depth.cpu().numpy(), strict=True):
                gt = it["depth"][0].numpy()
                try:
                    acc.add(str(int(it["index"])), evaluate_depth_frame(gt, d[0], protocol="none"))
                except DlnetError:
                    continue  # a frame without valid GT pixels
        if not len(acc):
            return None
        return acc.summary()

    # ------------------------------------------------------------------ checkpoints
    def _state_meta(self) -> dict[str, Any]:
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "steps_per_epoch": self.steps_per_epoch,
            "elapsed_s": self.elapsed_s,
            "model_config": self.model_cfg.to_dict(),
            "train_config": self.cfg.to_dict(),
            "loss_terms": self.weights.active_terms(),
            "data": self.data_desc,
            "world_size": self.info.world_size,
        }

    def save_checkpoint(self) -> Path:
        """Write ``checkpoints/step-N`` (weights + state) and update ``weights.safetensors`` (rank 0 only)."""
        from safetensors.torch import save_file

        from dlnet_cli.io.atomic import atomic_path, write_json
        from dlnet_cli.models.weights import save_weights

        final = self.out / "checkpoints" / f"step-{self.step:08d}"
        if not self.info.is_main:
            return final
        meta = self._state_meta()
        wmeta = {
            "train_config": json.dumps(self.cfg.to_dict(), sort_keys=True),
            "loss_terms": ",".join(self.weights.active_terms()),
            "step": str(self.step),
            "epoch": str(self.epoch),
            "trained_with": "dlnet train",
        }

        def write(tmp: Path) -> None:
            save_weights(tmp / "weights.safetensors", self.model_cfg, self.depth_net, self.pose_net, wmeta)
            t_opt, m_opt = optimizer_state(self.optimizer)
            t_rng, m_rng = rng_state()
            save_file({**t_opt, **t_rng}, str(tmp / "training_state.safetensors"))
            meta["optimizer"] = m_opt
            meta["scheduler"] = self.scheduler.state_dict()
            meta["rng"] = m_rng
            write_json(tmp / "state.json", meta)

        final.parent.mkdir(parents=True, exist_ok=True)
        _write_checkpoint_dir(final, write)
        with atomic_path(self.out / "weights.safetensors") as tmp:
            shutil.copyfile(final / "weights.safetensors", tmp)
        old = sorted(p for p in final.parent.glob("step-*") if p != final)
        for p in old[: max(0, len(old) - (self.keep - 1))]:
            shutil.rmtree(p, ignore_errors=True)
        if (self.out / "log.jsonl").is_file():
            try:
                plot_curves(self.out / "log.jsonl", self.out / "loss.png")
            except Exception as exc:  # a plot must never cost a checkpoint
                print(f"dlnet: warning: loss curve not written: {exc}")
        return final

    def load_networks(self, init) -> None:
        """Start a new run from the networks of a loaded weights file (``--init``; the pose net stays freshly
        initialised when the file has none). Optimizer, schedule and step start anew."""
        self.depth_net.load_state_dict(init.depth_net.state_dict(), strict=True)
        if init.pose_net is not None:
            self.pose_net.load_state_dict(init.pose_net.state_dict(), strict=True)
        self.data_desc["init"] = {"path": str(init.path), "sha256": init.sha256, "pose": init.pose_net is not None}

    def load_checkpoint(self, ckpt: str | Path) -> None:
        """Restore weights, optimizer, scheduler, RNG states and data position from a checkpoint folder."""
        from safetensors.torch import load_file

        ckpt = Path(ckpt)
        meta = read_checkpoint_meta(ckpt)
        w = load_file(str(ckpt / "weights.safetensors"))
        for prefix, net in (("depth.", self.depth_net), ("pose.", self.pose_net)):
            net.load_state_dict({k[len(prefix) :]: v for k, v in w.items() if k.startswith(prefix)}, strict=True)
        st = load_file(str(ckpt / "training_state.safetensors"), device="cpu")
        load_optimizer_state(self.optimizer, {k: v.to(self.device) if k.endswith(("exp_avg", "exp_avg_sq")) else v
                                              for k, v in st.items()}, meta["optimizer"])
        self.scheduler.load_state_dict(meta["scheduler"])
        set_rng_state(st, meta["rng"])
        self.step = int(meta["step"])
        self.epoch = int(meta["epoch"])
        self.batch_in_epoch = int(meta["batch_in_epoch"])
        self.elapsed_s = float(meta.get("elapsed_s", 0.0))
        if int(meta.get("steps_per_epoch", self.steps_per_epoch)) != self.steps_per_epoch:
            raise DlnetError(
                f"--resume {ckpt}: {meta['steps_per_epoch']} steps per epoch in the checkpoint, {self.steps_per_epoch} "
                "now (another --batch, data or number of processes)"
            )

    # ------------------------------------------------------------------ the loop
    def _log(self, record: dict[str, Any]) -> None:
        if not self.info.is_main:
            return
        with (self.out / "log.jsonl").open("a") as f:
            f.write(json.dumps(record) + "\n")

    def _trim_log(self) -> None:
        """Drop log lines written after the checkpoint we resume from (an interrupted run went further)."""
        p = self.out / "log.jsonl"
        if not self.info.is_main or not p.is_file():
            return
        keep = []
        for line in p.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            if r.get("step", 0) <= self.step:
                keep.append(line)
        from dlnet_cli.io.atomic import write_text

        write_text(p, "".join(x + "\n" for x in keep))

    def _agree(self, flag: bool) -> bool:
        """True on every rank if it is True on any (so that all processes stop at the same step)."""
        if not self.info.distributed:
            return flag
        t = torch.tensor([1.0 if flag else 0.0], device=self.device if self.device.type == "cuda" else "cpu")
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item() > 0)

    def _validate(self, history: list[dict[str, Any]]) -> None:
        if self.info.is_main:
            val = self.evaluate()
            if val is not None:
                self.last_val = val
                rec = {"step": self.step, "epoch": self.epoch, "val": val}
                history.append(rec)
                self._log(rec)
        if self.info.distributed:
            dist.barrier()

    def write_run_info(self, extra: dict[str, Any] | None = None) -> None:
        from dlnet_cli.io.atomic import write_json

        if self.info.is_main:
            info = {
                "model_config": self.model_cfg.to_dict(),
                "train_config": self.cfg.to_dict(),
                "loss_terms": self.weights.active_terms(),
                "data": self.data_desc,
                "device": str(self.device),
                "world_size": self.info.world_size,
                "steps_per_epoch": self.steps_per_epoch,
                **(extra or {}),
            }
            write_json(self.out / "run.json", info)

    def fit(self, on_step: Callable[[Trainer, dict[str, float]], None] | None = None) -> FitResult:
        """Train until the epochs are done, ``max_steps``, the time budget, or a signal; checkpoint and return.

        on_step: called after each step (tests use it to simulate an interruption by raising ``KeyboardInterrupt``
        or setting ``trainer.stop_reason``).
        """
        cfg = self.cfg
        if self.info.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            self._trim_log()
            self.write_run_info()
        if self.info.distributed:
            dist.barrier()
        history: list[dict[str, Any]] = []
        if self.step == 0 and self.epoch == 0:
            self._validate(history)  # the "before" point of the validation curve
        start = t_begin = time.monotonic()
        t_last, n_last = time.monotonic(), 0
        sps = 0.0
        reason = "finished"
        ckpt: Path | None = None
        self.stop_reason: str | None = None
        budget_s = cfg.time_budget_min * 60 if cfg.time_budget_min else None
        total_steps = cfg.epochs * self.steps_per_epoch
        if cfg.max_steps is not None:
            total_steps = min(total_steps, cfg.max_steps)
        last_saved = -1
        with _StopSignal() as signals, _progress(self.progress, total_steps, self.step) as bar:
            while self.epoch < cfg.epochs and reason == "finished":
                if cfg.max_steps is not None and self.step >= cfg.max_steps:
                    reason = "max_steps"
                    break
                self.sampler.set_epoch(self.epoch)
                self.sampler.start_batch = self.batch_in_epoch
                batches = iter(self.loader())
                while True:
                    try:
                        batch = next(batches)
                    except StopIteration:
                        break
                    except RuntimeError:
                        if not signals.reason:
                            raise
                        reason = signals.reason  # a worker went down with the same signal: checkpoint and stop
                        self._loader = None
                        break
                    terms = self.train_step(batch)
                    self.step += 1
                    self.batch_in_epoch += 1
                    n_last += self.local_batch * self.info.world_size
                    now = time.monotonic()
                    if now - t_last >= 2.0 or sps == 0.0:
                        sps = n_last / max(now - t_last, 1e-9)
                        t_last, n_last = now, 0
                    rec = {
                        "step": self.step,
                        "epoch": self.epoch,
                        "lr": self.optimizer.param_groups[0]["lr"],
                        "loss": terms.pop("total"),
                        **terms,
                        "samples_per_s": round(sps, 3),
                        "time_s": round(self.elapsed_s + now - start, 2),
                    }
                    self._log(rec)
                    bar(self.step, rec["loss"], sps)
                    if self.batch_in_epoch >= self.steps_per_epoch:
                        self.epoch += 1
                        self.batch_in_epoch = 0
                        self.scheduler.step()
                        self._validate(history)
                    elif cfg.val_every and self.step % cfg.val_every == 0:
                        self._validate(history)
                    if on_step is not None:
                        on_step(self, rec)
                    stop = None
                    if signals.reason or self.stop_reason:
                        stop = signals.reason or self.stop_reason
                    elif cfg.max_steps is not None and self.step >= cfg.max_steps:
                        stop = "max_steps"
                    elif budget_s is not None and time.monotonic() - t_begin >= budget_s:
                        stop = "time_budget"
                    if self._agree(stop is not None):
                        reason = stop or "stopped_by_other_rank"
                    if cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0 and reason == "finished":
                        self.elapsed_s += time.monotonic() - start
                        start = time.monotonic()
                        ckpt = self.save_checkpoint()
                        last_saved = self.step
                    if reason != "finished":
                        break
            self.elapsed_s += time.monotonic() - start
            if last_saved != self.step:
                ckpt = self.save_checkpoint()
            else:
                ckpt = self.out / "checkpoints" / f"step-{self.step:08d}"
        if self.info.is_main and (self.out / "log.jsonl").is_file():
            try:
                plot_curves(self.out / "log.jsonl", self.out / "loss.png")
            except Exception as exc:
                print(f"dlnet: warning: loss curve not written: {exc}")
        if self.info.distributed:
            dist.barrier()
        return FitResult(self.step, self.epoch, reason, ckpt, self.last_val, sps, history, self.info.rank)















"""The trainer of ``dlnet train``: the networks, the optimizer and schedule, the data position, one step.

Recipe (the paper's defaults in :class:`~dlnet_cli.config.TrainConfig`): Adam (lr 1e-4, default betas), the learning
rate x0.1 every 15 epochs (``StepLR`` stepped per epoch), 25 epochs, batch 12; the loss of
:mod:`dlnet_cli.train.losses` on 3-frame snippets (:mod:`dlnet_cli.train.dataset`), optionally with the network
forward passes autocast to bf16 (``amp``; the losses stay float32).

:class:`Trainer` holds the state and its pieces: :meth:`~Trainer.train_step`, :meth:`~Trainer.evaluate`
(validation), :meth:`~Trainer.save_checkpoint` / :meth:`~Trainer.load_checkpoint`
(:mod:`~dlnet_cli.train.checkpoints`); :meth:`~Trainer.fit` runs the loop (:mod:`~dlnet_cli.train.loop`). With
several processes (:mod:`~dlnet_cli.train.distributed`) both networks are wrapped in ``DistributedDataParallel``.
"""

from __future__ import annotations

import json
import random
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.se3 import pose_from_axis_angle
from dlnet_cli.train.checkpoints import (
    STATE_FORMAT,
    STATE_VERSION,
    prune_checkpoints,
    read_checkpoint,
    write_checkpoint,
)
from dlnet_cli.train.curves import update_plot
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.distributed import DistInfo, EpochSampler
from dlnet_cli.train.loader import make_loader, shutdown_workers
from dlnet_cli.train.loop import FitLoop, FitResult
from dlnet_cli.train.losses import LossWeights, photometric_weight, total_loss

#: ``Trainer.extra_loss(batch, disps, poses) -> (loss, terms)``: see :meth:`Trainer.compute_loss`
ExtraLoss = Callable[[dict[str, torch.Tensor], dict[int, torch.Tensor], list[torch.Tensor]],
                     tuple[torch.Tensor, dict[str, torch.Tensor]]]  # fmt: skip

__all__ = ["FitResult", "Trainer"]


class Trainer:
    """Holds the networks, optimizer, schedule and data position; :meth:`fit` runs the loop.

    Small pieces: :meth:`train_step` (one optimisation step on a batch), :meth:`evaluate` (validation metrics),
    :meth:`save_checkpoint` / :meth:`load_checkpoint`.

    ``extra_loss`` (default None): an optional hook ``(batch, disps, poses) -> (loss, terms)`` that
    :meth:`compute_loss` calls on every step (e.g. the adaptation code's extra terms); see there.
    """

    extra_loss: ExtraLoss | None = None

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
        self.stop_reason: str | None = None  # set (e.g. by an on_step callback) to stop after the current step
        self._loader: DataLoader | None = None

    # ------------------------------------------------------------------ pieces
    @property
    def steps_per_epoch(self) -> int:
        """Batches per epoch (of this process's shard)."""
        return self.sampler.batches_per_epoch

    def loader(self) -> DataLoader:
        """The training DataLoader (made on first use; its workers live until :meth:`release_loader`)."""
        if self._loader is None:
            self._loader = make_loader(self.dataset, self.sampler, self.local_batch, self.workers, self.cfg.seed,
                                       pin_memory=self.device.type == "cuda")
        return self._loader

    def release_loader(self) -> None:
        """Stop the DataLoader's worker processes now (:meth:`fit` does on return; see :mod:`~dlnet_cli.train.loader`
        for why this cannot be left to the garbage collector)."""
        loader, self._loader = self._loader, None
        shutdown_workers(loader)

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
        """The auto-mask tie-break noise of this step (a function of (seed, step): exact resume)."""
        if not self.weights.automask:
            return None
        g = torch.Generator().manual_seed(self.cfg.seed * 1_000_003 + self.step)
        return (torch.randn((B, 2, H, W), generator=g) * 1e-5).to(self.device)

    def _loss_masks(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(sky (B,1,H,W) bool or None, photometric weight (B,1,H,W) or None) of a batch on the device.

        Sky: ``batch["sky"]`` of the samples with ``has_sky`` (needs ``sky_supervision`` > 0). Weight:
        :func:`~dlnet_cli.train.losses.photometric_weight` of the target frame's ``batch["moving"][:, 1]`` (when a
        sample ``has_moving``) and of ``batch["loss_mask"]`` (when given).
        """
        dev = self.device
        sky = None
        if self.weights.sky_supervision > 0 and "sky" in batch:
            sky = batch["sky"].to(dev, non_blocking=True).bool()
            if "has_sky" in batch:
                sky = sky & batch["has_sky"].to(dev).view(-1, 1, 1, 1)
        if not self.weights.photometric:
            return sky, None
        moving = batch.get("moving")
        if moving is not None and "has_moving" in batch and not bool(batch["has_moving"].any()):
            moving = None
        loss_mask = batch.get("loss_mask")
        weight = photometric_weight(
            None if moving is None else moving[:, 1].to(dev, non_blocking=True),
            None if loss_mask is None else loss_mask.to(dev, non_blocking=True),
        )
        return sky, weight

    def compute_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Forward the networks on a batch and return the loss and its terms
        (:func:`~dlnet_cli.train.losses.total_loss`).

        Batch keys read: ``frames``, ``inputs``, ``K``, ``depth`` / ``has_depth`` (depth supervision), ``sky`` /
        ``has_sky`` (sky supervision), ``moving`` / ``has_moving`` (moving pixels of the target frame leave the
        photometric term) and the optional hook ``loss_mask`` (B,1,H,W) in [0,1], multiplied into the photometric
        term's per-pixel weight (0 = ignore the pixel). With ``photometric`` off the pose net is not run (``poses``
        is ``[]``). Then :attr:`extra_loss`, when set, is called as ``extra_loss(batch, disps, poses)``
        (``disps``: scale -> (B,1,h,w) float32 sigmoid disparity with gradients; ``poses``: the 2 poses T_src_tgt
        (B,4,4) of frames t-1, t+1); its loss is added to the total and its terms (detached) are reported with the
        others (``extra`` = its loss).
        """
        dev = self.device
        photometric = self.weights.photometric
        frames = batch["frames"].to(dev, non_blocking=True)
        inputs = batch["inputs"] if photometric else batch["inputs"][:, 1:2]
        inputs = inputs.to(dev, non_blocking=True)
        K = batch["K"].to(dev, non_blocking=True)
        B, _, _, H, W = frames.shape
        amp = torch.autocast(dev.type, dtype=torch.bfloat16, enabled=self.cfg.amp == "bf16")
        with amp:
            disps = self.depth_ddp(inputs[:, 1] if photometric else inputs[:, 0])
            poses = self._poses(inputs) if photometric else []
        disps = {s: d.float() for s, d in disps.items()}
        gt = has = None
        if self.weights.depth_supervision > 0:
            gt = batch["depth"].to(dev, non_blocking=True)
            has = batch["has_depth"].to(dev)
        sky, weight = self._loss_masks(batch)
        loss, terms = total_loss(
            disps, poses, frames, K, self.weights, self.model_cfg.min_depth, self.model_cfg.max_depth,
            gt_depth=gt, has_gt=has, noise=self._noise(B, H, W) if photometric else None, sky=sky, photo_mask=weight,
        )  # fmt: skip
        if self.extra_loss is not None:
            extra, extra_terms = self.extra_loss(batch, disps, poses)
            loss = loss + extra
            terms.update({k: v.detach() for k, v in extra_terms.items()})
            terms["extra"] = extra.detach()
            terms["total"] = loss.detach()
        return loss, terms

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
        (:func:`~dlnet_cli.evaluate.depth_metrics.evaluate_depth_frame`, no crop, depths capped at 80 m); None
        without validation data."""
        from dlnet_cli.evaluate.depth_metrics import DepthAccumulator, evaluate_depth_frame
        from dlnet_cli.inference.predictor import predict_depth

        ds = self.val_dataset
        if ds is None or not ds.has_depth:
            return None
        idx = [i for i, s in enumerate(ds.snippets) if ds.sequences[s.sequence].has_depth]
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
        """Write ``checkpoints/step-N`` (weights + state), update ``weights.safetensors`` and ``loss.png``, keep the
        last ``keep`` checkpoints (rank 0 only; every rank returns the folder)."""
        from dlnet_cli.io.atomic import atomic_path

        final = self.out / "checkpoints" / f"step-{self.step:08d}"
        if not self.info.is_main:
            return final
        wmeta = {
            "train_config": json.dumps(self.cfg.to_dict(), sort_keys=True),
            "loss_terms": ",".join(self.weights.active_terms()),
            "step": str(self.step),
            "epoch": str(self.epoch),
            "trained_with": "dlnet train",
        }
        write_checkpoint(final, self.model_cfg, (self.depth_net, self.pose_net), self.optimizer, self.scheduler,
                         self._state_meta(), wmeta)
        with atomic_path(self.out / "weights.safetensors") as tmp:
            shutil.copyfile(final / "weights.safetensors", tmp)
        prune_checkpoints(final, self.keep)
        update_plot(self.out / "log.jsonl", self.out / "loss.png")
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
        ckpt = Path(ckpt)
        meta = read_checkpoint(ckpt, (self.depth_net, self.pose_net), self.optimizer, self.scheduler, self.device)
        self.step = int(meta["step"])
        self.epoch = int(meta["epoch"])
        self.batch_in_epoch = int(meta["batch_in_epoch"])
        self.elapsed_s = float(meta.get("elapsed_s", 0.0))
        if int(meta.get("steps_per_epoch", self.steps_per_epoch)) != self.steps_per_epoch:
            raise DlnetError(
                f"--resume {ckpt}: {meta['steps_per_epoch']} steps per epoch in the checkpoint, {self.steps_per_epoch} "
                "now (another --batch, data or number of processes)"
            )

    def write_run_info(self, extra: dict[str, Any] | None = None) -> None:
        """Write ``run.json`` (configs, loss terms, data, device, world size; rank 0 only)."""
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

    # ------------------------------------------------------------------ the loop
    def fit(self, on_step: Callable[[Trainer, dict[str, float]], None] | None = None) -> FitResult:
        """Train until the epochs are done, ``max_steps``, the time budget, or a signal; checkpoint and return
        (:class:`~dlnet_cli.train.loop.FitLoop`). The DataLoader workers are stopped when fit returns or raises.

        on_step: called after each step (tests use it to simulate an interruption by raising ``KeyboardInterrupt``
        or setting ``trainer.stop_reason``).
        """
        return FitLoop(self, on_step).run()

"""``dlnet train`` as one call (:func:`run_training`): check the request, open the data, new run / ``--resume`` /
``--init``, train.

Nothing is written before every check has passed. Run folder (``--out``, default ``runs/train``)::

    weights.safetensors               latest weights (dlnet weights format: every command loads it)
    checkpoints/step-00000500/        one folder per checkpoint, the last two kept (see dlnet_cli.train.checkpoints)
    run.json                          model + train config, active loss terms, data, device, world size
    log.jsonl                         one line per step (loss terms, lr, samples/s) and per validation
    loss.png                          training loss and validation AbsRel / delta1 curves

``--resume`` continues the latest checkpoint of a run folder (or the given checkpoint folder) with its configs; only
the options of :data:`~dlnet_cli.train.checkpoints.RESUMABLE` may change. Without DATA it trains on the data the run
recorded (paths made absolute, frame ranges, ``--intrinsics``, validation sequences): :func:`recorded_data`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch.distributed as dist

from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.train.checkpoints import check_resume, find_checkpoint, read_checkpoint_meta, resolve_resume_configs
from dlnet_cli.train.distributed import init_distributed, pick_device
from dlnet_cli.train.trainer import FitResult, Trainer
from dlnet_cli.train.video_priors import attach_priors


@dataclass
class TrainRequest:
    """Everything ``dlnet train`` parsed. ``train`` / ``model``: explicitly given TrainConfig / ModelConfig fields
    (the rest: paper defaults for a new run, the checkpoint's values with ``resume``)."""

    data: list[str]
    out: Path | None = None
    intrinsics: Path | None = None
    kitti_root: Path | None = None
    split: Path | None = None
    val: list[str] = field(default_factory=list)
    frames: tuple[int, int] | None = None
    val_frames: tuple[int, int] | None = None
    resume: Path | None = None
    init: Path | None = None  # a new run starting from this weights file's networks (fine-tuning)
    device: str = "auto"
    workers: int = 0
    progress: bool = True
    train: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] = field(default_factory=dict)


DEFAULT_OUT = Path("runs/train")


def _has_run(out: Path) -> bool:
    return (out / "checkpoints").is_dir() and any((out / "checkpoints").glob("step-*"))


def build_training_data(req: TrainRequest, model_cfg: ModelConfig, train_cfg: TrainConfig):
    """(train dataset, validation dataset or None, data description) for a request."""
    from dlnet_cli.train.dataset import build_dataset, kitti_dataset

    size = (model_cfg.width, model_cfg.height)
    if req.kitti_root is not None or req.split is not None:
        if req.kitti_root is None or req.split is None:
            raise DlnetError("KITTI training needs both --kitti-root and --split")
        if req.data:
            raise DlnetError("give either DATA paths or --kitti-root/--split, not both")
        ds = kitti_dataset(req.kitti_root, req.split, size, train_cfg.frame_stride, train_cfg.augment, train_cfg.seed)
        desc: dict[str, Any] = {"kitti_root": str(req.kitti_root.resolve()), "split": str(req.split.resolve())}
    else:
        if not req.data:
            raise DlnetError("no training data: pass videos, image folders or synth drives, or --kitti-root/--split")
        ds = build_dataset(
            req.data, size, req.intrinsics, train_cfg.frame_stride, train_cfg.augment, train_cfg.seed,
            train_cfg.static_threshold or None, req.frames,
        )
        # absolute, not resolved: a symlinked clip keeps the K.txt beside the link
        desc = {"paths": [os.path.abspath(p) for p in req.data], "frames": list(req.frames) if req.frames else None,
                "intrinsics": str(req.intrinsics.resolve()) if req.intrinsics is not None else None}
    if train_cfg.depth_supervision > 0 and not ds.has_depth:
        raise DlnetError("--depth-supervision needs training data with ground-truth depth (synth drives, 7-Scenes)")
    val = None
    if req.val:
        val = build_dataset(req.val, size, req.intrinsics, train_cfg.frame_stride, False, train_cfg.seed, None,
                            req.val_frames)
        if not val.has_depth:
            raise DlnetError("--val data has no ground-truth depth (use synth drives or 7-Scenes folders)")
        desc["val"] = {"paths": [os.path.abspath(p) for p in req.val],
                       "frames": list(req.val_frames) if req.val_frames else None}
    return ds, val, desc


def recorded_data(req: TrainRequest, ckpt: Path) -> TrainRequest:
    """``req`` with the data that the checkpoint's run recorded, when it names none itself (``--resume`` without
    DATA or ``--kitti-root/--split``): training paths or KITTI root + split, frame ranges, ``--intrinsics`` and, unless
    ``--val`` is given, the validation sequences. A run recorded before paths were made absolute resolves its relative
    paths against the current folder."""
    if req.data or req.kitti_root is not None or req.split is not None:
        return req
    d = read_checkpoint_meta(ckpt).get("data") or {}
    val = d.get("val") or {}
    frames, val_frames = d.get("frames"), val.get("frames")

    def path(key: str) -> Path | None:
        return Path(d[key]) if d.get(key) else None

    if not req.val:
        req = dataclasses.replace(req, val=list(val.get("paths") or []),
                                  val_frames=tuple(val_frames) if val_frames else req.val_frames)
    return dataclasses.replace(
        req, data=list(d.get("paths") or []), kitti_root=path("kitti_root"), split=path("split"),
        frames=req.frames if req.frames is not None or not frames else tuple(frames),
        intrinsics=req.intrinsics or path("intrinsics"),
    )


def load_init_weights(path: Path, model_overrides: dict[str, Any]):
    """The weights file of ``--init``; its model config is the run's, so explicit model options must agree."""
    from dlnet_cli.models.weights import load_weights

    init = load_weights(path)
    cfg = init.cfg.to_dict()
    differ = {k: (v, cfg.get(k)) for k, v in model_overrides.items() if k in cfg and cfg[k] != v}
    if differ:
        what = ", ".join(f"{k}={v[0]!r} (file: {v[1]!r})" for k, v in differ.items())
        raise DlnetError(f"--init {path} holds another model than asked for: {what}")
    return init


def run_training(req: TrainRequest) -> FitResult:
    """Validate the request (nothing is written before every check passed), build data and networks, train."""
    from dlnet_cli.models.build import validate_config

    if req.resume is not None and req.init is not None:
        raise DlnetError("--init starts a new run and --resume continues one: give only one of them")
    info = init_distributed()
    ckpt = None
    if req.resume is not None:
        ckpt = find_checkpoint(req.resume)
        req = recorded_data(req, ckpt)
        model_cfg, train_cfg = resolve_resume_configs(ckpt, req.train, req.model)
        run_dir = ckpt.parent.parent if ckpt.parent.name == "checkpoints" else Path(req.resume)
        out = req.out or run_dir
        if out.resolve() != run_dir.resolve() and _has_run(out):
            raise DlnetError(f"--out {out} already holds a training run; choose another --out")
    else:
        init = load_init_weights(req.init, req.model) if req.init is not None else None
        try:
            model_cfg = init.cfg if init is not None else ModelConfig.from_dict(req.model)
            train_cfg = TrainConfig.from_dict(req.train)
        except TypeError as exc:
            raise DlnetError(f"bad configuration: {exc}") from None
        out = req.out or DEFAULT_OUT
        if _has_run(out):
            raise DlnetError(f"--out {out} already holds a training run: continue it with --resume {out} "
                             "or choose another --out")
    validate_config(model_cfg)
    if train_cfg.batch < 1 or train_cfg.epochs < 1 or train_cfg.lr <= 0:
        raise DlnetError("--batch and --epochs must be >= 1 and --lr > 0")
    ds, val, desc = build_training_data(req, model_cfg, train_cfg)
    if ckpt is not None:
        check_resume(ckpt, model_cfg, train_cfg, len(ds))
    device = pick_device(req.device, info)
    trainer = Trainer(model_cfg, train_cfg, ds, out, val, device, req.workers, info, req.progress, data_desc=desc)
    if ckpt is not None:
        trainer.load_checkpoint(ckpt)
    elif init is not None:
        trainer.load_networks(init)
    priors = attach_priors(trainer, out, resume=ckpt is not None)  # --frozen-mask, --sparse-depth: real clips
    if priors:
        trainer.data_desc["priors"] = priors
    try:
        return trainer.fit()
    finally:
        if info.distributed and dist.is_initialized():
            dist.destroy_process_group()

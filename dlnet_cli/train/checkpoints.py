"""Checkpoints: the full training state, written without pickles, restored for an exact ``--resume``.

A checkpoint is a folder ``checkpoints/step-00000500/`` of the run (the last ``keep`` are kept), written as a temp
folder and renamed, so a checkpoint is either complete or absent::

    weights.safetensors           the networks (dlnet weights format; also copied to the run's weights.safetensors)
    training_state.safetensors    optimizer moments + RNG states (tensors)
    state.json                    step, epoch, index in the epoch, optimizer hyper-parameters, scheduler,
                                  python/numpy RNG, configs, active loss terms, data description

No pickles: tensors go to safetensors, everything else to JSON. Exact resume: the order of the data is a function
of (seed, epoch) only (:class:`~dlnet_cli.train.distributed.EpochSampler`; a resumed epoch skips the batches already
done), every random augmentation of a sample is a function of (seed, epoch, index)
(:class:`~dlnet_cli.train.dataset.SnippetDataset`), the auto-mask tie-break noise of step n is a function of
(seed, n), and the optimizer, scheduler and RNG states are restored, so an interrupted and resumed run ends with the
same weights as an uninterrupted one (bit-identical on CPU). A resume must use the same model, recipe and amount of
data (:func:`check_resume`); only the fields of :data:`RESUMABLE` may change.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dlnet_cli.config import ModelConfig, TrainConfig
from dlnet_cli.errors import DlnetError

STATE_FORMAT = "dlnet-train-state"
STATE_VERSION = 1

#: train-config fields that may change when resuming (they do not change what a step computes)
RESUMABLE = {"max_steps", "time_budget_min", "checkpoint_every", "epochs", "val_every"}


# --------------------------------------------------------------------------------------------- state (no pickles)
def rng_state() -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """RNG states of python, numpy, torch (CPU and CUDA) as (tensors, json)."""
    tensors = {"rng.torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"rng.cuda.{i}"] = s
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    tensors["rng.numpy.keys"] = torch.from_numpy(np.asarray(keys, dtype=np.int64))
    py = random.getstate()
    meta = {
        "numpy": {"kind": kind, "pos": int(pos), "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
        "python": [py[0], list(py[1]), py[2]],
    }
    return tensors, meta


def set_rng_state(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(tensors["rng.torch"])
    cuda = [tensors[k] for k in sorted(k for k in tensors if k.startswith("rng.cuda."))]
    if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda)
    n = meta["numpy"]
    keys = tensors["rng.numpy.keys"].numpy().astype(np.uint32)
    np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["cached_gaussian"]))
    p = meta["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))


def optimizer_state(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Adam's state dict split into tensors (moments, step counts) and JSON (hyper-parameters)."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if isinstance(v, torch.Tensor):
                tensors[f"optim.{pid}.{k}"] = v.detach().to("cpu").contiguous().clone()
            else:
                scalars.setdefault(str(pid), {})[k] = v
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in sd["param_groups"]]
    return tensors, {"param_groups": groups, "scalars": scalars}


def load_optimizer_state(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Restore what :func:`optimizer_state` returned into an optimizer over the same parameters."""
    state: dict[int, dict[str, Any]] = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, pid, key = k.split(".", 2)
            state.setdefault(int(pid), {})[key] = v
    for pid, st in meta.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(st)
    groups = []
    for g in meta["param_groups"]:
        g = dict(g)
        if "betas" in g:
            g["betas"] = tuple(g["betas"])
        groups.append(g)
    opt.load_state_dict({"state": state, "param_groups": groups})


# --------------------------------------------------------------------------------------------- checkpoint folders
def write_checkpoint(
    final: Path,
    model_cfg: ModelConfig,
    nets: tuple[torch.nn.Module, torch.nn.Module],
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    meta: dict[str, Any],
    weights_meta: dict[str, str],
) -> None:
    """Write the checkpoint folder ``final``: the (depth, pose) networks with ``weights_meta``, the optimizer and RNG
    states, and ``meta`` (step, configs, ...) completed with the optimizer, scheduler and RNG entries."""
    from safetensors.torch import save_file

    from dlnet_cli.io.atomic import write_json
    from dlnet_cli.models.weights import save_weights

    def write(tmp: Path) -> None:
        save_weights(tmp / "weights.safetensors", model_cfg, nets[0], nets[1], weights_meta)
        t_opt, m_opt = optimizer_state(optimizer)
        t_rng, m_rng = rng_state()
        save_file({**t_opt, **t_rng}, str(tmp / "training_state.safetensors"))
        write_json(tmp / "state.json", {**meta, "optimizer": m_opt, "scheduler": scheduler.state_dict(), "rng": m_rng})

    final.parent.mkdir(parents=True, exist_ok=True)
    _write_checkpoint_dir(final, write)


def prune_checkpoints(latest: Path, keep: int) -> None:
    """Delete the oldest ``step-*`` folders beside ``latest`` so that ``keep`` remain (``latest`` always does)."""
    old = sorted(p for p in latest.parent.glob("step-*") if p != latest)
    for p in old[: max(0, len(old) - (keep - 1))]:
        shutil.rmtree(p, ignore_errors=True)


def read_checkpoint(
    ckpt: Path,
    nets: tuple[torch.nn.Module, torch.nn.Module],
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    device: torch.device,
) -> dict[str, Any]:
    """Load a checkpoint's (depth, pose) weights, optimizer (moments onto ``device``), scheduler and RNG states;
    return its ``state.json``."""
    from safetensors.torch import load_file

    meta = read_checkpoint_meta(ckpt)
    w = load_file(str(ckpt / "weights.safetensors"))
    for prefix, net in zip(("depth.", "pose."), nets, strict=True):
        net.load_state_dict({k[len(prefix) :]: v for k, v in w.items() if k.startswith(prefix)}, strict=True)
    st = load_file(str(ckpt / "training_state.safetensors"), device="cpu")
    moments = {k: v.to(device) if k.endswith(("exp_avg", "exp_avg_sq")) else v for k, v in st.items()}
    load_optimizer_state(optimizer, moments, meta["optimizer"])
    scheduler.load_state_dict(meta["scheduler"])
    set_rng_state(st, meta["rng"])
    return meta


def find_checkpoint(path: str | Path) -> Path:
    """A checkpoint folder: ``path`` itself, or the latest ``checkpoints/step-*`` of a run folder."""
    path = Path(path)
    if (path / "state.json").is_file():
        return path
    ckpts = sorted((path / "checkpoints").glob("step-*")) if (path / "checkpoints").is_dir() else []
    ckpts = [c for c in ckpts if (c / "state.json").is_file()]
    if not ckpts:
        raise DlnetError(f"--resume {path}: no checkpoint found (expected a run folder with checkpoints/step-*)")
    return ckpts[-1]


def read_checkpoint_meta(ckpt: Path) -> dict[str, Any]:
    """``state.json`` of a checkpoint folder (DlnetError when unreadable or not a training checkpoint)."""
    try:
        meta = json.loads((ckpt / "state.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DlnetError(f"--resume {ckpt}: unreadable state.json ({exc})") from None
    if meta.get("format") != STATE_FORMAT:
        raise DlnetError(f"--resume {ckpt}: not a dlnet training checkpoint")
    return meta


def check_resume(
    ckpt: Path, model_cfg: ModelConfig, train_cfg: TrainConfig, n_snippets: int | None = None
) -> dict[str, Any]:
    """DlnetError (one line) unless the checkpoint was made with the same model, recipe and amount of data."""
    meta = read_checkpoint_meta(ckpt)
    saved_model = ModelConfig.from_dict(meta["model_config"])
    if saved_model != model_cfg:
        a, b = saved_model.to_dict(), model_cfg.to_dict()
        diff = ", ".join(f"{k} {a[k]!r} vs {b[k]!r}" for k in a if a[k] != b.get(k))
        raise DlnetError(f"--resume {ckpt}: the checkpoint has another model config ({diff}); use another --out")
    defaults = TrainConfig().to_dict()
    saved_train = {**defaults, **meta["train_config"]}  # fields added since the checkpoint: their defaults
    now = train_cfg.to_dict()
    diff = [k for k in now if k not in RESUMABLE and saved_train.get(k) != now[k]]
    if diff:
        parts = ", ".join(f"{k} {saved_train.get(k)!r} vs {now[k]!r}" for k in diff)
        raise DlnetError(f"--resume {ckpt}: the checkpoint was trained with another recipe ({parts})")
    if n_snippets is not None and meta.get("data", {}).get("snippets") not in (None, n_snippets):
        raise DlnetError(
            f"--resume {ckpt}: the checkpoint was trained on {meta['data']['snippets']} snippets, "
            f"this data has {n_snippets}"
        )
    return meta


def resolve_resume_configs(ckpt: Path, overrides: dict[str, Any], model_overrides: dict[str, Any]):
    """(ModelConfig, TrainConfig) of a checkpoint with the given explicit overrides applied (for ``--resume``)."""
    meta = read_checkpoint_meta(ckpt)
    m = dict(meta["model_config"])
    m.update(model_overrides)
    known = set(TrainConfig().to_dict())
    t = {k: v for k, v in meta["train_config"].items() if k in known}
    t.update(overrides)
    return ModelConfig.from_dict(m), TrainConfig.from_dict(t)


def _write_checkpoint_dir(final: Path, write: Callable[[Path], None]) -> None:
    """Write a checkpoint into a temp folder beside ``final``, then rename it into place."""
    tmp = final.with_name(f".tmp-{final.name}-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        write(tmp)
        if final.exists():
            old = final.with_name(f".old-{final.name}-{os.getpid()}")
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

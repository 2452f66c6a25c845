"""What the real clips of a training run prove, computed once with the starting networks and cached in the run
folder (``priors.npz``): for every snippet of a sequence without ground-truth depth, the frozen auto-mask
(:mod:`~dlnet_cli.train.frozen_mask`, ``--frozen-mask``) and the sparse depth triangulated from its feature tracks
(:mod:`~dlnet_cli.train.tracks`, ``--sparse-depth W``). Synthetic and other GT sequences get none (used whole, no
sparse point). A resumed run loads the cache, so a chunked run trains on the same maps as an uninterrupted one.

:func:`attach_priors` wraps the trainer's dataset and sets the sparse-depth loss as its ``extra_loss``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import atomic_path
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.frozen_mask import MapSnippets, frozen_masks
from dlnet_cli.train.sparse_loss import SparseDepthLoss
from dlnet_cli.train.tracks import neighbours, sparse_depth
from dlnet_cli.train.trainer import Trainer

CACHE = "priors.npz"
MAX_STRIDE = 3  # the tracks reach up to 3 snippet steps on each side (a wider baseline where motion is small)


def real_snippets(ds: SnippetDataset) -> list[int]:
    """Indices of the snippets whose sequence has no ground-truth depth (the real clips)."""
    return [i for i, sn in enumerate(ds.snippets) if not ds.sequences[sn.sequence].has_depth]


def sparse_maps(ds: SnippetDataset, indices: list[int]) -> dict[int, np.ndarray]:
    """Snippet index -> (H, W) float32 sparse depth (0 = no point, median 1) of every snippet in ``indices``; each
    sequence's frames are decoded once and released after."""
    out: dict[int, np.ndarray] = {}
    by_seq: dict[int, list[int]] = {}
    for i in indices:
        by_seq.setdefault(ds.snippets[i].sequence, []).append(i)
    for s, idxs in by_seq.items():
        seq = ds.sequences[s]
        frames = {q: seq.frame(q) for q in range(len(seq))}
        for i in idxs:
            sn = ds.snippets[i]
            before, after = neighbours(frames, sn.target, max(1, sn.target - sn.prev), MAX_STRIDE)
            out[i] = sparse_depth(before, frames[sn.target], after, seq.intrinsics.K)
    return out


def compute_priors(trainer: Trainer, ds: SnippetDataset, frozen: bool, sparse: bool) -> dict[str, dict]:
    """The maps of the real snippets of ``ds`` from the trainer's current (starting) networks: name -> {snippet
    index -> (H, W) array} for ``loss_mask`` (uint8, 0 = still) and ``sparse_depth`` (float32), each when asked."""
    idx = real_snippets(ds)
    maps: dict[str, dict] = {}
    if frozen:
        plain = SnippetDataset(ds.sequences, [ds.snippets[i] for i in idx], ds.size, augment=False, seed=ds.seed)
        maps["loss_mask"] = {idx[j]: m for j, m in frozen_masks(trainer, plain).items()}
    if sparse:
        maps["sparse_depth"] = sparse_maps(ds, idx)
    return maps


def save_priors(path: Path, maps: dict[str, dict], n_snippets: int) -> None:
    """``maps`` as one .npz (written atomically): per name the snippet indices and the stacked maps."""
    arrays: dict[str, np.ndarray] = {"n_snippets": np.array(n_snippets)}
    for name, m in maps.items():
        keys = sorted(m)
        arrays[f"{name}.index"] = np.array(keys, dtype=np.int64)
        arrays[f"{name}.maps"] = np.stack([m[k] for k in keys]) if keys else np.zeros((0, 1, 1), np.float32)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def load_priors(path: Path, names: list[str], n_snippets: int) -> dict[str, dict]:
    """The maps of :func:`save_priors`; a missing file, a missing name or another number of snippets is an
    error (the run's data changed)."""
    if not path.is_file():
        raise DlnetError(f"{path} is missing: the run's frozen masks / sparse depth come from its starting "
                         "networks and cannot be made again on resume; start a new run")
    with np.load(path) as z:
        if int(z["n_snippets"]) != n_snippets or any(f"{n}.index" not in z for n in names):
            raise DlnetError(f"{path} was made for other training data than this run's: start a new run")
        return {n: dict(zip(z[f"{n}.index"].tolist(), z[f"{n}.maps"], strict=True)) for n in names}


def attach_priors(trainer: Trainer, run_dir: Path, resume: bool) -> dict:
    """Compute (new run) or load (resume) the priors the trainer's config asks for, wrap its dataset with them and
    set the sparse-depth loss; returns a record for the log: snippets with maps, the frozen share, sparse points."""
    cfg, ds = trainer.cfg, trainer.dataset
    names = [n for n, on in (("loss_mask", cfg.frozen_mask), ("sparse_depth", cfg.sparse_depth > 0)) if on]
    if not names:
        return {}
    path = Path(run_dir) / CACHE
    if resume:
        maps = load_priors(path, names, len(ds))
    else:
        maps = compute_priors(trainer, ds, cfg.frozen_mask, cfg.sparse_depth > 0)
        if trainer.info.is_main:
            save_priors(path, maps, len(ds))
    trainer.dataset = MapSnippets(ds, maps)
    if cfg.sparse_depth > 0:
        trainer.extra_loss = SparseDepthLoss(cfg.sparse_depth, trainer.model_cfg.min_depth, trainer.model_cfg.max_depth)
    rec: dict = {"file": str(path), "real_snippets": len(real_snippets(ds))}
    if "loss_mask" in maps and maps["loss_mask"]:
        rec["frozen_dropped_fraction"] = round(float(np.mean([1 - m.mean() for m in maps["loss_mask"].values()])), 4)
    if "sparse_depth" in maps and maps["sparse_depth"]:
        rec["sparse_median_points"] = float(np.median([(m > 0).sum() for m in maps["sparse_depth"].values()]))
    return rec

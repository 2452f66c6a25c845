"""Replay: short synthetic drives with ground-truth depth, mixed into every adaptation batch so that the networks
keep what they knew (CoMoDA's replay, here rendered rather than shipped).

Each drive (a training seed < 900, its own speed) is rendered once at the network resolution with
:func:`dlnet_cli.synth.render_drive` (the v1 street; about 35 ms a frame at 416x128) into the user cache folder
(``$DLNET_CACHE_DIR``, else ``$XDG_CACHE_HOME/dlnet``, else ``~/.cache/dlnet``), in
``replay/<generator>-<W>x<H>-s<seed>-v<speed>-n<frames>``, written whole (a temporary folder, then renamed) and
reused by later runs. It is read back as a ``dlnet synth`` drive folder by
:func:`~dlnet_cli.train.sources.open_sequence` (frames, K, GT depth), like ``dlnet train`` reads one.
"""

from __future__ import annotations

import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

from dlnet_cli.adapt.options import AdaptOptions
from dlnet_cli.errors import DlnetError
from dlnet_cli.train.dataset import Snippet, SnippetDataset
from dlnet_cli.train.sources import TrainSequence, open_sequence

REPLAY_FPS = 10.0
GUARD_SPEED = 9.0  # m/s of the guard's held-out synthetic drive


def replay_root(cache: str | Path | None = None) -> Path:
    """The replay cache folder (``cache`` overrides the user cache folder)."""
    from dlnet_cli.inference.export import cache_dir

    return Path(cache) if cache is not None else cache_dir() / "replay"


def drive_name(seed: int, speed: float, frames: int, size: tuple[int, int]) -> str:
    from dlnet_cli.synth import GENERATOR_VERSION

    return f"{GENERATOR_VERSION}-{size[0]}x{size[1]}-s{seed}-v{speed:g}-n{frames}".replace(" ", "_")


def cached_drive(root: Path, seed: int, speed: float, frames: int, size: tuple[int, int]) -> tuple[Path, bool]:
    """The drive's folder, rendered now unless already cached; returns (folder, rendered now)."""
    from dlnet_cli.synth import render_drive

    final = root / drive_name(seed, speed, frames, size)
    if (final / "meta.json").is_file():
        return final, False
    tmp = root / f".tmp-{uuid.uuid4().hex[:12]}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        render_drive(tmp, frames=frames, seed=seed, fps=REPLAY_FPS, speed=speed, size=size, progress=False)
        try:
            os.replace(tmp, final)
        except OSError:  # another run cached it meanwhile
            if not (final / "meta.json").is_file():
                raise
    except OSError as exc:
        raise DlnetError(f"cannot write the replay cache {root}: {exc.strerror or exc} (set DLNET_CACHE_DIR)") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final, True


@dataclass
class Replay:
    """The replay drives as a snippet dataset, with each drive's step length (m per frame) for the velocity loss."""

    dataset: SnippetDataset | None
    folders: list[Path]
    step_m: list[float]
    rendered: int
    root: Path

    def summary(self) -> dict:
        return {
            "drives": [str(f) for f in self.folders],
            "cache": str(self.root),
            "stored_in": "user cache folder",
            "rendered_now": self.rendered,
            "snippets": 0 if self.dataset is None else len(self.dataset),
            "generator": "dlnet_cli.synth.render_drive (v1 street)",
        }


def build_replay(opts: AdaptOptions, size: tuple[int, int], cache: str | Path | None = None) -> Replay:
    """Render (or reuse) the replay drives of ``opts`` at ``size`` (w, h) and make their snippet dataset."""
    root = replay_root(cache)
    if opts.replay_per_batch == 0 or not opts.replay_seeds:
        return Replay(None, [], [], 0, root)
    seqs: list[TrainSequence] = []
    folders, steps, rendered = [], [], 0
    snippets: list[Snippet] = []
    for seed, speed in zip(opts.replay_seeds, opts.replay_speeds, strict=True):
        folder, new = cached_drive(root, int(seed), float(speed), opts.replay_frames, size)
        rendered += int(new)
        seq = open_sequence(folder, size)
        snippets += [Snippet(len(seqs), t - 1, t, t + 1) for t in range(1, len(seq) - 1)]
        seqs.append(seq)
        folders.append(folder)
        steps.append(float(speed) / REPLAY_FPS)
    ds = SnippetDataset(seqs, snippets, size, augment=True, seed=opts.seed)
    return Replay(ds, folders, steps, rendered, root)


def guard_drive(opts: AdaptOptions, size: tuple[int, int], cache: str | Path | None = None) -> TrainSequence | None:
    """The guard's held-out synthetic drive (seed ``opts.guard_seed``, never trained on) with GT depth, from the
    same cache; None when the forgetting check is off (``forget_tolerance`` inf)."""
    if opts.forget_tolerance == float("inf"):
        return None
    folder, _ = cached_drive(replay_root(cache), opts.guard_seed, GUARD_SPEED, opts.guard_frames, size)
    return open_sequence(folder, size)

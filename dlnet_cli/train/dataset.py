"""The training dataset: 3-frame snippets (t-1, t, t+1) of :mod:`~dlnet_cli.train.sources` sequences.

:func:`build_dataset` makes every snippet of each sequence (videos, image folders, synth drives, 7-Scenes folders;
optionally only within a ``frame_range`` and without near-static snippets, :class:`StaticFilter`);
:func:`kitti_dataset` makes the snippets (f-s, f, f+s) of a KITTI raw split file (``--kitti-root`` + ``--split``,
lines ``date/drive frame side``). :class:`SnippetDataset` loads a snippet with its K at the training resolution, its
GT depth, and its augmentation (:mod:`~dlnet_cli.train.augment`).

All randomness of a sample comes from ``numpy.random.default_rng((seed, epoch, index))`` (the sampler yields
``(epoch, index)``): a sample is the same whatever worker or process loads it, which makes resumed and multi-process
runs exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.images import list_images
from dlnet_cli.train.augment import ColorJitterParams, color_jitter, flip_intrinsics
from dlnet_cli.train.sources import ImageSequence, TrainSequence, open_sequence


# --------------------------------------------------------------------------------------------- snippets
@dataclass(frozen=True)
class Snippet:
    """Frames (prev, target, next) of sequence number ``sequence`` (frame indices after stride)."""

    sequence: int
    prev: int
    target: int
    next: int


@dataclass
class AugmentConfig:
    """Probabilities of the two augmentations of :class:`SnippetDataset`."""

    flip: float = 0.5  # probability of a horizontal flip
    color: float = 0.5  # probability of a colour jitter


class SnippetDataset(Dataset):
    """3-frame snippets at the training resolution.

    Index with an int (epoch 0) or a tuple ``(epoch, index)`` (what :class:`~dlnet_cli.train.distributed.EpochSampler`
    yields), so that augmentation depends only on (seed, epoch, index). Each item is a dict:

    * ``frames`` (3,3,H,W) float32 in [0,1]: t-1, t, t+1 (flipped if flipped; never colour-jittered) - for the loss;
    * ``inputs`` (3,3,H,W) float32: the same frames, colour-jittered with probability 0.5 - for the networks;
    * ``K`` (3,3) float32 at (H,W); ``depth`` (1,H,W) float32 GT of frame t (zeros without GT);
      ``has_depth`` bool; ``index`` int64;
    * ``sky`` (1,H,W) bool, the sky mask of frame t, and ``has_sky`` bool; ``moving`` (3,1,H,W) bool, the
      moving-object masks of t-1, t, t+1, and ``has_moving`` bool (all False without masks). Flipped with the frames.
    """

    def __init__(
        self,
        sequences: list[TrainSequence],
        snippets: list[Snippet],
        size: tuple[int, int],
        augment: bool = True,
        seed: int = 0,
        aug: AugmentConfig | None = None,
    ):
        if not snippets:
            raise DlnetError("no 3-frame snippets: each sequence needs at least 3 frames (after --frame-stride)")
        self.sequences = sequences
        self.snippets = snippets
        self.size = size
        self.augment = augment
        self.seed = seed
        self.aug = aug or AugmentConfig()

    def __len__(self) -> int:
        return len(self.snippets)

    @property
    def has_depth(self) -> bool:
        return any(self.sequences[s.sequence].has_depth for s in self.snippets)

    @property
    def has_sky(self) -> bool:
        return any(self.sequences[s.sequence].has_sky for s in self.snippets)

    def _masks(self, src: TrainSequence, sn: Snippet, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(sky (H,W) bool of frame t, moving (3,H,W) bool of t-1, t, t+1); False where the sequence has none."""
        sky = src.sky(sn.target) if src.has_sky else None
        sky = np.zeros(shape, bool) if sky is None else sky
        moving = np.zeros((3, *shape), bool)
        if src.has_moving:
            for k, i in enumerate((sn.prev, sn.target, sn.next)):
                m = src.moving(i)
                if m is not None:
                    moving[k] = m
        return sky, moving

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Tensor]:
        epoch, idx = key if isinstance(key, tuple) else (0, key)
        sn = self.snippets[idx]
        src = self.sequences[sn.sequence]
        imgs = np.stack([src.frame(i) for i in (sn.prev, sn.target, sn.next)])  # (3,H,W,3) uint8
        K = src.intrinsics.K.astype(np.float32)
        d = src.depth(sn.target)
        depth = np.zeros(imgs.shape[1:3], np.float32) if d is None else d
        sky, moving = self._masks(src, sn, imgs.shape[1:3])
        frames = torch.from_numpy(imgs).permute(0, 3, 1, 2).float() / 255.0
        inputs = frames
        if self.augment:
            rng = np.random.default_rng((int(self.seed), int(epoch), int(idx)))
            flip = rng.random() < self.aug.flip
            jitter = rng.random() < self.aug.color
            params = ColorJitterParams.sample(rng)
            if flip:
                frames = frames.flip(-1)
                K = flip_intrinsics(K, self.size[0])
                depth = np.ascontiguousarray(depth[:, ::-1])
                sky, moving = sky[:, ::-1], moving[..., ::-1]
            inputs = color_jitter(frames, params) if jitter else frames
        return {
            "frames": frames.contiguous(),
            "inputs": inputs.contiguous(),
            "K": torch.from_numpy(np.ascontiguousarray(K)),
            "depth": torch.from_numpy(depth.copy()).unsqueeze(0),
            "has_depth": torch.tensor(d is not None),
            "sky": torch.from_numpy(np.ascontiguousarray(sky)).unsqueeze(0),
            "has_sky": torch.tensor(src.has_sky),
            "moving": torch.from_numpy(np.ascontiguousarray(moving)).unsqueeze(1),
            "has_moving": torch.tensor(src.has_moving),
            "index": torch.tensor(idx, dtype=torch.int64),
        }


@dataclass
class StaticFilter:
    """Drop near-static snippets: keep one only if both neighbours differ from the target by more than ``threshold``
    (mean absolute difference of [0,1] intensities at 1/4 of the training resolution)."""

    threshold: float
    dropped: int = field(default=0, init=False)

    def apply(self, sequences: list[TrainSequence], snippets: list[Snippet]) -> list[Snippet]:
        cache: dict[tuple[int, int], np.ndarray] = {}

        def small(s: int, i: int) -> np.ndarray:
            if (s, i) not in cache:
                img = sequences[s].frame(i)
                h, w = img.shape[:2]
                cache[(s, i)] = (
                    cv2.resize(img, (max(1, w // 4), max(1, h // 4)), interpolation=cv2.INTER_AREA).astype(np.float32)
                    / 255.0
                )
            return cache[(s, i)]

        kept = []
        for sn in snippets:
            t = small(sn.sequence, sn.target)
            d0 = float(np.abs(small(sn.sequence, sn.prev) - t).mean())
            d1 = float(np.abs(small(sn.sequence, sn.next) - t).mean())
            if min(d0, d1) > self.threshold:
                kept.append(sn)
        self.dropped = len(snippets) - len(kept)
        return kept


def build_dataset(
    paths: list[str | Path],
    size: tuple[int, int],
    intrinsics: str | Path | None = None,
    frame_stride: int = 1,
    augment: bool = True,
    seed: int = 0,
    static_threshold: float | None = None,
    frame_range: tuple[int, int] | None = None,
) -> SnippetDataset:
    """Snippet dataset over several sequences (videos, image folders, synth drives, 7-Scenes folders).

    frame_range: optional [start, stop) of the original frame indices (before ``frame_stride``) that snippets may use,
    in every sequence (e.g. 7-Scenes frames 0-499 for training, 500-599 for validation). DlnetError when a sequence
    has < 3 frames.
    """
    if not paths:
        raise DlnetError("no training data given")
    sequences: list[TrainSequence] = []
    snippets: list[Snippet] = []
    for p in paths:
        src = open_sequence(p, size, intrinsics, frame_stride)
        n = len(src)
        s = int(frame_stride)
        lo, hi = (0, n) if frame_range is None else (max(0, -(-frame_range[0] // s)), min(n, -(-frame_range[1] // s)))
        if hi - lo < 3:
            raise DlnetError(
                f"{p} has {max(0, hi - lo)} frame(s) (after --frame-stride {frame_stride}); a snippet needs 3"
            )
        sequences.append(src)
        snippets += [Snippet(len(sequences) - 1, t - 1, t, t + 1) for t in range(lo + 1, hi - 1)]
    if static_threshold is not None and static_threshold > 0:
        flt = StaticFilter(static_threshold)
        snippets = flt.apply(sequences, snippets)
        if not snippets:
            raise DlnetError(f"every snippet is near-static (mean frame difference <= {static_threshold:g})")
    return SnippetDataset(sequences, snippets, size, augment=augment, seed=seed)


def kitti_dataset(
    root: str | Path,
    split: str | Path,
    size: tuple[int, int],
    frame_stride: int = 1,
    augment: bool = True,
    seed: int = 0,
) -> SnippetDataset:
    """Snippets (f-s, f, f+s) for every line of a KITTI raw split file whose neighbours exist.

    Images: ``ROOT/date/drive/image_02/data/{f:010d}.png`` (side l; ``image_03`` for r; ``.jpg`` also accepted);
    intrinsics: ``ROOT/date/calib_cam_to_cam.txt`` (``P_rect_02``; the rectified cameras 02 and 03 share fx fy cx cy).
    """
    root = Path(root)
    if not root.is_dir():
        raise DlnetError(f"--kitti-root {root} is not a folder")
    from dlnet_cli.io.kitti import read_split_file

    entries = [(e.folder, e.frame, e.side) for e in read_split_file(split)]
    s = int(frame_stride)
    sequences: list[TrainSequence] = []
    index: dict[tuple[str, str], tuple[int, dict[int, int]]] = {}
    snippets: list[Snippet] = []
    missing = 0
    for drive, f, side in entries:
        key = (drive, side)
        if key not in index:
            folder = root / drive / ("image_02" if side == "l" else "image_03") / "data"
            if not folder.is_dir():
                index[key] = (-1, {})
            else:
                files = list_images(folder)
                calib = root / drive.split("/")[0] / "calib_cam_to_cam.txt"
                if not calib.is_file():
                    raise DlnetError(f"KITTI calibration {calib} does not exist")
                numbers = {int(p.stem): i for i, p in enumerate(files) if p.stem.isdigit()}
                sequences.append(ImageSequence(f"{drive}:{side}", files, calib, size))
                index[key] = (len(sequences) - 1, numbers)
        si, numbers = index[key]
        if si < 0 or any(x not in numbers for x in (f - s, f, f + s)):
            missing += 1
            continue
        snippets.append(Snippet(si, numbers[f - s], numbers[f], numbers[f + s]))
    if not snippets:
        raise DlnetError(f"none of the {len(entries)} snippets of {split} were found under {root}")
    ds = SnippetDataset(sequences, snippets, size, augment=augment, seed=seed)
    ds.missing = missing  # type: ignore[attr-defined]
    return ds

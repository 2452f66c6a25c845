"""The video's snippets with the maps and poses the adaptation attaches (:class:`MaskedSnippets`): the frozen
auto-mask (:mod:`dlnet_cli.train.frozen_mask`), the triangulated sparse depth (:mod:`dlnet_cli.train.tracks`) and
the two-view relative poses (:mod:`~dlnet_cli.adapt.track_poses`), all flipped with the frames."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from dlnet_cli.adapt.track_poses import flip_pose_record
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.frozen_mask import MapSnippets, frozen_masks

__all__ = ["MaskedSnippets", "frozen_masks"]


class MaskedSnippets(MapSnippets):
    """The video's snippets with per-snippet maps (by snippet index), each (H, W): ``loss_mask`` (1,H,W) float, the
    frozen mask of :func:`frozen_masks` (``masks``), and ``sparse_depth`` (1,H,W) float, the triangulated sparse
    depth (``sparse``, 0 = no point), and ``two_view_pose`` (2, 13), the relative poses of
    :mod:`~dlnet_cli.adapt.track_poses` (``poses``); any may be None (that field is then absent)."""

    def __init__(
        self,
        base: SnippetDataset,
        masks: dict[int, np.ndarray] | None,
        sparse: dict[int, np.ndarray] | None = None,
        poses: dict[int, np.ndarray] | None = None,
    ):
        super().__init__(base, {k: v for k, v in (("loss_mask", masks), ("sparse_depth", sparse)) if v is not None})
        self.poses = poses

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Tensor]:
        item, flip = self.item_and_flip(key)  # the target frame is compared once for the maps and the poses
        if self.poses is not None:
            idx = key[1] if isinstance(key, tuple) else key
            rec = self.poses[idx]
            flip = self.flipped(item, idx) if flip is None else flip
            rec = flip_pose_record(rec) if flip else rec
            item["two_view_pose"] = torch.from_numpy(np.ascontiguousarray(rec, dtype=np.float32))
        return item

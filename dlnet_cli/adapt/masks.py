"""The frozen auto-mask: pixels that stay still in the image while the camera moves (a car driving with the camera,
sky, blank walls), found once with the *starting* networks, and left out of the photometric loss for the whole run.

Monodepth2's auto-mask drops a pixel while its unwarped (identity) error is below its warped one; but it is
re-evaluated every step, so a network that learns to put a car that drives with the camera at infinity (which makes
the warp a no-op there) un-masks exactly that car and is rewarded for it: the run's "holes". Here the mask is taken
from the starting networks' depth and pose, before any step: a pixel whose identity error is below its warped error
then (min over the two source frames, the trainer's 0.85 SSIM + 0.15 L1) gets weight 0 in ``batch["loss_mask"]``
(the trainer's hook, multiplied into the photometric term; the auto-mask of each step still applies on top).

:class:`MaskedSnippets` is the video's snippet dataset with that mask (flipped with the frames when an item is
flipped); :func:`frozen_masks` computes the masks.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import default_collate

from dlnet_cli.adapt.guard import plain_loss
from dlnet_cli.adapt.track_poses import flip_pose_record
from dlnet_cli.geometry.warp import warp
from dlnet_cli.models.build import disp_to_depth
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.losses import stacked_errors
from dlnet_cli.train.trainer import Trainer


def _static_pixels(frames: Tensor, disp: Tensor, poses: list[Tensor], K: Tensor, cfg, ssim_weight: float) -> Tensor:
    """(B,1,H,W) bool: identity error < warped error (both minimised over the two sources).

    frames: (B,3,3,H,W) the snippet; disp: (B,1,H,W) scale-0 sigmoid disparity; poses: 2 x (B,4,4) T_src_tgt.
    """
    target, sources = frames[:, 1], [frames[:, 0], frames[:, 2]]
    depth = disp_to_depth(disp, cfg.min_depth, cfg.max_depth)[1]
    warped = [warp(src, depth, T, K)[0] for src, T in zip(sources, poses, strict=True)]
    e_warp = stacked_errors(target, warped, ssim_weight).min(1, keepdim=True).values
    e_id = stacked_errors(target, sources, ssim_weight).min(1, keepdim=True).values
    return e_id < e_warp


@torch.no_grad()
def frozen_masks(trainer: Trainer, dataset: SnippetDataset) -> dict[int, np.ndarray]:
    """Snippet index -> (H, W) uint8 weight (0 = still in the image, 1 = trained on) of every snippet of ``dataset``
    (built without augmentation), from the trainer's current networks."""
    captured: list[tuple[dict[int, Tensor], list[Tensor]]] = []
    out: dict[int, np.ndarray] = {}

    def capture(batch: dict[str, Tensor], disps: dict[int, Tensor], poses: list[Tensor]):
        captured.append((disps, poses))
        return poses[0].new_zeros(()), {}

    with plain_loss(trainer):
        trainer.extra_loss = capture  # plain_loss restores the trainer's own on exit
        for i in range(len(dataset)):
            item = default_collate([dataset[i]])
            captured.clear()
            trainer.compute_loss(item)
            disps, poses = captured[0]
            dev = poses[0].device
            still = _static_pixels(
                item["frames"].to(dev),
                disps[min(disps)],
                poses,
                item["K"].to(dev),
                trainer.model_cfg,
                trainer.weights.ssim_weight,
            )
            out[i] = (~still[0, 0]).to(torch.uint8).cpu().numpy()
    return out


class MaskedSnippets(SnippetDataset):
    """The video's snippets with per-snippet maps (by snippet index), each (H, W), flipped when the item's frames
    are (detected by comparing with the un-flipped target frame): ``loss_mask`` (1,H,W) float, the frozen mask of
    :func:`frozen_masks` (``masks``), and ``sparse_depth`` (1,H,W) float, the triangulated sparse depth of
    :mod:`~dlnet_cli.adapt.tracks` (``sparse``, 0 = no point), and ``two_view_pose`` (2, 13), the relative poses of
    :mod:`~dlnet_cli.adapt.track_poses` (``poses``); any may be None (that field is then absent)."""

    def __init__(
        self,
        base: SnippetDataset,
        masks: dict[int, np.ndarray] | None,
        sparse: dict[int, np.ndarray] | None = None,
        poses: dict[int, np.ndarray] | None = None,
    ):
        super().__init__(base.sequences, base.snippets, base.size, base.augment, base.seed, base.aug)
        self.maps = {k: v for k, v in (("loss_mask", masks), ("sparse_depth", sparse)) if v is not None}
        self.poses = poses

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Tensor]:
        item = super().__getitem__(key)
        idx = key[1] if isinstance(key, tuple) else key
        sn = self.snippets[idx]
        plain = torch.from_numpy(self.sequences[sn.sequence].frame(sn.target)).permute(2, 0, 1).float() / 255.0
        flipped = not torch.equal(item["frames"][1], plain)
        for name, maps in self.maps.items():
            m = maps[idx][:, ::-1] if flipped else maps[idx]
            item[name] = torch.from_numpy(np.ascontiguousarray(m, dtype=np.float32))[None]
        if self.poses is not None:
            rec = flip_pose_record(self.poses[idx]) if flipped else self.poses[idx]
            item["two_view_pose"] = torch.from_numpy(np.ascontiguousarray(rec, dtype=np.float32))
        return item

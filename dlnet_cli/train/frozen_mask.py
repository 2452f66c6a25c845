"""The frozen auto-mask: pixels that stay still in the image while the camera moves (a car driving with the camera,
sky, blank walls), found once with the *starting* networks, and left out of the photometric loss for the whole run.

Monodepth2's auto-mask drops a pixel while its unwarped (identity) error is below its warped one; but it is
re-evaluated every step, so a network that learns to put a car that drives with the camera at infinity (which makes
the warp a no-op there) un-masks exactly that car and is rewarded for it: the run's "holes". Here the mask is taken
from the starting networks' depth and pose, before any step: a pixel whose identity error is below its warped error
then (min over the two source frames, the trainer's 0.85 SSIM + 0.15 L1) gets weight 0 in ``batch["loss_mask"]``
(the trainer's hook, multiplied into the photometric term; the auto-mask of each step still applies on top).

:func:`frozen_masks` computes the masks of a dataset's snippets; :class:`MapSnippets` is a snippet dataset with such
per-snippet maps (flipped with the frames when an item is flipped). Used by ``dlnet train --frozen-mask``
(:mod:`~dlnet_cli.train.video_priors`) and by adaptation.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import default_collate

from dlnet_cli.geometry.warp import warp
from dlnet_cli.models.build import disp_to_depth
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.losses import stacked_errors
from dlnet_cli.train.trainer import Trainer

#: the value a snippet without a map of that name gets: used whole (loss_mask), no sparse point (sparse_depth)
MAP_FILL = {"loss_mask": 1.0, "sparse_depth": 0.0}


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
    (built without augmentation), from the trainer's current networks in eval mode (their modes are restored)."""
    dev, out = trainer.device, {}
    modes = (trainer.depth_net.training, trainer.pose_net.training)
    trainer.depth_net.eval()
    trainer.pose_net.eval()
    try:
        for i in range(len(dataset)):
            item = default_collate([dataset[i]])
            inputs = item["inputs"].to(dev)
            disps = trainer.depth_net(inputs[:, 1])
            poses = trainer._poses(inputs)
            disp = disps[min(disps)].float()
            still = _static_pixels(item["frames"].to(dev), disp, poses, item["K"].to(dev), trainer.model_cfg,
                                   trainer.weights.ssim_weight)
            out[i] = (~still[0, 0]).to(torch.uint8).cpu().numpy()
    finally:
        trainer.depth_net.train(modes[0])
        trainer.pose_net.train(modes[1])
    return out


class MapSnippets(SnippetDataset):
    """``base``'s snippets with per-snippet maps: ``maps`` is name -> {snippet index -> (H, W) array}; an item gets
    ``item[name]`` (1, H, W) float32 for every name, flipped when its frames are (detected by comparing with the
    un-flipped target frame), and :data:`MAP_FILL`'s value where a snippet has no map of that name."""

    def __init__(self, base: SnippetDataset, maps: dict[str, dict[int, np.ndarray]]):
        super().__init__(base.sequences, base.snippets, base.size, base.augment, base.seed, base.aug)
        self.maps = maps

    def flipped(self, item: dict[str, Tensor], idx: int) -> bool:
        """Whether ``item`` (of snippet ``idx``) holds the horizontally flipped frames."""
        sn = self.snippets[idx]
        plain = torch.from_numpy(self.sequences[sn.sequence].frame(sn.target)).permute(2, 0, 1).float() / 255.0
        return not torch.equal(item["frames"][1], plain)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, Tensor]:
        return self.item_and_flip(key)[0]

    def item_and_flip(self, key: int | tuple[int, int]) -> tuple[dict[str, Tensor], bool | None]:
        """The item with its maps, and whether its frames are flipped (None when nothing needed to know)."""
        item = super().__getitem__(key)
        if not self.maps:
            return item, None
        idx = key[1] if isinstance(key, tuple) else key
        flip = self.flipped(item, idx)
        h, w = item["frames"].shape[-2:]
        for name, maps in self.maps.items():
            m = maps.get(idx)
            if m is None:
                item[name] = torch.full((1, h, w), MAP_FILL[name])
                continue
            m = m[:, ::-1] if flip else m
            item[name] = torch.from_numpy(np.ascontiguousarray(m, dtype=np.float32))[None]
        return item, flip

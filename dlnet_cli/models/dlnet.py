"""The DLNet encoder: SSMLP embedding -> max-pool -> four encoder blocks of DLBlocks (token layout)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dlnet_cli.models.blocks import BlockOptions, DLBlock
from dlnet_cli.models.ssmlp import SSMLP, out_size

ENC_CHANNELS = (64, 64, 128, 256, 512)  # F1 (embedding) .. F5 (encoder block 4)


class DLNetEncoder(nn.Module):
    """``(B, H, W, in_ch)`` normalised image (token layout) -> [F1..F5] in token layout.

    F1: embedding SSMLP(7, 2, 3; in_ch -> 64) at H/2; max-pool 3/2/1; F2..F5: encoder blocks (64, 128, 256, 512)
    at H/4 .. H/32. Each encoder block is ``blocks_per_stage`` DLBlocks: the first one strided (except in block 1),
    the last one changing the width.
    """

    def __init__(
        self,
        height: int,
        width: int,
        in_ch: int = 3,
        opts: BlockOptions = BlockOptions(),
        blocks_per_stage: int = 1,
    ) -> None:
        super().__init__()
        self.num_ch_enc = ENC_CHANNELS
        self.embed = SSMLP(in_ch, ENC_CHANNELS[0], 7, 2, 3, act=opts.act, fused=opts.fused)
        hw = (out_size(height, 7, 2, 3), out_size(width, 7, 2, 3))
        hw = (out_size(hw[0], 3, 2, 1), out_size(hw[1], 3, 2, 1))  # max-pool
        stages = []
        d_in = ENC_CHANNELS[0]
        for i, d_out in enumerate(ENC_CHANNELS[1:]):
            blocks = []
            for j in range(blocks_per_stage):
                # the first block is strided, the last one changes the width (spec: 2 blocks -> 33.87 MB)
                stride = 2 if (i > 0 and j == 0) else 1
                width = d_out if j == blocks_per_stage - 1 else d_in
                blk = DLBlock(d_in, width, hw, stride=stride, residual=True, opts=opts)
                blocks.append(blk)
                hw, d_in = blk.out_hw, width
            stages.append(nn.Sequential(*blocks))
        self.stages = nn.ModuleList(stages)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f1 = self.embed(x)
        # max-pool on the channels-last NCHW view, back to token layout (no copies)
        y = F.max_pool2d(f1.permute(0, 3, 1, 2), 3, 2, 1).permute(0, 2, 3, 1)
        feats = [f1]
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        return feats

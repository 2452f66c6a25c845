"""DLNet depth and pose decoders (token layout ``(B, H, W, C)`` in; NCHW disparities / (B, n, 6) poses out)."""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from dlnet_cli.errors import DlnetError
from dlnet_cli.models.blocks import BlockOptions, DLBlock
from dlnet_cli.models.ssmlp import SSMLP, upsample2_tokens

DEC_CHANNELS = (16, 32, 64, 128, 256)  # decoder block 0 .. 4 output widths




class DecoderBlock(nn.Module):
    """DLBlock(3/1/1, no residual) -> x2 nearest upsample -> concat skip -> light SSMLP(1/1/0)."""

    def __init__(self, d_in: int, d_out: int, skip_ch: int, in_hw: tuple[int, int], opts: BlockOptions) -> None:
        super().__init__()
        self.dl = DLBlock(d_in, d_out, in_hw, stride=1, residual=False, opts=opts)
        self.skip_ch = skip_ch
        self.light = SSMLP(d_out + skip_ch, d_out, 1, 1, 0, act=opts.act, fused=opts.fused)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None, upsample: bool = True) -> torch.Tensor:
        """``upsample=False`` (no skip, fused): return the output *before* the final x2 upsampling (exact: the
        per-token light SSMLP commutes with nearest upsampling), for heads that run polyphase."""
        y = self.dl(x)
        if skip is None:
            if self.light.fused:
                z = self.light(y)
                return upsample2_tokens(z) if upsample else z
            return self.light(upsample2_tokens(y))
        if self.light.fused:
            return self.light.forward_upcat(y, skip)
        return self.light(torch.cat((upsample2_tokens(y), skip), dim=-1))


class DLDepthDecoder(nn.Module):
    """Encoder features [F1..F5] (token layout) -> {scale: sigmoid disparity (B, 1, H/2^s, W/2^s)}.

    Decoder blocks 4..0 (widths 256/128/64/32/16), block i takes skip F_i (i >= 1); an output head
    SSMLP(3/1/1 -> 1, sigmoid) on the output of block s for every s in ``scales``.
    """

    def __init__(
        self,
        height: int,
        width: int,
        num_ch_enc: tuple[int, ...] = (64, 64, 128, 256, 512),
        scales: tuple[int, ...] = (0, 3),
        opts: BlockOptions = BlockOptions(),
    ) -> None:
        super().__init__()
        if not scales or any(s not in (0, 1, 2, 3) for s in scales):
            raise DlnetError(f"output scales must be a non-empty subset of 0,1,2,3, got {list(scales)}")
        self.scales = tuple(sorted(set(scales)))
        opts = dataclasses.replace(opts, depth=1)  # decoder blocks have one Linformer layer
        blocks = {}
        heads_ = {}
        d_in = num_ch_enc[-1]
        for i in range(4, -1, -1):
            hw = (height // 2 ** (i + 1), width // 2 ** (i + 1))
            skip_ch = num_ch_enc[i - 1] if i > 0 else 0
            blocks[str(i)] = DecoderBlock(d_in, DEC_CHANNELS[i], skip_ch, hw, opts)
            d_in = DEC_CHANNELS[i]
            if i in self.scales:
                heads_[str(i)] = SSMLP(DEC_CHANNELS[i], 1, 3, 1, 1, act="sigmoid", fused=opts.fused)
        self.blocks = nn.ModuleDict(blocks)
        self.heads = nn.ModuleDict(heads_)

    def forward(self, feats: list[torch.Tensor]) -> dict[int, torch.Tensor]:
        x = feats[-1]
        out: dict[int, torch.Tensor] = {}
        for i in range(4, -1, -1):
            block = self.blocks[str(i)]
            if i == 0 and block.light.fused and 0 in self.scales:
                # block 0 has no skip: run its light SSMLP and the head at half resolution (exact, polyphase head)
                d = self.heads["0"].forward_up(block(x, None, upsample=False))
                b, h, w, _ = d.shape
                out[0] = d.reshape(b, 1, h, w)
                break
            x = block(x, feats[i - 1] if i > 0 else None)
            if i in self.scales:
                d = self.heads[str(i)](x)  # (B, h, w, 1)
                b, h, w, _ = d.shape
                out[i] = d.reshape(b, 1, h, w)
        return out


class DLPoseDecoder(nn.Module):
    """F5 (B, h, w, 512) -> DLBlock(no residual, 512 -> 256) -> SSMLP(1/1/0, 256 -> 6n) -> mean -> x0.01
    -> (B, n, 6)."""

    def __init__(
        self,
        in_hw: tuple[int, int],
        num_frames: int = 2,
        d_in: int = 512,
        opts: BlockOptions = BlockOptions(),
    ) -> None:
        super().__init__()
        self.num_frames = num_frames
        self.dl = DLBlock(d_in, 256, in_hw, stride=1, residual=False, opts=dataclasses.replace(opts, depth=1))
        self.out = SSMLP(256, 6 * num_frames, 1, 1, 0, act=None, fused=opts.fused)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        y = self.out(self.dl(feats[-1]))  # (B, h, w, 6n)
        y = y.mean(dim=(1, 2))
        return 0.01 * y.view(-1, self.num_frames, 6)

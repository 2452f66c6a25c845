"""DLBlock, the DLNet encoder / decoder block (SSMLP soft split, then Linformer attention layers), its knobs
(:class:`BlockOptions`), the fused-path switch and the initialisation.

Feature maps between blocks use the *token layout* ``(B, H, W, C)`` (channels last, contiguous), so that the token
sequence ``(B, H*W, C)`` the Linformer needs is a free view, and convolutions see a channels-last NCHW view.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from dlnet_cli.errors import DlnetError
from dlnet_cli.models.attention import Linformer
from dlnet_cli.models.ssmlp import SSMLP, act_inplace, out_size


@dataclasses.dataclass(frozen=True)
class BlockOptions:
    """The knobs every DLBlock of a network shares (the spec's ablations), from ``ModelConfig``.

    ``c``: width reduction of the hidden Linformer width ``d_h = min(d_in, d_out) / c``; ``k``: Linformer projected
    length; ``heads``; ``one_kv_head`` / ``share_kv``: the ``linformer`` package's flags; ``depth``: Linformer layers
    per DLBlock; ``act``: activation; ``fused``: fused soft split (else the reference Unfold path).
    """

    c: float = 1.0
    k: int = 64
    heads: int = 8
    one_kv_head: bool = True
    share_kv: bool = True
    depth: int = 1
    act: str = "gelu"
    fused: bool = True


class DLBlock(nn.Module):
    """Depth Linformer block ``(B, H, W, d_in) -> (B, H', W', d_out)``.

    SSMLP(3, s, 1; d_in -> d_h) -> Linformer(d_h) -> LayerNorm -> Linear(d_h -> d_out) -> + residual -> act.
    Residual: identity when the size is unchanged, else SSMLP(1, s, 0; d_in -> d_out) without activation;
    ``residual=False`` (decoder blocks) drops it.
    """

    def __init__(
        self,
        d_in: int,
        d_out: int,
        in_hw: tuple[int, int],
        stride: int = 1,
        residual: bool = True,
        opts: BlockOptions = BlockOptions(),
    ) -> None:
        super().__init__()
        c, heads, act, fused = opts.c, opts.heads, opts.act, opts.fused
        d_h = int(min(d_in, d_out) / c)
        if d_h < heads or d_h % heads:
            raise DlnetError(f"DLBlock hidden width {d_h} (c={c}) is not a multiple of heads={heads}")
        self.d_h, self.act_name = d_h, act
        self.out_hw = (out_size(in_hw[0], 3, stride, 1), out_size(in_hw[1], 3, stride, 1))
        seq_len = self.out_hw[0] * self.out_hw[1]
        self.ssmlp = SSMLP(d_in, d_h, 3, stride, 1, act=act, fused=fused)
        self.linformer = Linformer(d_h, seq_len, opts.depth, opts.k, heads, d_h // heads, opts.one_kv_head,
                                   opts.share_kv)
        self.norm = nn.LayerNorm(d_h)
        self.fc = nn.Linear(d_h, d_out)
        self.residual: nn.Module | None = None
        self.identity = False
        if residual:
            if d_in == d_out and stride == 1:
                self.identity = True
            else:
                self.residual = SSMLP(d_in, d_out, 1, stride, 0, act=None, fused=fused)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        ho, wo = self.out_hw
        t = self.ssmlp(x).reshape(b, ho * wo, self.d_h)
        t = self.linformer(t)
        y = self.fc(F.layer_norm(t, (self.d_h,), self.norm.weight, self.norm.bias, self.norm.eps))
        y = y.view(b, ho, wo, -1)
        if self.identity:
            y = y + x
        elif self.residual is not None:
            y = y + self.residual(x)
        return act_inplace(y, self.act_name)


def set_fused(model: nn.Module, fused: bool) -> None:
    """Switch every SSMLP of ``model`` to the fused (True) or reference (False) soft split."""
    for m in model.modules():
        if isinstance(m, SSMLP):
            m.fused = fused


def init_dlnet_(module: nn.Module) -> None:
    """The paper's initialisation: Linear N(0, 0.02), bias 0; LayerNorm weight 1, bias 0."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.normal_(m.weight, 0.0, 0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)

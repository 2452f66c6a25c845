"""Linformer attention with shared low-rank keys / values (Wang et al. 2020), as DLNet's DLBlocks use it: pre-norm
attention + feed-forward layers over the token sequence ``(B, N, C)``."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dlnet_cli.errors import DlnetError
from dlnet_cli.models.ssmlp import act_inplace


class PreNorm(nn.Module):
    """``fn(LayerNorm(x))`` (as linformer's ``PreNorm``)."""

    def __init__(self, dim: int, fn: nn.Module) -> None:
        super().__init__()
        self.fn = fn
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fn(self.norm(x))


class FeedForward(nn.Module):
    """Linear(dim -> 4 dim) -> GELU -> Linear(4 dim -> dim) (linformer's ``FeedForward``)."""

    def __init__(self, dim: int, mult: int = 4) -> None:
        super().__init__()
        self.w1 = nn.Linear(dim, dim * mult)
        self.act = nn.GELU()
        self.w2 = nn.Linear(dim * mult, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.w2(act_inplace(self.w1(x), "gelu"))


def _linformer_init_(t: torch.Tensor) -> torch.Tensor:
    std = 1 / math.sqrt(t.shape[-1])
    return t.uniform_(-std, std)


def shared_kv_attention(q: torch.Tensor, keys: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """Softmax attention of many queries against one shared set of k keys/values (Linformer ``one_kv_head``).

    ``q (B, M, dh)`` (M = tokens x heads, i.e. the queries of all heads side by side, no transpose),
    ``keys``/``values`` ``(B, k, dh)`` -> ``(B, M, dh)``, scale dh^-0.5. (PyTorch's fused CPU kernel was faster
    than blockwise exp/matmul variants for dh = 2..16 here.)
    """
    return F.scaled_dot_product_attention(q.unsqueeze(1), keys.unsqueeze(1), values.unsqueeze(1)).squeeze(1)


class LinformerSelfAttention(nn.Module):
    """Linformer attention, exactly ``linformer.LinformerSelfAttention`` (0.2.3) with the same parameters.

    Keys/values are projected along the sequence with ``proj_k`` / ``proj_v`` (seq_len x k). With ``one_kv_head``
    the single shared key/value head is attended by all query heads at once: queries viewed as
    ``(B, N*heads, dim_head)`` against the k projected keys in one ``scaled_dot_product_attention`` (no transposes).
    """

    def __init__(
        self,
        dim: int,
        seq_len: int,
        k: int = 64,
        heads: int = 8,
        dim_head: int | None = None,
        one_kv_head: bool = True,
        share_kv: bool = True,
    ) -> None:
        super().__init__()
        if dim % heads:
            raise DlnetError(f"Linformer width {dim} is not divisible by heads={heads}")
        self.seq_len, self.k, self.heads = seq_len, k, heads
        self.dim_head = dim_head or dim // heads
        self.one_kv_head, self.share_kv = one_kv_head, share_kv
        self.to_q = nn.Linear(dim, self.dim_head * heads, bias=False)
        kv_dim = self.dim_head if one_kv_head else self.dim_head * heads
        self.to_k = nn.Linear(dim, kv_dim, bias=False)
        self.proj_k = nn.Parameter(_linformer_init_(torch.zeros(seq_len, k)))
        if not share_kv:
            self.to_v = nn.Linear(dim, kv_dim, bias=False)
            self.proj_v = nn.Parameter(_linformer_init_(torch.zeros(seq_len, k)))
        self.to_out = nn.Linear(self.dim_head * heads, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, N, dim) -> (B, N, dim)``, N = seq_len."""
        b, n, _ = x.shape
        if n != self.seq_len:
            raise DlnetError(f"Linformer expects {self.seq_len} tokens, got {n} (the model accepts one resolution)")
        h, dh, k = self.heads, self.dim_head, self.k
        q = self.to_q(x)  # (B, N, h*dh)
        keys = torch.matmul(self.proj_k.t(), self.to_k(x))  # (B, k, kv_dim)
        values = keys if self.share_kv else torch.matmul(self.proj_v.t(), self.to_v(x))
        if self.one_kv_head:
            out = shared_kv_attention(q.view(b, n * h, dh), keys, values).view(b, n, h * dh)
        else:
            qh = q.view(b, n, h, dh).transpose(1, 2)
            kh = keys.view(b, k, h, dh).transpose(1, 2)
            vh = values.view(b, k, h, dh).transpose(1, 2)
            out = F.scaled_dot_product_attention(qh, kh, vh).transpose(1, 2).reshape(b, n, h * dh)
        return self.to_out(out)


class Linformer(nn.Module):
    """``depth`` x [x + Attn(LN(x)); x + FF(LN(x))] (``linformer.Linformer``; its state-dict keys minus ``net.``)."""

    def __init__(self, dim: int, seq_len: int, depth: int = 1, k: int = 64, heads: int = 8,
                 dim_head: int | None = None, one_kv_head: bool = True, share_kv: bool = True) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            nn.ModuleList([
                PreNorm(dim, LinformerSelfAttention(dim, seq_len, k, heads, dim_head, one_kv_head, share_kv)),
                PreNorm(dim, FeedForward(dim)),
            ])
            for _ in range(depth)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for attn, ff in self.layers:
            x = x + attn(x)
            x = x + ff(x)
        return x

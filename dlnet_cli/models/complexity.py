"""Model size and thop-style multiply-accumulate counts."""

from __future__ import annotations

import torch
from torch import nn

from dlnet_cli.models.ssmlp import SSMLP

MAC_COUNTER = "thop-style (Conv2d + Linear multiply-accumulates, forward hooks, no bias/norm/attention matmuls)"


def count_params(model: nn.Module) -> int:
    """Number of parameters."""
    return sum(p.numel() for p in model.parameters())


def fp32_mb(model: nn.Module) -> float:
    """Parameter storage in float32, MB = 10^6 bytes (the paper's "MS")."""
    return count_params(model) * 4 / 1e6


@torch.no_grad()
def count_macs(model: nn.Module, *inputs: torch.Tensor) -> int:
    """thop-style MACs of one forward pass: Conv2d ``out.numel() * C_in/groups * kh * kw`` and Linear
    ``in_features * out.numel()``; other ops count 0. SSMLPs run their reference (Linear) path while counting."""
    total = 0

    def conv_hook(m: nn.Conv2d, _inp, out) -> None:
        nonlocal total
        total += out.numel() * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]

    def linear_hook(m: nn.Linear, _inp, out) -> None:
        nonlocal total
        total += m.in_features * out.numel()

    handles = []
    fused = {}
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            handles.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            handles.append(m.register_forward_hook(linear_hook))
        if isinstance(m, SSMLP):
            fused[m] = m.fused
            m.fused = False
    was_training = model.training
    model.eval()
    try:
        model(*inputs)
    finally:
        for h in handles:
            h.remove()
        for m, f in fused.items():
            m.fused = f
        model.train(was_training)
    return int(total)

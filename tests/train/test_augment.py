"""Augmentation: one colour jitter for the whole snippet (torchvision semantics), exact flipped intrinsics."""

from __future__ import annotations

import numpy as np
import torch

from dlnet_cli.geometry.se3 import pose_from_axis_angle
from dlnet_cli.geometry.warp import warp
from dlnet_cli.train.augment import ColorJitterParams, color_jitter, flip_intrinsics


def test_color_jitter_same_parameters_for_the_snippet():
    x = torch.rand(1, 3, 8, 8).expand(3, 3, 8, 8).contiguous()  # three identical frames
    p = ColorJitterParams(1.15, 0.85, 1.1, 0.07)
    y = color_jitter(x, p)
    assert torch.allclose(y[0], y[1]) and torch.allclose(y[1], y[2]) and not torch.allclose(y[0], x[0])
    ident = color_jitter(x, ColorJitterParams(1.0, 1.0, 1.0, 0.0))
    assert torch.allclose(ident, x, atol=1e-6)
    # brightness is multiplicative (torchvision semantics)
    assert torch.allclose(color_jitter(x * 0.5, ColorJitterParams(1.2, 1, 1, 0)), x * 0.6, atol=1e-6)


def test_flipped_intrinsics_are_exact_for_warping():
    """Warping the mirrored snippet with the mirrored depth, pose and flipped K gives the mirror of the warp."""
    torch.manual_seed(0)
    H, W = 24, 40
    K = np.array([[30.0, 0, 17.3], [0, 30.0, 11.0], [0, 0, 1]])
    Kf = flip_intrinsics(K, W)
    src = torch.rand(1, 3, H, W, dtype=torch.float64)
    depth = 2 + torch.rand(1, 1, H, W, dtype=torch.float64)
    T = pose_from_axis_angle(
        torch.tensor([[0.01, 0.03, -0.02]], dtype=torch.float64), torch.tensor([[0.1, -0.05, 0.2]], dtype=torch.float64)
    )
    M = torch.diag(torch.tensor([-1.0, 1, 1, 1], dtype=torch.float64))[None]
    Kt = torch.as_tensor(K)[None]
    Kft = torch.as_tensor(Kf)[None]
    w, _ = warp(src, depth, T, Kt)
    wf, _ = warp(src.flip(-1), depth.flip(-1), M @ T @ M, Kft)
    inner = (slice(None), slice(None), slice(3, -3), slice(3, -3))
    assert torch.allclose(wf.flip(-1)[inner], w[inner], atol=1e-9)

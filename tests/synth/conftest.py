"""Helpers for the synth tests: the ground-truth warp check (photometric error of a frame warped with GT)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from dlnet_cli.geometry.warp import warp


def _gt_warp_error(rgb_t, depth_t, rgb_s, T_s_t, K) -> tuple[float, float]:
    """Mean abs photometric error (RGB in [0, 1]) of frame s warped onto frame t, over valid pixels; and the
    fraction of valid pixels."""
    src = torch.from_numpy(rgb_s).permute(2, 0, 1)[None].double() / 255.0
    tgt = torch.from_numpy(rgb_t).permute(2, 0, 1)[None].double() / 255.0
    dep = torch.from_numpy(depth_t.astype(np.float64))[None, None]
    warped, valid = warp(src, dep, torch.from_numpy(T_s_t)[None], torch.from_numpy(K)[None])
    err = (warped - tgt).abs().mean(1, keepdim=True)
    m = valid > 0
    return float(err[m].mean()), float(m.double().mean())


@pytest.fixture(scope="session")
def gt_warp_error() -> Callable[..., tuple[float, float]]:
    """``gt_warp_error(rgb_t, depth_t, rgb_s, T_s_t, K) -> (mean abs error, valid fraction)``."""
    return _gt_warp_error

"""geometry/camera.py: the one K-scaling rule, for numpy and torch, batched, and Intrinsics.resize agree."""

from __future__ import annotations

import numpy as np
import torch

from dlnet_cli.geometry.camera import Intrinsics, scale_intrinsics


def test_scale_intrinsics_keeps_the_image_centre() -> None:
    """The principal point at the centre of a 40x24 image must be the centre of the 20x12 resize: (cx + 0.5) s - 0.5,
    not cx * s (which shifts it by a quarter pixel)."""
    K = np.array([[40.0, 0.0, 19.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])
    Ks = scale_intrinsics(K, 0.5, 0.5)
    np.testing.assert_allclose(Ks, [[20.0, 0.0, 9.5], [0.0, 20.0, 5.5], [0.0, 0.0, 1.0]])
    assert K[0, 2] == 19.5  # the input is not modified


def test_scale_intrinsics_torch_batched_equals_intrinsics_resize() -> None:
    intr = Intrinsics(721.5, 710.0, 609.6, 172.9, 1242, 375)
    K = torch.tensor(intr.K).expand(4, 3, 3).clone()
    Ks = scale_intrinsics(K, 416 / 1242, 128 / 375)
    r = intr.resize(416, 128)
    assert Ks.shape == (4, 3, 3) and Ks.dtype == torch.float64
    np.testing.assert_allclose(Ks[3].numpy(), r.K, rtol=0, atol=1e-12)


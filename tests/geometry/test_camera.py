"""geometry/camera.py: the one K-scaling rule, for numpy and torch, batched, and Intrinsics.resize agree."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics, IntrinsicsGuessWarning, intrinsics_from_fov, scale_intrinsics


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


def _project(intr: Intrinsics, X: np.ndarray) -> np.ndarray:
    uvw = intr.K @ X.T
    return (uvw[:2] / uvw[2]).T


def test_crop_and_resize_closed_form() -> None:
    intr = Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)
    c = intr.crop(10, 20, 1200, 340)
    assert (c.fx, c.fy, c.cx, c.cy, c.size) == (intr.fx, intr.fy, intr.cx - 10, intr.cy - 20, (1200, 340))
    r = c.resize(416, 128)
    sx, sy = 416 / 1200, 128 / 340
    assert r.size == (416, 128)
    assert r.fx == pytest.approx(intr.fx * sx, rel=1e-15)
    assert r.cx == pytest.approx((intr.cx - 10 + 0.5) * sx - 0.5, rel=1e-15)
    assert r.fy == pytest.approx(intr.fy * sy, rel=1e-15)
    assert r.cy == pytest.approx((intr.cy - 20 + 0.5) * sy - 0.5, rel=1e-15)
    with pytest.raises(ValueError):
        Intrinsics(500, 500, 320, 240).resize(100, 100)  # size unknown
    with pytest.raises(ValueError):
        intr.crop(100, 0, 1200, 375)  # leaves the image


def test_projection_is_consistent_after_crop_and_resize() -> None:
    """A 3D point lands on the same image content after crop and resize (pixel centers at integer coordinates:
    a resize maps u to (u + 0.5) * s - 0.5, as cv2.resize samples)."""
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-5, 5, 50), rng.uniform(-2, 2, 50), rng.uniform(2, 60, 50)])
    intr = Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)
    x0, y0, w, h = 21, 7, 1200, 360
    uv_full = _project(intr, X)
    crop = intr.crop(x0, y0, w, h)
    uv_crop = _project(crop, X)
    np.testing.assert_allclose(uv_crop, uv_full - [x0, y0], atol=1e-9)
    small = crop.resize(416, 128)
    uv_small = _project(small, X)
    np.testing.assert_allclose((uv_small + 0.5) / [416, 128], (uv_crop + 0.5) / [w, h], atol=1e-12)


def test_fov_guess_warns_and_is_closed_form() -> None:
    with pytest.warns(IntrinsicsGuessWarning, match="field of view"):
        intr = intrinsics_from_fov(1280, 720, 90.0)
    assert intr.fx == pytest.approx(640.0) and intr.fy == intr.fx
    assert (intr.cx, intr.cy, intr.size) == (640.0, 360.0, (1280, 720))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f60 = intrinsics_from_fov(416, 128, 60.0).fx
    assert f60 == pytest.approx(208 / math.tan(math.radians(30)))
    for bad in (0.0, 180.0, float("nan")):
        with pytest.raises(DlnetError):
            intrinsics_from_fov(416, 128, bad)

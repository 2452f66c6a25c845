"""``FramePredictor(intrinsics=...)`` (``dlnet eval depth -K``) undistorts a distorted frame before the network, so
its depth lines up with ground truth of the undistorted image (what synthetic drives with lens distortion write).

The check is closed-form: the undistorted image is a pattern known analytically at every pixel (a function of the
undistorted pixel coordinates); the distorted frame is built by sampling that function at ``cv2.undistortPoints`` of
each distorted pixel; a fake depth net returns ``1 + image / 255``. With -K the full-resolution prediction must equal
``1 + pattern / 255`` at the undistorted pixel grid; without it, it is displaced by the distortion.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.predictor import FramePredictor

W, H = 320, 160
INTR = Intrinsics(200.0, 200.0, 159.5, 79.5, W, H, (-0.25, 0.06, 0.0, 0.0, 0.0))


def _pattern(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Intensity (0..255) of the undistorted image at undistorted pixel (u, v): smooth, non-separable."""
    return 127.5 + 60.0 * np.sin(u / 23.0) + 60.0 * np.cos(v / 17.0)


def _distorted_frame() -> np.ndarray:
    """(H, W, 3) uint8: what a camera with INTR's distortion records of the pattern (undistortion's target camera
    is the one ``undistort_maps`` uses: getOptimalNewCameraMatrix with alpha 0)."""
    dist = np.asarray(INTR.dist, np.float64)
    new_K, _ = cv2.getOptimalNewCameraMatrix(INTR.K, dist, (W, H), 0, (W, H))
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pts = np.stack([uu.ravel(), vv.ravel()], 1)[:, None]
    und = cv2.undistortPoints(pts, INTR.K, dist, P=new_K)[:, 0]
    img = _pattern(und[:, 0], und[:, 1]).reshape(H, W)
    return np.repeat(np.clip(np.round(img), 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def _brightness_depth(images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
    """Fake depth net: (N, h, w, 3) uint8 -> (N, h, w) float32 depth ``1 + red / 255``."""
    return 1.0 + images[..., 0].astype(np.float32) / 255.0


def test_with_K_the_depth_is_that_of_the_undistorted_image():
    frame = _distorted_frame()
    expected = 1.0 + _pattern(*np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))) / 255.0
    with_k = FramePredictor(_brightness_depth, (W, H // 2), intrinsics=INTR)(frame)
    without = FramePredictor(_brightness_depth, (W, H // 2))(frame)
    scored = with_k > 0  # the default crop (a band at the model's aspect)
    assert scored.sum() == W * H // 2 and np.array_equal(scored, without > 0)
    err_k = np.abs(with_k - expected)[scored]
    err_plain = np.abs(without - expected)[scored]
    assert np.median(err_k) < 2e-3  # rounding to uint8 + remap interpolation only
    assert np.median(err_plain) > 10 * np.median(err_k)  # distorted frame scored against undistorted truth


def test_without_distortion_K_changes_nothing():
    frame = _distorted_frame()
    plain = Intrinsics(INTR.fx, INTR.fy, INTR.cx, INTR.cy, W, H, None)
    a = FramePredictor(_brightness_depth, (W, H // 2), intrinsics=plain)(frame)
    b = FramePredictor(_brightness_depth, (W, H // 2))(frame)
    assert np.array_equal(a, b)

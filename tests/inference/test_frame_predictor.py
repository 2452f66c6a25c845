"""FramePredictor: whole frames of any size -> depth at that size, through dlnet depth's Preprocessor (0 outside
the crop), one Preprocessor per frame size."""

from __future__ import annotations

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.inference.predictor import FramePredictor
from dlnet_cli.inference.preprocess import Preprocessor


def _ramp(images: np.ndarray, positions) -> np.ndarray:
    """A fake network: depth = 1 + the model-input column (so the uncrop's resize is visible)."""
    b, h, w, _ = images.shape
    return np.broadcast_to(1.0 + np.arange(w, dtype=np.float32), (b, h, w)).copy()


def test_frame_depth_is_the_uncropped_model_depth() -> None:
    fp = FramePredictor(_ramp, (416, 128))
    rgb = np.random.default_rng(0).integers(0, 255, (96, 208, 3), dtype=np.uint8)
    depth = fp(rgb)
    pre = Preprocessor((208, 96), (416, 128))  # what dlnet depth builds for these frames
    assert pre.box == (0, 16, 208, 64)
    assert depth.shape == (96, 208) and depth.dtype == np.float32
    np.testing.assert_array_equal(depth, pre.uncrop(_ramp(pre(rgb)[None], [0])[0]))
    assert (depth[:16] == 0).all() and (depth[80:] == 0).all() and (depth[16:80] > 0).all()


def test_preprocessors_cached_per_size() -> None:
    fp = FramePredictor(_ramp, (416, 128))
    a = fp.preprocessor(208, 96)
    assert fp.preprocessor(208, 96) is a and fp.preprocessor(1242, 375) is not a
    assert fp(np.zeros((375, 1242, 3), np.uint8)).shape == (375, 1242)


def test_bad_provider_shape() -> None:
    fp = FramePredictor(lambda images, positions: np.ones((1, 10, 10), np.float32), (416, 128))
    with pytest.raises(DlnetError, match="depth provider returned shape"):
        fp(np.zeros((96, 208, 3), np.uint8))

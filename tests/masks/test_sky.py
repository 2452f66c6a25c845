"""The classical sky mask (masks/sky.py) against closed cases and against the renderer's ground-truth sky."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app
from dlnet_cli.masks.sky import sky_mask


def _scene() -> np.ndarray:
    """(60, 80, 3) RGB: blue sky (rows 0-19), a textured tree band with a blue car inside it (rows 20-34), a
    smooth white wall below the horizon (rows 35-44), a grey road (rows 45-59)."""
    rng = np.random.default_rng(0)
    img = np.zeros((60, 80, 3), np.uint8)
    img[:20] = (110, 160, 230)
    img[20:35] = rng.integers(0, 255, (15, 80, 3), dtype=np.uint8)  # leaves: strong texture
    img[24:31, 30:50] = (40, 60, 200)  # a blue car, smooth, not touching the top border
    img[35:45] = (235, 235, 235)
    img[45:] = (90, 90, 90)
    return img


def test_closed_cases():
    m = sky_mask(_scene(), horizon_row=30.0)
    assert m.dtype == bool and m.shape == (60, 80)
    assert m[:18].all()  # the sky (its last rows may close into the band edge)
    assert not m[24:31, 30:50].any()  # the blue car: smooth and blue, but cut off from the top by the leaves
    assert not m[30:].any()  # nothing below the horizon
    # without a horizon the white wall still is not sky: it does not touch the top border
    assert not sky_mask(_scene())[35:].any()
    # a frame with no sky-coloured region has no sky
    assert not sky_mask(np.full((20, 30, 3), 90, np.uint8)).any()


def test_bad_input():
    with pytest.raises(ValueError, match="uint8"):
        sky_mask(np.zeros((4, 4), np.uint8))


def test_against_rendered_sky(tmp_path):
    """Synthetic street drive (v2, seed 905: a validation seed, not an evaluation one): the mask keeps to the sky
    (precision >= 0.95) and finds most of it (IoU >= 0.6), with the horizon at the principal point's row."""
    d = tmp_path / "drive"
    args = ["synth", str(d), "--frames", "6", "--seed", "905", "--size", "416x128", "--scene", "street"]
    assert CliRunner().invoke(app, args).exit_code == 0
    inter = union = marked = hit = 0
    for i in range(6):
        gt = cv2.imread(str(d / "gt" / "sky" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
        rgb = cv2.imread(str(d / "frames" / f"{i:06d}.png"))[..., ::-1].copy()
        m = sky_mask(rgb, horizon_row=64.0)
        inter += (gt & m).sum()
        union += (gt | m).sum()
        marked += m.sum()
        hit += (gt & m).sum()
    assert hit / marked >= 0.95
    assert inter / union >= 0.6

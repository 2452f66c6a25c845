"""io/depthmaps.py: 16-bit depth PNG round trip, the depth colormap."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.depthmaps import colorize_depth, read_depth_png16, write_depth_color_png, write_depth_png16
from dlnet_cli.io.images import write_png


def test_depth_png16_round_trip(tmp_path: Path) -> None:
    depth = np.array([[0.0, 1.0, 2.5], [np.nan, -3.0, 1000.0], [1e-4, 80.123, np.inf]])
    write_depth_png16(tmp_path / "d.png", depth)
    raw = __import__("cv2").imread(str(tmp_path / "d.png"), -1)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, [[0, 256, 640], [0, 0, 65535], [1, round(80.123 * 256), 0]])
    back = read_depth_png16(tmp_path / "d.png")
    assert back.dtype == np.float32
    assert back[0, 1] == 1.0 and back[0, 2] == 2.5 and abs(back[2, 1] - 80.123) <= 1 / 512
    assert back[0, 0] == 0 and back[1, 0] == 0 and back[2, 2] == 0
    write_png(tmp_path / "rgb.png", np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(DlnetError, match="16-bit"):
        read_depth_png16(tmp_path / "rgb.png")
    with pytest.raises(DlnetError, match="does not exist"):
        read_depth_png16(tmp_path / "missing.png")


def test_colorize_depth_near_is_bright_invalid_is_black(tmp_path: Path) -> None:
    depth = np.tile(np.linspace(1.0, 50.0, 64), (8, 1))
    depth[0, 0] = 0.0
    depth[0, 1] = np.nan
    rgb = colorize_depth(depth)
    assert rgb.shape == (8, 64, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb[0, :2], 0)
    brightness = rgb[1].astype(int).sum(axis=1)
    assert brightness[0] > brightness[32] > brightness[-1]  # near = bright
    assert np.all(np.diff(brightness) <= 0)
    np.testing.assert_array_equal(colorize_depth(np.zeros((3, 3))), 0)
    write_depth_color_png(tmp_path / "c.png", depth, vmin=1.0, vmax=50.0)
    assert (tmp_path / "c.png").stat().st_size > 0

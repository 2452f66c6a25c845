"""io/images.py: PNG writing and the one image reader round-trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dlnet_cli.io.depthmaps import write_npy
from dlnet_cli.io.images import write_png


def test_png_and_npy_round_trip(tmp_path: Path) -> None:
    import cv2

    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", rgb)
    back = cv2.cvtColor(cv2.imread(str(tmp_path / "a.png")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, rgb)
    depth = np.random.default_rng(1).random((5, 7)).astype(np.float32)
    write_npy(tmp_path / "d.npy", depth)
    loaded = np.load(tmp_path / "d.npy")
    assert loaded.dtype == np.float32
    np.testing.assert_array_equal(loaded, depth)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "d.npy"]

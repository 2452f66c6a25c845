"""io/images.py: PNG writing and the one image reader round-trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.depth import folder_samples
from dlnet_cli.io.depthmaps import write_npy
from dlnet_cli.io.frames import open_source
from dlnet_cli.io.images import list_images, natural_key, read_rgb, write_png
from dlnet_cli.train.sources import open_sequence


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


def _numbered_folder(folder: Path) -> list[str]:
    """Images 1, 2, 10 (written in that order; lexicographic order would be 1, 10, 2), each of value i."""
    folder.mkdir()
    for i in (10, 2, 1):
        write_png(folder / f"{i}.png", np.full((8, 12, 3), i, np.uint8))
    return ["1", "2", "10"]


def test_list_images_is_natural_and_skips_other_files(tmp_path: Path) -> None:
    expect = _numbered_folder(tmp_path / "f")
    (tmp_path / "f" / "notes.txt").write_text("x")
    assert [p.stem for p in list_images(tmp_path / "f")] == expect
    assert sorted(["a10.png", "a2.png", "a1.png"], key=natural_key) == ["a1.png", "a2.png", "a10.png"]


def test_inference_training_and_evaluation_read_a_folder_in_the_same_natural_order(tmp_path: Path) -> None:
    """Before one natural sort, inference listed ``1, 10, 2`` while training listed ``1, 2, 10``."""
    expect = _numbered_folder(tmp_path / "f")
    (tmp_path / "f" / "K.txt").write_text("10 10 6 4\n")
    seq = open_sequence(tmp_path / "f", (12, 8))
    assert [p.stem for p in seq.files] == expect and [int(seq.frame(i)[0, 0, 0]) for i in range(3)] == [1, 2, 10]
    frames = list(open_source(tmp_path / "f", min_frames=1))
    assert [f.name for f in frames] == expect and [int(f.rgb[0, 0, 0]) for f in frames] == [1, 2, 10]
    gt = tmp_path / "gt"
    gt.mkdir()
    for i in (1, 2, 10):
        np.save(gt / f"{i}.npy", np.full((8, 12), float(i), np.float32))
    samples = folder_samples(tmp_path / "f", gt)
    assert [s.name for s in samples] == expect
    assert [int(s.load_rgb()[0, 0, 0]) for s in samples] == [float(s.load_gt()[0, 0]) for s in samples] == [1, 2, 10]


def test_read_rgb_errors_are_one_line(tmp_path: Path) -> None:
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "text.png").write_text("not an image")
    for name in ("empty.png", "text.png", "missing.png"):
        with pytest.raises(DlnetError, match="cannot read image") as err:
            read_rgb(tmp_path / name)
        assert "\n" not in str(err.value)

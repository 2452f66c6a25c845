"""The training dataset: snippets and their K at the training size, frame ranges, KITTI splits, augmentation of a
sample (a function of seed, epoch and index), near-static snippets."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.train.dataset import build_dataset, kitti_dataset

K_TEXT = "50 0 48\n0 50 32\n0 0 1\n"


def _frames(n: int, w: int = 96, h: int = 64, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    base = (rng.random((h, w, 3)) * 255).astype(np.uint8)
    return [np.roll(base, 3 * i, axis=1) for i in range(n)]


def _image_folder(tmp: Path, n: int, k: bool = True) -> Path:
    tmp.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(_frames(n)):
        cv2.imwrite(str(tmp / f"{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    if k:
        (tmp / "K.txt").write_text(K_TEXT)
    return tmp


def test_image_folder_snippets_and_intrinsics(tmp_path):
    folder = _image_folder(tmp_path / "seq", 6)
    ds = build_dataset([folder], size=(64, 32), augment=False)
    assert len(ds) == 4
    item = ds[0]
    assert item["frames"].shape == (3, 3, 32, 64) and item["inputs"].shape == (3, 3, 32, 64)
    assert item["frames"].dtype == torch.float32
    assert 0 <= float(item["frames"].min()) <= float(item["frames"].max()) <= 1
    assert not bool(item["has_depth"]) and float(item["depth"].abs().sum()) == 0
    # K follows exactly the inference preprocessing (crop to 2:1, resize)
    pre = Preprocessor((96, 64), (64, 32), load_intrinsics(folder / "K.txt"))
    assert np.allclose(item["K"].numpy(), pre.K.K, atol=1e-6)
    # frames are the files' (t-1, t, t+1), preprocessed the same way
    files = sorted(folder.glob("*.png"))
    for j, f in enumerate(files[0:3]):
        ref = pre(cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB))
        assert np.array_equal((item["frames"][j].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8), ref)
    # stride 2: 3 frames left -> one snippet (0, 2, 4)
    ds2 = build_dataset([folder], size=(64, 32), frame_stride=2, augment=False)
    assert len(ds2) == 1
    # frame range
    ds3 = build_dataset([folder], size=(64, 32), augment=False, frame_range=(1, 5))
    assert [s.target for s in ds3.snippets] == [2, 3]
    # the range is in original frame numbers: stride 2 over [0, 5) -> frames 0, 2, 4
    ds4 = build_dataset([folder], size=(64, 32), augment=False, frame_stride=2, frame_range=(0, 5))
    assert [(s.prev, s.target, s.next) for s in ds4.snippets] == [(0, 1, 2)]
    with pytest.raises(DlnetError, match="snippet needs 3"):
        build_dataset([folder], size=(64, 32), augment=False, frame_stride=2, frame_range=(0, 4))


def test_kitti_split(tmp_path):
    root = tmp_path / "kitti"
    date = root / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync" / "image_02" / "data"
    drive.mkdir(parents=True)
    for i, f in enumerate(_frames(5, w=128, h=40)):
        cv2.imwrite(str(drive / f"{i:010d}.png"), f)
    (date / "calib_cam_to_cam.txt").write_text(
        "S_rect_02: 1.280000e+02 4.000000e+01\n"
        "P_rect_02: 60.0 0.0 64.0 44.0 0.0 60.0 20.0 0.1 0.0 0.0 1.0 0.002\n"
    )
    split = tmp_path / "split.txt"
    split.write_text(
        "2011_09_26/2011_09_26_drive_0001_sync 1 l\n"
        "2011_09_26/2011_09_26_drive_0001_sync 3 l\n"
        "2011_09_26/2011_09_26_drive_0001_sync 4 l\n"  # no next frame: skipped
        "2011_09_26/2011_09_26_drive_0001_sync 2 r\n"  # no image_03: skipped
    )
    ds = kitti_dataset(root, split, size=(64, 32), augment=False)
    assert [(s.prev, s.target, s.next) for s in ds.snippets] == [(0, 1, 2), (2, 3, 4)]
    assert ds.missing == 2
    item = ds[0]
    assert item["frames"].shape == (3, 3, 32, 64)
    pre = Preprocessor((128, 40), (64, 32), Intrinsics(60.0, 60.0, 64.0, 20.0, 128, 40))
    assert np.allclose(item["K"].numpy(), pre.K.K)
    bad = tmp_path / "bad.txt"
    bad.write_text("2011_09_26/x one l\n")
    with pytest.raises(DlnetError, match="expected"):
        kitti_dataset(root, bad, size=(64, 32))


def test_augmentation_deterministic_and_only_on_inputs(tmp_path):
    folder = _image_folder(tmp_path / "seq", 6)
    plain = build_dataset([folder], size=(64, 32), augment=False)
    aug = build_dataset([folder], size=(64, 32), augment=True, seed=7)
    flips = jitters = 0
    for epoch in range(3):
        for i in range(len(aug)):
            a, b, p = aug[(epoch, i)], aug[(epoch, i)], plain[i]
            assert torch.equal(a["inputs"], b["inputs"]) and torch.equal(a["frames"], b["frames"])
            flipped = not torch.equal(a["frames"], p["frames"])
            if flipped:
                flips += 1
                assert torch.equal(a["frames"], p["frames"].flip(-1))
                assert a["K"][0, 2] == pytest.approx(64 - 1 - float(p["K"][0, 2]))
            else:
                assert torch.equal(a["K"], p["K"])
            if not torch.equal(a["inputs"], a["frames"]):
                jitters += 1
    assert 0 < flips < 12 and 0 < jitters < 12
    assert not torch.equal(aug[(0, 1)]["inputs"], aug[(1, 1)]["inputs"]) or not torch.equal(
        aug[(0, 2)]["inputs"], aug[(1, 2)]["inputs"]
    )


def test_static_snippets_skipped(tmp_path):
    folder = tmp_path / "static"
    folder.mkdir()
    frames = _frames(6)
    frames[3] = frames[2]  # frame 3 is a copy of 2: snippets with target 2 or 3 are near-static
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i:04d}.png"), f)
    (folder / "K.txt").write_text(K_TEXT)
    ds = build_dataset([folder], size=(64, 32), augment=False, static_threshold=0.01)
    assert [s.target for s in ds.snippets] == [1, 4]

"""Training data: sources, snippets, intrinsics at the training size, augmentation, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.geometry.se3 import pose_from_axis_angle
from dlnet_cli.geometry.warp import warp
from dlnet_cli.inference.preprocess import Preprocessor as VideoPreprocessor
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.train.augment import ColorJitterParams, color_jitter, flip_intrinsics
from dlnet_cli.train.dataset import build_dataset, kitti_dataset
from dlnet_cli.train.sources import open_source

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
    pre = VideoPreprocessor((96, 64), (64, 32), load_intrinsics(folder / "K.txt"))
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


def test_bad_input(tmp_path):
    with pytest.raises(DlnetError, match="snippet needs 3"):
        build_dataset([_image_folder(tmp_path / "two", 2)], size=(64, 32))
    with pytest.raises(DlnetError, match="no intrinsics"):
        build_dataset([_image_folder(tmp_path / "nok", 4, k=False)], size=(64, 32))
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    (tmp_path / "K.txt").write_text(K_TEXT)
    with pytest.raises(DlnetError, match="cannot read video"):
        build_dataset([bad], size=(64, 32))
    with pytest.raises(DlnetError, match="does not exist"):
        build_dataset([tmp_path / "missing"], size=(64, 32))
    with pytest.raises(DlnetError, match="frame-stride"):
        build_dataset([tmp_path / "two"], size=(64, 32), frame_stride=0)


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0) -> None:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()


def test_video_source_random_access(tmp_path):
    n = 12
    # frames whose mean brightness encodes the index (robust to compression)
    frames = [np.full((64, 96, 3), 20 * i + 10, np.uint8) for i in range(n)]
    video = tmp_path / "drive.mp4"
    _write_video(video, frames)
    (tmp_path / "K.txt").write_text(K_TEXT)
    src = open_source(video, (64, 32))
    assert len(src) == n

    def idx(img):
        return int(round((float(img.mean()) - 10) / 20))

    for i in [5, 0, 11, 3, 4, 10, 2]:  # back and forth: seeks and forward reads
        assert idx(src.frame(i)) == i
    src2 = open_source(video, (64, 32), frame_stride=3)
    assert len(src2) == 4
    assert [idx(src2.frame(i)) for i in (3, 1, 0, 2)] == [9, 3, 0, 6]
    # a fresh copy (as in a DataLoader worker) decodes on its own
    import pickle

    clone = pickle.loads(pickle.dumps(src2))
    assert clone._cap is None and idx(clone.frame(2)) == 6
    ds = build_dataset([video], size=(64, 32), augment=False)
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2, shuffle=False)
    means = [b["frames"].mean(dim=(2, 3, 4)) for b in loader]
    got = torch.cat(means) * 255
    expect = torch.tensor([[20.0 * (t - 1) + 10, 20.0 * t + 10, 20.0 * (t + 1) + 10] for t in range(1, n - 1)])
    assert torch.allclose(got, expect, atol=6.0)  # mp4v level shifts


def test_synth_drive_folder_has_depth(tmp_path):
    import dlnet_cli.synth as synth
    out = synth.render_drive(tmp_path / "drive", frames=4, seed=5, size=(128, 48), progress=False)
    ds = build_dataset([out], size=(64, 32), augment=False)
    assert len(ds) == 2 and ds.has_depth
    item = ds[1]
    gt = np.load(out / "gt" / "depth" / "000002.npy")
    pre = VideoPreprocessor((128, 48), (64, 32), load_intrinsics(out / "K.txt"))
    x0, y0, cw, ch = pre.box
    ref = cv2.resize(gt[y0 : y0 + ch, x0 : x0 + cw], (64, 32), interpolation=cv2.INTER_NEAREST)
    assert bool(item["has_depth"]) and np.array_equal(item["depth"][0].numpy(), ref)


def test_7scenes_folder(data_dir):
    folder = data_dir / "7scenes" / "frames"
    ds = build_dataset([folder], size=(64, 48), augment=False, frame_range=(0, 4))
    assert len(ds) == 2 and ds.has_depth
    item = ds[0]
    d = item["depth"][0].numpy()
    valid = d[d > 0]
    assert valid.size > 0.5 * d.size and 0.3 < float(np.median(valid)) < 6  # metres (from mm)
    K = item["K"].numpy()
    assert K[0, 0] == pytest.approx(585 * 64 / 640) and K[0, 2] == pytest.approx((320 + 0.5) * 64 / 640 - 0.5)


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
    pre = VideoPreprocessor((128, 40), (64, 32), Intrinsics(60.0, 60.0, 64.0, 20.0, 128, 40))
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


def test_color_jitter_same_parameters_for_the_snippet():
    x = torch.rand(1, 3, 8, 8).expand(3, 3, 8, 8).contiguous()  # three identical frames
    p = ColorJitterParams(1.15, 0.85, 1.1, 0.07)
    y = color_jitter(x, p)
    assert torch.allclose(y[0], y[1]) and torch.allclose(y[1], y[2]) and not torch.allclose(y[0], x[0])
    ident = color_jitter(x, ColorJitterParams(1.0, 1.0, 1.0, 0.0))
    assert torch.allclose(ident, x, atol=1e-6)
    # brightness is multiplicative (torchvision semantics)
    assert torch.allclose(color_jitter(x * 0.5, ColorJitterParams(1.2, 1, 1, 0)), x * 0.6, atol=1e-6)


def test_flipped_intrinsics_are_exact_for_warping():
    """Warping the mirrored snippet with the mirrored depth, pose and flipped K gives the mirror of the warp."""
    torch.manual_seed(0)
    H, W = 24, 40
    K = np.array([[30.0, 0, 17.3], [0, 30.0, 11.0], [0, 0, 1]])
    Kf = flip_intrinsics(K, W)
    src = torch.rand(1, 3, H, W, dtype=torch.float64)
    depth = 2 + torch.rand(1, 1, H, W, dtype=torch.float64)
    T = pose_from_axis_angle(
        torch.tensor([[0.01, 0.03, -0.02]], dtype=torch.float64), torch.tensor([[0.1, -0.05, 0.2]], dtype=torch.float64)
    )
    M = torch.diag(torch.tensor([-1.0, 1, 1, 1], dtype=torch.float64))[None]
    Kt = torch.as_tensor(K)[None]
    Kft = torch.as_tensor(Kf)[None]
    w, _ = warp(src, depth, T, Kt)
    wf, _ = warp(src.flip(-1), depth.flip(-1), M @ T @ M, Kft)
    inner = (slice(None), slice(None), slice(3, -3), slice(3, -3))
    assert torch.allclose(wf.flip(-1)[inner], w[inner], atol=1e-9)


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

"""Training sequences: video random access (in DataLoader workers too), synth drives and 7-Scenes folders with GT
depth, bad input (one-line errors)."""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dlnet_cli.errors import DlnetError
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.intrinsics import load_intrinsics
from dlnet_cli.train.dataset import build_dataset
from dlnet_cli.train.sources import ImageSequence, VideoSequence, open_sequence

K_TEXT = "50 0 48\n0 50 32\n0 0 1\n"


def test_bad_input(tmp_path, make_sequence):
    with pytest.raises(DlnetError, match="snippet needs 3"):
        build_dataset([make_sequence(tmp_path / "two", n=2)], size=(64, 32))
    (make_sequence(tmp_path / "nok", n=4) / "K.txt").unlink()
    with pytest.raises(DlnetError, match="no intrinsics"):
        build_dataset([tmp_path / "nok"], size=(64, 32))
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


def test_video_sequence_random_access(tmp_path):
    n = 12
    # frames whose mean brightness encodes the index (robust to compression)
    frames = [np.full((64, 96, 3), 20 * i + 10, np.uint8) for i in range(n)]
    video = tmp_path / "drive.mp4"
    _write_video(video, frames)
    (tmp_path / "K.txt").write_text(K_TEXT)
    src = open_sequence(video, (64, 32))
    assert isinstance(src, VideoSequence) and len(src) == n

    def idx(img):
        return int(round((float(img.mean()) - 10) / 20))

    for i in [5, 0, 11, 3, 4, 10, 2]:  # back and forth: seeks and forward reads
        assert idx(src.frame(i)) == i
    src2 = open_sequence(video, (64, 32), frame_stride=3)
    assert len(src2) == 4
    assert [idx(src2.frame(i)) for i in (3, 1, 0, 2)] == [9, 3, 0, 6]
    # a fresh copy (as in a DataLoader worker) decodes on its own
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
    assert isinstance(ds.sequences[0], ImageSequence) and len(ds) == 2 and ds.has_depth
    item = ds[1]
    gt = np.load(out / "gt" / "depth" / "000002.npy")
    pre = Preprocessor((128, 48), (64, 32), load_intrinsics(out / "K.txt"))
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

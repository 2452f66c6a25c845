"""Frame sources (video, image folder, single image): timestamps, names, order, validation, image sizes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.frames import batched, open_source


def _frames(n: int, w: int = 64, h: int = 48) -> list[np.ndarray]:
    out = []
    for i in range(n):
        img = np.zeros((h, w, 3), np.uint8)
        img[:, :, 0] = 40 * i % 256
        img[h // 4 : h // 2, (3 * i) % w : (3 * i) % w + 8] = 255
        out.append(img)
    return out


def write_video(path: Path, n: int, w: int = 64, h: int = 48, fps: float = 10.0) -> Path:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in _frames(n, w, h):
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()
    return path


def write_folder(path: Path, n: int, w: int = 64, h: int = 48) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(_frames(n, w, h)):
        cv2.imwrite(str(path / f"img_{i:03d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    return path


def test_video_source_streams_frames_with_timestamps(tmp_path):
    src = open_source(write_video(tmp_path / "v.mp4", 6))
    assert (src.width, src.height, src.num_frames, src.fps) == (64, 48, 6, 10.0)
    frames = list(src)
    assert [f.index for f in frames] == list(range(6))
    assert [f.name for f in frames] == [f"{i:06d}" for i in range(6)]
    np.testing.assert_allclose([f.time for f in frames], np.arange(6) / 10.0, atol=1e-6)
    assert frames[0].rgb.shape == (48, 64, 3) and frames[0].rgb.dtype == np.uint8
    assert frames[2].rgb[..., 0].mean() == pytest.approx(80, abs=6)  # RGB order (red channel ramps)
    # every / max_frames keep input indices and times
    sub = list(open_source(tmp_path / "v.mp4", every=2, max_frames=2, min_frames=1))
    assert [f.index for f in sub] == [0, 2]
    assert sub[1].time == pytest.approx(0.2, abs=1e-6)
    assert [len(b) for b in batched(iter(src), 4)] == [4, 2]


def test_image_folder_sorted_names_and_fps(tmp_path):
    folder = write_folder(tmp_path / "imgs", 4)
    (folder / "notes.txt").write_text("not an image")
    src = open_source(folder, fps=5.0)
    frames = list(src)
    assert [f.name for f in frames] == [f"img_{i:03d}" for i in range(4)]
    assert [f.time for f in frames] == pytest.approx([0.0, 0.2, 0.4, 0.6])
    single = open_source(folder / "img_001.png", min_frames=1, allow_single_image=True)
    assert [f.name for f in single] == ["img_001"]


def _empty(p: Path) -> Path:
    (p / "empty.mp4").write_bytes(b"")
    return p / "empty.mp4"


def _text(p: Path) -> Path:
    (p / "text.mp4").write_text("hello, not a video\n" * 20)
    return p / "text.mp4"


def _garbage_folder(p: Path) -> Path:
    (p / "bad").mkdir()
    (p / "bad" / "a.png").write_bytes(b"garbage")
    return p / "bad"


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p: p / "missing.mp4", "does not exist"),
        (_empty, "is empty"),
        (_text, "video"),
        (lambda p: write_video(p / "two.mp4", 2), "at least 3"),
        (lambda p: (p / "none").mkdir() or p / "none", "no images"),
        (_garbage_folder, "cannot read"),
        (lambda p: write_folder(p / "one", 1) / "img_000.png", "single image"),
    ],
)
def test_bad_inputs(tmp_path, make, match):
    with pytest.raises(DlnetError, match=match):
        open_source(make(tmp_path))


def test_mismatched_image_sizes(tmp_path):
    folder = write_folder(tmp_path / "imgs", 3)
    cv2.imwrite(str(folder / "img_999.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(DlnetError, match="is 10x10, but the first image is 64x48"):
        list(open_source(folder))
    # a folder of photos: each keeps its own size; the source's size is the first one's
    photos = open_source(folder, one_size=False)
    assert (photos.width, photos.height) == (64, 48)
    assert [f.rgb.shape[:2] for f in photos] == [(48, 64)] * 3 + [(10, 10)]

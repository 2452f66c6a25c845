"""``run_depth`` with ground truth injected: files at the input resolution named by frame, every format; photos of
different sizes each at their own."""

from __future__ import annotations

import json

import cv2
import numpy as np

from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.inference.providers import GroundTruthDepth
from dlnet_cli.io.depthmaps import read_depth_png16
from dlnet_cli.io.frames import ArraySource
from dlnet_cli.reconstruct.depth_run import DepthRunOptions, run_depth
from dlnet_cli.reconstruct.stream import PreprocessorPerSize, ScaleConfig


def test_depth_files_at_input_resolution_named_by_frame(gt_drive, tmp_path):
    d, rgb, depth, W, H, FACTOR = gt_drive.drive, gt_drive.rgb, gt_drive.depth, gt_drive.width, gt_drive.height, \
        gt_drive.factor
    pad = 16  # frames 416x160: the default crop keeps the centred 416x128 band = the original frame
    frames = [np.pad(f, ((pad, pad), (0, 0), (0, 0))) for f in rgb[:4]]
    K = Intrinsics(d.K[0, 0], d.K[1, 1], d.K[0, 2], d.K[1, 2] + pad, W, H + 2 * pad)
    pre = Preprocessor((W, H + 2 * pad), (W, H), K)
    assert pre.box == (0, pad, W, H)
    s = run_depth(ArraySource(frames, fps=10), pre, GroundTruthDepth(lambda i: depth[i], FACTOR), tmp_path,
                  ScaleConfig("road", camera_height=1.65),
                  options=DepthRunOptions(formats=("png", "png16", "npy", "mp4")))
    assert s["units"] == "meters" and s["frames"] == 4
    names = sorted(p.name for p in (tmp_path / "npy").iterdir())
    assert names == [f"{i:06d}.npy" for i in range(4)]
    full = np.load(tmp_path / "npy" / "000002.npy")
    assert full.shape == (H + 2 * pad, W)
    assert full[:pad].max() == 0 and full[-pad:].max() == 0
    inside = full[pad:-pad]
    valid = depth[2] > 0
    np.testing.assert_allclose(inside[valid], depth[2][valid], rtol=0.02)  # metric again (flat-road scale)
    png16 = read_depth_png16(tmp_path / "png16" / "000002.png")
    np.testing.assert_allclose(png16, np.clip(full, 0, 255.99), atol=1 / 256 + 1e-6)
    assert (tmp_path / "color" / "000003.png").is_file() and (tmp_path / "depth.mp4").stat().st_size > 0
    assert (tmp_path / "preview_depth.png").is_file()
    assert not [p.name for p in tmp_path.rglob(".*")]
    assert "size" not in json.loads((tmp_path / "run.json").read_text())["per_frame"][0]


def test_photos_of_different_sizes_each_at_their_own(tmp_path):
    sizes = [(96, 48), (50, 60), (96, 48)]
    photos = [np.random.default_rng(i).integers(0, 255, (h, w, 3), dtype=np.uint8) for i, (w, h) in enumerate(sizes)]
    pre = PreprocessorPerSize(Preprocessor(sizes[0], (32, 16)))
    s = run_depth(ArraySource(photos), pre, GroundTruthDepth(lambda i: np.full((16, 32), 2.0 + i, np.float32)),
                  tmp_path, ScaleConfig("none"), options=DepthRunOptions(formats=("npy", "png16", "mp4")))
    for i, (w, h) in enumerate(sizes):
        full = np.load(tmp_path / "npy" / f"{i:06d}.npy")
        assert full.shape == (h, w) and full.max() == 2.0 + i
        assert read_depth_png16(tmp_path / "png16" / f"{i:06d}.png").shape == (h, w)
    assert [f.get("size") for f in s["per_frame"]] == [None, [50, 60], None]
    assert s["per_frame"][1]["crop"] == [0, 18, 50, 25]
    video = cv2.VideoCapture(str(tmp_path / "depth.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 and int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 192
    video.release()

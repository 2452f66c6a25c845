"""The static region in ``reconstruct``: found from the video and kept out of fusion (static_mask.png, run.json),
a user's ``--mask``, ``--no-static-mask``, letterbox bars cropped before the network with K following."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.inference.providers import GroundTruthDepth, GroundTruthPoses
from dlnet_cli.io.frames import ArraySource
from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
from dlnet_cli.reconstruct.static_region import prepare_static
from dlnet_cli.reconstruct.stream import ScaleConfig
from dlnet_cli.synth import SynthDrive
from dlnet_cli.synth.dashcam import DashcamSpec
from dlnet_cli.synth.spec import WorldSpec

SIZE = (416, 128)


@pytest.fixture(scope="module")
def hood_drive():
    """20 frames of the v1 street with a hood and a timestamp: frames, GT depth, poses, gt/static, K."""
    d = SynthDrive(seed=3, frames=20, size=SIZE, spec=WorldSpec(dashcam=DashcamSpec(hood=True, overlay=True)))
    fr = [d.render_frame(i) for i in range(d.frames)]
    return [f.rgb for f in fr], np.stack([f.depth for f in fr]), d.poses(), fr[0].static, d.K


def _run(drive, out, **opts):
    rgb, depth, poses, _, K = drive
    pre = Preprocessor(SIZE, SIZE, Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *SIZE))
    return run_reconstruct(ArraySource(rgb), pre, GroundTruthDepth(lambda i: depth[i]), GroundTruthPoses(poses), out,
                           ScaleConfig("none"), ReconstructOptions(voxel=0.2, refine_poses=False, **opts))


def test_static_pixels_stay_out_of_the_cloud(hood_drive, tmp_path):
    gt = hood_drive[3]
    on = _run(hood_drive, tmp_path / "on")
    off = _run(hood_drive, tmp_path / "off", static_mask=False)
    sm = on["static_mask"]
    assert sm["source"] == "auto" and abs(sm["share"] - gt.mean()) < 0.06 and sm["file"] == "static_mask.png"
    png = cv2.imread(str(tmp_path / "on" / "static_mask.png"), cv2.IMREAD_GRAYSCALE)
    found = png == 0  # white = use
    iou = (found & gt).sum() / (found | gt).sum()
    # 20 frames (2 s) of a straight street: its far end stands nearly still, and the parts of the hood's region that
    # merge with the road (where cars and shadows pass) go with it (0.76)
    assert iou >= 0.75, iou
    assert off["static_mask"]["source"] == "off" and not (tmp_path / "off" / "static_mask.png").exists()
    assert on["cloud"]["points_in"] < off["cloud"]["points_in"]  # the hood's pixels are not fused ...
    np.testing.assert_allclose(json.loads((tmp_path / "on" / "run.json").read_text())["scale"]["per_frame"],
                               off["scale"]["per_frame"])  # ... and nothing else changes with GT poses


def test_user_mask_and_bad_masks(hood_drive, tmp_path):
    m = np.full((SIZE[1], SIZE[0]), 255, np.uint8)
    m[96:] = 0
    cv2.imwrite(str(tmp_path / "mine.png"), m)
    s = _run(hood_drive, tmp_path / "user", mask=tmp_path / "mine.png")
    assert s["static_mask"]["source"] == "user" and s["static_mask"]["share"] == pytest.approx(32 / 128)
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros_like(m))
    with pytest.raises(DlnetError, match="all black"):
        _run(hood_drive, tmp_path / "bad", mask=tmp_path / "black.png")
    assert not (tmp_path / "bad" / "run.json").exists()


def test_letterbox_bars_are_cropped_and_K_follows():
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(8):  # a moving scene (fresh texture every frame) between black bars of 16 rows
        f = rng.integers(40, 220, (144, 256, 3), dtype=np.uint8)
        f[:16], f[-16:] = 0, 0
        frames.append(f)
    K = Intrinsics(200.0, 200.0, 127.5, 71.5, 256, 144)
    pre = Preprocessor((256, 144), (208, 64), K)
    new, region = prepare_static(ArraySource(frames), pre)
    assert region.letterbox == (16, 16, 0, 0)
    x0, y0, w, h = new.box
    assert y0 >= 16 and y0 + h <= 144 - 16 and region.crop == list(new.box)
    np.testing.assert_allclose(new.K.K, K.crop(*new.box).resize(208, 64).K)
    bars = Preprocessor((256, 144), (256, 128), K)  # a 2:1 model: the default band would take the bars in
    assert bars.box == (0, 8, 256, 128)
    new, region = prepare_static(ArraySource(frames), bars)
    assert new.box == (16, 16, 224, 112) and new.K.K[1, 2] == pytest.approx((K.cy - 16 + 0.5) * 128 / 112 - 0.5)


def test_the_road_box_moves_above_a_hood():
    from dlnet_cli.reconstruct.static_region import StaticRegion

    K = Intrinsics(200.0, 200.0, 207.5, 63.5, 416, 128)
    pre = Preprocessor(SIZE, SIZE, K)
    hood = np.zeros((128, 416), bool)
    hood[96:] = True  # the lower quarter
    region = StaticRegion("auto", hood, model=hood)
    cfg = region.refine_options(pre).config
    top = 63.5 / 128 + 0.05  # the box keeps 5 % of the image below the level horizon (row cy)
    assert cfg.road_rows == pytest.approx((top, 0.75)) and region.summary()["road_rows"] == [round(top, 3), 0.75]
    assert StaticRegion("off").refine_options(pre).config.road_rows == (0.65, 1.0)

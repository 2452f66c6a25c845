"""Preprocessing of input frames to the model's input: the default crop, K following the crop and resize exactly,
explicit and no crop, undistortion."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor, default_crop, parse_crop


def test_default_crop_geometry():
    # 16:9 dashcam to 416x128: full width, centred vertical band (drops sky and bonnet)
    assert default_crop(1280, 720, 416 / 128) == (0, 163, 1280, 394)
    assert default_crop(1280, 720, 416 / 128, crop_v=1.0) == (0, 326, 1280, 394)
    # wider than the model (KITTI): centred horizontally, full height
    assert default_crop(1242, 375, 416 / 128) == (11, 0, 1219, 375)
    assert parse_crop("1,2,30,40") == (1, 2, 30, 40)
    with pytest.raises(DlnetError):
        parse_crop("1,2,3")


def test_preprocess_k_follows_exactly():
    intr = Intrinsics(700.0, 710.0, 640.0, 350.0, 1280, 720)
    pre = Preprocessor((1280, 720), (416, 128), intr)
    x0, y0, cw, ch = pre.box
    expect = intr.crop(x0, y0, cw, ch).resize(416, 128)
    assert pre.K == expect
    # a 3D point keeps its position in the crop (pixel centres at integer coordinates, as cv2.resize samples)
    X = np.array([1.3, -0.4, 9.0])
    u_in = intr.fx * X[0] / X[2] + intr.cx
    v_in = intr.fy * X[1] / X[2] + intr.cy
    u_out = pre.K.fx * X[0] / X[2] + pre.K.cx
    v_out = pre.K.fy * X[1] / X[2] + pre.K.cy
    assert u_out == pytest.approx((u_in - x0 + 0.5) * 416 / cw - 0.5)
    assert v_out == pytest.approx((v_in - y0 + 0.5) * 128 / ch - 0.5)
    # K of another resolution (same aspect) is rescaled to the input first
    half = Intrinsics(350.0, 355.0, 320.0, 175.0, 640, 360)
    assert Preprocessor((1280, 720), (416, 128), half).K_in == half.resize(1280, 720)
    # the image follows the box
    img = np.zeros((720, 1280, 3), np.uint8)
    img[y0 : y0 + ch, x0 : x0 + cw] = 200
    out = pre(img)
    assert out.shape == (128, 416, 3) and out.min() == 200
    # depth back to the input resolution: zeros outside the crop
    full = pre.uncrop(np.full((128, 416), 5.0, np.float32))
    assert full.shape == (720, 1280)
    assert full[y0:y0 + ch].min() == 5.0 and full[:y0].max() == 0 and full[y0 + ch:].max() == 0


def test_preprocess_explicit_and_no_crop():
    intr = Intrinsics(700.0, 700.0, 640.0, 360.0, 1280, 720)
    squash = Preprocessor((1280, 720), (416, 128), intr, no_crop=True)
    assert squash.box == (0, 0, 1280, 720)
    assert squash.K.fx == pytest.approx(700 * 416 / 1280) and squash.K.fy == pytest.approx(700 * 128 / 720)
    box = Preprocessor((1280, 720), (416, 128), intr, crop=(100, 200, 832, 256))
    assert box.box == (100, 200, 832, 256) and box.K.cx == pytest.approx((640 - 100 + 0.5) / 2 - 0.5)
    with pytest.raises(DlnetError, match="does not fit"):
        Preprocessor((1280, 720), (416, 128), intr, crop=(1000, 0, 832, 256))
    with pytest.raises(DlnetError, match="aspect"):
        Preprocessor((1280, 720), (416, 128), Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480))


def test_undistortion_once_and_k_of_the_undistorted_camera():
    W, H = 320, 240
    intr = Intrinsics(260.0, 260.0, 160.0, 120.0, W, H, dist=(-0.25, 0.07, 0.0, 0.0, 0.0))
    pre = Preprocessor((W, H), (W, H), intr, no_crop=True)
    assert pre.maps is not None and pre.K_in.dist is None and pre.K.dist is None
    # a dot drawn where the distorted camera sees a 3D point lands where the undistorted camera projects it
    X = np.array([[0.55, 0.35, 1.0]])
    uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), intr.K, np.array(intr.dist))
    img = np.zeros((H, W, 3), np.uint8)
    cv2.circle(img, tuple(int(round(c)) for c in uv[0, 0]), 3, (255, 255, 255), -1)
    und = pre.undistort(img)[..., 0].astype(np.float64)
    vs, us = np.nonzero(und > 100)
    k = pre.K_in
    assert us.mean() == pytest.approx(k.fx * X[0, 0] / X[0, 2] + k.cx, abs=1.0)
    assert vs.mean() == pytest.approx(k.fy * X[0, 1] / X[0, 2] + k.cy, abs=1.0)

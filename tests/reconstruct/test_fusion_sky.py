"""Sky (depth predicted at or near the model's maximum) stays out of the fused cloud."""

from __future__ import annotations

import numpy as np
import pytest

from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor
from dlnet_cli.io.frames import ArraySource, Frame
from dlnet_cli.reconstruct.fusion import SKY_DEPTH_FRACTION, sky_depth, valid_depth_mask
from dlnet_cli.reconstruct.reconstruct_run import Reconstruction, ReconstructOptions
from dlnet_cli.reconstruct.stream import FrameResult

W, H = 64, 48


def _sky_frame(raw_near: float = 5.0, raw_sky: float = 100.0) -> np.ndarray:
    """(H, W) relative depth: top half at ``raw_sky`` (the model's max depth), bottom half a wall at ``raw_near``."""
    d = np.full((H, W), raw_near, np.float32)
    d[: H // 2] = raw_sky
    return d


def test_far_depth_is_a_hole():
    d = _sky_frame()
    assert sky_depth(100.0) == pytest.approx(SKY_DEPTH_FRACTION * 100.0)
    assert sky_depth(100.0, 2.5, 0.9) == pytest.approx(225.0)
    assert sky_depth(None) is None and sky_depth(100.0, 1.0, 0.0) is None
    m = valid_depth_mask(d, max_depth=1000.0, far_depth=90.0)
    assert not m[: H // 2 + 1].any()  # the sky and the row next to it (a depth edge against a hole)
    assert m[H // 2 + 1 :].all()
    # without the cut, the top half is a "wall" at 100: kept (the edge rows between the two go)
    m0 = valid_depth_mask(d, max_depth=1000.0)
    assert m0[: H // 2 - 1].all() and not m0[H // 2 - 1 : H // 2 + 1].any()
    # at 0.89 x max depth the pixel is not sky
    assert valid_depth_mask(_sky_frame(raw_sky=89.0), 1000.0, far_depth=90.0)[: H // 2 - 1].all()


@pytest.mark.parametrize("fraction", [SKY_DEPTH_FRACTION, 0.0])
def test_frame_with_sky_adds_no_point_there(tmp_path, fraction):
    """A frame whose top half is predicted at the model's max depth (100 relative units, metric scale 2.5: 250 m,
    within --max-depth 1000) adds points of the bottom half only; with the cut off (fraction 0), the top half too."""
    K = Intrinsics(40.0, 40.0, (W - 1) / 2, (H - 1) / 2, W, H)
    pre = Preprocessor((W, H), (W, H), K)
    rgb = np.full((H, W, 3), 128, np.uint8)
    opts = ReconstructOptions(voxel=0.5, max_depth=1000.0, sky_fraction=fraction, keep_radius=1e6)
    rec = Reconstruction(ArraySource([rgb] * 3), pre, opts, tmp_path, model_max_depth=100.0)
    scale = 2.5
    res = FrameResult(0, Frame(0, 0.0, "000000", rgb), rgb, _sky_frame() * scale, scale, scale, np.eye(4), pre)
    try:
        rec.fuse(res)
        pts, _ = rec.fusion.points()
    finally:
        rec.close()
    below = pts[:, 1] > 0  # y down: rows below the principal point (the bottom half)
    assert below.any() and np.allclose(pts[below, 2], 5.0 * scale, atol=0.5)
    if fraction > 0:
        assert below.all()  # nothing from the top half
    else:
        assert (~below).sum() > 0 and np.allclose(pts[~below, 2], 250.0, atol=0.5)


@pytest.mark.parametrize("use_mask", [True, False])
def test_blue_sky_predicted_near_stays_out_with_the_sky_mask(tmp_path, use_mask):
    """Weights that never learned sky = far put a smooth blue sky at a wall's depth (5 units, within every cut):
    the classical sky mask (masks/sky.py) still keeps it out of the cloud; with ``--no-sky-mask`` it is a wall."""
    K = Intrinsics(40.0, 40.0, (W - 1) / 2, (H - 1) / 2, W, H)
    pre = Preprocessor((W, H), (W, H), K)
    rgb = np.full((H, W, 3), 90, np.uint8)  # a grey road below
    rgb[: H // 2] = (110, 160, 230)  # a blue sky above the horizon (row cy)
    opts = ReconstructOptions(voxel=0.5, max_depth=1000.0, keep_radius=1e6)
    opts.sky_mask = use_mask
    rec = Reconstruction(ArraySource([rgb] * 3), pre, opts, tmp_path, model_max_depth=100.0)
    depth = np.full((H, W), 5.0, np.float32)
    res = FrameResult(0, Frame(0, 0.0, "000000", rgb), rgb, depth, 1.0, 1.0, np.eye(4), pre)
    try:
        rec.fuse(res)
        pts, _ = rec.fusion.points()
        share = rec.sky_share()
    finally:
        rec.close()
    above = pts[:, 1] < 0
    assert (pts[:, 1] > 0).any()
    if use_mask:
        assert not above.any() and res.sky is not None and share == pytest.approx(0.5, abs=0.02)
    else:
        assert above.sum() > 0 and res.sky is None and share is None

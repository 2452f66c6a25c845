"""Depth metrics: Monodepth2's formulas, crops, median scaling and the accumulator on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.depth_metrics import (
    DepthAccumulator,
    compute_depth_errors,
    evaluate_depth_frame,
    evaluation_mask,
    garg_crop_mask,
    make3d_crop_mask,
)


def _gt(h: int = 60, w: int = 200, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    gt = rng.uniform(1.0, 30.0, size=(h, w)).astype(np.float32)
    gt[rng.random((h, w)) < 0.3] = 0.0  # sparse, like LiDAR
    return gt


def _monodepth2_errors(gt: np.ndarray, pred: np.ndarray) -> tuple[float, ...]:
    """Verbatim port of Monodepth2's compute_errors (the reference)."""
    thresh = np.maximum((gt / pred), (pred / gt))
    a1 = (thresh < 1.25).mean()
    a2 = (thresh < 1.25**2).mean()
    a3 = (thresh < 1.25**3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3


def test_compute_errors_matches_monodepth2() -> None:
    rng = np.random.default_rng(1)
    gt = rng.uniform(1, 80, 5000)
    pred = gt * rng.uniform(0.6, 1.6, 5000)
    ours = compute_depth_errors(gt, pred)
    ref = _monodepth2_errors(gt, pred)
    for k, r in zip(("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"), ref, strict=True):
        assert ours[k] == pytest.approx(r, rel=1e-12)
    assert ours["log10"] == pytest.approx(np.mean(np.abs(np.log10(gt) - np.log10(pred))))


@pytest.mark.parametrize("protocol", ["eigen", "make3d", "none"])
def test_twice_gt_median_scaling(protocol: str) -> None:
    gt = _gt()
    res = evaluate_depth_frame(gt, 2.0 * gt, protocol=protocol)
    assert res.metrics["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert res.metrics["rmse"] == pytest.approx(0.0, abs=1e-4)
    assert res.metrics["a1"] == 1.0
    assert res.ratio == pytest.approx(0.5)


def test_twice_gt_without_median_scaling() -> None:
    gt = _gt()
    res = evaluate_depth_frame(gt, 2.0 * gt, median_scaling=False)
    assert res.metrics["abs_rel"] == pytest.approx(1.0, rel=1e-6)
    assert res.metrics["sq_rel"] == pytest.approx(float(np.mean(gt[evaluation_mask(gt)])), rel=1e-5)
    assert res.metrics["a1"] == res.metrics["a2"] == res.metrics["a3"] == 0.0  # 2 > 1.25^3
    assert res.ratio == 1.0


def test_prediction_clipped_to_cap_and_min() -> None:
    gt = np.full((10, 10), 10.0, dtype=np.float32)
    pred = np.full((10, 10), 500.0, dtype=np.float32)
    res = evaluate_depth_frame(gt, pred, protocol="none", max_depth=20.0, median_scaling=False)
    assert res.metrics["abs_rel"] == pytest.approx(1.0)  # 500 clipped to 20
    pred[:] = 1e-9
    res = evaluate_depth_frame(gt, pred, protocol="none", median_scaling=False)
    assert res.metrics["abs_rel"] == pytest.approx(abs(1e-3 - 10.0) / 10.0)  # clipped up to 1e-3


def test_garg_crop_kitti_size() -> None:
    m = garg_crop_mask(375, 1242)
    rows = np.nonzero(m.any(axis=1))[0]
    cols = np.nonzero(m.any(axis=0))[0]
    assert (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1) == (153, 371, 44, 1197)


def test_make3d_crop_is_centred_2_to_1() -> None:
    m = make3d_crop_mask(2272, 1704)  # portrait Make3D frame (H, W)
    rows = np.nonzero(m.any(axis=1))[0]
    assert m[:, 0].any() and m[:, -1].any()
    assert len(rows) == 852 and rows[0] == (2272 - 852) // 2
    m = make3d_crop_mask(100, 300)
    cols = np.nonzero(m.any(axis=0))[0]
    assert len(cols) == 200 and cols[0] == 50


def test_make3d_c1_cap_excludes_far_gt() -> None:
    gt = np.full((40, 80), 50.0, dtype=np.float32)
    gt[:, 40:] = 75.0  # beyond 70 m: not counted (C1)
    mask = evaluation_mask(gt, "make3d")
    assert mask.sum() == 40 * 40
    assert evaluation_mask(gt, "make3d", max_depth=80).sum() == 40 * 80


def test_accumulator_ratio_statistics() -> None:
    acc = DepthAccumulator()
    gt = _gt(seed=3)
    for k in (1.0, 2.0, 4.0):
        acc.add(f"f{k}", evaluate_depth_frame(gt, gt / k))
    s = acc.summary()
    assert s["frames"] == 3
    assert s["ratio_median"] == pytest.approx(2.0)
    assert s["ratio_std"] == pytest.approx(np.std([0.5, 1.0, 2.0]))
    assert s["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert DepthAccumulator(median_scaling=False).median_scaling is False


def test_mean_over_images_not_pixels() -> None:
    acc = DepthAccumulator(median_scaling=False)
    gt = np.full((20, 20), 10.0, dtype=np.float32)
    acc.add("a", evaluate_depth_frame(gt, gt, "none", median_scaling=False))
    gt2 = gt.copy()
    gt2[:10] = 0  # fewer valid pixels, still weighs one image
    acc.add("b", evaluate_depth_frame(gt2, 2 * gt2 + (gt2 == 0), "none", median_scaling=False))
    assert acc.summary()["abs_rel"] == pytest.approx(0.5)


def test_bad_inputs() -> None:
    gt = _gt()
    with pytest.raises(DlnetError, match="differ in size"):
        evaluate_depth_frame(gt, gt[:, :10])
    with pytest.raises(DlnetError, match="no valid pixels"):
        evaluate_depth_frame(np.zeros_like(gt), gt)
    with pytest.raises(DlnetError, match="unknown depth protocol"):
        evaluation_mask(gt, "kitti")  # type: ignore[arg-type]
    with pytest.raises(DlnetError, match="no frames"):
        DepthAccumulator().summary()

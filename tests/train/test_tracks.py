"""Sparse depth from triangulated feature tracks: it agrees with the exact GT of a synthetic drive up to one scale,
rejects the moving vehicles, gives no points without motion; the robust scale-invariant loss on it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dlnet_cli.models.build import disp_to_depth
from dlnet_cli.train.sparse_loss import SparseDepthLoss, sparse_log_loss
from dlnet_cli.train.tracks import neighbours, snippet_sparse_depths, sparse_depth


@pytest.fixture(scope="module")
def city():
    """9 frames of a synthetic city drive with traffic (seed 60, a training seed; 416x128, 10 m/s, 10 fps), the
    undistorted noise-free renders with exact depth and moving-object masks."""
    from dlnet_cli.synth import SynthDrive
    from dlnet_cli.synth.spec import WorldSpec

    drive = SynthDrive(seed=60, frames=9, size=(416, 128), spec=WorldSpec("city", traffic=True))
    return drive.K, [drive.render_frame(i) for i in range(9)]


def _sparse(city, t: int) -> np.ndarray:
    K, fr = city
    return sparse_depth([fr[t - k].clean for k in (1, 2, 3)], fr[t].clean, [fr[t + k].clean for k in (1, 2, 3)], K)


def test_triangulated_depth_matches_gt_up_to_one_scale(city):
    _, fr = city
    rels = []
    for t in (3, 4, 5):
        sp = _sparse(city, t)
        assert sp.shape == (128, 416) and sp.dtype == np.float32
        gt, static = fr[t].depth, ~fr[t].moving
        ok = (sp > 0) & (gt > 0) & static
        assert ok.sum() > 100  # a textured street at 416x128 gives a few hundred points
        assert abs(float(np.median(sp[sp > 0])) - 1.0) < 1e-6  # normalised to median 1
        s = np.median(gt[ok] / sp[ok])  # the one unknown scale of the snippet
        rels.append(np.abs(sp[ok] * s - gt[ok]) / gt[ok])
    assert float(np.median(np.concatenate(rels))) < 0.05


def test_points_on_moving_vehicles_are_rejected(city):
    import cv2

    _, fr = city
    for t in (3, 4, 5):
        moving = fr[t].moving
        gray = cv2.cvtColor(fr[t].clean, cv2.COLOR_RGB2GRAY)
        corners = cv2.goodFeaturesToTrack(gray, 1000, 0.001, 3, blockSize=5).reshape(-1, 2).round().astype(int)
        on_moving_before = moving[corners[:, 1].clip(0, 127), corners[:, 0].clip(0, 415)].mean()
        sp = _sparse(city, t)
        on_moving_after = moving[sp > 0].mean()
        assert on_moving_before > 0.08  # the vehicles do hold corners
        assert on_moving_after < 0.03 and on_moving_after < 0.25 * on_moving_before, (on_moving_before, on_moving_after)


def test_no_motion_or_no_texture_gives_no_points(city):
    K, fr = city
    still = fr[4].clean
    assert not sparse_depth([still, still], still, [still, still], K).any()
    flat = np.full_like(still, 128)
    assert not sparse_depth([flat], flat, [flat], K).any()
    assert not sparse_depth([], still, [], K).any()  # no neighbour at all


def test_neighbours_stop_at_the_first_missing_frame_and_the_record():
    frames = {p: np.zeros((4, 4, 3), np.uint8) + p for p in (0, 2, 4, 6, 10)}
    before, after = neighbours(frames, 4, 2, 3)
    assert [int(f[0, 0, 0]) for f in before] == [2, 0] and [int(f[0, 0, 0]) for f in after] == [6]
    maps, rec = snippet_sparse_depths(frames, [4, 6], np.eye(3), 2, 3)
    assert set(maps) == {0, 1} and rec["snippets"] == 2 and rec["with_points"] == 0 and rec["median_points"] == 0


def test_the_loss_is_zero_for_a_scaled_gt_and_hand_computed_on_a_small_case():
    gt = torch.zeros(1, 1, 2, 4)
    gt[0, 0, 0] = torch.tensor([1.0, 2.0, 4.0, 8.0])
    gt[0, 0, 1, 0] = 3.0
    pred = 7.5 * torch.where(gt > 0, gt, torch.ones_like(gt))  # a scaled GT (any value where there is no point)
    assert float(sparse_log_loss(pred, gt)) == pytest.approx(0.0, abs=1e-6)
    # log ratios g = log(pred / sparse) at the 5 points: 0, 0, log 1.5, log 4, -0.1 -> median 0;
    # |g - 0| capped at log 2: 0, 0, log 1.5, log 2, 0.1
    pred = torch.ones(1, 1, 2, 4)
    pred[0, 0, 0] = torch.tensor([1.0, 2.0, 6.0, 32.0])
    pred[0, 0, 1, 0] = 3.0 * math.exp(-0.1)
    expected = (math.log(1.5) + math.log(2.0) + 0.1) / 5
    assert float(sparse_log_loss(pred, gt)) == pytest.approx(expected, rel=1e-5)
    # an image with fewer than 5 points does not count; none at all is 0 with a gradient
    two = torch.cat([gt, torch.zeros_like(gt)])
    assert float(sparse_log_loss(torch.cat([pred, pred]), two)) == pytest.approx(expected, rel=1e-5)
    p = pred.clone().requires_grad_(True)
    zero = sparse_log_loss(p, torch.zeros_like(gt))
    zero.backward()
    assert float(zero.detach()) == 0.0 and p.grad is not None and float(p.grad.abs().sum()) == 0.0


def test_the_extra_loss_sums_the_scales_and_skips_batches_without_points():
    sparse = torch.zeros(2, 1, 8, 8)
    sparse[0, 0, ::2, ::2] = torch.rand(4, 4) + 0.5
    disps = {0: torch.full((2, 1, 8, 8), 0.3), 1: torch.full((2, 1, 4, 4), 0.3)}
    depth = disp_to_depth(disps[0], 0.1, 100.0)[1]
    per_scale = float(sparse_log_loss(depth, sparse))  # a constant depth: both scales give the same
    loss, terms = SparseDepthLoss(0.5, 0.1, 100.0)({"sparse_depth": sparse}, disps, [])
    assert float(terms["sparse_depth"]) == pytest.approx(2 * per_scale, rel=1e-5)
    assert float(loss) == pytest.approx(0.5 * 2 * per_scale, rel=1e-5)
    none, t = SparseDepthLoss(0.5, 0.1, 100.0)({"sparse_depth": torch.zeros_like(sparse)}, disps, [])
    assert float(none) == 0.0 and t == {}

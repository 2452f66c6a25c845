"""Losses against hand-computed values on tiny tensors, plus geometric sanity checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dlnet_cli.geometry.camera import scale_intrinsics
from dlnet_cli.geometry.projection import pixel_grid
from dlnet_cli.geometry.se3 import pose_from_axis_angle
from dlnet_cli.geometry.warp import warp
from dlnet_cli.models.build import disp_to_depth
from dlnet_cli.train.losses import (
    LossWeights,
    disparity_smoothness,
    min_reprojection,
    normal_smoothness,
    photometric_error,
    scale_invariant_log_loss,
    sine_distance,
    ssim_dissimilarity,
    total_loss,
)


def _ssim_by_hand(x: np.ndarray, y: np.ndarray, i: int, j: int) -> float:
    """(1 - SSIM)/2 at pixel (i, j) of 2D arrays, 3x3 window, reflection padding, written out with loops."""
    H, W = x.shape

    def refl(k: int, n: int) -> int:
        return -k if k < 0 else (2 * (n - 1) - k if k >= n else k)

    xs, ys = [], []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            xs.append(x[refl(i + di, H), refl(j + dj, W)])
            ys.append(y[refl(i + di, H), refl(j + dj, W)])
    xs, ys = np.array(xs, np.float64), np.array(ys, np.float64)
    mx, my = xs.mean(), ys.mean()
    vx = (xs**2).mean() - mx**2
    vy = (ys**2).mean() - my**2
    cxy = (xs * ys).mean() - mx * my
    c1, c2 = 0.01**2, 0.03**2
    ssim = (2 * mx * my + c1) * (2 * cxy + c2) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
    return float(np.clip((1 - ssim) / 2, 0, 1))


def test_ssim_matches_hand_computation():
    rng = np.random.default_rng(0)
    x = rng.random((4, 5))
    y = np.clip(x + 0.2 * rng.standard_normal((4, 5)), 0, 1)
    out = ssim_dissimilarity(torch.tensor(x)[None, None], torch.tensor(y)[None, None])[0, 0].numpy()
    for i, j in [(0, 0), (1, 2), (3, 4), (2, 0)]:
        assert out[i, j] == pytest.approx(_ssim_by_hand(x, y, i, j), abs=1e-12)
    same = ssim_dissimilarity(torch.tensor(x)[None, None], torch.tensor(x)[None, None])
    assert float(same.abs().max()) < 1e-9


def test_photometric_error_is_weighted_l1_plus_ssim():
    x = torch.zeros(1, 3, 3, 3, dtype=torch.float64)
    y = torch.full((1, 3, 3, 3), 0.5, dtype=torch.float64)
    # constant images: sigma = 0, so SSIM = (2*0*0.5 + c1) / (0 + 0.25 + c1) and L1 = 0.5
    c1 = 0.01**2
    ssim = c1 / (0.25 + c1)
    expect = 0.15 * 0.5 + 0.85 * (1 - ssim) / 2
    out = photometric_error(x, y)
    assert out.shape == (1, 1, 3, 3)
    assert torch.allclose(out, torch.full_like(out, expect), atol=1e-12)
    assert torch.allclose(photometric_error(x, y, ssim_weight=0.0), torch.full_like(out, 0.5))


def test_min_reprojection_and_automask():
    reproj = torch.tensor([[[[0.3, 0.1]], [[0.2, 0.4]]]])  # (1, 2 sources, 1, 2)
    identity = torch.tensor([[[[0.25, 0.5]], [[0.9, 0.6]]]])
    loss, mask = min_reprojection(reproj, None)
    assert loss.flatten().tolist() == pytest.approx([0.2, 0.1])
    assert mask.all()
    # pixel 0: best unwarped 0.25 > best warped 0.2 -> used; pixel 1: 0.5 > 0.1 -> used
    loss, mask = min_reprojection(reproj, identity)
    assert loss.flatten().tolist() == pytest.approx([0.2, 0.1]) and mask.all()
    # a static pixel: the unwarped source matches better -> masked (constant, no gradient)
    identity2 = torch.tensor([[[[0.05, 0.5]], [[0.9, 0.6]]]])
    r = reproj.clone().requires_grad_(True)
    loss, mask = min_reprojection(r, identity2, noise=torch.zeros_like(identity2))
    assert loss.flatten().tolist() == pytest.approx([0.05, 0.1]) and mask.flatten().tolist() == [False, True]
    loss.sum().backward()
    assert r.grad.flatten().tolist() == [0.0, 1.0, 0.0, 0.0]
    # ties are broken by the noise
    loss, mask = min_reprojection(reproj, reproj.clone(), noise=torch.full_like(reproj, 1e-5))
    assert mask.all()


def test_disparity_smoothness_by_hand():
    disp = torch.tensor([[[[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]]]])  # mean 1.5
    img = torch.zeros(1, 3, 2, 3)
    img[:, :, 0, 2] = 1.0  # an edge between columns 1 and 2 in row 0
    n = disp / 1.5
    dx = [abs(n[0, 0, 0, 0] - n[0, 0, 0, 1]), abs(n[0, 0, 0, 1] - n[0, 0, 0, 2]) * math.exp(-1.0), 0.0, 0.0]
    dy = [0.0, abs(n[0, 0, 0, 1] - n[0, 0, 1, 1]), abs(n[0, 0, 0, 2] - n[0, 0, 1, 2]) * math.exp(-1.0)]
    expect = float(sum(dx)) / 4 + float(sum(dy)) / 3
    assert float(disparity_smoothness(disp, img)) == pytest.approx(expect, rel=1e-6)


def test_sine_distance():
    t = 0.3
    n1 = torch.tensor([1.0, 0.0, 0.0]).view(1, 3, 1, 1)
    n2 = torch.tensor([math.cos(t), math.sin(t), 0.0]).view(1, 3, 1, 1)
    assert float(sine_distance(n1, n2)) == pytest.approx(math.sin(t) ** 2, abs=1e-6)
    assert float(sine_distance(n1, -n1)) == pytest.approx(0.0, abs=1e-6)  # orientation does not matter


def _K(H: int, W: int) -> torch.Tensor:
    return torch.tensor([[[W * 0.8, 0.0, W / 2], [0.0, W * 0.8, H / 2], [0.0, 0.0, 1.0]]], dtype=torch.float64)


def _plane_depth(K: torch.Tensor, H: int, W: int, n: list[float], d: float) -> torch.Tensor:
    """Depth of the plane n . P = d seen by camera K: depth = d / (n . K^-1 (u, v, 1))."""
    rays = torch.linalg.inv(K) @ pixel_grid(1, H, W, dtype=K.dtype)  # (1,3,HW)
    denom = (torch.tensor(n, dtype=K.dtype).view(1, 3, 1) * rays).sum(1)
    return (d / denom).view(1, 1, H, W)


def test_3dgs_zero_on_plane_positive_on_crease():
    H, W = 12, 16
    K = _K(H, W)
    img = torch.zeros(1, 3, H, W, dtype=torch.float64)
    tilted = _plane_depth(K, H, W, [0.0, -0.6, -0.8], -4.0)  # a tilted plane (ground-like)
    assert float(tilted.min()) > 0
    assert float(normal_smoothness(tilted, K, img)) < 1e-10
    flat = torch.full((1, 1, H, W), 5.0, dtype=torch.float64)
    assert float(normal_smoothness(flat, K, img)) < 1e-9
    assert float(disparity_smoothness(1 / flat, img)) < 1e-9  # fronto-parallel: both 3DGS parts ~0
    # a crease: two planes meeting along a vertical line (a corner of a room seen from inside)
    left = _plane_depth(K, H, W, [0.7071, 0.0, -0.7071], -3.0)
    right = _plane_depth(K, H, W, [-0.7071, 0.0, -0.7071], -3.0)
    crease = torch.minimum(left, right)
    assert float(normal_smoothness(crease, K, img)) > 0.05
    # the edge-aware weight relaxes it where the image has an edge at the crease
    edge = img.clone()
    edge[..., W // 2 :] = 1.0
    assert float(normal_smoothness(crease, K, edge)) < float(normal_smoothness(crease, K, img))


def test_scale_invariant_log_loss_by_hand():
    gt = torch.tensor([[[[1.0, 2.0], [4.0, 0.0]]]])
    pred = torch.tensor([[[[2.0, 4.0], [8.0, 123.0]]]])  # 2x gt where valid; the invalid pixel is ignored
    lam = 0.85
    expect = math.log(2) ** 2 * (1 - lam)
    assert float(scale_invariant_log_loss(pred, gt, lam)) == pytest.approx(expect, rel=1e-5)
    assert float(scale_invariant_log_loss(pred, gt, 1.0)) == pytest.approx(0.0, abs=1e-6)
    pred2 = torch.tensor([[[[1.0, 4.0], [4.0, 1.0]]]])  # g = (0, log2, 0)
    g = [0.0, math.log(2), 0.0]
    expect2 = sum(x * x for x in g) / 3 - 0.5 * (sum(g) / 3) ** 2
    assert float(scale_invariant_log_loss(pred2, gt, 0.5)) == pytest.approx(expect2, rel=1e-5)
    assert float(scale_invariant_log_loss(pred, torch.zeros_like(gt))) == 0.0


def test_total_loss_composition(monkeypatch):
    torch.manual_seed(0)
    B, H, W = 2, 16, 24
    frames = torch.rand(B, 3, 3, H, W)
    K = _K(H, W).float().expand(B, 3, 3)
    d0 = torch.rand(B, 1, H, W, requires_grad=True)
    d3 = torch.rand(B, 1, H // 8, W // 8, requires_grad=True)
    poses = [pose_from_axis_angle(torch.zeros(B, 3), torch.tensor([[0.05, 0, 0.1]] * B))] * 2
    w = LossWeights(beta_3dgs=1e-3, smooth_weight=1e-3)
    total, terms = total_loss({0: d0, 3: d3}, poses, frames, K, w, 0.1, 100.0)
    total.backward()
    assert d0.grad is not None and d3.grad is not None and float(d3.grad.abs().sum()) > 0
    # recombine from the parts: recons(0)+recons(3) + beta*(normal0 + normal3/8) + c0 weights likewise
    w_n = LossWeights(beta_3dgs=0.0, smooth_weight=0.0)
    t_rec, _ = total_loss({0: d0, 3: d3}, poses, frames, K, w_n, 0.1, 100.0)

    img3 = torch.nn.functional.interpolate(frames[:, 1], (H // 8, W // 8), mode="area")
    n0 = normal_smoothness(disp_to_depth(d0, 0.1, 100.0)[1], K, frames[:, 1])
    n3 = normal_smoothness(disp_to_depth(d3, 0.1, 100.0)[1], scale_intrinsics(K, 1 / 8, 1 / 8), img3)
    c0 = disparity_smoothness(d0, frames[:, 1])
    c3 = disparity_smoothness(d3, img3)
    expect = t_rec + 1e-3 * (n0 + n3 / 8) + 1e-3 * (c0 + c3 / 8)
    assert total.item() == pytest.approx(expect.item(), rel=1e-6)
    assert set(terms) >= {"recons", "normal", "c0", "total", "automask_frac"}
    gt = torch.rand(B, 1, H, W) + 0.5
    w_s = LossWeights(depth_supervision=0.5)
    t_s, terms_s = total_loss({0: d0, 3: d3}, poses, frames, K, w_s, 0.1, 100.0, gt, torch.tensor([True, False]))
    assert "silog" in terms_s and t_s.item() > total.item() - 1e-6
    assert w_s.active_terms()[-1] == "depth_supervision_silog"


def test_photometric_near_zero_with_gt_depth_and_pose():
    """Warping the neighbours of a synthetic frame with GT depth and pose reproduces it (up to resampling and
    occlusions, which the minimum over sources removes); a wrong depth does not."""
    import dlnet_cli.synth as synth
    W, H = 128, 48
    drive = synth.SynthDrive(seed=3, frames=8, size=(W, H))
    K = torch.as_tensor(np.asarray(drive.K), dtype=torch.float32).view(1, 3, 3)
    t = 5

    def img(i):
        rgb, depth = drive.render(i)
        return torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255, torch.from_numpy(depth)[None, None]

    target, depth = img(t)
    depth = torch.where(depth <= 0, torch.full_like(depth, 1e4), depth)  # sky at infinity
    srcs = [img(s)[0] for s in (t - 1, t + 1)]
    Ts = [torch.as_tensor(np.linalg.inv(drive.pose(s)) @ drive.pose(t), dtype=torch.float32)[None]
          for s in (t - 1, t + 1)]

    def min_err(d):
        errs = [photometric_error(warp(s, d, T, K)[0], target) for s, T in zip(srcs, Ts, strict=True)]
        return min_reprojection(torch.cat(errs, 1))[0]

    good = min_err(depth)
    ident = min_reprojection(torch.cat([photometric_error(s, target) for s in srcs], 1))[0]
    bad = min_err(depth * 0.5)
    assert float(good.median()) < 0.015
    assert float(good.median()) < 0.2 * float(ident.median())
    assert float(good.mean()) < 0.5 * float(ident.mean())
    assert float(bad.median()) > 2 * float(good.median())

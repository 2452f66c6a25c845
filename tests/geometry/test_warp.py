"""TODO docstring."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dlnet_cli.geometry.normals import surface_normals
from dlnet_cli.geometry.projection import backproject
from dlnet_cli.geometry.se3 import pose_from_axis_angle
from dlnet_cli.geometry.warp import warp, warp_grid

H, W = 24, 40


def _texture(h: int, w: int) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    return torch.stack([torch.sin(u * 0.7) + torch.cos(v * 0.45), torch.sin(u * 0.3 + v * 0.2), u / w], 0)[None]


def test_pure_translation_warp_matches_shifted_image(make_K) -> None:
    # source camera 2 px to the right of target at depth 5 and fx=30: t_x = 2 * 5 / 30 m -> src(u + 2) = tgt(u)
    K = make_K(1)
    depth = torch.full((1, 1, H, W), 5.0, dtype=torch.float64)
    T = pose_from_axis_angle(
        torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[-2 * 5 / 30.0, 0.0, 0.0]], dtype=torch.float64)
    )
    src = _texture(H, W)
    warped, valid = warp(src, depth, T, K)
    expect = torch.roll(src, shifts=2, dims=3)
    assert torch.allclose(warped[..., 2:], expect[..., 2:], atol=1e-9)
    assert valid[0, 0, :, 2:].all() and not valid[0, 0, :, :2].any()
    # a vertical shift of 3 px through y
    T = pose_from_axis_angle(
        torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[0.0, 3 * 5 / 32.0, 0.0]], dtype=torch.float64)
    )
    warped, valid = warp(src, depth, T, K)
    assert torch.allclose(warped[:, :, : H - 3], src[:, :, 3:], atol=1e-9)
    assert valid[0, 0, : H - 3].all() and not valid[0, 0, H - 3 :].any()


def test_warp_grid_identity_is_pixel_centers(make_K) -> None:
    K = make_K(1)
    depth = torch.full((1, 1, H, W), 3.0, dtype=torch.float64)
    grid = warp_grid(depth, torch.eye(4, dtype=torch.float64)[None], K)
    src = _texture(H, W)
    out = F.grid_sample(src, grid, align_corners=False)
    assert torch.allclose(out, src, atol=1e-9)


def test_gradients_flow(make_K) -> None:
    K = make_K(1).float()
    depth = (torch.rand(1, 1, H, W) * 5 + 2).requires_grad_()
    aa = torch.zeros(1, 3, requires_grad=True)
    t = torch.tensor([[0.1, 0.0, 0.2]], requires_grad=True)
    T = pose_from_axis_angle(aa, t)
    src = _texture(H, W).float()
    warped, valid = warp(src, depth, T, K)
    normals = surface_normals(backproject(depth, torch.linalg.inv(K)))
    ((warped - src).abs() * valid).mean().add(normals[:, 2].mean()).backward()
    for g in (depth.grad, aa.grad, t.grad):
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0

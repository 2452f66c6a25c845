"""Closed-form checks of dlnet_cli.geometry."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from dlnet_cli.geometry.normals import surface_normals
from dlnet_cli.geometry.projection import backproject, pixel_grid, project
from dlnet_cli.geometry.se3 import compose, invert_pose, pose_from_axis_angle, transform_points
from dlnet_cli.geometry.warp import warp, warp_grid

H, W = 24, 40


def _K(B: int = 1, fx: float = 30.0, fy: float = 32.0, cx: float = 19.5, cy: float = 11.0) -> torch.Tensor:
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return K.expand(B, 3, 3).clone()


def test_pixel_grid_convention() -> None:
    g = pixel_grid(2, H, W)
    assert g.shape == (2, 3, H * W)
    assert g[1, :, 5 * W + 7].tolist() == [7.0, 5.0, 1.0]


def test_fronto_parallel_plane_backprojects_to_constant_z() -> None:
    K = _K(2)
    depth = torch.full((2, 1, H, W), 7.5, dtype=torch.float64)
    pts = backproject(depth, torch.linalg.inv(K))
    assert pts.shape == (2, 3, H, W)
    assert torch.allclose(pts[:, 2], torch.full((2, H, W), 7.5, dtype=torch.float64))
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    assert torch.allclose(pts[0, 0], (u - 19.5) * 7.5 / 30.0)
    assert torch.allclose(pts[0, 1], (v - 11.0) * 7.5 / 32.0)


def test_project_backproject_roundtrip() -> None:
    torch.manual_seed(0)
    K = _K(3)
    depth = torch.rand(3, 1, H, W, dtype=torch.float64) * 50 + 0.5
    pix, z = project(backproject(depth, torch.linalg.inv(K)), K)
    assert pix.shape == (3, H, W, 2) and z.shape == (3, 1, H, W)
    grid = pixel_grid(3, H, W, dtype=torch.float64)[:, :2].reshape(3, 2, H, W).permute(0, 2, 3, 1)
    assert torch.allclose(pix, grid, atol=1e-9)
    assert torch.allclose(z, depth)


def test_pose_compose_inverse_identity() -> None:
    torch.manual_seed(1)
    aa = torch.randn(4, 3, dtype=torch.float64)
    t = torch.randn(4, 3, dtype=torch.float64)
    T = pose_from_axis_angle(aa, t)
    eye = torch.eye(4, dtype=torch.float64).expand(4, 4, 4)
    assert torch.allclose(compose(T, invert_pose(T)), eye, atol=1e-12)
    assert torch.allclose(compose(invert_pose(T), T), eye, atol=1e-12)
    assert torch.allclose(pose_from_axis_angle(aa, t, invert=True), torch.linalg.inv(T), atol=1e-12)
    R = T[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(4, 3, 3), atol=1e-12)


def test_axis_angle_matches_closed_form() -> None:
    a = 0.3
    T = pose_from_axis_angle(torch.tensor([[0.0, a, 0.0]]), torch.zeros(1, 3))  # rotation about +y
    expect = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    assert torch.allclose(T[0, :3, :3], expect, atol=1e-6)


def test_transform_points_shapes() -> None:
    T = pose_from_axis_angle(torch.zeros(2, 3), torch.tensor([[1.0, 0, 0], [0, 0, 2.0]]))
    p = torch.zeros(2, 3, 5)
    out = transform_points(T, p)
    assert out.shape == (2, 3, 5) and out[1, 2, 0] == 2.0 and out[0, 0, 4] == 1.0


def test_tilted_plane_normals() -> None:
    # plane n . P = d with n = (0, -cos a, -sin a) facing the camera (a road seen from above, tilted)
    K = _K(1)
    a = 0.8
    n = torch.tensor([0.1, -math.cos(a), -math.sin(a)], dtype=torch.float64)
    n = n / n.norm()
    d = -2.0
    rays = torch.linalg.inv(K)[0] @ pixel_grid(1, H, W, dtype=torch.float64)[0]  # (3, N)
    depth = (d / (n @ rays)).reshape(1, 1, H, W)
    assert (depth > 0).all()
    normals = surface_normals(backproject(depth, torch.linalg.inv(K)))
    inner = normals[0, :, 1:-1, 1:-1].reshape(3, -1)
    assert torch.allclose(inner, n[:, None].expand_as(inner), atol=1e-4)
    assert torch.allclose(normals.norm(dim=1), torch.ones(1, H, W, dtype=torch.float64), atol=1e-6)


def test_normals_face_camera() -> None:
    K = _K(1)
    pts = backproject(torch.full((1, 1, H, W), 4.0, dtype=torch.float64), torch.linalg.inv(K))
    n = surface_normals(pts)
    assert torch.allclose(n[0, :, 1:-1, 1:-1], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)[:, None, None])
    assert ((n * pts).sum(1) < 0).all()


def _texture(h: int, w: int) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    return torch.stack([torch.sin(u * 0.7) + torch.cos(v * 0.45), torch.sin(u * 0.3 + v * 0.2), u / w], 0)[None]


def test_pure_translation_warp_matches_shifted_image() -> None:
    # source camera 2 px to the right of target at depth 5 and fx=30: t_x = 2 * 5 / 30 m -> src(u + 2) = tgt(u)
    K = _K(1)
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


def test_warp_grid_identity_is_pixel_centers() -> None:
    K = _K(1)
    depth = torch.full((1, 1, H, W), 3.0, dtype=torch.float64)
    grid = warp_grid(depth, torch.eye(4, dtype=torch.float64)[None], K)
    src = _texture(H, W)
    out = F.grid_sample(src, grid, align_corners=False)
    assert torch.allclose(out, src, atol=1e-9)


def test_gradients_flow() -> None:
    K = _K(1).float()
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


@pytest.mark.parametrize(
    "call",
    [
        lambda: backproject(torch.ones(1, 2, 4, 4), torch.eye(3)[None]),
        lambda: backproject(torch.ones(2, 1, 4, 4), torch.eye(3)[None]),
        lambda: project(torch.ones(1, 4, 4), torch.eye(3)[None]),
        lambda: pose_from_axis_angle(torch.zeros(1, 4), torch.zeros(1, 3)),
        lambda: invert_pose(torch.eye(3)[None]),
        lambda: warp(torch.ones(1, 3, 5, 5), torch.ones(1, 1, 4, 4), torch.eye(4)[None], torch.eye(3)[None]),
        lambda: surface_normals(torch.ones(1, 2, 4, 4)),
        lambda: transform_points(torch.eye(4)[None], torch.ones(1, 2, 4)),
    ],
)
def test_shape_errors(call) -> None:
    with pytest.raises(ValueError):
        call()

"""Closed-form checks of dlnet_cli.geometry."""

from __future__ import annotations

import pytest
import torch

from dlnet_cli.geometry.normals import surface_normals
from dlnet_cli.geometry.projection import backproject, pixel_grid, project
from dlnet_cli.geometry.se3 import invert_pose, pose_from_axis_angle, transform_points
from dlnet_cli.geometry.warp import warp

H, W = 24, 40


def test_pixel_grid_convention() -> None:
    g = pixel_grid(2, H, W)
    assert g.shape == (2, 3, H * W)
    assert g[1, :, 5 * W + 7].tolist() == [7.0, 5.0, 1.0]


def test_fronto_parallel_plane_backprojects_to_constant_z(make_K) -> None:
    K = make_K(2)
    depth = torch.full((2, 1, H, W), 7.5, dtype=torch.float64)
    pts = backproject(depth, torch.linalg.inv(K))
    assert pts.shape == (2, 3, H, W)
    assert torch.allclose(pts[:, 2], torch.full((2, H, W), 7.5, dtype=torch.float64))
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    assert torch.allclose(pts[0, 0], (u - 19.5) * 7.5 / 30.0)
    assert torch.allclose(pts[0, 1], (v - 11.0) * 7.5 / 32.0)


def test_project_backproject_roundtrip(make_K) -> None:
    torch.manual_seed(0)
    K = make_K(3)
    depth = torch.rand(3, 1, H, W, dtype=torch.float64) * 50 + 0.5
    pix, z = project(backproject(depth, torch.linalg.inv(K)), K)
    assert pix.shape == (3, H, W, 2) and z.shape == (3, 1, H, W)
    grid = pixel_grid(3, H, W, dtype=torch.float64)[:, :2].reshape(3, 2, H, W).permute(0, 2, 3, 1)
    assert torch.allclose(pix, grid, atol=1e-9)
    assert torch.allclose(z, depth)




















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

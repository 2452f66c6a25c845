"""TODO docstring."""

from __future__ import annotations

import math

import torch

from dlnet_cli.geometry.normals import surface_normals
from dlnet_cli.geometry.projection import backproject, pixel_grid

H, W = 24, 40


def test_tilted_plane_normals(make_K) -> None:
    # plane n . P = d with n = (0, -cos a, -sin a) facing the camera (a road seen from above, tilted)
    K = make_K(1)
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


def test_normals_face_camera(make_K) -> None:
    K = make_K(1)
    pts = backproject(torch.full((1, 1, H, W), 4.0, dtype=torch.float64), torch.linalg.inv(K))
    n = surface_normals(pts)
    assert torch.allclose(n[0, :, 1:-1, 1:-1], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64)[:, None, None])
    assert ((n * pts).sum(1) < 0).all()

"""TODO docstring."""

from __future__ import annotations

import math

import torch

from dlnet_cli.geometry.se3 import compose, invert_pose, pose_from_axis_angle, transform_points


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

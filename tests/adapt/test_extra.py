"""The extra losses: GPS velocity (|‖t‖ - d|) and L2-SP, exact values."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from dlnet_cli.adapt.extra import L2SP, ExtraLosses, VelocityLoss, translation_norms


def _pose(tx: float, ty: float, tz: float, batch: int = 2) -> torch.Tensor:
    T = torch.eye(4).repeat(batch, 1, 1)
    T[:, :3, 3] = torch.tensor([tx, ty, tz])
    return T


def test_translation_norms_are_the_camera_distances():
    poses = [_pose(3.0, 4.0, 0.0), _pose(0.0, 0.0, -2.0)]
    assert translation_norms(poses).tolist() == [[5.0, 2.0], [5.0, 2.0]]


def test_velocity_loss_is_the_mean_absolute_norm_error_over_known_steps():
    poses = [_pose(3.0, 4.0, 0.0), _pose(0.0, 0.0, -2.0)]  # norms 5 and 2
    batch = {"step_m": torch.tensor([[4.0, 2.5], [math.nan, math.nan]])}
    loss, terms = VelocityLoss(0.5)(batch, {}, poses)
    assert float(terms["velocity"]) == pytest.approx((1.0 + 0.5) / 2)  # only the first sample's two steps
    assert float(loss) == pytest.approx(0.5 * 0.75)
    none, t = VelocityLoss(0.5)({"step_m": torch.full((2, 2), math.nan)}, {}, poses)
    assert float(none) == 0.0 and t == {}


def test_velocity_loss_gradient_moves_the_norm_towards_the_gps_step():
    t = torch.tensor([0.6, 0.0, 0.8], requires_grad=True)  # norm 1
    T = torch.cat([torch.cat([torch.eye(3)[None], t.view(1, 3, 1)], 2), torch.tensor([[[0, 0, 0, 1.0]]])], 1)
    loss, _ = VelocityLoss(1.0)({"step_m": torch.tensor([[2.0, 2.0]])}, {}, [T, T])
    loss.backward()
    assert torch.allclose(t.grad, -t.detach())  # d/dt |‖t‖ - 2| = -t / ‖t‖ (mean of two equal terms)


def test_l2sp_is_the_squared_distance_to_the_start():
    net = nn.Linear(3, 2)  # 8 parameters
    l2 = L2SP(net.parameters(), 0.1)
    assert float(l2({}, {}, [torch.eye(4)[None]])[0].detach()) == 0.0
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.5)
    loss, terms = l2({}, {}, [torch.eye(4)[None]])
    assert float(terms["l2sp"]) == pytest.approx(8 * 0.25) and float(loss.detach()) == pytest.approx(0.2)


def test_extra_losses_sum_and_merge_terms():
    net = nn.Linear(1, 1)
    both = ExtraLosses([VelocityLoss(1.0), L2SP(net.parameters(), 1.0)])
    loss, terms = both({"step_m": torch.tensor([[1.0, 1.0], [1.0, 1.0]])}, {}, [_pose(0, 0, 3.0)] * 2)
    assert float(loss.detach()) == pytest.approx(2.0) and set(terms) == {"velocity", "l2sp"}
    empty, t = ExtraLosses([])({}, {}, [_pose(0, 0, 1.0)])
    assert float(empty) == 0.0 and t == {}

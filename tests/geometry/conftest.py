"""Fixtures of the geometry tests."""

from __future__ import annotations

import pytest
import torch


def _camera_matrix(B: int = 1, fx: float = 30.0, fy: float = 32.0, cx: float = 19.5, cy: float = 11.0) -> torch.Tensor:
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return K.expand(B, 3, 3).clone()


@pytest.fixture
def make_K():
    """``make_K(B=1, fx=30, fy=32, cx=19.5, cy=11) -> (B, 3, 3)`` float64 pinhole K."""
    return _camera_matrix

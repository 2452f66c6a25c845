"""Surface normals of a back-projected depth map from its 8 neighbours (averaged cross products of consecutive
neighbour differences), unit length, oriented towards the camera: the input of the 3D geometry smoothness loss.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from dlnet_cli.geometry.projection import _check

# 8 neighbours as (dv, du), in counter-clockwise order on screen (v points down): right, up-right, up, up-left,
# left, down-left, down, down-right. With this winding the cross products point towards the camera.
_NEIGHBOURS = [(0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1)]


def surface_normals(points: Tensor, eps: float = 1e-12) -> Tensor:
    """Per-pixel unit surface normals from a back-projected point map (the paper's 3DGS estimate).

    For every pixel ``P_t`` the 8 neighbour vectors ``P_i - P_t`` are taken in circular order, the cross products
    of consecutive pairs ``n_i = (P_i - P_t) x (P_{i+1} - P_t)`` are averaged, ``n_t = 1/8 sum n_i``, and
    normalised. Borders use replicate padding. The winding is chosen so that normals of visible surfaces face the
    camera: ``dot(n, P) < 0`` (e.g. ``(0, 0, -1)`` for a fronto-parallel plane).

    Args:
        points: ``(B, 3, H, W)`` camera-frame points (from :func:`backproject`).
        eps: added to the squared length before normalising (pixels with a degenerate neighbourhood give ~0).

    Returns:
        ``(B, 3, H, W)`` unit normals.

    >>> from dlnet_cli.geometry.projection import backproject
    >>> K = torch.tensor([[[10.0, 0.0, 4.0], [0.0, 10.0, 4.0], [0.0, 0.0, 1.0]]])
    >>> n = surface_normals(backproject(torch.full((1, 1, 8, 8), 3.0), torch.linalg.inv(K)))
    >>> n[0, :, 4, 4]
    tensor([ 0.,  0., -1.])
    """
    _check(points, "points", 4, {1: 3})
    H, W = points.shape[2:]
    padded = F.pad(points, (1, 1, 1, 1), mode="replicate")
    center = points
    vecs = [padded[:, :, 1 + dv : 1 + dv + H, 1 + du : 1 + du + W] - center for dv, du in _NEIGHBOURS]
    total = torch.zeros_like(points)
    for i in range(8):
        total = total + torch.cross(vecs[i], vecs[(i + 1) % 8], dim=1)
    n = total / 8.0
    return n * torch.rsqrt((n * n).sum(dim=1, keepdim=True) + eps)

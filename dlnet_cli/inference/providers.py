"""Ground-truth providers: depth and pose providers (the :class:`~dlnet_cli.inference.predictor.DepthProvider` /
:class:`~dlnet_cli.inference.predictor.PoseProvider` protocols) that return known depth and poses (e.g. a synthetic
drive's), optionally off by a scale factor, to test the pipelines without a network."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np


class GroundTruthDepth:
    """Depth provider from a callable ``depth_of(position) -> (h, w)`` (e.g. a synthetic drive's GT), times
    ``factor`` (to simulate an unknown scale)."""

    def __init__(self, depth_of: Callable[[int], np.ndarray], factor: float = 1.0):
        self.depth_of = depth_of
        self.factor = factor

    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        return np.stack([np.asarray(self.depth_of(p), np.float32) * np.float32(self.factor) for p in positions])


class GroundTruthPoses:
    """Pose provider from GT camera-to-world poses ``(N, 4, 4)`` (indexed by stream position); translations times
    ``factor``."""

    def __init__(self, poses: np.ndarray, factor: float = 1.0):
        self.poses = np.asarray(poses, dtype=np.float64)
        self.factor = factor

    def _rel(self, a: int, b: int) -> np.ndarray:
        T = np.linalg.inv(self.poses[a]) @ self.poses[b]  # T_a_b
        T[:3, 3] *= self.factor
        return T

    def __call__(self, snippets: np.ndarray, positions: Sequence[int],
                 neighbours: Sequence[tuple[int, int]] | None = None) -> np.ndarray:
        """``(B, 2, 4, 4)``: ``T(t -> prev)``, ``T(t -> next)`` of each centre ``t``; its neighbours are ``t - 1``,
        ``t + 1`` unless ``neighbours`` gives their positions (a pose stride)."""
        nb = neighbours if neighbours is not None else [(t - 1, t + 1) for t in positions]
        return np.stack([np.stack([self._rel(a, t), self._rel(b, t)]) for t, (a, b) in zip(positions, nb, strict=True)])

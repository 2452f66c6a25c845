"""TODO docstring."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from dlnet_cli.errors import DlnetError


class DepthProvider(Protocol):
    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        """(B, h, w, 3) uint8 -> (B, h, w) float32 depth (relative units, 0 = invalid)."""


class PoseProvider(Protocol):
    def __call__(self, snippets: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        """(B, 3, h, w, 3) uint8 frames (t-1, t, t+1) -> (B, 2, 4, 4): [:, 0] = T_{t-1,t}, [:, 1] = T_{t+1,t}."""


def _to_tensor(images: np.ndarray):
    import torch

    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
    return x.float().div_(255.0)


class NetworkDepth:
    """Depth provider wrapping a loaded model's depth network (scale-0 sigmoid disparity -> depth, relative units
    via ``disp_to_depth(min_depth, max_depth)`` of the model config)."""

    def __init__(self, model: Any, device: str = "cpu"):
        from dlnet_cli.models.build import disp_to_depth

        self.net = model.depth_net.to(device).eval()
        self.cfg = model.cfg
        self.device = device
        self._disp_to_depth = disp_to_depth

    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        import torch

        with torch.inference_mode():
            x = _to_tensor(images).to(self.device)
            disp = self.net(x)[0]
            _, depth = self._disp_to_depth(disp, self.cfg.min_depth, self.cfg.max_depth)
            return depth[:, 0].float().cpu().numpy()


class NetworkPose:
    """Pose provider wrapping a loaded model's pose network.

    Snippet networks: ``pose_net(cat(I_{t-1}, I_t, I_{t+1}))`` -> ``(B, 2, 6)`` axis-angle + translation,
    ``[0] = T(t -> t-1)``, ``[1] = T(t -> t+1)``, turned into 4x4 with ``pose_from_axis_angle``. Pairwise networks
    (``pose_input="pairwise"``), as in training: ``T(t -> t+1) = net(I_t, I_{t+1})`` and
    ``T(t -> t-1) = net(I_{t-1}, I_t)^-1``.
    """

    def __init__(self, model: Any, device: str = "cpu"):
        if model.pose_net is None:
            raise DlnetError("the weights hold no pose network (depth-only weights); reconstruct and --gps need one")
        self.net = model.pose_net.to(device).eval()
        self.cfg = model.cfg
        self.device = device

    def __call__(self, snippets: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        import torch

        from dlnet_cli.geometry.se3 import pose_from_axis_angle

        B = snippets.shape[0]
        with torch.inference_mode():
            prev, mid, nxt = (_to_tensor(snippets[:, i]).to(self.device) for i in range(3))
            if getattr(self.cfg, "pose_input", "snippet") == "pairwise":
                # as in training (Monodepth2): net(I_a, I_b) = T(a -> b) in temporal order, the previous one inverted
                a = self.net(torch.cat([prev, mid], 1)).reshape(B, 6).double()
                b = self.net(torch.cat([mid, nxt], 1)).reshape(B, 6).double()
                T = torch.stack([pose_from_axis_angle(a[:, :3], a[:, 3:], invert=True),
                                 pose_from_axis_angle(b[:, :3], b[:, 3:])], 1)
            else:
                out = self.net(torch.cat([prev, mid, nxt], 1)).reshape(B * 2, 6).double()  # (B, 2, 6)
                T = pose_from_axis_angle(out[:, :3], out[:, 3:])
            return T.reshape(B, 2, 4, 4).cpu().numpy()

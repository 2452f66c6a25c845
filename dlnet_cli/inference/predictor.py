"""The depth and pose predictors: the one place where a network's output becomes depth and camera motion.

:func:`predict_depth` maps a batch of model-resolution images to depth (relative units); :class:`NetworkDepth` and
:class:`NetworkPose` wrap a loaded model as the providers of the streaming pipelines; evaluation and training
validation call the same function, so no command scores a prediction the others would not make.
"""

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


def predict_depth(depth_net: Any, cfg: Any, images: Any, amp_bf16: bool = False) -> Any:
    """Depth ``(B, 1, h, w)`` float32 (relative units: ``disp_to_depth`` with ``cfg.min_depth`` / ``cfg.max_depth``)
    of images ``(B, 3, h, w)`` float in [0, 1] at the model's resolution, from the scale-0 sigmoid disparity.

    ``amp_bf16`` runs the network under bf16 autocast (training on a GPU); the caller picks eval / no-grad modes.
    """
    import torch

    from dlnet_cli.models.build import disp_to_depth

    with torch.autocast(images.device.type, dtype=torch.bfloat16, enabled=amp_bf16):
        disp = depth_net(images)[0]
    return disp_to_depth(disp.float(), cfg.min_depth, cfg.max_depth)[1]


class NetworkDepth:
    """Depth provider wrapping a loaded model's depth network (:func:`predict_depth`): ``(B, h, w, 3)`` uint8
    model-resolution frames -> ``(B, h, w)`` float32 depth in relative units."""

    def __init__(self, model: Any, device: str = "cpu"):
        self.net = model.depth_net.to(device).eval()
        self.cfg = model.cfg
        self.device = device

    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        import torch

        with torch.inference_mode():
            depth = predict_depth(self.net, self.cfg, _to_tensor(images).to(self.device))
            return depth[:, 0].cpu().numpy()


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

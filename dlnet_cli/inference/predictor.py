"""The depth and pose predictors: the one place where a network's output becomes depth and camera motion.

:func:`predict_depth` maps a batch of model-resolution images to depth (relative units); :class:`NetworkDepth` and
:class:`NetworkPose` wrap a loaded model as the providers of the streaming pipelines; :class:`FramePredictor` runs a
depth provider on whole frames of any size through the same :class:`~dlnet_cli.inference.preprocess.Preprocessor`
as ``dlnet depth`` (crop to the model's aspect, resize, uncrop: 0 outside the crop). Evaluation and training
validation call the same functions, so no command scores a prediction the others would not make.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.inference.preprocess import Preprocessor


class DepthProvider(Protocol):
    def __call__(self, images: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        """(B, h, w, 3) uint8 -> (B, h, w) float32 depth (relative units, 0 = invalid)."""


class PoseProvider(Protocol):
    def __call__(self, snippets: np.ndarray, positions: Sequence[int]) -> np.ndarray:
        """(B, 3, h, w, 3) uint8 frames (t-1, t, t+1) -> (B, 2, 4, 4): [:, 0] = T_{t-1,t}, [:, 1] = T_{t+1,t}.
        With a pose stride the stream also passes ``neighbours=[(prev, next), ...]``, the positions of each snippet's
        outer frames (``t - N``, ``t + N``; the last snippet's next is the last frame)."""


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
    model-resolution frames -> ``(B, h, w)`` float32 depth in relative units.

    ``net``: the network to call instead of the eager ``model.depth_net`` (a backend net of
    :mod:`dlnet_cli.inference.backends`: ``(B, 3, h, w)`` float32 -> ``{0: disparity (B, 1, h, w)}``)."""

    def __init__(self, model: Any, device: str = "cpu", net: Any = None):
        self.net = net if net is not None else model.depth_net.to(device).eval()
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
    ``T(t -> t-1) = net(I_{t-1}, I_t)^-1``. ``net``: the network to call instead of the eager ``model.pose_net``
    (a backend net of :mod:`dlnet_cli.inference.backends`, same input and output).
    """

    def __init__(self, model: Any, device: str = "cpu", net: Any = None):
        if model.pose_net is None:
            raise DlnetError("the weights hold no pose network (depth-only weights); reconstruct and --gps need one")
        self.net = net if net is not None else model.pose_net.to(device).eval()
        self.cfg = model.cfg
        self.device = device

    def __call__(self, snippets: np.ndarray, positions: Sequence[int],
                 neighbours: Sequence[tuple[int, int]] | None = None) -> np.ndarray:
        """``neighbours`` (the positions of each snippet's outer frames, with a pose stride) is not needed: the
        network sees the frames themselves."""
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


class FramePredictor:
    """Full-frame depth, as ``dlnet depth`` writes it: ``rgb`` uint8 ``(H, W, 3)`` of any size -> ``(H, W)`` float32
    depth (relative units), 0 outside the crop.

    Each frame goes through a :class:`Preprocessor` (default crop to the model's aspect, resize), the depth
    provider, and :meth:`Preprocessor.uncrop`; one Preprocessor per input size, built on first use.

    Args:
        depth: a depth provider on model-resolution frames (:class:`NetworkDepth`, or a fake in tests).
        model_size: the model's input ``(width, height)``.
        crop / no_crop / crop_v: as :class:`Preprocessor` (defaults: those of ``dlnet depth``).
        intrinsics: the camera of the frames; with distortion coefficients each frame is undistorted first, as
            ``dlnet depth -K`` does, so the depth is that of the undistorted image (what synthetic GT describes).
    """

    def __init__(
        self,
        depth: DepthProvider,
        model_size: tuple[int, int],
        crop: tuple[int, int, int, int] | None = None,
        no_crop: bool = False,
        crop_v: float = 0.5,
        intrinsics: Intrinsics | None = None,
    ):
        self.depth = depth
        self.model_size = (int(model_size[0]), int(model_size[1]))
        self._options = {"crop": crop, "no_crop": no_crop, "crop_v": crop_v, "intrinsics": intrinsics}
        self._pre: dict[tuple[int, int], Preprocessor] = {}

    @classmethod
    def from_model(cls, model: Any, device: str = "cpu") -> FramePredictor:
        """The frame predictor of a loaded model (:func:`dlnet_cli.models.weights.load_weights`)."""
        return cls(NetworkDepth(model, device), (model.cfg.width, model.cfg.height))

    def preprocessor(self, width: int, height: int) -> Preprocessor:
        """The (cached) preprocessor of ``width x height`` frames."""
        key = (int(width), int(height))
        pre = self._pre.get(key)
        if pre is None:
            pre = self._pre[key] = Preprocessor(key, self.model_size, **self._options)
        return pre

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise DlnetError(f"expected an RGB frame (H, W, 3), got shape {rgb.shape}")
        pre = self.preprocessor(rgb.shape[1], rgb.shape[0])
        depth = np.asarray(self.depth(pre(rgb)[None], [0]), dtype=np.float32)
        h_w = self.model_size[::-1]
        if depth.shape != (1, *h_w):
            raise DlnetError(f"the depth provider returned shape {depth.shape}; expected (1, {h_w[0]}, {h_w[1]})")
        return pre.uncrop(depth[0])

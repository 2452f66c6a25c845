"""Variant (LL / CL / CC) -> depth and pose networks from one :class:`~dlnet_cli.config.ModelConfig`."""

from __future__ import annotations

import torch
from torch import nn

from dlnet_cli.config import ModelConfig
from dlnet_cli.errors import DlnetError
from dlnet_cli.models.blocks import BlockOptions, init_dlnet_
from dlnet_cli.models.decoders import DLDepthDecoder, DLPoseDecoder
from dlnet_cli.models.dlnet import DLNetEncoder
from dlnet_cli.models.monodepth import MonoDepthDecoder, MonoPoseDecoder
from dlnet_cli.models.resnet import ResnetEncoder
from dlnet_cli.models.ssmlp import ACTIVATIONS

MEAN, STD = 0.45, 0.225  # input normalisation (x - 0.45) / 0.225 (Monodepth2 / paper)


def validate_config(cfg: ModelConfig) -> None:
    """DlnetError (one line) for a configuration no network can be built from."""
    if cfg.variant not in ("LL", "CL", "CC"):
        raise DlnetError(f"unknown variant {cfg.variant!r} (choose LL, CL or CC)")
    if cfg.height <= 0 or cfg.width <= 0 or cfg.height % 32 or cfg.width % 32:
        raise DlnetError(f"model resolution must be positive multiples of 32, got {cfg.width}x{cfg.height}")
    if cfg.activation not in ACTIVATIONS:
        raise DlnetError(f"unknown activation {cfg.activation!r} (choose one of: {', '.join(ACTIVATIONS)})")
    if not cfg.scales or any(s not in (0, 1, 2, 3) for s in cfg.scales):
        raise DlnetError(f"output scales must be a non-empty subset of 0,1,2,3, got {list(cfg.scales)}")
    if cfg.pose_input not in ("snippet", "pairwise"):
        raise DlnetError(f"unknown pose input {cfg.pose_input!r} (choose snippet or pairwise)")
    if cfg.c <= 0 or cfg.linformer_k <= 0 or cfg.heads <= 0 or cfg.linformer_depth < 1 or cfg.blocks_per_stage < 1:
        raise DlnetError("c, linformer_k, heads, linformer_depth and blocks_per_stage must be positive")


def _check_input(x: torch.Tensor, channels: int, cfg: ModelConfig, what: str) -> None:
    if x.ndim != 4 or x.shape[1] != channels or tuple(x.shape[2:]) != (cfg.height, cfg.width):
        raise DlnetError(
            f"{what} expects images of shape (B, {channels}, {cfg.height}, {cfg.width}) (the resolution "
            f"{cfg.width}x{cfg.height} it was built for; resize inputs), got {tuple(x.shape)}"
        )


def block_options(cfg: ModelConfig) -> BlockOptions:
    """The DLBlock knobs of ``cfg`` (encoder depth = ``cfg.linformer_depth``; the decoders use one layer)."""
    return BlockOptions(c=cfg.c, k=cfg.linformer_k, heads=cfg.heads, one_kv_head=cfg.one_kv_head,
                        share_kv=cfg.share_kv, depth=cfg.linformer_depth, act=cfg.activation,
                        fused=cfg.fused_soft_split)


def _tokens(feats: list[torch.Tensor]) -> list[torch.Tensor]:
    """NCHW CNN features -> token layout (B, H, W, C) contiguous."""
    return [f.permute(0, 2, 3, 1).contiguous() for f in feats]


class DepthNet(nn.Module):
    """Image ``(B, 3, H, W)`` in [0, 1] -> {scale s: sigmoid disparity ``(B, 1, H/2^s, W/2^s)``}."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        opts = block_options(cfg)
        if cfg.variant == "LL":
            self.encoder: nn.Module = DLNetEncoder(cfg.height, cfg.width, 3, opts, cfg.blocks_per_stage)
        else:
            self.encoder = ResnetEncoder(1)
        if cfg.variant == "CC":
            self.decoder: nn.Module = MonoDepthDecoder(self.encoder.num_ch_enc, cfg.scales)
        else:
            self.decoder = DLDepthDecoder(cfg.height, cfg.width, self.encoder.num_ch_enc, cfg.scales, opts)
            init_dlnet_(self.decoder)
        if cfg.variant == "LL":
            init_dlnet_(self.encoder)

    def forward(self, x: torch.Tensor) -> dict[int, torch.Tensor]:
        _check_input(x, 3, self.cfg, "the depth network")
        if self.cfg.variant == "LL":
            feats = self.encoder(((x.permute(0, 2, 3, 1) - MEAN) / STD).contiguous())  # token layout
        else:
            feats = self.encoder((x - MEAN) / STD)
            if self.cfg.variant == "CL":
                feats = _tokens(feats)
        return self.decoder(feats)


class PoseNet(nn.Module):
    """Snippet ``(B, 9, H, W)`` = cat(I_{t-1}, I_t, I_{t+1}) in [0, 1] -> ``(B, 2, 6)`` (axis-angle, translation):
    [0] = T(t -> t-1), [1] = T(t -> t+1). Pairwise (``pose_input="pairwise"``): ``(B, 6, H, W) -> (B, 1, 6)``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.num_images = 3 if cfg.pose_input == "snippet" else 2
        self.num_frames = self.num_images - 1
        opts = block_options(cfg)
        hw5 = (cfg.height // 32, cfg.width // 32)
        if cfg.variant == "LL":
            self.encoder: nn.Module = DLNetEncoder(cfg.height, cfg.width, 3 * self.num_images, opts,
                                                   cfg.blocks_per_stage)
            init_dlnet_(self.encoder)
        else:
            self.encoder = ResnetEncoder(self.num_images)
        if cfg.variant == "CC":
            self.decoder: nn.Module = MonoPoseDecoder(self.encoder.num_ch_enc, self.num_frames)
        else:
            self.decoder = DLPoseDecoder(hw5, self.num_frames, self.encoder.num_ch_enc[-1], opts)
            init_dlnet_(self.decoder)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_input(x, 3 * self.num_images, self.cfg, "the pose network")
        if self.cfg.variant == "LL":
            feats = self.encoder(((x.permute(0, 2, 3, 1) - MEAN) / STD).contiguous())  # token layout
        else:
            feats = self.encoder((x - MEAN) / STD)
            if self.cfg.variant == "CL":
                feats = _tokens(feats[-1:])
        return self.decoder(feats)


def build_depth_net(cfg: ModelConfig) -> DepthNet:
    """The depth network of ``cfg.variant`` (paper initialisation; ResNets with torchvision's)."""
    validate_config(cfg)
    return DepthNet(cfg)


def build_pose_net(cfg: ModelConfig) -> PoseNet:
    """The pose network of ``cfg.variant`` (snippet: 9 channels -> 2 poses; pairwise: 6 -> 1)."""
    validate_config(cfg)
    return PoseNet(cfg)


def disp_to_depth(disp: torch.Tensor, min_depth: float = 0.1, max_depth: float = 100.0
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Monodepth2: sigmoid disparity in (0, 1) -> (scaled disparity in [1/max, 1/min], depth in [min, max])."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled = min_disp + (max_disp - min_disp) * disp
    return scaled, 1.0 / scaled

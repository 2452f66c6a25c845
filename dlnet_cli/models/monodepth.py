"""Monodepth2's convolutional depth and pose decoders (variant CC), NCHW in and out."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dlnet_cli.errors import DlnetError


class Conv3x3(nn.Module):
    """Reflection padding + 3x3 convolution."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(in_ch, out_ch, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """Conv3x3 -> ELU."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.conv = Conv3x3(in_ch, out_ch)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nonlin(self.conv(x))


class MonoDepthDecoder(nn.Module):
    """Monodepth2 ``DepthDecoder``: features [f0..f4] -> {scale: sigmoid disparity (B, 1, H/2^s, W/2^s)}."""

    def __init__(self, num_ch_enc: tuple[int, ...] = (64, 64, 128, 256, 512), scales: tuple[int, ...] = (0, 1, 2, 3)):
        super().__init__()
        if not scales or any(s not in (0, 1, 2, 3) for s in scales):
            raise DlnetError(f"output scales must be a non-empty subset of 0,1,2,3, got {list(scales)}")
        self.scales = tuple(sorted(set(scales)))
        self.num_ch_dec = (16, 32, 64, 128, 256)
        up0, up1, disp = {}, {}, {}
        for i in range(4, -1, -1):
            c_in = num_ch_enc[-1] if i == 4 else self.num_ch_dec[i + 1]
            up0[str(i)] = ConvBlock(c_in, self.num_ch_dec[i])
            c_in = self.num_ch_dec[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            up1[str(i)] = ConvBlock(c_in, self.num_ch_dec[i])
        for s in self.scales:
            disp[str(s)] = Conv3x3(self.num_ch_dec[s], 1)
        self.upconv0 = nn.ModuleDict(up0)
        self.upconv1 = nn.ModuleDict(up1)
        self.dispconv = nn.ModuleDict(disp)

    def forward(self, feats: list[torch.Tensor]) -> dict[int, torch.Tensor]:
        out: dict[int, torch.Tensor] = {}
        x = feats[-1]
        for i in range(4, -1, -1):
            x = self.upconv0[str(i)](x)
            x = [F.interpolate(x, scale_factor=2, mode="nearest")]
            if i > 0:
                x.append(feats[i - 1])
            x = self.upconv1[str(i)](torch.cat(x, 1))
            if i in self.scales:
                out[i] = torch.sigmoid(self.dispconv[str(i)](x))
        return out


class MonoPoseDecoder(nn.Module):
    """Monodepth2 ``PoseDecoder``: f4 -> squeeze 1x1 -> 2 x (3x3 conv, ReLU) -> 1x1 -> mean -> x0.01 -> (B, n, 6)."""

    def __init__(self, num_ch_enc: tuple[int, ...] = (64, 64, 128, 256, 512), num_frames: int = 2) -> None:
        super().__init__()
        self.num_frames = num_frames
        self.squeeze = nn.Conv2d(num_ch_enc[-1], 256, 1)
        self.pose0 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose2 = nn.Conv2d(256, 6 * num_frames, 1)

    def forward(self, feats: list[torch.Tensor]) -> torch.Tensor:
        x = F.relu(self.squeeze(feats[-1]))
        x = F.relu(self.pose0(x))
        x = F.relu(self.pose1(x))
        x = self.pose2(x).mean(dim=(2, 3))
        return 0.01 * x.view(-1, self.num_frames, 6)

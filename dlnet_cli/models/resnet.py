"""ResNet-18 with torchvision's parameter names (no torchvision dependency) and Monodepth2's encoder wrapper.

A user's torchvision ``resnet18`` ImageNet state dict loads with :func:`load_pretrained_resnet` (the ``fc`` layer,
unused for dense prediction, is ignored). Multi-image inputs (pose encoder) repeat the pretrained ``conv1`` weights
over the images and divide by their number, as Monodepth2 does.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from dlnet_cli.errors import DlnetError


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """torchvision ``resnet18`` layout (conv1, bn1, layer1..4) without ``avgpool``/``fc``; ``in_ch`` input channels."""

    def __init__(self, in_ch: int = 3) -> None:
        super().__init__()
        self.inplanes = 64
        self.conv1 = nn.Conv2d(in_ch, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = self._make_layer(64, 1)
        self.layer2 = self._make_layer(128, 2)
        self.layer3 = self._make_layer(256, 2)
        self.layer4 = self._make_layer(512, 2)
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _make_layer(self, planes: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.inplanes != planes:
            downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))
        layers = [BasicBlock(self.inplanes, planes, stride, downsample), BasicBlock(planes, planes)]
        self.inplanes = planes
        return nn.Sequential(*layers)


class ResnetEncoder(nn.Module):
    """Monodepth2's ``ResnetEncoder`` (ResNet-18): normalised NCHW image -> 5 NCHW features (64,64,128,256,512)."""

    def __init__(self, num_input_images: int = 1) -> None:
        super().__init__()
        self.num_ch_enc = (64, 64, 128, 256, 512)
        self.num_input_images = num_input_images
        self.encoder = ResNet18(3 * num_input_images)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        e = self.encoder
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        f4 = e.layer4(f3)
        return [f0, f1, f2, f3, f4]


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise DlnetError(f"pretrained ResNet-18 weights not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        try:
            return load_file(str(path))
        except (SafetensorError, OSError, ValueError) as exc:
            raise DlnetError(f"cannot read {path} as safetensors: {exc}") from exc
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle errors, zip errors, unsafe globals
        raise DlnetError(f"cannot read {path} as a PyTorch state dict (weights_only): {exc}") from exc
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise DlnetError(f"{path} is not a ResNet-18 state dict (expected a dict of tensors)")
    return {k.removeprefix("module."): v for k, v in obj.items()}


def load_pretrained_resnet(model: nn.Module, path: str | Path) -> int:
    """Load a torchvision-format ResNet-18 state dict into every ResNet-18 inside ``model``.

    ``fc.*`` is ignored; for an ``n``-image encoder ``conv1.weight`` is repeated n times and divided by n
    (Monodepth2). Returns the number of ResNets loaded; DlnetError when the file does not fit.
    """
    sd = _read_state_dict(Path(path))
    sd = {k: v for k, v in sd.items() if not k.startswith("fc.")}
    count = 0
    for m in model.modules():
        if not isinstance(m, ResNet18):
            continue
        own = m.state_dict()
        loaded = dict(sd)
        if "conv1.weight" in loaded:
            w = loaded["conv1.weight"]
            n = own["conv1.weight"].shape[1] // 3
            if w.ndim == 4 and w.shape[1] == 3 and n > 1:
                loaded["conv1.weight"] = torch.cat([w] * n, 1) / n
        for key in own:  # old checkpoints lack BatchNorm's counter
            if key.endswith("num_batches_tracked") and key not in loaded:
                loaded[key] = own[key]
        missing = sorted(set(own) - set(loaded))
        unexpected = sorted(set(loaded) - set(own))
        if missing or unexpected:
            raise DlnetError(
                f"{path} is not a torchvision ResNet-18 state dict (missing {missing[:3]}, unexpected {unexpected[:3]})"
            )
        bad = [k for k in own if own[k].shape != loaded[k].shape]
        if bad:
            raise DlnetError(f"{path}: shape mismatch for {bad[0]}: {tuple(loaded[bad[0]].shape)} vs "
                             f"{tuple(own[bad[0]].shape)} (is it a ResNet-18?)")
        m.load_state_dict(loaded)
        count += 1
    if count == 0:
        raise DlnetError("this model has no ResNet-18 encoder (variant LL): --pretrained does not apply")
    return count

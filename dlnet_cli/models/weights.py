"""Weights files: safetensors with the model config in the metadata (never a pickle).

Layout: tensors ``depth.<state-dict key>`` and (optionally) ``pose.<state-dict key>``; metadata
``{"format": "dlnet-weights", "version": "1", "model_config": ModelConfig.to_json(), ...user metadata}``.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from dlnet_cli.config import ModelConfig
from dlnet_cli.errors import DlnetError

FORMAT = "dlnet-weights"
VERSION = "1"
RESERVED = ("format", "version", "model_config", "dtype")
DEFAULT_NAME = "dlnet-ll-416x128.safetensors"


@dataclass
class LoadedModel:
    """A weights file, built: networks in eval mode on the requested device."""

    cfg: ModelConfig
    depth_net: nn.Module
    pose_net: nn.Module | None
    metadata: dict[str, str] = field(default_factory=dict)
    sha256: str = ""
    path: Path | None = None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_weights(
    path: str | Path,
    cfg: ModelConfig,
    depth_net: nn.Module,
    pose_net: nn.Module | None = None,
    metadata: dict[str, str] | None = None,
    dtype: torch.dtype | None = None,
) -> None:
    """Write ``depth_net`` (+ ``pose_net``) and ``cfg`` to a safetensors file, atomically.

    ``dtype`` (e.g. ``torch.float16``) stores floating-point tensors in that type to halve the file; loading casts
    them back into the float32 networks.
    """
    from safetensors.torch import save_file

    from dlnet_cli.io.atomic import atomic_path

    tensors: dict[str, torch.Tensor] = {}
    for prefix, net in (("depth", depth_net), ("pose", pose_net)):
        if net is None:
            continue
        for k, v in net.state_dict().items():
            v = v.detach().to("cpu")
            if dtype is not None and v.is_floating_point():
                v = v.to(dtype)
            tensors[f"{prefix}.{k}"] = v.contiguous().clone()
    meta = {str(k): str(v) for k, v in (metadata or {}).items() if str(k) not in RESERVED}
    meta.update({"format": FORMAT, "version": VERSION, "model_config": cfg.to_json()})
    if dtype is not None:
        meta["dtype"] = str(dtype).removeprefix("torch.")
    path = Path(path)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def _describe(cfg: ModelConfig) -> str:
    return f"variant {cfg.variant} at {cfg.width}x{cfg.height}"


def _read(path: Path) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise DlnetError(f"{path} is not a readable safetensors weights file (corrupted or truncated?): {reason}"
                         ) from None
    return meta, tensors


def _load_into(net: nn.Module, tensors: dict[str, torch.Tensor], prefix: str, path: Path) -> None:
    own = net.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {prefix}.{missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {prefix}.{unexpected[0]})")
        raise DlnetError(f"{path}: the {prefix} tensors do not match the network of its model config: "
                         + ", ".join(parts))
    for k, v in own.items():
        if tensors[k].shape != v.shape:
            raise DlnetError(f"{path}: tensor {prefix}.{k} has shape {tuple(tensors[k].shape)}, the network "
                             f"expects {tuple(v.shape)}")
    net.load_state_dict(tensors, strict=True)


def load_weights(path: str | Path, expect: ModelConfig | None = None, device: str | torch.device = "cpu"
                 ) -> LoadedModel:
    """Read a weights file and build its networks (eval mode, on ``device``).

    ``expect``: the variant and resolution the caller needs; a file of another variant or resolution raises a
    one-line DlnetError naming both (the other architecture knobs come from the file). Any problem with the file
    (missing, not safetensors, truncated, no dlnet metadata, tensors that do not fit) is a DlnetError too.
    """
    from dlnet_cli.models.build import build_depth_net, build_pose_net

    path = Path(path)
    if not path.is_file():
        raise DlnetError(f"weights file not found: {path} (train one with `dlnet train` or pass --weights PATH)")
    meta, tensors = _read(path)
    if meta.get("format") != FORMAT or "model_config" not in meta:
        raise DlnetError(f"{path} is a safetensors file without dlnet metadata (not a dlnet weights file)")
    if meta.get("version") != VERSION:
        raise DlnetError(f"{path} has dlnet weights format version {meta.get('version')!r}, this dlnet reads "
                         f"version {VERSION}")
    cfg = ModelConfig.from_json(meta["model_config"])
    if expect is not None and (cfg.variant, cfg.height, cfg.width) != (expect.variant, expect.height, expect.width):
        raise DlnetError(f"weights are for {_describe(cfg)}, expected {_describe(expect)} ({path})")
    groups: dict[str, dict[str, torch.Tensor]] = {"depth": {}, "pose": {}}
    for k, v in tensors.items():
        prefix, _, rest = k.partition(".")
        if prefix not in groups or not rest:
            raise DlnetError(f"{path}: unexpected tensor {k!r} (expected depth.* and pose.* tensors)")
        groups[prefix][rest] = v
    if not groups["depth"]:
        raise DlnetError(f"{path} has no depth network tensors")
    depth_net = build_depth_net(cfg)
    _load_into(depth_net, groups["depth"], "depth", path)
    pose_net = None
    if groups["pose"]:
        pose_net = build_pose_net(cfg)
        _load_into(pose_net, groups["pose"], "pose", path)
        pose_net.to(device).eval()
    depth_net.to(device).eval()
    user_meta = {k: v for k, v in meta.items() if k not in RESERVED}
    return LoadedModel(cfg, depth_net, pose_net, user_meta, _sha256(path), path)


def default_weights_path() -> Path:
    """The bundled LL 416x128 weights: ``dlnet_cli/bundled_weights/`` in an installed wheel, the repository's
    top-level ``weights/`` in a checkout (editable install); DlnetError if neither has them."""
    package = Path(__file__).resolve().parents[1]
    candidates = [package / "bundled_weights" / DEFAULT_NAME, package.parent / "weights" / DEFAULT_NAME]
    for p in candidates:
        if p.is_file():
            return p
    raise DlnetError(
        f"no bundled weights at {candidates[0]} or {candidates[1]}: train a model with `dlnet train` or pass "
        "--weights PATH"
    )

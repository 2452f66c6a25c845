"""Configuration dataclasses, one per concern; each is saved inside every weights file / checkpoint.

``ModelConfig`` fixes a network completely (variant, input resolution, every ablation knob of
``DLNET-SPEC.md``); ``TrainConfig`` holds the training recipe (the paper's defaults).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any, Literal

from dlnet_cli.errors import DlnetError

Variant = Literal["LL", "CL", "CC"]


def _check_fields(cls: type, d: dict[str, Any], what: str) -> None:
    """DlnetError when ``d`` names fields that the dataclass ``cls`` does not have."""
    unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise DlnetError(f"{what} has unknown fields: {sorted(unknown)}")


@dataclass(frozen=True)
class ModelConfig:
    """Depth + pose network configuration (the paper's LL defaults).

    The Linformer projections are (seq_len x k) matrices, so a built model accepts exactly one input resolution:
    ``height`` x ``width`` pixels.
    """

    variant: Variant = "LL"
    height: int = 128
    width: int = 416
    c: float = 1.0  # hidden-width ratio: d_h = int(min(d_in, d_out) / c)
    linformer_k: int = 64
    heads: int = 8
    one_kv_head: bool = True
    share_kv: bool = True
    linformer_depth: int = 1  # encoder blocks only
    blocks_per_stage: int = 1  # DLBlocks per encoder block
    activation: Literal["gelu", "relu", "elu"] = "gelu"
    scales: tuple[int, ...] = (0, 3)  # output scales of the depth decoder (maximum-margin dual-scale prediction)
    pose_input: Literal["snippet", "pairwise"] = "snippet"  # 9 channels -> 2 poses, or 6 channels -> 1 pose
    min_depth: float = 0.1  # disparity -> depth mapping (relative units)
    max_depth: float = 100.0
    fused_soft_split: bool = True  # exact fused Unfold->LayerNorm->Linear (inference default)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["scales"] = list(self.scales)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        _check_fields(cls, d, "model config")
        d = dict(d)
        if "scales" in d:
            d["scales"] = tuple(int(s) for s in d["scales"])
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> ModelConfig:
        try:
            return cls.from_dict(json.loads(text))
        except (json.JSONDecodeError, TypeError) as exc:
            raise DlnetError(f"model config is not valid JSON: {exc}") from exc


@dataclass(frozen=True)
class TrainConfig:
    """Training recipe; defaults are the paper's (Adam 1e-4, x0.1 every 15 epochs, 25 epochs, batch 12)."""

    lr: float = 1e-4
    lr_step_epochs: int = 15
    lr_gamma: float = 0.1
    epochs: int = 25
    batch: int = 12
    seed: int = 0
    beta_3dgs: float = 1e-3  # weight of the 3D geometry smoothness loss
    smooth_weight: float = 1e-3  # weight of the C0 edge-aware disparity smoothness
    ssim_weight: float = 0.85  # photometric: 0.15 * L1 + 0.85 * (1 - SSIM) / 2
    automask: bool = True
    depth_supervision: float = 0.0  # weight of a scale-invariant log loss where GT depth exists (0 = off)
    frame_stride: int = 1
    augment: bool = True
    max_steps: int | None = None
    time_budget_min: float | None = None
    checkpoint_every: int = 500
    amp: Literal["none", "bf16"] = "none"  # autocast of the network forward passes (losses stay float32)
    static_threshold: float = 0.0  # drop snippets whose frames differ by <= this mean abs intensity (0 = keep all)
    val_every: int = 0  # validate every N steps as well as after each epoch (0 = after each epoch only)
    silog_lambda: float = 1.0  # lambda of the scale-invariant log loss (1 = fully scale invariant)
    sky_supervision: float = 0.0  # weight of the mean sky disparity where a GT sky mask exists (0 = off)
    outlier_mask: float = 0.0  # K: drop pixels whose reprojection error > K x the image's median (0 = off)
    photometric: bool = True  # False: depth net only, from depth (+ sky) supervision; no pose net, no warps
    frozen_mask: bool = False  # real clips: the starting networks' auto-mask, frozen (train/frozen_mask.py)
    sparse_depth: float = 0.0  # weight of the loss against the clips' triangulated sparse depth (train/tracks.py)

    def __post_init__(self) -> None:
        if self.sky_supervision < 0 or self.outlier_mask < 0 or self.sparse_depth < 0:
            raise DlnetError("--sky-supervision, --outlier-mask and --sparse-depth must be >= 0")
        if not self.photometric and (self.frozen_mask or self.sparse_depth > 0):
            raise DlnetError("--frozen-mask and --sparse-depth act on the photometric training: drop --no-photometric")
        if not self.photometric and not self.depth_supervision > 0:
            raise DlnetError("--no-photometric trains from ground-truth depth only: give --depth-supervision W > 0")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        _check_fields(cls, d, "train config")
        return cls(**d)

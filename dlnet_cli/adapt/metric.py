"""With GPS, the global metric scale in closed form before the velocity loss refines it.

The photometric loss is invariant to scaling depth and translation together, and both can be scaled exactly in the
weights: the pose network's translation is linear in the rows of its last layer that produce it (``0.01 * mean(W x
+ b)``), and depth ``1 / (1/max_depth + (1/min_depth - 1/max_depth) * sigmoid)`` scales by s when ``min_depth`` and
``max_depth`` of the model config do. So :func:`fit_metric_scale` takes ``s = median(d / ‖t‖)`` over the training
snippets (d: GPS meters of the step, ‖t‖: the pose network's translation), and :func:`rescale_` applies it: the
held-out photometric error is unchanged (to float rounding), and the networks start metric. Adam alone would need
thousands of steps to move the outputs by the factor ~70 that the bundled model is off on KITTI.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import Tensor, nn

from dlnet_cli.adapt.guard import measure_holdout
from dlnet_cli.models.decoders import DLPoseDecoder
from dlnet_cli.models.monodepth import MonoPoseDecoder
from dlnet_cli.train.dataset import SnippetDataset
from dlnet_cli.train.trainer import Trainer


def translation_head(pose_net: nn.Module) -> tuple[Tensor, Tensor, int]:
    """(weight, bias, frames) of the pose network's last layer: outputs ``6 f + 3 .. 6 f + 5`` are frame f's
    translation (before the x0.01)."""
    dec = getattr(pose_net, "decoder", None)
    if isinstance(dec, DLPoseDecoder):
        return dec.out.fc.weight, dec.out.fc.bias, dec.num_frames
    if isinstance(dec, MonoPoseDecoder):
        return dec.pose2.weight, dec.pose2.bias, dec.num_frames
    raise TypeError(f"unknown pose decoder {type(dec).__name__}")


@torch.no_grad()
def rescale_(trainer: Trainer, s: float) -> None:
    """Scale the trainer's depth and translation outputs by ``s`` exactly (see the module doc), in place."""
    w, b, n = translation_head(trainer.pose_net)
    rows = [6 * f + 3 + j for f in range(n) for j in range(3)]
    w[rows] *= s
    b[rows] *= s
    cfg = trainer.model_cfg
    trainer.model_cfg = dataclasses.replace(cfg, min_depth=cfg.min_depth * s, max_depth=cfg.max_depth * s)


def fit_metric_scale(trainer: Trainer, dataset: SnippetDataset, steps_m: np.ndarray) -> float | None:
    """``median(d / ‖t‖)`` over the snippets of ``dataset`` (no augmentation) with GPS meters ``steps_m`` (N, 2)
    above 5 cm; None when no step qualifies."""
    norms = measure_holdout(trainer, dataset).norms
    ok = np.isfinite(steps_m) & (steps_m > 0.05) & (norms > 1e-9)
    if not ok.any():
        return None
    return float(np.median(steps_m[ok] / norms[ok]))

"""The ``--worst-png`` figure of ``dlnet eval depth``: the frames with the highest AbsRel, one row each (image |
prediction | AbsRel error map)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.depth import FrameVisual
from dlnet_cli.io.depthmaps import colorize_depth
from dlnet_cli.io.images import write_png


def _error_map(v: FrameVisual, vmax: float = 0.5) -> np.ndarray:
    """AbsRel error ``|pred - gt| / gt`` at valid pixels, 0..vmax on the inferno colormap, dilated for sparse GT."""
    err = np.zeros(v.gt.shape, dtype=np.float32)
    err[v.mask] = np.abs(v.pred[v.mask] - v.gt[v.mask]) / v.gt[v.mask]
    u8 = np.clip(err / vmax * 255.0, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(u8, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)
    valid = v.mask.astype(np.uint8)
    if valid.mean() < 0.3:  # sparse LiDAR: grow each sample to 3x3 for visibility
        kernel = np.ones((3, 3), np.uint8)
        rgb = cv2.dilate(rgb * valid[..., None], kernel)
        valid = cv2.dilate(valid, kernel)
    rgb[valid == 0] = 0
    return rgb


def write_worst_png(path: str | Path, worst: list[FrameVisual], max_width: int = 640) -> None:
    """One row per frame (worst first): image | prediction (magma, near = bright) | AbsRel error (inferno,
    0..0.5, black = no ground truth); panels scaled to at most ``max_width`` pixels wide. Written atomically."""
    if not worst:
        raise DlnetError("no frames to draw")
    rows = []
    for v in worst:
        h, w = v.gt.shape
        valid_gt = v.gt[v.mask]
        vmin = float(valid_gt.min()) if valid_gt.size else None
        vmax = float(valid_gt.max()) if valid_gt.size else None
        panels = [v.rgb, colorize_depth(v.pred, vmin=vmin, vmax=vmax), _error_map(v)]
        sw = min(1.0, max_width / w)
        size = (max(1, round(w * sw)), max(1, round(h * sw)))
        panels = [cv2.resize(p, size, interpolation=cv2.INTER_AREA) for p in panels]
        row = np.concatenate(panels, axis=1)
        cv2.putText(row, f"{v.name}  AbsRel {v.abs_rel:.3f}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(row)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    write_png(path, np.ascontiguousarray(np.concatenate(rows, axis=0)))

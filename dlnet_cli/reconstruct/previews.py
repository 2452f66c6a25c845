"""Preview images and the camera-path PLY of a run.

* ``preview_depth.png`` (:class:`ContactSheet`): up to ``tiles`` frames spread evenly over the input, each tile the
  model input above its colored depth (magma, near = bright), labelled with the frame's name, two tiles per row.
* ``preview_bev.png`` (:func:`write_bev_preview`): top view (world x to the right, world z = the first camera's
  forward axis up) of the fused cloud, each pixel showing the highest point's color, the camera path in red (start
  green, end blue) and a grid every 1/2/5 x 10^k meters (relative units when unscaled), labelled.
* ``trajectory.ply`` (:func:`write_trajectory_ply`): camera centres as vertices (red) joined by edges
  (:mod:`dlnet_cli.io.ply`: ``element vertex`` + ``element edge``, readable by Open3D as a LineSet and by MeshLab /
  CloudCompare).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from dlnet_cli.io.depthmaps import colorize_depth
from dlnet_cli.io.images import write_png
from dlnet_cli.io.ply import write_ply


class ContactSheet:
    """Collects thumbnails of ``tiles`` frames evenly spread over ``num_frames`` stream positions."""

    def __init__(self, num_frames: int, tiles: int = 8, tile_width: int = 416):
        n = max(1, int(num_frames))
        self.wanted = set(np.unique(np.round(np.linspace(0, n - 1, min(tiles, n))).astype(int)).tolist())
        self.tile_width = tile_width
        self.tiles: list[np.ndarray] = []

    def add(self, position: int, rgb: np.ndarray, depth: np.ndarray, label: str | None = None) -> None:
        """Offer a frame (model input (h, w, 3) uint8 and its (h, w) depth); kept when its position is wanted."""
        if position not in self.wanted:
            return
        tile = np.concatenate([rgb, colorize_depth(depth)], axis=0)
        if tile.shape[1] != self.tile_width:
            h = int(round(tile.shape[0] * self.tile_width / tile.shape[1]))
            tile = cv2.resize(tile, (self.tile_width, h), interpolation=cv2.INTER_AREA)
        tile = np.ascontiguousarray(tile)
        cv2.putText(tile, label or f"#{position}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
        self.tiles.append(tile)

    def image(self) -> np.ndarray:
        """The sheet (H, W, 3) uint8 RGB."""
        if not self.tiles:
            return np.zeros((64, self.tile_width, 3), np.uint8)
        cols = 2 if len(self.tiles) > 1 else 1
        th, tw = self.tiles[0].shape[:2]
        rows = math.ceil(len(self.tiles) / cols)
        sheet = np.zeros((rows * th, cols * tw, 3), np.uint8)
        for i, t in enumerate(self.tiles):
            r, c = divmod(i, cols)
            sheet[r * th : r * th + t.shape[0], c * tw : c * tw + t.shape[1]] = t[:th, :tw]
        return sheet

    def write(self, path: str | Path) -> None:
        write_png(path, self.image())


def grid_step(extent: float, lines: int = 8) -> float:
    """A 1/2/5 x 10^k step giving about ``lines`` grid lines over ``extent``."""
    if not (extent > 0) or not math.isfinite(extent):
        return 1.0
    raw = extent / lines
    k = math.floor(math.log10(raw))
    for m in (1, 2, 5, 10):
        if m * 10**k >= raw:
            return float(m * 10**k)
    return float(10 ** (k + 1))


def write_bev_preview(path: str | Path, fusion, poses: np.ndarray, metric: bool = True, max_side: int = 1024) -> None:
    """Top view of ``fusion``'s points (streamed from :meth:`VoxelFusion.chunks`) and the path ``poses`` (N, 4, 4)."""
    cam = poses[:, :3, 3]
    lo = np.array([cam[:, 0].min(), cam[:, 2].min()])
    hi = np.array([cam[:, 0].max(), cam[:, 2].max()])
    for rec in fusion.chunks():
        if len(rec):
            lo = np.minimum(lo, [rec["x"].min(), rec["z"].min()])
            hi = np.maximum(hi, [rec["x"].max(), rec["z"].max()])
    span = np.maximum(hi - lo, 1e-6)
    margin = 0.03 * span.max() + 1e-3
    lo, hi = lo - margin, hi + margin
    span = hi - lo
    res = span.max() / (max_side - 1)
    W = max(16, int(math.ceil(span[0] / res)) + 1)
    H = max(16, int(math.ceil(span[1] / res)) + 1)
    img = np.full((H, W, 3), 24, np.uint8)
    height = np.full(H * W, np.inf, np.float32)
    flat = img.reshape(-1, 3)
    for rec in fusion.chunks():
        if not len(rec):
            continue
        order = np.argsort(-rec["y"], kind="stable")  # largest y (lowest point) first, the highest point last
        r = rec[order]
        u = ((r["x"] - lo[0]) / res).astype(np.int64)
        v = ((hi[1] - r["z"]) / res).astype(np.int64)
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        idx = (v * W + u)[ok]
        y = r["y"][ok]
        col = np.stack([r["red"], r["green"], r["blue"]], axis=1)[ok]
        top = y < height[idx]
        height[idx[top]] = y[top]
        flat[idx[top]] = col[top]
    step = grid_step(span.max())
    unit = "m" if metric else "units"
    grid = img.copy()
    for gx in np.arange(math.ceil(lo[0] / step) * step, hi[0], step):
        u = int(round((gx - lo[0]) / res))
        cv2.line(grid, (u, 0), (u, H - 1), (90, 90, 90), 1)
    for gz in np.arange(math.ceil(lo[1] / step) * step, hi[1], step):
        v = int(round((hi[1] - gz) / res))
        cv2.line(grid, (0, v), (W - 1, v), (90, 90, 90), 1)
    img = cv2.addWeighted(grid, 0.6, img, 0.4, 0) if len(fusion) else grid
    pts = np.stack([(cam[:, 0] - lo[0]) / res, (hi[1] - cam[:, 2]) / res], axis=1).round().astype(np.int32)
    cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (255, 40, 40), 2, cv2.LINE_AA)
    cv2.circle(img, tuple(int(v) for v in pts[0]), 5, (40, 220, 40), -1)
    cv2.circle(img, tuple(int(v) for v in pts[-1]), 5, (60, 120, 255), -1)
    label = f"grid {step:g} {unit}, top view (x right, z forward)"
    cv2.putText(img, label, (8, H - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, label, (8, H - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    write_png(path, img)


def write_trajectory_ply(path: str | Path, poses: np.ndarray) -> None:
    """Camera centres of ``poses`` (N, 4, 4) as red vertices joined by N-1 edges (:mod:`dlnet_cli.io.ply`)."""
    n = len(poses)
    write_ply(path, poses[:, :3, 3].astype(np.float32), np.tile(np.array([255, 0, 0], np.uint8), (n, 1)),
              edges=np.stack([np.arange(n - 1), np.arange(1, n)], axis=1),
              comment="dlnet camera path (camera centres, world = first camera)")

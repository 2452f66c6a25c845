"""The static region of a reconstruct run (:func:`prepare_static`): found from the video
(:func:`dlnet_cli.masks.static.static_mask`, over frames spread through it: one extra decoding pass), given by the
user (``--mask FILE.png``, white = use) or off (``--no-static-mask``).

What it changes: letterbox bars are cropped before the network (the default crop is taken inside the picture
between the bars, K follows: :meth:`~dlnet_cli.inference.preprocess.Preprocessor.with_box`); at the model's
resolution the static pixels (:attr:`StaticRegion.model`) get no depth for the pose refinement (its image pixels,
road box and photometric check), the road-plane fits and fusion (the depth maps written keep every pixel).
``static_mask.png`` (input resolution, the ``--mask`` convention: white = use) and run.json's ``static_mask``
record it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dlnet_cli.inference.preprocess import Preprocessor, default_crop
from dlnet_cli.io.frames import FrameSource
from dlnet_cli.io.images import write_png
from dlnet_cli.masks.static import load_mask, mask_png, sample_frames, static_mask
from dlnet_cli.reconstruct.pose_refiner import RefineOptions

MASK_FILE = "static_mask.png"


@dataclass
class StaticRegion:
    """``source`` ("auto", "user", "off"), ``mask`` (H, W) bool at the input resolution and ``model`` (h, w) bool
    at the model's (True = static; None when off or empty), and :meth:`summary` for run.json."""

    source: str
    mask: np.ndarray | None = None
    model: np.ndarray | None = None
    letterbox: tuple[int, int, int, int] = (0, 0, 0, 0)
    frames: int = 0
    note: str | None = None
    crop: list[int] | None = None
    road_rows: list[float] | None = None  # the refinement's road box rows, when moved above the static region

    def summary(self) -> dict:
        share = float(self.mask.mean()) if self.mask is not None else 0.0
        return {"source": self.source, "file": MASK_FILE if self.mask is not None else None, "share": round(share, 5),
                "share_model": round(float(self.model.mean()), 5) if self.model is not None else 0.0,
                "letterbox": list(self.letterbox), "letterbox_crop": self.crop, "frames": self.frames,
                "road_rows": self.road_rows, "note": self.note,
                "convention": "static_mask.png: white = used, black = static (as --mask)"}

    def refine_options(self, pre: Preprocessor) -> RefineOptions:
        """The pose refinement's options: its road box moved up above a static region that covers the box's lower
        part (a hood), keeping its height but staying 5 % of the image below the level horizon (row ``cy``)."""
        opts = RefineOptions()
        if self.model is None or pre.K is None:
            return opts
        cfg = opts.config
        h, w = self.model.shape
        c0, c1 = int(cfg.road_cols[0] * w), int(cfg.road_cols[1] * w)
        free = np.flatnonzero(self.model[:, c0:c1].mean(axis=1) < 0.5)  # rows mostly outside the static region
        below = free[free > int(cfg.road_rows[0] * h)]
        if not len(below):
            return opts
        bottom = (int(np.max(np.split(below, np.flatnonzero(np.diff(below) > 1) + 1)[0])) + 1) / h
        if bottom >= cfg.road_rows[1] - 0.02:
            return opts
        top = max(float(pre.K.K[1, 2]) / h + 0.05, bottom - (cfg.road_rows[1] - cfg.road_rows[0]))
        if bottom - top < 0.1:
            return opts
        self.road_rows = [round(top, 3), round(bottom, 3)]
        return replace(opts, config=replace(cfg, road_rows=(top, bottom)))

    def write(self, out: Path) -> None:
        if self.mask is not None:
            write_png(out / MASK_FILE, mask_png(self.mask))


def prepare_static(source: FrameSource, pre: Preprocessor, enabled: bool = True,
                   user_mask: str | Path | None = None) -> tuple[Preprocessor, StaticRegion]:
    """The run's static region and its preprocessor (the letterbox cropped when the crop is the default one)."""
    size = (source.width, source.height)
    if user_mask is not None:
        region = StaticRegion("user", load_mask(user_mask, size))
    elif not enabled:
        return pre, StaticRegion("off")
    else:
        frames = sample_frames((f.rgb for f in source), source.num_frames)
        found = static_mask(frames)
        region = StaticRegion("auto", found.mask, letterbox=found.letterbox, frames=found.frames, note=found.note)
    pre = _letterbox_crop(pre, region)
    model = pre.depth_to_model(region.mask.astype(np.float32)) > 0.5
    region.model = model if model.any() else None
    return pre, region


def _letterbox_crop(pre: Preprocessor, region: StaticRegion) -> Preprocessor:
    """``pre`` cropping the default box inside the letterbox bars (unchanged without bars or with a user crop)."""
    top, bottom, left, right = region.letterbox
    W, H = pre.in_size
    w, h = pre.out_size
    if not any(region.letterbox) or tuple(pre.box) != default_crop(W, H, w / h):
        return pre
    cw, ch = W - left - right, H - top - bottom
    x0, y0, bw, bh = default_crop(cw, ch, w / h)
    box = (left + x0, top + y0, bw, bh)
    region.crop = list(box)
    return pre.with_box(box)

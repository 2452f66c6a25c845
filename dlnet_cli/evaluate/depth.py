"""Evaluation drivers behind ``dlnet eval depth`` and ``dlnet eval trajectory``.

Depth: a *predictor* (any callable ``rgb uint8 (H, W, 3) -> depth (h, w) float``; :func:`network_predictor`
wraps a DLNet weights file) runs on every image that has ground truth; its depth is resized to the ground truth's
size (bilinearly in inverse depth, as Monodepth2 resizes disparities) and scored with :mod:`dlnet_cli.metrics`.
Trajectory: read, associate (timestamps, or line by line), align, ATE / RPE / KITTI errors / snippet ATE, plots.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.depth_metrics import (
    DEFAULT_MAX_DEPTH,
    MIN_DEPTH,
    DepthAccumulator,
    Protocol,
    evaluate_depth_frame,
    evaluation_mask,
)
from dlnet_cli.io.depthmaps import read_depth_file
from dlnet_cli.io.images import list_images, natural_key, read_rgb
from dlnet_cli.io.kitti import find_split_file, kitti_image_path, kitti_velodyne_depth, read_split_file

Predictor = Callable[[np.ndarray], np.ndarray]
GT_SUFFIXES = (".npy", ".png")

# ---------------------------------------------------------------------------------------------------------------------
# depth: samples
# ---------------------------------------------------------------------------------------------------------------------


@dataclass
class DepthSample:
    """One image with ground truth: ``name``, and loaders for ``rgb`` (uint8 (H, W, 3)) and ``gt`` (float32
    (Hg, Wg) meters, 0 = invalid)."""

    name: str
    load_rgb: Callable[[], np.ndarray]
    load_gt: Callable[[], np.ndarray]


def _key(stem: str) -> str | int:
    """Matching key of a file stem: ``frame-000012.color`` / ``frame-000012.depth`` -> ``frame-000012``;
    all-digit stems compare as integers (``0000000012`` == ``000012``)."""
    base = stem.split(".")[0]
    return int(base) if base.isdigit() else base


def _gt_list(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise DlnetError(f"ground-truth folder {folder} does not exist")
    return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in GT_SUFFIXES), key=natural_key)


def _gt_files(gt_dir: Path, same_as_images: bool) -> list[Path]:
    files = _gt_list(gt_dir)
    if same_as_images:  # e.g. 7-Scenes: frame-*.color.jpg beside frame-*.depth.png
        files = [p for p in files if "depth" in p.name.lower()]
    if not files:
        raise DlnetError(f"ground-truth folder {gt_dir} holds no depth files (.npy meters or 16-bit .png)")
    return files


def match_by_name(
    items: list[tuple[str, Any]], gt_files: list[Path], what: str
) -> list[tuple[str, Any, Path]]:
    """Pair inputs ``(stem, payload)`` with ground-truth files by stem key (see :func:`_key`); when no key matches,
    by sorted order, which needs equal counts. Inputs without ground truth are dropped (when keys match)."""
    by_key: dict[str | int, Path] = {}
    for p in gt_files:
        k = _key(p.stem)
        if k in by_key:
            raise DlnetError(f"two ground-truth files share the frame name {k!r}: {by_key[k].name} and {p.name}")
        by_key[k] = p
    pairs = [(stem, payload, by_key[_key(stem)]) for stem, payload in items if _key(stem) in by_key]
    if pairs:
        return pairs
    if len(items) != len(gt_files):
        raise DlnetError(
            f"no {what} name matches a ground-truth file name, and the counts differ ({len(items)} {what} vs "
            f"{len(gt_files)} ground-truth files): cannot pair them"
        )
    return [(stem, payload, g) for (stem, payload), g in zip(items, gt_files, strict=True)]


def folder_samples(images_dir: str | Path, gt_dir: str | Path, gt_scale: float = 256.0) -> list[DepthSample]:
    """Images of a folder paired with ground-truth files (``.npy`` meters or 16-bit ``.png`` / ``gt_scale``)."""
    images_dir, gt_dir = Path(images_dir), Path(gt_dir)
    same = images_dir.resolve() == gt_dir.resolve()
    gts = _gt_files(gt_dir, same)
    gt_set = set(gts)
    images = [p for p in list_images(images_dir) if p not in gt_set]
    if not images:
        raise DlnetError(f"image folder {images_dir} holds no images")
    pairs = match_by_name([(p.stem, p) for p in images], gts, "images")
    return [
        DepthSample(stem, lambda p=img: read_rgb(p), lambda g=g: read_depth_file(g, gt_scale))
        for stem, img, g in pairs
    ]


def video_samples(video: str | Path, gt_dir: str | Path, gt_scale: float = 256.0) -> Iterator[DepthSample]:
    """Frames of a video paired with ground truth: numeric stems name frame indices (``000012.npy`` = frame 12);
    otherwise sorted order, which needs as many files as frames."""
    from dlnet_cli.io.frames import open_source

    src = open_source(video, min_frames=1)
    gts = _gt_files(Path(gt_dir), False)
    keys = [_key(p.stem) for p in gts]
    by_index: dict[int, Path]
    if all(isinstance(k, int) for k in keys):
        by_index = {int(k): p for k, p in zip(keys, gts, strict=True)}
    else:
        if src.num_frames != len(gts):
            raise DlnetError(
                f"{video} has {src.num_frames} frames but {gt_dir} holds {len(gts)} ground-truth files; name them by "
                f"frame index (000012.npy) or provide one per frame"
            )
        by_index = dict(enumerate(gts))
    if not any(i < src.num_frames for i in by_index):
        raise DlnetError(f"no ground-truth file of {gt_dir} names a frame of {video} ({src.num_frames} frames)")
    for frame in src:
        g = by_index.get(frame.index)
        if g is None:
            continue
        yield DepthSample(frame.name, lambda rgb=frame.rgb: rgb, lambda g=g: read_depth_file(g, gt_scale))


def kitti_split_samples(kitti_root: str | Path, split: str) -> list[DepthSample]:
    """The samples of a KITTI raw split list (``--split eigen`` or a path) with Velodyne ground truth projected
    through each date folder's raw calibration (Monodepth2's ``export_gt_depth.py`` semantics)."""
    root = Path(kitti_root)
    if not root.is_dir():
        raise DlnetError(f"KITTI root {root} does not exist")
    samples = read_split_file(find_split_file(split, root))
    out = []
    for s in samples:
        img = kitti_image_path(root, s)  # fail early on a missing file
        out.append(
            DepthSample(s.name, lambda p=img: read_rgb(p), lambda s=s: kitti_velodyne_depth(root, s))
        )
    return out


# ---------------------------------------------------------------------------------------------------------------------
# depth: prediction and evaluation
# ---------------------------------------------------------------------------------------------------------------------


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize a depth map to ``size`` = (width, height) bilinearly in inverse depth (Monodepth2 resizes the
    disparity); non-positive depth stays invalid (0)."""
    d = np.asarray(depth, dtype=np.float32)
    if (d.shape[1], d.shape[0]) == tuple(size):
        return d
    with np.errstate(divide="ignore"):
        disp = np.where(d > 0, 1.0 / d, 0.0).astype(np.float32)
    disp = cv2.resize(disp, tuple(size), interpolation=cv2.INTER_LINEAR)
    with np.errstate(divide="ignore"):
        return np.where(disp > 0, 1.0 / disp, 0.0).astype(np.float32)


def network_predictor(weights: str | Path | None = None, device: str = "cpu") -> tuple[Predictor, dict[str, Any]]:
    """A predictor running a DLNet depth network: the image is resized to the model's resolution, the scale-0
    disparity mapped to depth (``disp_to_depth`` with the model's min/max depth; relative units).

    Returns:
        ``(predictor, info)`` where ``info`` describes the weights (path, sha256, resolution).
    """
    import torch

    from dlnet_cli.models.build import disp_to_depth
    from dlnet_cli.models.weights import default_weights_path, load_weights

    path = Path(weights) if weights is not None else default_weights_path()
    model = load_weights(path, device=device)
    cfg = model.cfg
    net = model.depth_net
    net.eval()

    def predict(rgb: np.ndarray) -> np.ndarray:
        interp = cv2.INTER_AREA if rgb.shape[1] > cfg.width else cv2.INTER_LINEAR
        x = cv2.resize(rgb, (cfg.width, cfg.height), interpolation=interp)
        t = torch.from_numpy(x).to(device).permute(2, 0, 1)[None].float() / 255.0
        with torch.no_grad():
            disp = net(t)[0]
            _, depth = disp_to_depth(disp, cfg.min_depth, cfg.max_depth)
        return depth[0, 0].float().cpu().numpy()

    info = {"weights": str(path), "sha256": getattr(model, "sha256", None), "resolution": f"{cfg.width}x{cfg.height}"}
    return predict, info


@dataclass
class FrameVisual:
    """What the worst-frames figure needs of one frame (all at ground-truth size)."""

    name: str
    abs_rel: float
    rgb: np.ndarray
    pred: np.ndarray  # scaled prediction (H, W)
    gt: np.ndarray
    mask: np.ndarray


@dataclass
class DepthReport:
    """``summary`` (mean metrics, ratios, frames), ``per_frame`` rows and the ``worst`` frames (highest AbsRel)."""

    summary: dict[str, Any]
    per_frame: list[dict[str, Any]]
    worst: list[FrameVisual] = field(default_factory=list)


def evaluate_depth(
    samples: Iterable[DepthSample],
    predictor: Predictor,
    protocol: Protocol = "eigen",
    max_depth: float | None = None,
    median_scaling: bool = True,
    keep_worst: int = 0,
    total: int | None = None,
    progress: bool = False,
) -> DepthReport:
    """Run ``predictor`` on every sample and score it (see :func:`evaluate_depth_frame`).

    Args:
        samples: images with ground truth.
        predictor: ``rgb uint8 (H, W, 3) -> depth (h, w)``; resized to the ground truth's size here.
        protocol / max_depth / median_scaling: the evaluation protocol (Eigen: Garg crop, 80 m; Make3D: 2:1 centre
            crop, 70 m; ``none``: no crop).
        keep_worst: keep this many frames with the highest AbsRel for :func:`write_worst_png`.
        total / progress: a rich progress bar on stderr.
    """
    acc = DepthAccumulator(median_scaling=median_scaling)
    rows: list[dict[str, Any]] = []
    heap: list[tuple[float, int, FrameVisual]] = []
    if protocol not in DEFAULT_MAX_DEPTH:
        raise DlnetError(f"unknown protocol {protocol!r} (choose eigen, make3d or none)")
    cap = DEFAULT_MAX_DEPTH[protocol] if max_depth is None else float(max_depth)
    if not (math.isfinite(cap) and cap > MIN_DEPTH):
        raise DlnetError(f"--max-depth must be a positive number of meters, got {max_depth}")

    def _run(step: Callable[[], None] | None) -> None:
        for i, s in enumerate(samples):
            gt = s.load_gt()
            rgb = s.load_rgb()
            pred = predictor(rgb)
            pred = np.asarray(pred, dtype=np.float32)
            if pred.ndim != 2:
                raise DlnetError(f"the predictor returned shape {pred.shape} for {s.name}; expected (H, W)")
            pred = resize_depth(pred, (gt.shape[1], gt.shape[0]))
            try:
                res = evaluate_depth_frame(gt, pred, protocol, cap, median_scaling=median_scaling)
            except DlnetError as exc:
                raise DlnetError(f"{s.name}: {exc}") from None
            acc.add(s.name, res)
            rows.append({"name": s.name, **res.metrics, "ratio": res.ratio, "valid_pixels": res.n_valid})
            if keep_worst > 0:
                item = (res.metrics["abs_rel"], i)
                if len(heap) < keep_worst or item > heap[0][:2]:
                    mask = evaluation_mask(gt, protocol, cap)
                    vis = FrameVisual(
                        s.name,
                        res.metrics["abs_rel"],
                        cv2.resize(rgb, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_AREA),
                        np.clip(pred * res.ratio, MIN_DEPTH, cap),
                        gt,
                        mask,
                    )
                    entry = (*item, vis)
                    if len(heap) < keep_worst:
                        heapq.heappush(heap, entry)
                    else:
                        heapq.heapreplace(heap, entry)
            if step is not None:
                step()

    if progress:
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(
            TextColumn("evaluating depth"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            console=Console(stderr=True), transient=True,
        ) as bar:
            task = bar.add_task("eval", total=total)
            _run(lambda: bar.advance(task))
    else:
        _run(None)
    if len(acc) == 0:
        raise DlnetError("no image had ground truth to evaluate")
    summary = acc.summary()
    summary.update({"protocol": protocol, "max_depth": cap, "min_depth": MIN_DEPTH})
    worst = [v for _, _, v in sorted(heap, key=lambda e: (-e[0], e[1]))]
    return DepthReport(summary, rows, worst)






# ---------------------------------------------------------------------------------------------------------------------
# trajectories
# ---------------------------------------------------------------------------------------------------------------------

TrajFormat = Literal["auto", "tum", "kitti"]













"""The driver behind ``dlnet eval depth``: samples (image + ground truth), prediction and scoring.

Samples come from an image folder, a video or a KITTI raw split (Velodyne ground truth). A *predictor* (any
callable ``rgb uint8 (H, W, 3) -> depth (H, W) float`` at the image's size, 0 = no prediction) runs on every image
that has ground truth; :func:`network_predictor` wraps a DLNet weights file in
:class:`~dlnet_cli.inference.predictor.FramePredictor`, the preprocessing of ``dlnet depth`` itself (crop to the
model's aspect, resize, uncrop), so the scores are those of the depth maps ``dlnet depth`` writes. Pixels outside the
crop are left out of the scores. The depth is scored with :mod:`dlnet_cli.evaluate.depth_metrics` (resized to the
ground truth's size first if that differs, bilinearly in inverse depth as Monodepth2 resizes disparities).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.depth_metrics import (
    DEFAULT_MAX_DEPTH,
    MIN_DEPTH,
    DepthAccumulator,
    DepthProtocol,
    FrameDepthResult,
    evaluate_depth_frame,
    evaluation_mask,
)
from dlnet_cli.geometry.camera import Intrinsics
from dlnet_cli.io.depthmaps import read_depth_file
from dlnet_cli.io.images import list_images, natural_key, read_rgb
from dlnet_cli.io.kitti import find_split_file, kitti_image_path, kitti_velodyne_depth, read_split_file

Predictor = Callable[[np.ndarray], np.ndarray]  # rgb uint8 (H, W, 3) -> depth (H, W), 0 = no prediction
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
    disparity); invalid pixels (depth <= 0) stay 0 (nearest-neighbour) and do not blend into their valid
    neighbours (the disparity is normalised by the interpolated validity)."""
    d = np.asarray(depth, dtype=np.float32)
    size = (int(size[0]), int(size[1]))
    if (d.shape[1], d.shape[0]) == size:
        return d
    valid = d > 0
    with np.errstate(divide="ignore"):
        disp = np.where(valid, 1.0 / d, 0.0).astype(np.float32)
    disp = cv2.resize(disp, size, interpolation=cv2.INTER_LINEAR)
    weight = cv2.resize(valid.astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
    keep = (cv2.resize(valid.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0) & (disp > 0)
    out = np.zeros(disp.shape, dtype=np.float32)
    out[keep] = weight[keep] / disp[keep]
    return out


def network_predictor(weights: str | Path | None = None, device: str = "cpu", backend: str = "torch",
                      precision: str = "fp32", threads: int | None = None,
                      intrinsics: Intrinsics | None = None) -> tuple[Predictor, dict[str, Any]]:
    """The predictor of a DLNet weights file: :class:`~dlnet_cli.inference.predictor.FramePredictor`, i.e. the
    preprocessing of ``dlnet depth`` (crop to the model's aspect, resize, network, uncrop to the input size; 0
    outside the crop), depth in relative units, on ``backend`` / ``precision`` / ``threads``
    (:func:`dlnet_cli.inference.backends.choose`). With ``intrinsics`` that carry distortion, every frame is
    undistorted before the network (as ``dlnet depth -K``), so the prediction is scored as the undistorted image.

    Returns:
        ``(predictor, info)`` where ``info`` describes the weights (path, sha256, resolution).
    """
    from dlnet_cli.inference.backends import build_providers, choose
    from dlnet_cli.inference.predictor import FramePredictor
    from dlnet_cli.models.weights import default_weights_path, load_weights

    choice = choose(backend, precision, threads)
    path = Path(weights) if weights is not None else default_weights_path()
    model = load_weights(path, device=device)
    cfg = model.cfg
    info = {"weights": str(path), "sha256": getattr(model, "sha256", None), "resolution": f"{cfg.width}x{cfg.height}",
            "inference": choice.to_dict()}
    depth, _ = build_providers(model, choice, need_pose=False, device=device)
    if intrinsics is not None:
        info["undistorted"] = intrinsics.has_distortion
    return FramePredictor(depth, (cfg.width, cfg.height), intrinsics=intrinsics), info


@dataclass
class FrameVisual:
    """What the worst-frames figure needs of one frame (all at ground-truth size)."""

    name: str
    abs_rel: float
    rgb: np.ndarray
    pred: np.ndarray  # scaled prediction (H, W), 0 = no prediction
    gt: np.ndarray
    mask: np.ndarray


@dataclass
class DepthReport:
    """``summary`` (mean metrics, ratios, frames), ``per_frame`` rows and the ``worst`` frames (highest AbsRel)."""

    summary: dict[str, Any]
    per_frame: list[dict[str, Any]]
    worst: list[FrameVisual] = field(default_factory=list)


@dataclass
class _Scored:
    """One evaluated sample: its image, ground truth, prediction (at ground-truth size) and result."""

    name: str
    rgb: np.ndarray
    gt: np.ndarray
    pred: np.ndarray
    result: FrameDepthResult


def _score(
    s: DepthSample, predictor: Predictor, protocol: DepthProtocol, cap: float, median_scaling: bool
) -> _Scored:
    gt = s.load_gt()
    rgb = s.load_rgb()
    pred = np.asarray(predictor(rgb), dtype=np.float32)
    if pred.ndim != 2:
        raise DlnetError(f"the predictor returned shape {pred.shape} for {s.name}; expected (H, W)")
    pred = resize_depth(pred, (gt.shape[1], gt.shape[0]))
    try:
        res = evaluate_depth_frame(gt, pred, protocol, cap, median_scaling=median_scaling)
    except DlnetError as exc:
        raise DlnetError(f"{s.name}: {exc}") from None
    return _Scored(s.name, rgb, gt, pred, res)


class _WorstFrames:
    """Keeps the ``k`` frames with the highest AbsRel (ties: the earlier frame) as :class:`FrameVisual`."""

    def __init__(self, k: int, protocol: DepthProtocol, cap: float):
        self.k, self.protocol, self.cap = k, protocol, cap
        self.heap: list[tuple[float, int, FrameVisual]] = []

    def offer(self, i: int, sc: _Scored) -> None:
        item = (sc.result.metrics["abs_rel"], i)
        if self.k <= 0 or (len(self.heap) >= self.k and item <= self.heap[0][:2]):
            return
        gt, pred = sc.gt, sc.pred
        h, w = gt.shape
        scaled = np.where(pred > 0, np.clip(pred * sc.result.ratio, MIN_DEPTH, self.cap), 0.0).astype(np.float32)
        vis = FrameVisual(
            sc.name,
            item[0],
            cv2.resize(sc.rgb, (w, h), interpolation=cv2.INTER_AREA),
            scaled,
            gt,
            evaluation_mask(gt, self.protocol, self.cap, pred=pred),
        )
        if len(self.heap) < self.k:
            heapq.heappush(self.heap, (*item, vis))
        else:
            heapq.heapreplace(self.heap, (*item, vis))

    def frames(self) -> list[FrameVisual]:
        return [v for _, _, v in sorted(self.heap, key=lambda e: (-e[0], e[1]))]


@contextmanager
def _progress_bar(total: int | None, enabled: bool) -> Iterator[Callable[[], None]]:
    """``step()`` advancing a rich progress bar on stderr (a no-op when not ``enabled``)."""
    if not enabled:
        yield lambda: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn("evaluating depth"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
        console=Console(stderr=True), transient=True,
    ) as bar:
        task = bar.add_task("eval", total=total)
        yield lambda: bar.advance(task)


def evaluate_depth(
    samples: Iterable[DepthSample],
    predictor: Predictor,
    protocol: DepthProtocol = "eigen",
    max_depth: float | None = None,
    median_scaling: bool = True,
    keep_worst: int = 0,
    total: int | None = None,
    progress: bool = False,
) -> DepthReport:
    """Run ``predictor`` on every sample and score it (see :func:`evaluate_depth_frame`).

    Args:
        samples: images with ground truth.
        predictor: ``rgb uint8 (H, W, 3) -> depth (H, W)`` at the image's size, 0 = no prediction (left out of
            the scores, like the ground truth's invalid pixels); resized to the ground truth's size if that differs.
        protocol / max_depth / median_scaling: the evaluation protocol (Eigen: Garg crop, 80 m; Make3D: 2:1 centre
            crop, 70 m; ``none``: no crop).
        keep_worst: keep this many frames with the highest AbsRel for :func:`write_worst_png`.
        total / progress: a rich progress bar on stderr.
    """
    if protocol not in DEFAULT_MAX_DEPTH:
        raise DlnetError(f"unknown protocol {protocol!r} (choose eigen, make3d or none)")
    cap = DEFAULT_MAX_DEPTH[protocol] if max_depth is None else float(max_depth)
    if not (math.isfinite(cap) and cap > MIN_DEPTH):
        raise DlnetError(f"--max-depth must be a positive number of meters, got {max_depth}")
    acc = DepthAccumulator(median_scaling=median_scaling)
    rows: list[dict[str, Any]] = []
    worst = _WorstFrames(keep_worst, protocol, cap)
    with _progress_bar(total, progress) as step:
        for i, s in enumerate(samples):
            sc = _score(s, predictor, protocol, cap, median_scaling)
            res = sc.result
            acc.add(s.name, res)
            rows.append({"name": s.name, **res.metrics, "ratio": res.ratio, "valid_pixels": res.n_valid})
            worst.offer(i, sc)
            step()
    if len(acc) == 0:
        raise DlnetError("no image had ground truth to evaluate")
    summary = acc.summary()
    summary.update({"protocol": protocol, "max_depth": cap, "min_depth": MIN_DEPTH})
    return DepthReport(summary, rows, worst.frames())

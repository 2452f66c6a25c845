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

from dlnet_cli import groundtruth as gtmod
from dlnet_cli import metrics
from dlnet_cli.errors import DlnetError
from dlnet_cli.outputs import (
    atomic_path,
    colorize_depth,
    read_trajectory_kitti,
    read_trajectory_tum,
    trajectory_format,
    write_png,
)

Predictor = Callable[[np.ndarray], np.ndarray]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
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


def read_rgb(path: Path) -> np.ndarray:
    """An image file -> RGB uint8 (H, W, 3)."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DlnetError(f"cannot read image {path}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _key(stem: str) -> str | int:
    """Matching key of a file stem: ``frame-000012.color`` / ``frame-000012.depth`` -> ``frame-000012``;
    all-digit stems compare as integers (``0000000012`` == ``000012``)."""
    base = stem.split(".")[0]
    return int(base) if base.isdigit() else base


def _list(folder: Path, suffixes: tuple[str, ...], what: str) -> list[Path]:
    if not folder.is_dir():
        raise DlnetError(f"{what} folder {folder} does not exist")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


def _gt_files(gt_dir: Path, same_as_images: bool) -> list[Path]:
    files = _list(gt_dir, GT_SUFFIXES, "ground-truth")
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
    images = [p for p in _list(images_dir, IMAGE_SUFFIXES, "image") if p not in gt_set]
    if not images:
        raise DlnetError(f"image folder {images_dir} holds no images")
    pairs = match_by_name([(p.stem, p) for p in images], gts, "images")
    return [
        DepthSample(stem, lambda p=img: read_rgb(p), lambda g=g: gtmod.read_depth_file(g, gt_scale))
        for stem, img, g in pairs
    ]


def video_samples(video: str | Path, gt_dir: str | Path, gt_scale: float = 256.0) -> Iterator[DepthSample]:
    """Frames of a video paired with ground truth: numeric stems name frame indices (``000012.npy`` = frame 12);
    otherwise sorted order, which needs as many files as frames."""
    from dlnet_cli.video import open_source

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
        yield DepthSample(frame.name, lambda rgb=frame.rgb: rgb, lambda g=g: gtmod.read_depth_file(g, gt_scale))


def kitti_split_samples(kitti_root: str | Path, split: str) -> list[DepthSample]:
    """The samples of a KITTI raw split list (``--split eigen`` or a path) with Velodyne ground truth projected
    through each date folder's raw calibration (Monodepth2's ``export_gt_depth.py`` semantics)."""
    root = Path(kitti_root)
    if not root.is_dir():
        raise DlnetError(f"KITTI root {root} does not exist")
    samples = gtmod.read_split_file(gtmod.find_split_file(split, root))
    out = []
    for s in samples:
        img = gtmod.kitti_image_path(root, s)  # fail early on a missing file
        out.append(
            DepthSample(s.name, lambda p=img: read_rgb(p), lambda s=s: gtmod.kitti_velodyne_depth(root, s))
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
    from dlnet_cli.weights import default_weights_path, load_weights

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
    protocol: metrics.Protocol = "eigen",
    max_depth: float | None = None,
    median_scaling: bool = True,
    keep_worst: int = 0,
    total: int | None = None,
    progress: bool = False,
) -> DepthReport:
    """Run ``predictor`` on every sample and score it (see :func:`metrics.evaluate_depth_frame`).

    Args:
        samples: images with ground truth.
        predictor: ``rgb uint8 (H, W, 3) -> depth (h, w)``; resized to the ground truth's size here.
        protocol / max_depth / median_scaling: the evaluation protocol (Eigen: Garg crop, 80 m; Make3D: 2:1 centre
            crop, 70 m; ``none``: no crop).
        keep_worst: keep this many frames with the highest AbsRel for :func:`write_worst_png`.
        total / progress: a rich progress bar on stderr.
    """
    acc = metrics.DepthAccumulator(median_scaling=median_scaling)
    rows: list[dict[str, Any]] = []
    heap: list[tuple[float, int, FrameVisual]] = []
    if protocol not in metrics.DEFAULT_MAX_DEPTH:
        raise DlnetError(f"unknown protocol {protocol!r} (choose eigen, make3d or none)")
    cap = metrics.DEFAULT_MAX_DEPTH[protocol] if max_depth is None else float(max_depth)
    if not (math.isfinite(cap) and cap > metrics.MIN_DEPTH):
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
                res = metrics.evaluate_depth_frame(gt, pred, protocol, cap, median_scaling=median_scaling)
            except DlnetError as exc:
                raise DlnetError(f"{s.name}: {exc}") from None
            acc.add(s.name, res)
            rows.append({"name": s.name, **res.metrics, "ratio": res.ratio, "valid_pixels": res.n_valid})
            if keep_worst > 0:
                item = (res.metrics["abs_rel"], i)
                if len(heap) < keep_worst or item > heap[0][:2]:
                    mask = metrics.evaluation_mask(gt, protocol, cap)
                    vis = FrameVisual(
                        s.name,
                        res.metrics["abs_rel"],
                        cv2.resize(rgb, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_AREA),
                        np.clip(pred * res.ratio, metrics.MIN_DEPTH, cap),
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
    summary.update({"protocol": protocol, "max_depth": cap, "min_depth": metrics.MIN_DEPTH})
    worst = [v for _, _, v in sorted(heap, key=lambda e: (-e[0], e[1]))]
    return DepthReport(summary, rows, worst)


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


# ---------------------------------------------------------------------------------------------------------------------
# trajectories
# ---------------------------------------------------------------------------------------------------------------------

TrajFormat = Literal["auto", "tum", "kitti"]


@dataclass
class Trajectory:
    """``poses`` (N, 4, 4) camera-to-world; ``stamps`` (N,) seconds, or ``None`` (KITTI format)."""

    poses: np.ndarray
    stamps: np.ndarray | None
    path: Path


def load_trajectory(path: str | Path, fmt: TrajFormat = "auto") -> Trajectory:
    """Read a TUM or KITTI trajectory (``auto``: by the number of columns)."""
    path = Path(path)
    kind = trajectory_format(path) if fmt == "auto" else fmt
    if kind == "tum":
        stamps, poses = read_trajectory_tum(path)
        return Trajectory(poses, stamps, path)
    if kind == "kitti":
        return Trajectory(read_trajectory_kitti(path), None, path)
    raise DlnetError(f"unknown trajectory format {fmt!r} (choose tum or kitti)")


def match_trajectories(
    est: Trajectory, gt: Trajectory, max_diff: float = 0.01
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Matched ``(est poses, gt poses, gt stamps or None)``: by timestamps (evo's nearest-time association within
    ``max_diff`` s) when both files have them, else line by line (equal counts required)."""
    if est.stamps is not None and gt.stamps is not None:
        ie, ig = metrics.associate_timestamps(est.stamps, gt.stamps, max_diff)
        if len(ie) == 0:
            raise DlnetError(
                f"no timestamps of {est.path.name} ({est.stamps[0]:.3f}..{est.stamps[-1]:.3f} s) associate with "
                f"{gt.path.name} ({gt.stamps[0]:.3f}..{gt.stamps[-1]:.3f} s) within {max_diff} s"
            )
        if len(ie) < 3:
            raise DlnetError(f"only {len(ie)} timestamps associate within {max_diff} s; at least 3 are needed")
        return est.poses[ie], gt.poses[ig], gt.stamps[ig]
    if len(est.poses) != len(gt.poses):
        raise DlnetError(
            f"frame counts differ: {est.path.name} has {len(est.poses)} poses, {gt.path.name} has "
            f"{len(gt.poses)} (files without timestamps are matched line by line)"
        )
    if len(est.poses) < 3:
        raise DlnetError("trajectories need at least 3 poses")
    return est.poses, gt.poses, None


@dataclass
class TrajectoryReport:
    """``summary`` (JSON-ready numbers) plus the arrays the plots need."""

    summary: dict[str, Any]
    gt_xyz: np.ndarray
    est_xyz: np.ndarray
    ate_errors: np.ndarray
    times: np.ndarray | None


def evaluate_trajectory(
    est: Trajectory,
    gt: Trajectory,
    align: metrics.Align = "sim3",
    delta: int = 1,
    max_diff: float = 0.01,
    all_pairs: bool = True,
) -> TrajectoryReport:
    """ATE (after ``align``), RPE over ``delta`` frames (on the aligned estimate), KITTI odometry ``t_err`` /
    ``r_err`` (on the aligned estimate; ``None`` under 100 m), and the 5-frame snippet ATE."""
    p_est, p_gt, stamps = match_trajectories(est, gt, max_diff)
    if delta >= len(p_est):
        raise DlnetError(f"--delta {delta} must be smaller than the number of matched poses ({len(p_est)})")
    a = metrics.ate(p_est, p_gt, align)
    r = metrics.rpe(a.aligned, p_gt, delta, all_pairs=all_pairs)
    kitti = metrics.kitti_odometry_errors(a.aligned, p_gt)
    snip = metrics.snippet_ate(p_est, p_gt)
    path_len = float(np.sum(np.linalg.norm(np.diff(p_gt[:, :3, 3], axis=0), axis=1)))
    summary: dict[str, Any] = {
        "estimate": str(est.path),
        "ground_truth": str(gt.path),
        "poses_estimate": len(est.poses),
        "poses_ground_truth": len(gt.poses),
        "matched": len(p_est),
        "association": "timestamps" if stamps is not None else "line by line",
        "gt_path_length": path_len,
        "align": align,
        "scale": a.scale,
        "ate_rmse": a.stats["rmse"],
        "ate_mean": a.stats["mean"],
        "ate_median": a.stats["median"],
        "ate_std": a.stats["std"],
        "ate_max": a.stats["max"],
        "rpe_delta": delta,
        "rpe_pairs": len(r.pairs),
        "rpe_trans_rmse": r.trans_stats["rmse"],
        "rpe_trans_mean": r.trans_stats["mean"],
        "rpe_rot_rmse_deg": r.rot_stats["rmse"],
        "rpe_rot_mean_deg": r.rot_stats["mean"],
        "kitti_t_err": kitti["t_err"] if kitti else None,
        "kitti_r_err": kitti["r_err"] if kitti else None,
        "kitti_segments": kitti["segments"] if kitti else 0,
        "snippet_ate_mean": snip["mean"],
        "snippet_ate_std": snip["std"],
    }
    times = stamps - stamps[0] if stamps is not None else None
    return TrajectoryReport(summary, p_gt[:, :3, 3], a.aligned[:, :3, 3], a.errors, times)


def plot_trajectory(path: str | Path, report: TrajectoryReport) -> None:
    """PNG with a top view of the ground truth and the aligned estimate (the two axes along which the ground truth
    extends most, e.g. x/z for KITTI cameras) and the per-frame ATE. Written atomically (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gt, est = report.gt_xyz, report.est_xyz
    ax0, ax1 = sorted(np.argsort(np.ptp(gt, axis=0))[-2:])
    names = "xyz"
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5), gridspec_kw={"width_ratios": [1, 1.3]})
    try:
        a.plot(gt[:, ax0], gt[:, ax1], "-", color="0.6", lw=3.0, label="ground truth")
        a.plot(est[:, ax0], est[:, ax1], "-", color="tab:blue", lw=1.0, label=f"estimate ({report.summary['align']})")
        a.plot(gt[0, ax0], gt[0, ax1], "ko", ms=4)
        a.set_xlabel(f"{names[ax0]} [m]")
        a.set_ylabel(f"{names[ax1]} [m]")
        a.set_aspect("equal", adjustable="datalim")
        a.legend(loc="best", fontsize=8)
        a.set_title("top view")
        x = report.times if report.times is not None else np.arange(len(report.ate_errors))
        b.plot(x, report.ate_errors, color="tab:red", lw=1.0)
        rmse = report.summary["ate_rmse"]
        b.axhline(rmse, color="k", ls="--", lw=0.8, label=f"RMSE {rmse:.4g} m")
        b.set_xlabel("time [s]" if report.times is not None else "frame")
        b.set_ylabel("ATE [m]")
        b.set_title("per-frame position error")
        b.legend(loc="best", fontsize=8)
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=100, format="png")
    finally:
        plt.close(fig)

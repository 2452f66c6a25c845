"""`dlnet eval depth` and `dlnet eval trajectory`."""

from __future__ import annotations

import json
import math
from enum import StrEnum
from pathlib import Path

import typer

from dlnet_cli.cli._common import BackendOption, PrecisionOption, ThreadsOption, print_warnings
from dlnet_cli.errors import DlnetError

HELP = "Depth metrics (Eigen / Make3D protocol) and trajectory error (ATE / RPE / KITTI) against ground truth."

app = typer.Typer(no_args_is_help=True, help=HELP, rich_markup_mode="rich")


class ProtocolChoice(StrEnum):
    eigen = "eigen"
    make3d = "make3d"
    none = "none"


class AlignChoice(StrEnum):
    sim3 = "sim3"
    se3 = "se3"
    none = "none"


class FormatChoice(StrEnum):
    auto = "auto"
    tum = "tum"
    kitti = "kitti"


def _json_out(obj: object) -> None:
    def _clean(v: object) -> object:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: _clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [_clean(x) for x in v]
        return v

    typer.echo(json.dumps(_clean(obj), indent=2))


@app.command("depth")
def depth(
    weights: Path | None = typer.Option(
        None, "--weights", "-w", help="DLNet weights (.safetensors); default: the bundled model."
    ),
    images: Path | None = typer.Option(None, "--images", help="Folder of input images (matched to --gt by name)."),
    video: Path | None = typer.Option(
        None, "--video", help="Video file; frame i pairs with ground truth named i (000012.npy) or the i-th file."
    ),
    gt: Path | None = typer.Option(
        None, "--gt", help="Folder of ground-truth depth: .npy (meters) or 16-bit .png (value / --gt-scale)."
    ),
    gt_scale: float = typer.Option(
        256.0, "--gt-scale", help="16-bit PNG units per meter: 256 (KITTI), 1000 (7-Scenes millimeters)."
    ),
    kitti_root: Path | None = typer.Option(
        None, "--kitti-root", help="KITTI raw root (date folders); with --split, ground truth from the Velodyne."
    ),
    split: str | None = typer.Option(
        None, "--split", help="KITTI split name (eigen) or a split list file (date/drive frame l|r per line)."
    ),
    protocol: ProtocolChoice = typer.Option(
        ProtocolChoice.eigen, "--protocol",
        help="eigen: Garg crop, cap 80 m; make3d: centre 2:1 crop, cap 70 m (C1); none: no crop.",
    ),
    no_median_scaling: bool = typer.Option(
        False, "--no-median-scaling", help="Score metric predictions as they are (no per-image median scaling)."
    ),
    max_depth: float | None = typer.Option(
        None, "--max-depth", help="Depth cap in meters (default: 80 eigen/none, 70 make3d)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON (stdout) instead of a table."),
    worst_png: Path | None = typer.Option(
        None, "--worst-png", help="Write a PNG of the worst frames: image | prediction | AbsRel error."
    ),
    worst: int = typer.Option(3, "--worst", min=1, help="How many frames --worst-png shows."),
    per_frame: bool = typer.Option(False, "--per-frame", help="Include per-frame metrics in the JSON output."),
    intrinsics: Path | None = typer.Option(
        None, "--intrinsics", "-K", help="K.txt of the frames: with a 'dist' line they are undistorted first, as "
        "dlnet depth -K does (synthetic drives with lens distortion: GT is for the undistorted image)."
    ),
    backend: BackendOption = "torch",
    precision: PrecisionOption = "fp32",
    threads: ThreadsOption = None,
) -> None:
    """Evaluate predicted depth against ground truth (Monodepth2's protocol: per-image median scaling unless
    [bold]--no-median-scaling[/bold]; mean of per-image AbsRel, SqRel, RMSE, RMSE log, d<1.25^k).

    The prediction is the depth map [bold]dlnet depth[/bold] writes (default crop to the model's aspect, resize,
    back to the input size); pixels outside the crop are not scored."""
    from dlnet_cli.evaluate.depth import (
        evaluate_depth,
        folder_samples,
        kitti_split_samples,
        network_predictor,
        video_samples,
    )
    from dlnet_cli.evaluate.worst import write_worst_png

    modes = [m for m, on in (("--images", images), ("--video", video), ("--kitti-root", kitti_root)) if on]
    if len(modes) != 1:
        raise DlnetError("give exactly one input: --images DIR, --video FILE, or --kitti-root R --split eigen")
    if kitti_root is not None:
        if split is None:
            raise DlnetError("--kitti-root needs --split (eigen, or a split list file)")
        if gt is not None:
            raise DlnetError("--gt is not used with --kitti-root (the ground truth comes from the Velodyne scans)")
    else:
        if gt is None:
            raise DlnetError(f"{modes[0]} needs --gt DIR (ground-truth depth files)")
        if split is not None:
            raise DlnetError("--split works with --kitti-root only")
    if not (math.isfinite(gt_scale) and gt_scale > 0):
        raise DlnetError(f"--gt-scale must be positive, got {gt_scale}")

    if kitti_root is not None:
        samples = kitti_split_samples(kitti_root, split or "eigen")
        total: int | None = len(samples)
    elif images is not None:
        samples = folder_samples(images, gt, gt_scale)  # type: ignore[arg-type]
        total = len(samples)
    else:
        samples = video_samples(video, gt, gt_scale)  # type: ignore[arg-type,assignment]
        total = None

    intr = _eval_intrinsics(intrinsics, images or video)
    predictor, info = network_predictor(weights, backend=backend, precision=precision, threads=threads,
                                        intrinsics=intr)
    report = evaluate_depth(
        samples,
        predictor,
        protocol=protocol.value,
        max_depth=max_depth,
        median_scaling=not no_median_scaling,
        keep_worst=worst if worst_png else 0,
        total=total,
        progress=not as_json,
    )
    if worst_png is not None:
        write_worst_png(worst_png, report.worst)
    out = {**report.summary, "model": info}
    if worst_png is not None:
        out["worst_png"] = str(worst_png)
        out["worst_frames"] = [v.name for v in report.worst]
    if as_json:
        if per_frame:
            out["per_frame"] = report.per_frame
        _json_out(out)
        return
    _print_depth_table(out)


def _eval_intrinsics(path: Path | None, source: Path | None):
    """The Intrinsics of ``-K`` (None without it); without it, a note on stderr when the input's drive folder has a
    K.txt with lens distortion (the frames would be scored distorted against undistorted GT)."""
    from dlnet_cli.io.intrinsics import load_intrinsics

    if path is not None:
        return load_intrinsics(path)
    beside = source.resolve().parent / "K.txt" if source is not None else None
    if beside is not None and beside.is_file():
        try:
            if load_intrinsics(beside).has_distortion:
                print_warnings([f"{beside} has lens distortion; pass -K {beside} to undistort the frames first"])
        except DlnetError:
            pass
    return None


def _print_depth_table(s: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    scaling = (
        f"median scaling: ratio median {s['ratio_median']:.3f}, std {s['ratio_std']:.3f}"
        if s["median_scaling"]
        else "no median scaling"
    )
    t = Table(title=f"depth, {s['protocol']} protocol, {s['frames']} frames, cap {s['max_depth']:g} m, {scaling}")
    cols = ["abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3"]
    heads = ["AbsRel", "SqRel", "RMSE", "RMSE log", "log10", "d<1.25", "d<1.25^2", "d<1.25^3"]
    for h in heads:
        t.add_column(h, justify="right")
    t.add_row(*[f"{s[c]:.3f}" for c in cols])
    con = Console()
    con.print(t)
    if "worst_png" in s:
        con.print(f"worst frames ({', '.join(s['worst_frames'])}) -> {s['worst_png']}")


@app.command("trajectory")
def trajectory(
    est: Path = typer.Argument(..., help="Estimated trajectory (TUM or KITTI format, camera-to-world)."),
    gt: Path = typer.Argument(..., help="Ground-truth trajectory (TUM or KITTI format)."),
    fmt: FormatChoice = typer.Option(
        FormatChoice.auto, "--format", help="File format of both files; auto: 8 columns = TUM, 12 = KITTI."
    ),
    align: AlignChoice = typer.Option(
        AlignChoice.sim3, "--align", help="Umeyama alignment of the estimate: sim3 (with scale; monocular), se3, none."
    ),
    delta: int = typer.Option(1, "--delta", min=1, help="RPE frame distance (every pair i, i+delta)."),
    max_diff: float = typer.Option(
        0.01, "--max-diff", help="TUM: max. timestamp difference in seconds for associating poses (evo's default)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON (stdout) instead of a table."),
    plot: Path | None = typer.Option(
        None, "--plot", help="Write a PNG: top view of the aligned trajectories and the per-frame ATE."
    ),
) -> None:
    """Trajectory error against ground truth: ATE (RMSE after alignment), RPE (translation m, rotation deg),
    KITTI odometry t_err (%) / r_err (deg/100 m) over 100-800 m segments, and the 5-frame snippet ATE."""
    from dlnet_cli.evaluate.trajectory import evaluate_trajectory, plot_trajectory
    from dlnet_cli.io.trajectories import load_trajectory

    if not (math.isfinite(max_diff) and max_diff >= 0):
        raise DlnetError(f"--max-diff must be a non-negative number of seconds, got {max_diff}")
    e = load_trajectory(est, fmt.value)
    g = load_trajectory(gt, fmt.value)
    report = evaluate_trajectory(e, g, align.value, delta, max_diff)
    if plot is not None:
        plot_trajectory(plot, report)
        report.summary["plot"] = str(plot)
    if as_json:
        _json_out(report.summary)
        return
    _print_traj_table(report.summary)


def _print_traj_table(s: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(
        title=f"{s['matched']} matched poses ({s['association']}), align {s['align']}, scale {s['scale']:.4f}, "
        f"ground-truth path {s['gt_path_length']:.1f} m"
    )
    t.add_column("metric")
    t.add_column("value", justify="right")

    def fmt(v: float | None, unit: str) -> str:
        return "n/a (path < 100 m)" if v is None else f"{v:.4f} {unit}"

    rows = [
        ("ATE RMSE", fmt(s["ate_rmse"], "m")),
        ("ATE mean / median / max", f"{s['ate_mean']:.4f} / {s['ate_median']:.4f} / {s['ate_max']:.4f} m"),
        (f"RPE trans RMSE (delta {s['rpe_delta']})", fmt(s["rpe_trans_rmse"], "m")),
        (f"RPE rot RMSE (delta {s['rpe_delta']})", fmt(s["rpe_rot_rmse_deg"], "deg")),
        ("KITTI t_err", fmt(s["kitti_t_err"], "%")),
        ("KITTI r_err", fmt(s["kitti_r_err"], "deg/100m")),
        ("5-frame snippet ATE", f"{s['snippet_ate_mean']:.4f} +- {s['snippet_ate_std']:.4f} m"),
    ]
    for r in rows:
        t.add_row(*r)
    con = Console()
    con.print(t)
    if "plot" in s:
        con.print(f"plot -> {s['plot']}")

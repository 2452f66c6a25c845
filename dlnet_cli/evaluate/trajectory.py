"""The driver behind ``dlnet eval trajectory``: match an estimated trajectory with its ground truth (timestamps,
or line by line), score it (:mod:`dlnet_cli.evaluate.trajectory_metrics`: ATE, RPE, KITTI errors, snippet ATE) and
plot it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.evaluate.trajectory_metrics import (
    Align,
    associate_timestamps,
    ate,
    kitti_odometry_errors,
    rpe,
    snippet_ate,
)
from dlnet_cli.io.atomic import atomic_path
from dlnet_cli.io.trajectories import Trajectory


def match_trajectories(
    est: Trajectory, gt: Trajectory, max_diff: float = 0.01
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Matched ``(est poses, gt poses, gt stamps or None)``: by timestamps (evo's nearest-time association within
    ``max_diff`` s) when both files have them, else line by line (equal counts required)."""
    if est.stamps is not None and gt.stamps is not None:
        ie, ig = associate_timestamps(est.stamps, gt.stamps, max_diff)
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
    align: Align = "sim3",
    delta: int = 1,
    max_diff: float = 0.01,
    all_pairs: bool = True,
) -> TrajectoryReport:
    """ATE (after ``align``), RPE over ``delta`` frames (on the aligned estimate), KITTI odometry ``t_err`` /
    ``r_err`` (on the aligned estimate; ``None`` under 100 m), and the 5-frame snippet ATE."""
    p_est, p_gt, stamps = match_trajectories(est, gt, max_diff)
    if delta >= len(p_est):
        raise DlnetError(f"--delta {delta} must be smaller than the number of matched poses ({len(p_est)})")
    a = ate(p_est, p_gt, align)
    r = rpe(a.aligned, p_gt, delta, all_pairs=all_pairs)
    kitti = kitti_odometry_errors(a.aligned, p_gt)
    snip = snippet_ate(p_est, p_gt)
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

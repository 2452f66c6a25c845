"""Trajectory benchmark of `dlnet reconstruct` (not a test): ATE with and without pose refinement, the flat-road
scale, and what refinement costs per frame.

Usage::

    python benchmarks/bench_trajectory.py                       # everything below (about 10 min on 2 cores)
    python benchmarks/bench_trajectory.py --parts kitti,synth,turn,speed --seeds 1001,1002,1003

Parts (each runs the real command, ``python -m dlnet_cli reconstruct ... --backend torch``, in a subprocess, with
and without ``--no-refine-poses``; bundled weights):

* ``kitti``: ``../shared/data/kitti-odometry-turn`` (51 real KITTI frames through a 98-degree turn, GT poses) with
  ``--camera-height 1.65 --fps 10``: Sim(3) ATE (m and % of the GT path), RPE rotation per frame, path length vs GT;
* ``synth``: ``dlnet synth`` drives of the evaluation seeds (60 frames, 416x128) with ``--gps``: SE(3) ATE;
* ``turn``: the same seeds with the road turning 90 degrees (``SynthDrive(turn_deg=90)``, 40 frames at 10 m/s,
  an image folder) with ``--gps``: SE(3) ATE and the final heading error;
* ``speed``: end-to-end seconds of the same synthetic run with and without refinement, ``--repeat`` times
  alternating (the machine is shared: the medians are compared), and the refinement's own ms per frame
  (run.json ``refinement.ms_per_frame``).

Drives are cached in ``--work``. Evaluation seeds (>= 1000) are for measuring only: nothing is tuned on them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
KITTI = ROOT.parent / "shared" / "data" / "kitti-odometry-turn"


def reconstruct(args: list[str], out: Path, refine: bool) -> tuple[dict, float]:
    """Run `dlnet reconstruct ARGS -o OUT` (torch backend); run.json (plus ``cpu_s``, the child's user + system
    seconds) and the wall time."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    cmd = [sys.executable, "-m", "dlnet_cli", "reconstruct", *args, "-o", str(out), "--backend", "torch"]
    if not refine:
        cmd.append("--no-refine-poses")
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    run = json.loads((out / "run.json").read_text())
    run["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return run, wall


def metrics(out: Path, gt_file: Path, align: str) -> dict:
    from dlnet_cli.evaluate.trajectory_metrics import ate, rpe
    from dlnet_cli.geometry.se3_numpy import rotation_angle
    from dlnet_cli.io.trajectories import read_trajectory_kitti

    est, gt = read_trajectory_kitti(out / "trajectory_kitti.txt"), read_trajectory_kitti(gt_file)
    length = float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)))
    path = float(np.sum(np.linalg.norm(np.diff(est[:, :3, 3], axis=0), axis=1)))
    a = ate(est, gt, align).rmse
    heading = float(np.degrees(rotation_angle(est[-1][:3, :3].T @ gt[-1][:3, :3])[0]))
    return {"ate_m": a, "ate_pct": 100 * a / length, "rpe_rot_deg": rpe(est, gt, 1).rot_stats["rmse"],
            "path_m": path, "gt_path_m": length, "heading_err_deg": heading}


def turn_drive(work: Path, seed: int, frames: int = 40) -> Path:
    """A drive whose road turns 90 degrees, written as an image folder + K.txt + gps.csv + gt/poses_kitti.txt."""
    import cv2

    from dlnet_cli.geometry.camera import Intrinsics
    from dlnet_cli.io.intrinsics import write_intrinsics
    from dlnet_cli.io.trajectories import write_trajectory_kitti
    from dlnet_cli.synth import SynthDrive

    out = work / f"turn{seed}"
    if (out / "gt" / "poses_kitti.txt").is_file():
        return out
    d = SynthDrive(seed=seed, frames=frames, size=(416, 128), speed=10.0, turn_deg=90.0)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "gt").mkdir(exist_ok=True)
    for i in range(frames):
        cv2.imwrite(str(out / "frames" / f"{i:06d}.png"), d.render(i)[0][..., ::-1])
    K = d.K
    write_intrinsics(out / "K.txt", Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.size))
    t = np.arange(frames) / d.fps
    (out / "gps.csv").write_text("time,speed\n" + "".join(f"{x:.3f},{d.speed}\n" for x in t))
    write_trajectory_kitti(out / "gt" / "poses_kitti.txt", d.poses())
    return out


def synth_drive(work: Path, seed: int) -> Path:
    from dlnet_cli.synth import render_drive

    out = work / f"s{seed}"
    if not (out / "meta.json").is_file():
        render_drive(out, frames=60, seed=seed, size=(416, 128), progress=False)
    return out


def row(name: str, cfg: str, m: dict, run: dict, wall: float) -> dict:
    ref = run.get("refinement") or {}
    fb = sum(len(v) for v in (ref.get("fallbacks") or {}).values()) if ref.get("enabled") else None
    return {"set": name, "refine": cfg, **{k: round(v, 4) for k, v in m.items()}, "fallback_steps": fb,
            "refine_ms_per_frame": ref.get("ms_per_frame"), "total_s": run["timings"]["total_s"], "wall_s": wall}


def bench_accuracy(work: Path, parts: list[str], seeds: list[int]) -> list[dict]:
    rows = []
    sets = []
    if "kitti" in parts and KITTI.is_dir():
        sets.append(("kitti-odometry-turn", [str(KITTI / "frames"), "-K", str(KITTI / "K.txt"), "--camera-height",
                                              "1.65", "--fps", "10"], KITTI / "poses_kitti.txt", "sim3"))
    for s in seeds if "synth" in parts else []:
        d = synth_drive(work, s)
        sets.append((f"synth {s}", [str(d / "video.mp4"), "-K", str(d / "K.txt"), "--gps", str(d / "gps.csv")],
                     d / "gt" / "poses_kitti.txt", "se3"))
    for s in seeds if "turn" in parts else []:
        d = turn_drive(work, s)
        sets.append((f"turn90 {s}", [str(d / "frames"), "-K", str(d / "K.txt"), "--gps", str(d / "gps.csv"),
                                     "--fps", "10"], d / "gt" / "poses_kitti.txt", "se3"))
    for name, args, gt, align in sets:
        for refine in (False, True):
            out = work / "out" / f"{name.replace(' ', '_')}_{'ref' if refine else 'raw'}"
            run, wall = reconstruct(args, out, refine)
            rows.append(row(name, "on" if refine else "off", metrics(out, gt, align), run, wall))
            print(json.dumps(rows[-1]), flush=True)
    return rows


def bench_speed(work: Path, seed: int, repeat: int) -> dict:
    d = synth_drive(work, seed)
    args = [str(d / "video.mp4"), "-K", str(d / "K.txt"), "--gps", str(d / "gps.csv")]
    times: dict[bool, list[float]] = {False: [], True: []}
    cpu: dict[bool, list[float]] = {False: [], True: []}
    per_frame = []
    for _ in range(repeat):
        for refine in (False, True):
            run, _ = reconstruct(args, work / "out" / f"speed_{refine}", refine)
            times[refine].append(run["timings"]["total_s"] / run["frames"])
            cpu[refine].append(run["cpu_s"] / run["frames"])
            if refine:
                per_frame.append(run["refinement"]["ms_per_frame"])
    off, on = float(np.median(times[False])), float(np.median(times[True]))
    c_off, c_on = float(np.median(cpu[False])), float(np.median(cpu[True]))
    res = {"ms_per_frame_off": 1000 * off, "ms_per_frame_on": 1000 * on, "overhead_pct": 100 * (on / off - 1),
           "cpu_ms_per_frame_off": 1000 * c_off, "cpu_ms_per_frame_on": 1000 * c_on,
           "cpu_overhead_pct": 100 * (c_on / c_off - 1), "refine_ms_per_frame": float(np.median(per_frame)),
           "runs": repeat, "all_ms_per_frame": {str(k): [round(1000 * x, 1) for x in v] for k, v in times.items()}}
    print(json.dumps(res), flush=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="kitti,synth,turn,speed")
    ap.add_argument("--seeds", default="1001,1002,1003")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--work", type=Path, default=Path("/tmp/dlnet-bench-trajectory"))
    a = ap.parse_args()
    parts, seeds = a.parts.split(","), [int(s) for s in a.seeds.split(",")]
    a.work.mkdir(parents=True, exist_ok=True)
    result = {"accuracy": bench_accuracy(a.work, parts, seeds)}
    if "speed" in parts:
        result["speed"] = bench_speed(a.work, seeds[0], a.repeat)
    print("\n| set | refine | ATE (m) | ATE (% path) | RPE rot (deg) | path / GT (m) | fallbacks | refine ms/frame |")
    print("|---|---|---|---|---|---|---|---|")
    for r in result["accuracy"]:
        print(f"| {r['set']} | {r['refine']} | {r['ate_m']:.3f} | {r['ate_pct']:.2f} | {r['rpe_rot_deg']:.3f} | "
              f"{r['path_m']:.1f} / {r['gt_path_m']:.1f} | {r['fallback_steps']} | "
              f"{r['refine_ms_per_frame'] or 0:.1f} |")
    (a.work / "result.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

"""GPS fusion benchmark (not a test): fused vs visual-only error on a synthetic turning drive, and the figure
``docs/gps_fused.png``.

The drive: ``SynthDrive(seed=1001, frames=300, fps=5, speed=10, turn_deg=90)`` (60 s, 600 m, a 90-degree turn), its
GT poses turned into ENU through a fixed origin and heading (30 degrees north of east); the visual odometry = the GT
steps with a 3 % scale error, a heading drift of 0.02 degrees per step and noise (5e-4 rad, 1 cm per axis and step),
as in ``tests/reconstruct/test_georef.py``; 1 Hz fixes with Gaussian horizontal noise (two levels: 3 m horizontal
RMS = 2.12 m per axis, and 3 m per axis), vertical noise twice that, and two 40 m outliers (fixes 7 and 19). Fused:
:class:`dlnet_cli.reconstruct.georef.GpsFusion` with its defaults, horizontal RMSE against GT with no alignment;
visual-only: Sim(3)-aligned to GT (the best it can be, with the GT's help).

``--network``: the real command instead, ``python -m dlnet_cli reconstruct`` with the bundled weights on a rendered
turning drive (``SynthDrive(seed=1001, frames=150, turn_deg=90)``: 15 s, 150 m, an image folder), once with a GPX of
noisy positions (3 m horizontal RMS, one 40 m outlier; fused) and once with a CSV of its speeds (visual only).

Usage::

    python benchmarks/bench_gps_fusion.py [--seeds 0,1,2,3,4] [--figure docs/gps_fused.png] [--network]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def perturbed_vo(P: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The GT steps of ``P`` (N, 4, 4) re-chained with a 3 % scale error, 0.02 deg/step heading drift and noise."""
    from scipy.spatial.transform import Rotation

    V = [np.eye(4)]
    drift = Rotation.from_rotvec([0.0, math.radians(0.02), 0.0])
    for j in range(1, len(P)):
        step = np.linalg.inv(P[j - 1]) @ P[j]
        step[:3, 3] = step[:3, 3] * 1.03 + rng.normal(0.0, 0.01, 3)
        step[:3, :3] = (drift * Rotation.from_rotvec(rng.normal(0.0, 5e-4, 3))).as_matrix() @ step[:3, :3]
        V.append(V[-1] @ step)
    return np.stack(V)


def run(seed: int, sigma: float) -> dict:
    """One drive: fused and visual-only errors, rejected fixes, seconds; plus the arrays for the figure."""
    from dlnet_cli.evaluate.trajectory_metrics import ate
    from dlnet_cli.reconstruct.georef import EnuFixes, GpsFusion, level_rotation
    from dlnet_cli.synth import SynthDrive

    fps = 5.0
    P = SynthDrive(seed=1001, frames=300, size=(416, 128), speed=10.0, fps=fps, turn_deg=90.0).poses()
    T = np.eye(4)
    T[:3, :3] = level_rotation(math.radians(30.0))
    gt = T @ P
    rng = np.random.default_rng(seed)
    V = perturbed_vo(P, rng)
    times = np.arange(len(P)) / fps
    tf = np.arange(0.0, times[-1] + 1e-9, 1.0)
    enu = gt[np.rint(tf * fps).astype(int), :3, 3].copy()
    enu[:, :2] += rng.normal(0.0, sigma, (len(tf), 2))
    enu[:, 2] += rng.normal(0.0, 2 * sigma, len(tf))
    enu[7, 0] += 40.0
    enu[19, 1] -= 40.0
    fusion = GpsFusion(EnuFixes(tf, enu, np.full(len(tf), 3.0), np.full(len(tf), 6.0)))
    t0 = time.perf_counter()
    got = {}
    for j in range(len(P)):
        got.update({k: X for k, X, _ in fusion.push(j, times[j], V[j], j)})
    got.update({k: X for k, X, _ in fusion.finish()})
    secs = time.perf_counter() - t0
    F = np.stack([got[j] for j in range(len(P))])
    fused = float(np.sqrt(np.mean(np.sum((F[:, :2, 3] - gt[:, :2, 3]) ** 2, axis=1))))
    s = fusion.summary()
    return {"seed": seed, "sigma_per_axis_m": round(sigma, 3), "fused_rmse_m": round(fused, 3),
            "visual_sim3_ate_m": round(ate(V, P, "sim3").rmse, 3), "rejected": [r["fix"] for r in s["rejected"]],
            "ms_per_frame": round(1000 * secs / len(P), 2), "_arrays": (gt, F, enu)}


def figure(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gt, F, enu = res["_arrays"]
    fig, ax = plt.subplots(figsize=(8, 4.4), dpi=110)
    ok = np.ones(len(enu), bool)
    ok[res["rejected"]] = False
    ax.plot(enu[ok, 0], enu[ok, 1], "o", ms=4, color="tab:orange", alpha=0.8, label="raw GPS fixes (1 Hz)")
    ax.plot(enu[~ok, 0], enu[~ok, 1], "x", ms=9, mew=2, color="tab:red", label="rejected fixes (> 5 sigma)")
    ax.plot(gt[:, 0, 3], gt[:, 1, 3], "--", color="0.4", lw=1.2, label="ground truth")
    ax.plot(F[:, 0, 3], F[:, 1, 3], "-", color="tab:blue", lw=2,
            label=f"fused (RMSE {res['fused_rmse_m']:.2f} m, no alignment)")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m, ENU at the first fix)")
    ax.set_ylabel("north (m)")
    noise = res["sigma_per_axis_m"]
    ax.set_title(f"GPS + visual trajectory, synthetic 90-degree turn (noise {noise:.2f} m per axis)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)


def network_drive(work: Path, frames: int = 150) -> tuple[Path, np.ndarray]:
    """Render the turning drive (frames/, K.txt, gps.csv of its speed, track.gpx of noisy positions); GT ENU poses."""
    import cv2

    from dlnet_cli.geometry.camera import Intrinsics
    from dlnet_cli.geometry.geodesy import LocalTangentPlane
    from dlnet_cli.io.intrinsics import write_intrinsics
    from dlnet_cli.reconstruct.georef import level_rotation
    from dlnet_cli.synth import SynthDrive

    d = SynthDrive(seed=1001, frames=frames, size=(416, 128), speed=10.0, turn_deg=90.0)
    T = np.eye(4)
    T[:3, :3] = level_rotation(math.radians(30.0))
    gt = T @ d.poses()
    (work / "frames").mkdir(parents=True, exist_ok=True)
    if len(list((work / "frames").glob("*.png"))) != frames:
        for i in range(frames):
            cv2.imwrite(str(work / "frames" / f"{i:06d}.png"), d.render(i)[0][..., ::-1])
    K = d.K
    write_intrinsics(work / "K.txt", Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d.size))
    t = np.arange(frames) / d.fps
    (work / "gps.csv").write_text("time,speed\n" + "".join(f"{x:.3f},{d.speed}\n" for x in t))
    tf = np.arange(0.0, t[-1] + 1e-9, 1.0)
    rng = np.random.default_rng(0)
    enu = gt[np.rint(tf * d.fps).astype(int), :3, 3].copy()
    enu[:, :2] += rng.normal(0.0, 3.0 / math.sqrt(2.0), (len(tf), 2))
    enu[6, 0] += 40.0
    lat, lon, h = LocalTangentPlane(48.137, 11.575, 500.0).to_geodetic(enu)
    pts = "".join(f'<trkpt lat="{a:.9f}" lon="{b:.9f}"><ele>{c:.2f}</ele><time>2025-06-01T08:30:{x:06.3f}Z</time>'
                  "</trkpt>" for a, b, c, x in zip(lat, lon, h, tf, strict=True))
    (work / "track.gpx").write_text('<?xml version="1.0"?><gpx version="1.1" creator="bench" xmlns='
                                    f'"http://www.topografix.com/GPX/1/1"><trk><trkseg>{pts}</trkseg></trk></gpx>')
    return work, gt


def bench_network(work: Path) -> dict:
    """Fused (GPX positions) vs visual-only (CSV speed) on the rendered drive, the real command, bundled weights."""
    import subprocess

    from dlnet_cli.evaluate.trajectory_metrics import ate
    from dlnet_cli.geometry.geodesy import LocalTangentPlane
    from dlnet_cli.io.trajectories import read_trajectory_kitti

    d, gt = network_drive(work)
    out = {}
    for name, gps in (("fused", "track.gpx"), ("visual", "gps.csv")):
        o = work / f"out_{name}"
        cmd = [sys.executable, "-m", "dlnet_cli", "reconstruct", str(d / "frames"), "--fps", "10", "-K",
               str(d / "K.txt"), "--gps", str(d / gps), "-o", str(o), "--backend", "torch"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
        run = json.loads((o / "run.json").read_text())
        P = read_trajectory_kitti(o / "trajectory_kitti.txt")
        row = {"wall_s": round(time.perf_counter() - t0, 1), "sim3_ate_m": round(ate(P, gt, "sim3").rmse, 3)}
        if name == "fused":
            g = run["gps_fusion"]
            plane = LocalTangentPlane(g["origin"]["lat"], g["origin"]["lon"], g["origin"]["h"])
            truth = LocalTangentPlane(48.137, 11.575, 500.0)
            X = np.loadtxt(o / "trajectory_enu.txt")[:, 1:4]
            lat, lon, h = plane.to_geodetic(X)
            e = truth.to_enu(lat, lon, h)[:, :2] - gt[:, :2, 3]
            row |= {"georef_rmse_m": round(float(np.sqrt(np.mean(np.sum(e**2, axis=1)))), 3),
                    "rejected": [r["fix"] for r in g["rejected"]], "fusion_s": round(g["seconds"], 2)}
        out[name] = row
        print(name, json.dumps(row), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--figure", type=Path, default=ROOT / "docs" / "gps_fused.png")
    ap.add_argument("--network", action="store_true")
    ap.add_argument("--work", type=Path, default=Path("/tmp/dlnet-bench-gps"))
    a = ap.parse_args()
    if a.network:
        bench_network(a.work)
        return
    rows = []
    for sigma in (3.0 / math.sqrt(2.0), 3.0):
        for seed in (int(s) for s in a.seeds.split(",")):
            r = run(seed, sigma)
            if seed == 0 and sigma < 3.0 and a.figure:
                figure(a.figure, r)
            r.pop("_arrays")
            rows.append(r)
            print(json.dumps(r), flush=True)
    print("\n| noise (m/axis) | seed | fused RMSE (m) | visual-only Sim(3) ATE (m) | rejected | ms/frame |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['sigma_per_axis_m']} | {r['seed']} | {r['fused_rmse_m']:.2f} | {r['visual_sim3_ate_m']:.2f} | "
              f"{r['rejected']} | {r['ms_per_frame']:.1f} |")


if __name__ == "__main__":
    main()

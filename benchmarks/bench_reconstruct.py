"""Benchmark of `dlnet reconstruct` (not a test): end-to-end frames/s at 416x128, and peak RSS on long drives.

Usage::

    python benchmarks/bench_reconstruct.py                  # both parts, defaults below
    python benchmarks/bench_reconstruct.py fps --frames 100 [--weights W.safetensors]
    python benchmarks/bench_reconstruct.py rss --short 200 --long 2000
    python benchmarks/bench_reconstruct.py backends --frames 60 --rounds 2 [--backends torch:fp32,openvino:fp32]
    python benchmarks/bench_reconstruct.py overlap --frames 100 --rounds 3 --threads 2 [--weights W.safetensors]

* ``fps``: renders a synthetic drive (416x128, ``dlnet synth`` layout, cached in ``--work``), then runs the real
  command ``python -m dlnet_cli reconstruct video.mp4 -K K.txt -o OUT -w W`` in a subprocess and reports the
  frames/s of the run (``run.json`` timings: reading, both networks, scale, fusion; start-up excluded) and the wall
  time. Without ``--weights`` the LL networks are random-init (same compute as trained ones; the output is in
  relative units then, and all points pass the depth filter, so fusion works on full frames).
* ``backends``: the ``fps`` run once per ``--backends`` entry (``backend:precision``; default every installed
  runtime and precision, as ``dlnet bench --backend all``) with ``--threads``, round-robin for ``--rounds`` rounds
  in the same invocation; median frames/s per entry and the ratio to ``torch:fp32`` (the baseline, always run). The
  ONNX exports are made (and cached) by a 3-frame warm-up run of each entry first, so they are not timed.
* ``overlap``: the ``fps`` run with ``--threads``, serial (``--no-overlap``) and overlapped (the default)
  interleaved for ``--rounds`` rounds after one warm-up run of each; median frames/s of each, their ratio, and the
  per-stage split in ms per frame (medians; run.json timings: decoding, preprocessing, the networks' wait for input,
  depth, pose, refinement, fusion, contact sheet / frame outputs, the stream's wait for the fusion thread, final
  writing, and the whole run). With overlap the decoding / fusion times run beside the networks (helper threads),
  so the stages add up to more than the total.
* ``rss``: peak resident memory (``ru_maxrss`` of a fresh child process, via ``os.wait4``) of ``run_reconstruct``
  on a ``--short`` and a ``--long`` drive. The long drive loops the rendered frames from disk and continues the
  ground-truth path (each loop appended to the previous one's end), with GT depth and pose providers, so the fused
  cloud keeps growing along a ~2 km road as on a real long drive; the networks' memory does not depend on the
  length (fixed batches) and is left out to keep the run short.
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


def ensure_drive(work: Path, frames: int) -> Path:
    from dlnet_cli.synth import render_drive

    drive = work / f"drive{frames}"
    if not (drive / "meta.json").is_file():
        print(f"rendering a {frames}-frame synthetic drive at 416x128 into {drive} ...", flush=True)
        render_drive(drive, frames=frames, seed=7, size=(416, 128), progress=False)
    return drive


def ensure_weights(work: Path) -> Path:
    import torch

    from dlnet_cli.config import ModelConfig
    from dlnet_cli.models.build import build_depth_net, build_pose_net
    from dlnet_cli.models.weights import save_weights

    path = work / "random-ll-416x128.safetensors"
    if not path.is_file():
        torch.manual_seed(0)
        cfg = ModelConfig()
        save_weights(path, cfg, build_depth_net(cfg), build_pose_net(cfg), {"note": "random init (benchmark)"})
    return path


def bench_fps(work: Path, frames: int, weights: Path | None) -> dict:
    drive = ensure_drive(work, frames)
    w = weights or ensure_weights(work)
    out = work / "fps_out"
    cmd = [sys.executable, "-m", "dlnet_cli", "reconstruct", str(drive / "video.mp4"), "-K", str(drive / "K.txt"),
           "-o", str(out), "-w", str(w)]
    if weights is not None:
        cmd += ["--gps", str(drive / "gps.csv")]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    wall = time.perf_counter() - t0
    run = json.loads((out / "run.json").read_text())
    t = run["timings"]
    res = {
        "frames": run["frames"],
        "frames_per_s": t["frames_per_s"],
        "wall_s": wall,
        "depth_net_s_per_frame": t["depth_net_s"] / run["frames"],
        "pose_net_s_per_frame": t["pose_net_s"] / run["frames"],
        "fusion_s_per_frame": t["fusion_s"] / run["frames"],
        "weights": "given" if weights is not None else "random-init LL 416x128",
        "command": " ".join(cmd),
    }
    print(json.dumps(res, indent=2))
    return res


def bench_backends_fps(work: Path, frames: int, weights: Path | None, entries: list[str] | None, rounds: int,
                       threads: int) -> list[dict]:
    """Per-backend end-to-end frames/s (see the module docstring); prints a markdown table."""
    import statistics

    from dlnet_cli.inference.bench_backends import combos

    drive = ensure_drive(work, frames)
    w = weights or ensure_weights(work)
    pairs = [tuple(e.split(":", 1)) if ":" in e else (e, "fp32") for e in entries] if entries else combos("all", None)
    pairs = [("torch", "fp32")] + [p for p in pairs if tuple(p) != ("torch", "fp32")]
    base = [sys.executable, "-m", "dlnet_cli", "reconstruct", str(drive / "video.mp4"), "-K", str(drive / "K.txt"),
            "-w", str(w), "--threads", str(threads)] + (["--gps", str(drive / "gps.csv")] if weights else [])
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def run(be: str, prec: str, extra: list[str]) -> dict:
        out = work / f"backends_out_{be}_{prec}"
        subprocess.run(base + ["-o", str(out), "--backend", be, "--precision", prec] + extra, check=True, cwd=ROOT,
                       env=env, stdout=subprocess.DEVNULL)
        return json.loads((out / "run.json").read_text())

    for be, prec in pairs:  # warm-up: exports, int8 calibration
        run(be, prec, ["--max-frames", "3"])
    fps: dict[tuple, list[float]] = {p: [] for p in pairs}
    for _ in range(rounds):
        for be, prec in pairs:
            fps[(be, prec)].append(run(be, prec, [])["timings"]["frames_per_s"])
    ref = statistics.median(fps[("torch", "fp32")])
    rows = [{"backend": be, "precision": prec, "frames_per_s": round(statistics.median(v), 2),
             "runs": [round(x, 2) for x in v], "ratio_vs_torch_fp32": round(statistics.median(v) / ref, 3)}
            for (be, prec), v in fps.items()]
    print(f"| backend | precision | frames/s (median of {rounds}) | runs | vs torch fp32 |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['backend']} | {r['precision']} | {r['frames_per_s']:.2f} | "
              f"{', '.join(f'{x:.2f}' for x in r['runs'])} | {r['ratio_vs_torch_fp32']:.2f} |")
    return rows


STAGES = [("decode", "read_s"), ("preprocess", "preprocess_s"), ("input wait", "input_wait_s"),
          ("depth net", "depth_net_s"), ("pose net", "pose_net_s"), ("refinement", None), ("fusion", "fusion_s"),
          ("frame outputs", "frame_outputs_s"), ("fusion wait", "fusion_wait_s"), ("final write", "write_s"),
          ("total (excl. final write)", "total_s")]


def stage_ms(run: dict) -> dict[str, float]:
    """ms per frame of each stage of a reconstruct run.json (:data:`STAGES`)."""
    t, n = run["timings"], run["frames"]
    out = {}
    for name, key in STAGES:
        sec = (run.get("refinement") or {}).get("seconds", 0.0) if key is None else t.get(key, 0.0)
        out[name] = 1000.0 * sec / n
    return out


def bench_overlap(work: Path, frames: int, weights: Path | None, rounds: int, threads: int) -> dict:
    """Serial vs overlapped end-to-end frames/s, interleaved (see the module docstring); prints a markdown table."""
    import statistics

    drive = ensure_drive(work, frames)
    w = weights or ensure_weights(work)
    base = [sys.executable, "-m", "dlnet_cli", "reconstruct", str(drive / "video.mp4"), "-K", str(drive / "K.txt"),
            "-w", str(w), "--threads", str(threads)] + (["--gps", str(drive / "gps.csv")] if weights else [])
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    modes = {"serial": ["--no-overlap"], "overlap": []}

    def run(mode: str, extra: list[str]) -> dict:
        out = work / f"overlap_out_{mode}"
        subprocess.run(base + ["-o", str(out)] + modes[mode] + extra, check=True, cwd=ROOT, env=env,
                       stdout=subprocess.DEVNULL)
        return json.loads((out / "run.json").read_text())

    for mode in modes:  # warm-up (file cache, first-run allocations)
        run(mode, ["--max-frames", "10"])
    runs: dict[str, list[dict]] = {m: [] for m in modes}
    for _ in range(rounds):
        for mode in modes:
            runs[mode].append(run(mode, []))
            print(mode, f"{runs[mode][-1]['timings']['frames_per_s']:.2f} frames/s", flush=True)
    fps = {m: [r["timings"]["frames_per_s"] for r in v] for m, v in runs.items()}
    med = {m: statistics.median(v) for m, v in fps.items()}
    split = {m: {k: statistics.median(stage_ms(r)[k] for r in v) for k, _ in STAGES} for m, v in runs.items()}
    print(f"\n{frames} frames, --threads {threads}, {rounds} rounds; frames/s (median): serial {med['serial']:.2f} "
          f"({', '.join(f'{x:.2f}' for x in fps['serial'])}), overlap {med['overlap']:.2f} "
          f"({', '.join(f'{x:.2f}' for x in fps['overlap'])}); overlap / serial {med['overlap'] / med['serial']:.3f}")
    print("\n| stage (ms / frame) | serial | overlap |\n|---|---|---|")
    for k, _ in STAGES:
        print(f"| {k} | {split['serial'][k]:.1f} | {split['overlap'][k]:.1f} |")
    return {"frames_per_s": fps, "median": med, "split_ms_per_frame": split}


def _child_rss(work: Path, frames: int, base_frames: int) -> None:
    """Run the reconstruct pipeline on ``frames`` looped frames (GT providers) and exit."""
    import cv2

    from dlnet_cli.inference.preprocess import Preprocessor
    from dlnet_cli.inference.providers import GroundTruthDepth, GroundTruthPoses
    from dlnet_cli.io.frames import ArraySource
    from dlnet_cli.io.gps import GpsTrack, load_gps
    from dlnet_cli.io.intrinsics import load_intrinsics
    from dlnet_cli.io.trajectories import read_trajectory_kitti
    from dlnet_cli.reconstruct.reconstruct_run import ReconstructOptions, run_reconstruct
    from dlnet_cli.reconstruct.stream import ScaleConfig

    drive = work / f"drive{base_frames}"
    base = read_trajectory_kitti(drive / "gt" / "poses_kitti.txt")
    step = np.linalg.inv(base[-2]) @ base[-1]
    loop = base[-1] @ step  # the next loop starts one step after the previous one's last pose
    poses = []
    P = np.eye(4)
    for k in range(0, frames, base_frames):
        for i in range(min(base_frames, frames - k)):
            poses.append(P @ base[i])
        P = P @ loop
    poses = np.stack(poses)
    intr = load_intrinsics(drive / "K.txt")

    def rgb(i: int) -> np.ndarray:
        return cv2.cvtColor(cv2.imread(str(drive / "frames" / f"{i % base_frames:06d}.png")), cv2.COLOR_BGR2RGB)

    def depth(i: int) -> np.ndarray:
        return np.load(drive / "gt" / "depth" / f"{i % base_frames:06d}.npy")

    src = ArraySource(rgb, fps=10.0, count=frames)
    pre = Preprocessor((416, 128), (416, 128), intr)
    speed = float(load_gps(drive / "gps.csv").speeds[0])
    track = GpsTrack(np.arange(frames) / 10.0, np.full(frames, speed), "csv time,speed", "loop")
    out = work / f"rss_out{frames}"
    s = run_reconstruct(src, pre, GroundTruthDepth(depth), GroundTruthPoses(poses), out, ScaleConfig("gps", track),
                        ReconstructOptions())
    print(json.dumps({"frames": s["frames"], "points": s["cloud"]["points"], "path_m": s["trajectory"]["length"],
                      "frames_per_s": s["timings"]["frames_per_s"]}), flush=True)


def bench_rss(work: Path, short: int, long: int, base_frames: int) -> dict:
    ensure_drive(work, base_frames)
    res = {}
    for n in (short, long):
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, __file__, "_child", "--frames", str(n), "--base", str(base_frames),
                              "--work", str(work)], stdout=subprocess.PIPE, text=True)
        out = p.stdout.read()
        _, status, ru = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode:
            raise SystemExit(f"child failed ({p.returncode})")
        info = json.loads(out.strip().splitlines()[-1])
        res[n] = {"peak_rss_mb": ru.ru_maxrss / 1024.0, "wall_s": time.perf_counter() - t0, **info}
        print(n, json.dumps(res[n]), flush=True)
    growth = res[long]["peak_rss_mb"] / res[short]["peak_rss_mb"] - 1.0
    summary = {"short": res[short], "long": res[long], "growth": growth}
    print(f"peak RSS {short} frames: {res[short]['peak_rss_mb']:.0f} MB, {long} frames: "
          f"{res[long]['peak_rss_mb']:.0f} MB ({growth * 100:+.1f}%)")
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", nargs="?", default="all", choices=["all", "fps", "rss", "backends", "overlap", "_child"])
    ap.add_argument("--work", type=Path, default=Path(os.environ.get("TMPDIR", "/tmp")) / "dlnet-bench")
    ap.add_argument("--frames", type=int, default=200, help="fps: frames of the drive")
    ap.add_argument("--weights", type=Path, default=None, help="fps: trained weights (default random-init LL)")
    ap.add_argument("--short", type=int, default=200)
    ap.add_argument("--long", type=int, default=2000)
    ap.add_argument("--base", type=int, default=200, help="rss: rendered frames that the long drive loops")
    ap.add_argument("--backends", default=None, help="backends: backend:precision,... (default: all installed)")
    ap.add_argument("--rounds", type=int, default=2, help="backends / overlap: round-robin rounds")
    ap.add_argument("--threads", type=int, default=2, help="backends / overlap: --threads of each run")
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    if a.part == "_child":
        _child_rss(a.work, a.frames, a.base)
        return
    if a.part in ("all", "fps"):
        bench_fps(a.work, a.frames, a.weights)
    if a.part in ("all", "rss"):
        bench_rss(a.work, a.short, a.long, a.base)
    if a.part == "backends":
        entries = [e.strip() for e in a.backends.split(",") if e.strip()] if a.backends else None
        bench_backends_fps(a.work, a.frames, a.weights, entries, a.rounds, a.threads)
    if a.part == "overlap":
        bench_overlap(a.work, a.frames, a.weights, a.rounds, a.threads)


if __name__ == "__main__":
    main()

"""Write a rendered drive to a folder (the ``dlnet synth`` layout): video, frames, K, GPS, ground truth, meta."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.synth.constants import EVAL_SEED_MIN, GENERATOR_VERSION, ZFAR
from dlnet_cli.synth.drive import SynthDrive


def _make_folders(out: Path) -> None:
    """``out/frames`` and ``out/gt/depth`` (``DlnetError`` when ``out`` is a file or cannot be created)."""
    if out.exists() and not out.is_dir():
        raise DlnetError(f"{out} exists and is not a folder")
    try:
        (out / "frames").mkdir(parents=True, exist_ok=True)
        (out / "gt" / "depth").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DlnetError(f"cannot create {out}: {exc.strerror or exc}") from None


def _meta(drive: SynthDrive, seed: int) -> dict:
    """The ``meta.json`` contents: generator, seed, timing, camera and the ground-truth conventions."""
    W, H = drive.size
    return {
        "generator": GENERATOR_VERSION,
        "seed": int(seed),
        "eval_seed": bool(seed >= EVAL_SEED_MIN),
        "frames": drive.frames,
        "fps": drive.fps,
        "speed": float(drive.speed),
        "camera_height": float(drive.height),
        "width": W,
        "height": H,
        "zfar": ZFAR,
        "K": drive.K.tolist(),
        "world": "first camera (x right, y down, z forward); poses camera-to-world",
        "depth": "gt/depth/NNNNNN.npy float32 meters (camera z), 0 = sky / farther than zfar",
    }


def render_drive(
    out_dir: str | Path,
    frames: int,
    seed: int,
    fps: float = 10.0,
    speed: float = 10.0,
    height: float = 1.65,
    size: tuple[int, int] = (832, 256),
    progress: bool = True,
) -> Path:
    """Render a drive into ``out_dir`` and return it.

    Layout: ``video.mp4`` (mp4v), ``frames/NNNNNN.png``, ``K.txt``, ``gps.csv`` (``time,speed``),
    ``gt/depth/NNNNNN.npy`` (float32 m, 0 = sky), ``gt/poses_kitti.txt``, ``gt/poses_tum.txt`` (camera-to-world,
    world = first camera, timestamps ``i / fps``), ``meta.json``.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from dlnet_cli.geometry.camera import Intrinsics
    from dlnet_cli.io.atomic import write_json, write_text
    from dlnet_cli.io.depthmaps import write_npy
    from dlnet_cli.io.images import write_png
    from dlnet_cli.io.intrinsics import write_intrinsics
    from dlnet_cli.io.trajectories import write_trajectory_kitti, write_trajectory_tum
    from dlnet_cli.io.video_writer import VideoWriter

    drive = SynthDrive(seed=seed, frames=frames, fps=fps, speed=speed, height=height, size=size)
    out = Path(out_dir)
    _make_folders(out)
    W, H = drive.size
    K = drive.K
    write_intrinsics(out / "K.txt", Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width=W, height=H))
    times = np.arange(drive.frames) / drive.fps
    with Progress(
        TextColumn("[bold]synth[/bold] seed {task.fields[seed]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not progress,
        transient=True,
    ) as bar:
        task = bar.add_task("render", total=drive.frames, seed=seed)
        with VideoWriter(out / "video.mp4", fps=drive.fps, size=(W, H)) as video:
            for i in range(drive.frames):
                rgb, depth = drive.render(i)
                video.write(rgb)
                write_png(out / "frames" / f"{i:06d}.png", rgb)
                write_npy(out / "gt" / "depth" / f"{i:06d}.npy", depth)
                bar.advance(task)
    poses = drive.poses()
    write_trajectory_kitti(out / "gt" / "poses_kitti.txt", poses)
    write_trajectory_tum(out / "gt" / "poses_tum.txt", times, poses)
    write_text(out / "gps.csv", "time,speed\n" + "".join(f"{t!r},{float(drive.speed)!r}\n" for t in times.tolist()))
    write_json(out / "meta.json", _meta(drive, seed))
    return out

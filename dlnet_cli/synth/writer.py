"""Write a rendered drive to a folder (the ``dlnet synth`` layout): video, frames, K, GPS, ground truth (depth, sky,
moving, ids, poses), meta."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from dlnet_cli.errors import DlnetError
from dlnet_cli.synth.constants import EVAL_SEED_MIN, GENERATOR_VERSION, ZFAR
from dlnet_cli.synth.drive import SynthDrive
from dlnet_cli.synth.spec import SynthFrame, WorldSpec

_GT_DIRS = ("depth", "sky", "moving", "ids")


def _make_folders(out: Path) -> None:
    """``out/frames`` and ``out/gt/{depth,sky,moving,ids}`` (``DlnetError`` when ``out`` is a file or cannot be
    created)."""
    if out.exists() and not out.is_dir():
        raise DlnetError(f"{out} exists and is not a folder")
    try:
        (out / "frames").mkdir(parents=True, exist_ok=True)
        for name in _GT_DIRS:
            (out / "gt" / name).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DlnetError(f"cannot create {out}: {exc.strerror or exc}") from None


def _spec_dict(spec: WorldSpec) -> dict:
    d = dataclasses.asdict(spec)
    d["textures"] = str(spec.textures) if spec.textures is not None else None
    return d


def _meta(drive: SynthDrive, seed: int) -> dict:
    """The ``meta.json`` contents: generator, seed, world spec, timing, camera, light, sensor and the ground-truth
    conventions."""
    W, H = drive.size
    light, preset = drive.look.light, getattr(drive, "preset", None)
    return {
        "generator": GENERATOR_VERSION,
        "seed": int(seed),
        "eval_seed": bool(seed >= EVAL_SEED_MIN),
        "scene": drive.spec.scene,
        "scene_type": preset.scene if preset is not None else "street",  # mixed: the type drawn for this seed
        "spec": _spec_dict(drive.spec),
        "frames": drive.frames,
        "fps": drive.fps,
        "speed": float(drive.speed),
        "camera_height": float(drive.height),
        "width": W,
        "height": H,
        "zfar": ZFAR,
        "K": drive.K.tolist(),
        "camera": drive.camera.meta(W),
        "light": None
        if light is None
        else {
            "mode": light.mode,
            "sun": drive.look.sun.tolist(),
            "haze_m": light.haze_m if math.isfinite(light.haze_m) else None,
            "cloud_cover": light.cover,
            "shadows": light.shadow is not None,
        },
        "sensor": drive.sensor.meta() if drive.sensor is not None else None,
        "dashcam": drive.dashcam.meta() if drive.dashcam is not None else None,
        "world": "first camera (x right, y down, z forward); poses camera-to-world",
        "depth": "gt/depth/NNNNNN.npy float32 meters (camera z), 0 = sky / farther than zfar",
        "gt_image": "gt/ is for the undistorted image of K (the tool's undistortion of frames/ with K.txt's K and "
        "dist); frames/ and video.mp4 hold the recorded (distorted, sensor) image",
        "masks": "gt/sky, gt/moving: PNG uint8 0 / 255; gt/ids: PNG uint16 object id (0 = none)",
    }


def _write_frame(out: Path, i: int, fr: SynthFrame, video) -> None:
    """The files of frame ``i``: recorded image (PNG + video), depth, sky / moving masks, object ids and, with
    dashcam artefacts, the static mask."""
    from dlnet_cli.io.depthmaps import write_npy
    from dlnet_cli.io.images import write_png

    name = f"{i:06d}"
    video.write(fr.rgb)
    write_png(out / "frames" / f"{name}.png", fr.rgb)
    write_npy(out / "gt" / "depth" / f"{name}.npy", fr.depth)
    write_png(out / "gt" / "sky" / f"{name}.png", fr.sky.astype(np.uint8) * np.uint8(255))
    write_png(out / "gt" / "moving" / f"{name}.png", fr.moving.astype(np.uint8) * np.uint8(255))
    write_png(out / "gt" / "ids" / f"{name}.png", np.clip(fr.ids, 0, 65535).astype(np.uint16))
    if fr.static is not None:
        write_png(out / "gt" / "static" / f"{name}.png", fr.static.astype(np.uint8) * np.uint8(255))


def render_drive(
    out_dir: str | Path,
    frames: int,
    seed: int,
    fps: float = 10.0,
    speed: float = 10.0,
    height: float = 1.65,
    size: tuple[int, int] = (832, 256),
    progress: bool = True,
    spec: WorldSpec | None = None,
) -> Path:
    """Render a drive of ``spec`` (default: the v1 street) into ``out_dir`` and return it.

    Layout: ``video.mp4`` (mp4v) and ``frames/NNNNNN.png`` (the recorded image: lens distortion and sensor
    effects when on), ``K.txt`` (the recorded camera; a ``dist k1 k2 p1 p2 k3`` line with distortion),
    ``gps.csv`` (``time,speed``), ``gt/depth/NNNNNN.npy`` (float32 m, 0 = sky), ``gt/sky/NNNNNN.png`` and
    ``gt/moving/NNNNNN.png`` (uint8 0 / 255), ``gt/ids/NNNNNN.png`` (uint16), all for the undistorted image (the
    tool's undistortion of ``frames/`` with ``K.txt``); with dashcam artefacts ``gt/static/NNNNNN.png`` (uint8 0 /
    255, in the recorded image's pixels: hood, overlay box, letterbox); ``gt/poses_kitti.txt``, ``gt/poses_tum.txt``
    (camera-to-world, world = first camera, timestamps ``i / fps``), ``meta.json``.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from dlnet_cli.geometry.camera import Intrinsics
    from dlnet_cli.io.atomic import write_json, write_text
    from dlnet_cli.io.intrinsics import write_intrinsics
    from dlnet_cli.io.trajectories import write_trajectory_kitti, write_trajectory_tum
    from dlnet_cli.io.video_writer import VideoWriter

    drive = SynthDrive(seed=seed, frames=frames, fps=fps, speed=speed, height=height, size=size, spec=spec)
    out = Path(out_dir)
    _make_folders(out)
    if drive.dashcam is not None:
        (out / "gt" / "static").mkdir(parents=True, exist_ok=True)
    W, H = drive.size
    K, dist = drive.camera.K_lens, drive.camera.dist
    write_intrinsics(out / "K.txt", Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width=W, height=H, dist=dist))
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
                _write_frame(out, i, drive.render_frame(i), video)
                bar.advance(task)
    poses = drive.trajectory()
    write_trajectory_kitti(out / "gt" / "poses_kitti.txt", poses)
    write_trajectory_tum(out / "gt" / "poses_tum.txt", times, poses)
    write_text(out / "gps.csv", "time,speed\n" + "".join(f"{t!r},{float(drive.speed)!r}\n" for t in times.tolist()))
    write_json(out / "meta.json", _meta(drive, seed))
    return out

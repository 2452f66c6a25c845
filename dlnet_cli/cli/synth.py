"""`dlnet synth`: render a procedural drive with exact ground truth."""

from __future__ import annotations

from pathlib import Path

import typer

from dlnet_cli.errors import DlnetError

HELP = "Render a synthetic drive (video, frames, K, GPS) with exact ground-truth depth, poses and masks."


def command(
    out: Path = typer.Argument(..., help="Output folder (created; existing files in it are replaced)."),
    frames: int = typer.Option(60, "--frames", help="Number of frames (>= 1)."),
    seed: int = typer.Option(0, "--seed", help="Scene seed. Seeds >= 1000 are reserved for evaluation."),
    fps: float = typer.Option(10.0, "--fps", help="Frame rate (Hz)."),
    speed: float = typer.Option(10.0, "--speed", help="Camera speed (m/s), constant."),
    height: float | None = typer.Option(
        None,
        "--height",
        help="Camera height above the road (m; default 1.65). Drawn per seed (1.2-2.5 m) with "
        "camera randomisation: give it only with --no-camera-randomisation or --scene street.",
    ),
    size: str = typer.Option("832x256", "--size", help="Image size WIDTHxHEIGHT (pixels)."),
    scene: str = typer.Option(
        "mixed",
        "--scene",
        help="World: street (the v1 street: fixed camera, clean sensor, no traffic), city, "
        "residential, highway, rural, or mixed (one of the four per seed). Every scene but street has traffic, "
        "camera randomisation, lens distortion, sensor effects and random light on (switch them off below).",
    ),
    textures: Path | None = typer.Option(
        None, "--textures", help="Folder of photographs or a video whose crops texture the surfaces (v2 scenes)."
    ),
    no_traffic: bool = typer.Option(False, "--no-traffic", help="No vehicles."),
    no_camera: bool = typer.Option(
        False, "--no-camera-randomisation", help="The v1 camera: fx = 0.58 W, centered, --height, no tilt."
    ),
    no_distortion: bool = typer.Option(False, "--no-distortion", help="No lens distortion (K.txt without dist)."),
    no_sensor: bool = typer.Option(
        False, "--no-sensor-effects", help="Frames as rendered: no motion blur, noise, exposure changes, JPEG."
    ),
    no_light: bool = typer.Option(False, "--no-light", help="The v1 light: fixed sun, gradient sky, no shadows."),
    hood: bool = typer.Option(False, "--hood", help="Dashcam artefact: the car's hood at the lower edge, with its "
                              "own highlights (in gt/static/)."),
    overlay: bool = typer.Option(False, "--overlay", help="Dashcam artefact: a burnt-in timestamp and speed that "
                                 "change every second, on a dark box (in gt/static/)."),
    reflection: bool = typer.Option(False, "--reflection", help="Dashcam artefact: the dashboard reflected in the "
                                    "windshield, semi-transparent (the scene moves through it: not in gt/static/)."),
    letterbox: bool = typer.Option(False, "--letterbox", help="Dashcam artefact: constant black bars at the top "
                                   "and bottom (in gt/static/)."),
) -> None:
    """Render a procedural road scene seen by a forward-moving camera, with exact per-pixel ground truth.

    Writes into OUT: [bold]video.mp4[/bold] and [bold]frames/NNNNNN.png[/bold] (what the camera records: lens
    distortion and sensor effects), [bold]K.txt[/bold] (with a dist line when the lens distorts),
    [bold]gps.csv[/bold] (time,speed), [bold]gt/depth/NNNNNN.npy[/bold] (float32 m, 0 = sky),
    [bold]gt/sky/[/bold], [bold]gt/moving/[/bold] (PNG 0 / 255), [bold]gt/ids/[/bold] (PNG uint16): the ground
    truth of the undistorted image (the tool's own undistortion with K.txt), [bold]gt/poses_kitti.txt[/bold],
    [bold]gt/poses_tum.txt[/bold] (camera-to-world, world = first camera) and [bold]meta.json[/bold]. With
    --hood / --overlay / --letterbox / --reflection also [bold]gt/static/[/bold] (PNG 0 / 255, in the recorded
    image's pixels: the pixels that do not move with the scene). Same seed, same drive.
    """
    from rich.console import Console

    from dlnet_cli.cli._common import parse_size
    from dlnet_cli.synth import EVAL_SEED_MIN, render_drive

    wh = parse_size(size)
    from dataclasses import replace

    from dlnet_cli.synth.dashcam import DashcamSpec

    spec = world_spec(scene, textures, no_traffic, no_camera, no_distortion, no_sensor, no_light)
    spec = replace(spec, dashcam=DashcamSpec(hood, overlay, reflection, letterbox))
    if height is not None and spec.camera:
        raise DlnetError(
            "--height is drawn per seed with camera randomisation: add --no-camera-randomisation to fix it"
        )
    h = 1.65 if height is None else height
    path = render_drive(out, frames=frames, seed=seed, fps=fps, speed=speed, height=h, size=wh, spec=spec)
    note = " (evaluation seed: do not train on it)" if seed >= EVAL_SEED_MIN else ""
    Console(stderr=True).print(f"synth: wrote {frames} frames {wh[0]}x{wh[1]} {scene} seed {seed}{note} to {path}")


def world_spec(
    scene: str,
    textures: Path | None = None,
    no_traffic: bool = False,
    no_camera: bool = False,
    no_distortion: bool = False,
    no_sensor: bool = False,
    no_light: bool = False,
):
    """The :class:`~dlnet_cli.synth.spec.WorldSpec` of the options (``DlnetError`` on a bad ``--scene`` or
    ``--textures``): ``WorldSpec.v2(scene)`` less the switched-off features; ``street`` is the v1 street."""
    from dataclasses import replace

    from dlnet_cli.synth.spec import SCENE_TYPES, WorldSpec

    name = scene.strip().lower()
    if name not in SCENE_TYPES:
        raise DlnetError(f"--scene must be one of {', '.join(SCENE_TYPES)}, got {scene!r}")
    if textures is not None:
        if name == "street":
            raise DlnetError("--textures needs a v2 scene (city, residential, highway, rural, mixed), not street")
        if not textures.exists():
            raise DlnetError(f"--textures {textures} does not exist (a folder of photographs or a video)")
    spec = WorldSpec.v2(name, textures)  # type: ignore[arg-type]
    if name == "street":
        return spec
    return replace(
        spec,
        traffic=spec.traffic and not no_traffic,
        camera=spec.camera and not no_camera,
        distortion=spec.distortion and not no_distortion,
        sensor=spec.sensor and not no_sensor,
        light=spec.light and not no_light,
    )

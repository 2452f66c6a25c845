"""`dlnet fleet`: many videos, one Ray task each, running the function `dlnet reconstruct` runs."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

from dlnet_cli.cli._common import BackendOption, PrecisionOption

HELP = "Reconstruct many videos (a folder, a manifest) on a local or remote Ray cluster: OUT/NAME per video."


def command(
    inputs: list[Path] = typer.Argument(..., help="Videos, image folders, folders of them, or manifests (.csv / "
                                        ".jsonl: video, intrinsics, gps, gps_offset, camera_height, fov, name; "
                                        "paths relative to the manifest).", show_default=False),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder: OUT/NAME per video, fleet.json, fleet.csv, "
                             "overview.png, index.html.", show_default=False),
    intrinsics: Path | None = typer.Option(None, "--intrinsics", "-K", help="Intrinsics of every video without "
                                           "its own (sidecar or manifest)."),
    fov: float | None = typer.Option(None, "--fov", help="Guess K from this horizontal field of view (degrees) "
                                     "for every video without its own K."),
    camera_height: float | None = typer.Option(None, "--camera-height", help="Camera height (m) of every video "
                                               "without its own."),
    gps_offset: float = typer.Option(0.0, "--gps-offset", help="Seconds added to the GPS times of every video "
                                     "without its own."),
    no_refine_poses: bool = typer.Option(False, "--no-refine-poses", help="As on reconstruct."),
    pose_stride: str = typer.Option("auto", "--pose-stride", help="As on reconstruct (auto: ~10 steps/s)."),
    voxel: float = typer.Option(0.1, "--voxel", help="Voxel size of the fused clouds (m)."),
    max_depth: float = typer.Option(40.0, "--max-depth", help="Ignore points farther than this (m)."),
    every: int = typer.Option(1, "--every", min=1, help="Fuse the points of every N-th frame."),
    mesh: bool = typer.Option(False, "--mesh", help="Also write mesh.ply per video."),
    save_frames: bool = typer.Option(False, "--save-frames", help="Keep frames/ per video for `dlnet export`."),
    weights: Path | None = typer.Option(None, "--weights", "-w", help="Weights file; default: the bundled model."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="Stop each video after M frames."),
    crop: str | None = typer.Option(None, "--crop", help="Crop box x0,y0,w,h (input pixels)."),
    no_crop: bool = typer.Option(False, "--no-crop", help="Squash the whole frame to the model's size."),
    fps: float | None = typer.Option(None, "--fps", help="Frame rate of image folders (default 10)."),
    scale_window: int | None = typer.Option(None, "--scale-window", min=1, help="As on reconstruct."),
    device: str = typer.Option("cpu", "--device", help="Torch device (cpu, cuda)."),
    adapt: bool = typer.Option(False, "--adapt", help="Adapt the networks to each video first (OUT/NAME/adapt)."),
    adapt_minutes: float = typer.Option(5.0, "--adapt-minutes", help="Minutes of --adapt's optimisation per video."),
    backend: BackendOption = "torch",
    precision: PrecisionOption = "fp32",
    no_sky_mask: bool = typer.Option(False, "--no-sky-mask", help="As on reconstruct."),
    threads_per_video: int = typer.Option(2, "--threads-per-video", min=1, help="CPU threads of each video's "
                                          "networks = the CPUs its Ray task requests."),
    address: str | None = typer.Option(None, "--address", help="Join a running Ray cluster (auto, or HOST:PORT of "
                                       "`ray start --head`); default: a local cluster with this machine's cores."),
    num_cpus: int | None = typer.Option(None, "--num-cpus", min=1, help="CPUs of the local cluster (default: all "
                                        "cores; not with --address)."),
    force: bool = typer.Option(False, "--force", help="Redo videos whose OUT/NAME/run.json says they finished."),
) -> None:
    """Run `dlnet reconstruct` for every input, OUT/NAME each (the same outputs as `reconstruct -o OUT/NAME`), as
    Ray tasks; rerunning skips the videos that finished with the same options and weights.

    A folder is one image sequence when it holds images and no video, else a folder of inputs (its videos, its
    image sub-folders, and sub-folders holding videos). Sidecars: drive.K.txt and drive.gps.csv|.gpx|.nmea beside
    drive.mp4, else the K.txt / gps.* of the video's folder when it holds one video (an image folder: its own).
    Names: the stem; videos sharing a stem are named parent_stem (more parent folders until distinct); a
    manifest's name wins. Exit code 0 when every video is done or skipped, else 1. See docs/fleet.md.

    Example: [bold]dlnet fleet drives/ -o fleet_out[/]   (cluster: [bold]--address auto[/])
    """
    from dlnet_cli.cli._reconstruct import check_request, reconstruct_video
    from dlnet_cli.errors import DlnetError
    from dlnet_cli.fleet.engine import FleetInterrupted, import_ray
    from dlnet_cli.fleet.inputs import collect_inputs
    from dlnet_cli.fleet.run import plan_jobs, run_fleet
    from dlnet_cli.reconstruct.request import ReconstructRequest

    if num_cpus is not None and address is not None:
        raise DlnetError("--num-cpus sets the local cluster's size; a cluster joined with --address keeps its own")
    shared = ReconstructRequest(
        input=Path("."), intrinsics=intrinsics, fov=fov, camera_height=camera_height, gps_offset=gps_offset,
        no_refine_poses=no_refine_poses, pose_stride=pose_stride, voxel=voxel, max_depth=max_depth, every=every,
        mesh=mesh, save_frames=save_frames, weights=weights, max_frames=max_frames, crop=crop, no_crop=no_crop, fps=fps,
        scale_window=scale_window, device=device, adapt=adapt, adapt_minutes=adapt_minutes, backend=backend,
        precision=precision, threads=threads_per_video, no_sky_mask=no_sky_mask)
    check_request(shared)
    for p in (intrinsics, weights):
        if p is not None and not p.is_file():
            raise DlnetError(f"{p} does not exist")
    import_ray()  # a missing extra is an error before anything runs
    jobs = plan_jobs(collect_inputs(list(inputs)), shared, out)
    from dlnet_cli.io.atomic import check_output_dir

    check_output_dir(out)
    with _progress(len(jobs), threads_per_video) as on_event:
        try:
            report = run_fleet(jobs, reconstruct_video, out, threads_per_video, address, num_cpus, force, on_event)
        except FleetInterrupted:
            sys.stderr.write(f"dlnet: interrupted; fleet.json in {out} (the videos cut short run again next time)\n")
            raise KeyboardInterrupt from None
    _summary(report)
    c = report["counts"]
    bad = c["failed"] + c["interrupted"]
    if bad:
        sys.stderr.write(f"dlnet: {bad} of {len(jobs)} videos failed (see {out}/fleet.json)\n")
        raise typer.Exit(1)


@contextmanager
def _progress(total: int, threads: int) -> Iterator[Callable]:
    """A rich bar over the videos (done / failed / running / queued / skipped) on stderr; yields the event callback."""
    import os

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    state = {"done": 0, "skipped": 0, "failed": 0, "running": 0, "queued": 0}
    with Progress(TextColumn("fleet"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[text]}"), TimeElapsedColumn(), console=console,
                  disable=not console.is_terminal and not os.environ.get("DLNET_PROGRESS")) as prog:
        task = prog.add_task("fleet", total=total, text="")

        def on_event(what: str, name: str, result: dict | None) -> None:
            if what == "poll":
                state.update(result)
            elif what == "skipped":
                state["skipped"] += 1
            elif what == "finished":
                state["done" if result["status"] == "done" else "failed"] += 1
            finished = state["done"] + state["skipped"] + state["failed"]
            prog.update(task, completed=finished, text=f"{state['done']} done, {state['failed']} failed, "
                        f"{state['running']} running, {state['queued']} queued, {state['skipped']} skipped")

        yield on_event


def _summary(report: dict) -> None:
    """The table of the videos (rich) on stdout."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"dlnet fleet: {len(report['videos'])} videos in {report['out']}")
    for col in ("name", "status", "frames", "frames/s", "path", "scale", "wall s", "error"):
        table.add_column(col, overflow="fold")
    for r in report["videos"]:
        unit = "m" if r.get("units") == "meters" else "rel."
        table.add_row(r["name"], r["status"], str(r.get("frames") or ""),
                      f"{r['frames_per_s']:.1f}" if r.get("frames_per_s") else "",
                      f"{r['path_length']:.2f} {unit}" if r.get("path_length") is not None else "",
                      r.get("scale_mode") or "", f"{r['wall_s']:.1f}", r.get("error") or "")
    Console(width=max(100, Console().width)).print(table)

"""``dlnet fleet`` as plain functions: :func:`plan_jobs` (one :class:`~dlnet_cli.fleet.engine.Job` per input: the
shared options where the video has no value of its own, output ``OUT/NAME``) and :func:`run_fleet` (skip what
finished before, run the rest on Ray, write fleet.json / fleet.csv / overview.png / index.html, also on Ctrl-C)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

from dlnet_cli.fleet.engine import FleetInterrupted, Job, Runner, connect, disconnect, run_jobs
from dlnet_cli.fleet.inputs import FleetInput
from dlnet_cli.fleet.overview import write_index_html, write_overview_png
from dlnet_cli.fleet.report import counts, finished_run, row, skipped_result, write_report
from dlnet_cli.reconstruct.request import ReconstructRequest

Progress = Callable[[str, str, dict | None], None]  # (skipped|submitted|finished|poll, name, result | counts)


def _abs(p: Path | None) -> Path | None:
    return Path(p).expanduser().resolve() if p is not None else None


def plan_jobs(inputs: list[FleetInput], shared: ReconstructRequest, out: Path) -> list[Job]:
    """One job per input: ``shared``'s options with the input's own K / field of view (together: a video's own K
    or fov replaces both shared ones), GPS file, GPS offset and camera height where it has them; absolute paths
    (Ray workers on other machines see the same shared file system); output ``OUT/NAME``."""
    out = _abs(out)
    jobs = []
    for it in inputs:
        own_k = it.intrinsics is not None or it.fov is not None
        req = dataclasses.replace(
            shared, input=_abs(it.video), out=out / it.name,
            intrinsics=_abs(it.intrinsics) if own_k else _abs(shared.intrinsics),
            fov=it.fov if own_k else shared.fov,
            gps=_abs(it.gps) if it.gps is not None else _abs(shared.gps),
            gps_offset=it.gps_offset if it.gps_offset is not None else shared.gps_offset,
            camera_height=it.camera_height if it.camera_height is not None else shared.camera_height,
            weights=_abs(shared.weights), gt_poses=_abs(shared.gt_poses))
        jobs.append(Job(it.name, req))
    return jobs


def run_fleet(
    jobs: list[Job],
    runner: Runner,
    out: Path,
    threads: int,
    address: str | None = None,
    num_cpus: int | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> dict:
    """Run the jobs not finished before (all with ``force``) on Ray, ``threads`` CPUs each; write the reports and
    return fleet.json's content. Ctrl-C: the reports are written with the videos cut short as ``interrupted``,
    then :class:`~dlnet_cli.fleet.engine.FleetInterrupted` is raised."""
    out = _abs(out)
    t0 = time.perf_counter()
    results: dict[str, dict] = {}
    todo = []
    for job in jobs:
        run = None if force else finished_run(job)
        if run is not None:
            results[job.name] = skipped_result(run)
            if progress:
                progress("skipped", job.name, results[job.name])
        else:
            todo.append(job)
    engine = {"address": address or "local", "started_here": False, "cpus": None, "nodes": None}
    interrupted = None
    try:
        if todo:
            engine = connect(address, num_cpus)
            try:
                results.update(run_jobs(todo, runner, threads, out, progress))
            finally:
                disconnect(engine)
    except FleetInterrupted as exc:
        results.update(exc.results)
        interrupted = exc
    report = finish(jobs, results, out, engine, threads, time.perf_counter() - t0)
    if interrupted is not None:
        raise interrupted
    return report


def finish(jobs: list[Job], results: dict, out: Path, engine: dict, threads: int, wall_s: float) -> dict:
    """Write fleet.json, fleet.csv, overview.png and index.html; a job without a result counts as interrupted."""
    from dlnet_cli import __version__

    rows = [row(j, results.get(j.name, {"status": "interrupted", "error": "not started"})) for j in jobs]
    header = {"tool": "dlnet", "version": __version__, "command": "fleet", "out": str(out), "wall_s": wall_s,
              "threads_per_video": threads,
              "engine": {k: engine.get(k) for k in ("address", "started_here", "cpus", "nodes")}}
    report = write_report(out, rows, header)
    write_overview_png(out / "overview.png", rows)
    write_index_html(out, rows, counts(rows))
    return report

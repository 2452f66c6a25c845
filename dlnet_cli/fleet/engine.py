"""The engine of ``dlnet fleet``: Ray Core, one task per video (:func:`run_job`, which calls the runner that
``dlnet reconstruct`` itself runs), a CPU request equal to the video's threads, one retry when a worker dies.

:func:`connect` starts a local Ray cluster with the machine's cores (nothing to set up) or joins a running one
(``--address auto|HOST:PORT``); a Ray already initialised in this process (the tests' cluster) is used as it is and
left running. :func:`run_jobs` submits every job, follows them with ``ray.wait`` and turns each outcome into one
result dict (never an exception): ``done``, ``failed`` (+ a one-line error) or ``interrupted``. On Ctrl-C it
cancels the running tasks (Ray raises KeyboardInterrupt inside them, so each keeps what ``reconstruct`` keeps on
Ctrl-C: complete files for the frames done, ``"interrupted": true``) and waits for them to finish writing.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.atomic import write_json
from dlnet_cli.reconstruct.request import ReconstructRequest

MARKERS = ".fleet"  # OUT/.fleet/NAME.json: the pid, host and attempt of the worker running NAME
CANCEL_WAIT_S = 120.0  # after Ctrl-C: how long the cancelled tasks may take to write what they have
POLL_S = 0.5  # progress refresh while waiting for tasks (s)

Runner = Callable[[ReconstructRequest], dict]
Event = Callable[[str, str, dict | None], None]  # (submitted|finished|poll, name, result | poll's counts)


@dataclass
class Job:
    """One video to run: ``name`` (``OUT/name``) and the request for it."""

    name: str
    request: ReconstructRequest


def import_ray():
    """The ``ray`` module, or a one-line DlnetError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise DlnetError("dlnet fleet needs Ray: pip install 'dlnet-cli[fleet]'") from None
    return ray


def connect(address: str | None = None, num_cpus: int | None = None) -> dict:
    """Initialise Ray: join ``address`` (``auto`` or ``HOST:PORT``), else start a local cluster with ``num_cpus``
    (default: all cores); reuse one already initialised here. Returns ``{"address", "started_here", "cpus",
    "nodes"}`` (call :func:`disconnect` with it at the end)."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        import logging

        kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        try:
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=num_cpus or os.cpu_count() or 1, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"the Ray cluster at {address}" if address else "a local Ray cluster"
            raise DlnetError(f"cannot start or join {where}: {' '.join(str(exc).split())[:300]}") from None
    res = ray.cluster_resources()
    nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
    ctx = ray.get_runtime_context()
    return {"address": address or "local", "started_here": started, "cpus": float(res.get("CPU", 0.0)),
            "nodes": nodes, "gcs_address": getattr(ctx, "gcs_address", None)}


def disconnect(info: dict) -> None:
    """Shut Ray down if :func:`connect` started it (a joined cluster keeps running; only this driver leaves)."""
    ray = import_ray()
    if info.get("started_here") and ray.is_initialized():
        ray.shutdown()


def marker_path(out: Path, name: str) -> Path:
    """``OUT/.fleet/NAME.json``: written by the task when it starts (pid, host, attempt)."""
    return out / MARKERS / f"{name}.json"


def run_job(runner: Runner, request: ReconstructRequest, marker: str) -> dict:
    """The Ray task: run ``runner(request)`` (``dlnet reconstruct``'s function) and return its outcome as a dict;
    the worker's pid, host and attempt go to ``marker`` first (a retry after a killed worker is attempt 2)."""
    import json

    attempt = 1
    try:
        attempt = int(json.loads(Path(marker).read_text()).get("attempt", 0)) + 1
    except (OSError, ValueError, AttributeError):
        pass
    where = {"pid": os.getpid(), "host": socket.gethostname(), "attempt": attempt}
    write_json(marker, {**where, "started": time.time()})
    _remove_stale_temp_files(Path(request.out))
    t0 = time.perf_counter()
    try:
        summary = runner(request)
    except DlnetError as exc:
        return {**where, "status": "failed", "error": " ".join(str(exc).split()), "wall_s": time.perf_counter() - t0}
    except KeyboardInterrupt:
        return {**where, "status": "interrupted", "error": "interrupted", "wall_s": time.perf_counter() - t0}
    except Exception as exc:  # a bug: one line, the others go on
        msg = " ".join(f"internal error: {type(exc).__name__}: {exc}".split())
        return {**where, "status": "failed", "error": msg, "wall_s": time.perf_counter() - t0}
    return {**where, "status": "done", "wall_s": time.perf_counter() - t0, **run_facts(summary)}


def run_facts(summary: dict) -> dict:
    """What fleet.json keeps of a run.json: frames, frames/s, path length, units, scale source, warnings."""
    return {"frames": summary.get("frames"),
            "frames_per_s": (summary.get("timings") or {}).get("frames_per_s"),
            "path_length": (summary.get("trajectory") or {}).get("length"),
            "units": summary.get("units"),
            "scale_mode": (summary.get("scale") or {}).get("mode"),
            "warnings": list(summary.get("warnings") or [])}


def _remove_stale_temp_files(out: Path) -> None:
    """Hidden temporary files a killed attempt left in ``out`` (the atomic writers' ``.NAME.tmp-*``)."""
    if out.is_dir():
        for p in out.rglob(".*.tmp-*"):
            try:
                p.unlink()
            except OSError:
                pass


def run_jobs(jobs: list[Job], runner: Runner, threads: int, out: Path, on_event: Event | None = None) -> dict:
    """Run every job as a Ray task (``num_cpus=threads``, one retry after a worker's death); returns
    ``{name: result}``. Ctrl-C cancels the tasks still running and waits for them (results ``interrupted``)."""
    ray = import_ray()
    task = ray.remote(run_job).options(num_cpus=threads, max_retries=1, retry_exceptions=False)
    refs = {}
    for job in jobs:
        marker = marker_path(out, job.name)
        marker.unlink(missing_ok=True)
        refs[task.remote(runner, job.request, str(marker))] = job.name
        if on_event:
            on_event("submitted", job.name, None)
    results: dict[str, dict] = {}
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
            for ref in ready:
                results[refs[ref]] = _outcome(ray, ref)
                if on_event:
                    on_event("finished", refs[ref], results[refs[ref]])
            if on_event:  # the tasks that started (their marker is written) are running, the others queued
                running = sum(marker_path(out, refs[r]).is_file() for r in pending)
                on_event("poll", "", {"running": running, "queued": len(pending) - running})
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=False)
        done, _ = ray.wait(pending, num_returns=len(pending), timeout=CANCEL_WAIT_S)
        for ref in pending:
            res = _outcome(ray, ref) if ref in done else {"status": "interrupted", "error": "interrupted"}
            if res["status"] == "done":
                results[refs[ref]] = res
            else:
                results[refs[ref]] = {**res, "status": "interrupted", "error": "interrupted"}
        raise FleetInterrupted(results) from None
    return results


class FleetInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_jobs`; ``results`` holds every outcome known by then."""

    def __init__(self, results: dict):
        super().__init__("interrupted")
        self.results = results


def _outcome(ray, ref) -> dict:
    """The task's result dict; a Ray error (worker died twice, cancelled, ...) as a one-line failure."""
    try:
        return ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        return {"status": "interrupted", "error": "interrupted"}
    except ray.exceptions.RayError as exc:
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), type(exc).__name__)
        return {"status": "failed", "error": f"{type(exc).__name__} (after one retry): {first}"[:400]}

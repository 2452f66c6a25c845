"""The bookkeeping of ``dlnet fleet``: which videos finished before (:func:`finished_run`: resume), one row per video
(:func:`row`), and the fleet's record, ``OUT/fleet.json`` and ``OUT/fleet.csv`` (:func:`write_report`, atomic)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from dlnet_cli.fleet.engine import Job, run_facts
from dlnet_cli.io.atomic import write_json, write_text

CSV_COLUMNS = ("name", "status", "input", "frames", "frames_per_s", "path_length", "units", "scale_mode", "wall_s",
               "attempt", "host", "warnings", "error")
STATUSES = ("done", "skipped", "failed", "interrupted")


def finished_run(job: Job) -> dict | None:
    """``OUT/NAME/run.json`` when it says the run finished (a reconstruct run, not interrupted) with this job's
    request record (same options, same weights and sidecar files by SHA-256); else None: to run (again)."""
    path = Path(job.request.out) / "run.json"
    try:
        run = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(run, dict) or run.get("command") != "reconstruct" or run.get("interrupted") is not False:
        return None
    want = json.loads(json.dumps(job.request.record(), default=str))
    return run if run.get("request") == want else None


def row(job: Job, result: dict) -> dict:
    """fleet.json's entry of one video: name, input, output folder, status, error, wall time (s, this run), frames,
    frames/s, path length (m, or relative units), units, scale source, attempt, host, warnings."""
    entry = {"name": job.name, "input": str(job.request.input), "out": str(job.request.out),
             "status": result.get("status"), "error": result.get("error"), "wall_s": result.get("wall_s", 0.0)}
    for key in ("frames", "frames_per_s", "path_length", "units", "scale_mode", "attempt", "host", "pid"):
        entry[key] = result.get(key)
    entry["warnings"] = list(result.get("warnings") or [])
    return entry


def skipped_result(run: dict) -> dict:
    """The result of a video skipped because its run.json says it finished (its facts from that run.json)."""
    return {"status": "skipped", "error": None, "wall_s": 0.0, **run_facts(run)}


def counts(rows: list[dict]) -> dict:
    """Videos per status."""
    return {s: sum(r["status"] == s for r in rows) for s in STATUSES}


def write_report(out: Path, rows: list[dict], header: dict) -> dict:
    """Write ``OUT/fleet.json`` (``header`` + counts + the rows) and ``OUT/fleet.csv`` (one line per video)."""
    report = {**header, "counts": counts(rows), "videos": rows}
    write_json(out / "fleet.json", report)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({**r, "warnings": len(r["warnings"]), "error": r["error"] or ""})
    write_text(out / "fleet.csv", buf.getvalue())
    return report

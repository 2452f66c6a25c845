"""`dlnet fleet` end to end on a local Ray cluster of 2 CPUs (conftest): four drives and a corrupt file, the rerun
that skips them, outputs identical to `dlnet reconstruct`, and a worker killed mid-task (retried, finishes)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlnet_cli.cli.app import app

pytestmark = pytest.mark.slow
NAMES = ["broken_video", "d0_video", "d1_video", "d2_video", "d3_video"]
VOLATILE = {"timings", "seconds", "ms_per_frame"}  # run.json's timings (wall-clock seconds)


def _fleet(args: list[str]):
    """``dlnet fleet ARGS --threads-per-video 1`` (two videos at a time on the 2-CPU cluster)."""
    return CliRunner().invoke(app, ["fleet", *args, "--threads-per-video", "1"])


def _without_timings(obj):
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def first_run(fleet_data, ray_cluster):
    out = fleet_data["base"] / "out"
    r = _fleet([str(fleet_data["drives"]), "-o", str(out), "-w", str(fleet_data["w"])])
    return out, r


def test_four_done_one_failed_exit_1(first_run):
    out, r = first_run
    assert r.exit_code == 1, r.output + repr(r.exception)
    assert "1 of 5 videos failed" in r.output
    report = json.loads((out / "fleet.json").read_text())
    rows = {v["name"]: v for v in report["videos"]}
    assert sorted(rows) == NAMES
    assert report["counts"] == {"done": 4, "skipped": 0, "failed": 1, "interrupted": 0}
    bad = rows["broken_video"]
    assert bad["status"] == "failed" and "cannot open" in bad["error"] and "\n" not in bad["error"]
    for n in NAMES[1:]:
        v = rows[n]
        assert v["status"] == "done" and v["frames"] == 8 and v["scale_mode"] == "gps" and v["units"] == "meters"
        assert v["path_length"] > 0 and v["frames_per_s"] > 0 and v["wall_s"] > 0 and v["attempt"] == 1
    csv_lines = (out / "fleet.csv").read_text().splitlines()
    assert csv_lines[0].startswith("name,status,") and len(csv_lines) == 6
    assert (out / "overview.png").stat().st_size > 5000
    page = (out / "index.html").read_text()
    assert 'href="d2_video/run.json"' in page and 'src="d2_video/preview_bev.png"' in page
    assert "http" not in page.replace("http-equiv", "")  # a static page: nothing from the network
    assert not list(out.rglob(".*.tmp-*"))


def test_rerun_skips_the_finished(first_run, fleet_data):
    out, _ = first_run
    before = {n: (out / n / "run.json").stat().st_mtime_ns for n in NAMES[1:]}
    r = _fleet([str(fleet_data["drives"]), "-o", str(out), "-w", str(fleet_data["w"])])
    assert r.exit_code == 1, r.output  # the corrupt file fails again
    report = json.loads((out / "fleet.json").read_text())
    assert report["counts"] == {"done": 0, "skipped": 4, "failed": 1, "interrupted": 0}
    assert {n: (out / n / "run.json").stat().st_mtime_ns for n in NAMES[1:]} == before
    skipped = {v["name"]: v for v in report["videos"]}["d1_video"]
    assert skipped["frames"] == 8 and skipped["path_length"] > 0  # facts from its run.json


def test_outputs_identical_to_reconstruct(first_run, fleet_data, tmp_path):
    out, _ = first_run
    for name, drive in (("d0_video", "d0"), ("d3_video", "d3")):
        d = (fleet_data["drives"] / drive).resolve()
        ref = (tmp_path / name).resolve()
        r = CliRunner().invoke(app, ["reconstruct", str(d / "video.mp4"), "-K", str(d / "K.txt"), "--gps",
                                     str(d / "gps.csv"), "-w", str(fleet_data["w"].resolve()), "--threads", "1",
                                     "-o", str(ref)])
        assert r.exit_code == 0, r.output + repr(r.exception)
        files = sorted(p.relative_to(ref) for p in ref.rglob("*") if p.is_file())
        assert files == sorted(p.relative_to(out / name) for p in (out / name).rglob("*") if p.is_file())
        for f in files:
            if f.name == "run.json":
                a, b = (json.loads((x / f).read_text()) for x in (ref, out / name))
                assert _without_timings(a) == _without_timings(b)
                assert a["request"]["threads"] == 1 and a["interrupted"] is False
            else:
                assert (ref / f).read_bytes() == (out / name / f).read_bytes(), f


def test_changed_options_are_redone(first_run, fleet_data, tmp_path):
    from dlnet_cli.fleet.inputs import collect_inputs
    from dlnet_cli.fleet.report import finished_run
    from dlnet_cli.fleet.run import plan_jobs
    from dlnet_cli.reconstruct.request import ReconstructRequest

    out, _ = first_run
    items = collect_inputs([fleet_data["drives"]])
    same = plan_jobs(items, ReconstructRequest(input=Path("."), weights=fleet_data["w"], threads=1), out)
    other = plan_jobs(items, ReconstructRequest(input=Path("."), weights=fleet_data["w"], threads=1, voxel=0.2),
                       out)
    assert [finished_run(j) is not None for j in same] == [False, True, True, True, True]
    assert not any(finished_run(j) for j in other)


def test_killed_worker_is_retried_and_finishes(fleet_data, ray_cluster, tmp_path):
    from dlnet_cli.cli._reconstruct import reconstruct_video
    from dlnet_cli.fleet.engine import marker_path
    from dlnet_cli.fleet.inputs import collect_inputs
    from dlnet_cli.fleet.run import plan_jobs, run_fleet
    from dlnet_cli.reconstruct.request import ReconstructRequest

    src = tmp_path / "one"
    shutil.copytree(fleet_data["drives"] / "d1", src)
    out = tmp_path / "out"
    jobs = plan_jobs(collect_inputs([src]), ReconstructRequest(input=Path("."), weights=fleet_data["w"], threads=1),
                     out)
    box: dict = {}
    th = threading.Thread(target=lambda: box.update(report=run_fleet(jobs, reconstruct_video, out, 1)))
    th.start()
    marker = marker_path(out.resolve(), "video")
    deadline = time.monotonic() + 120
    while not marker.is_file() and time.monotonic() < deadline:
        time.sleep(0.02)
    first = json.loads(marker.read_text())
    os.kill(first["pid"], signal.SIGKILL)
    th.join(timeout=240)
    assert not th.is_alive()
    (v,) = box["report"]["videos"]
    assert v["status"] == "done", v
    assert v["attempt"] == 2 and v["pid"] != first["pid"] and v["frames"] == 8
    run = json.loads((out / "video" / "run.json").read_text())
    assert run["interrupted"] is False

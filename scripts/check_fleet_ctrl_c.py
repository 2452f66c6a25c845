"""Check by hand that Ctrl-C stops `dlnet fleet` cleanly (not a test: it starts its own Ray cluster and takes
a minute or two).

Usage::

    python scripts/check_fleet_ctrl_c.py WORK [--frames 80] [--delay 28] [--weights W.safetensors]

Renders two drives (``dlnet synth``, 256x96, cached in WORK), starts ``dlnet fleet WORK/drives -o WORK/out
--threads-per-video 1 --num-cpus 2`` in its own session, waits until both tasks started (``OUT/.fleet/*.json``)
plus ``--delay`` seconds, sends SIGINT to the whole process group (what a terminal's Ctrl-C does), and prints the
exit code (130 expected), each video's run.json ``interrupted`` flag and frame count, fleet.json's statuses, and
any temporary file left behind (none expected). A delay shorter than the tasks' set-up interrupts them before their
first frame: nothing is written for them then, as with ``dlnet reconstruct``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path)
    ap.add_argument("--frames", type=int, default=80)
    ap.add_argument("--delay", type=float, default=28.0)
    ap.add_argument("--weights", default=None)
    args = ap.parse_args()
    drives, out = args.work / "drives", args.work / "out"
    for i in range(2):
        if not (drives / f"l{i}" / "video.mp4").is_file():
            subprocess.run([sys.executable, "-m", "dlnet_cli", "synth", str(drives / f"l{i}"), "--frames",
                            str(args.frames), "--size", "256x96", "--seed", str(70 + i)], check=True)
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "dlnet_cli", "fleet", str(drives), "-o", str(out), "--num-cpus", "2",
           "--threads-per-video", "1", *(["-w", args.weights] if args.weights else [])]
    log = open(args.work / "fleet.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    t0 = time.time()
    while time.time() - t0 < 300 and len(list((out / ".fleet").glob("*.json"))) < 2:
        time.sleep(0.2)
    time.sleep(args.delay)
    print(f"SIGINT to the process group {time.time() - t0:.1f} s after the start", flush=True)
    os.killpg(proc.pid, signal.SIGINT)
    rc = proc.wait(timeout=600)
    print(f"exit code {rc} after {time.time() - t0:.1f} s")
    for d in sorted(p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")):
        run = json.loads((d / "run.json").read_text()) if (d / "run.json").is_file() else {}
        print(f"{d.name}: interrupted={run.get('interrupted')} frames={run.get('frames')}")
    report = json.loads((out / "fleet.json").read_text())
    print("fleet.json:", report["counts"], [(v["name"], v["status"]) for v in report["videos"]])
    print("temporary files left:", [str(p) for p in out.rglob(".*.tmp-*")])


if __name__ == "__main__":
    main()

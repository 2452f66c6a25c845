"""The fleet overview (:mod:`dlnet_cli.fleet.overview`, no Ray): overview.png's grid, index.html's relative links,
and the page in a real headless browser (Debian's Chromium; skipped where /usr/bin/chromium is absent)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from dlnet_cli.fleet.overview import write_index_html, write_overview_png
from dlnet_cli.fleet.report import counts

CHROMIUM = Path("/usr/bin/chromium")


def _fake_fleet(out: Path, n: int = 7) -> list[dict]:
    """``n`` run folders (a curved path of 30 poses in TUM, two previews) and one failed video."""
    rows = []
    rng = np.random.default_rng(0)
    for i in range(n):
        d = out / f"drive{i}"
        d.mkdir(parents=True)
        t = np.linspace(0, 1, 30)
        xyz = np.stack([np.sin(t * (i + 1)) * 5, np.zeros_like(t), t * 20 + i], axis=1)
        tum = np.column_stack([t, xyz, np.zeros((30, 3)), np.ones(30)])
        np.savetxt(d / "trajectory_tum.txt", tum)
        for name in ("preview_bev.png", "preview_depth.png"):
            cv2.imwrite(str(d / name), rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
        (d / "run.json").write_text("{}\n")
        (d / "cloud.ply").write_bytes(b"ply\n")
        length = float(np.linalg.norm(np.diff(xyz, axis=0), axis=1).sum())
        rows.append({"name": d.name, "out": str(d), "status": "done", "error": None, "frames": 30,
                     "frames_per_s": 7.5, "path_length": length, "units": "meters", "scale_mode": "gps"})
    rows.append({"name": "broken", "out": str(out / "broken"), "status": "failed", "frames": None,
                 "error": "cannot open broken.mp4 as a video", "path_length": None})
    return rows


def test_overview_grid_and_static_page(tmp_path):
    rows = _fake_fleet(tmp_path)
    write_overview_png(tmp_path / "overview.png", rows)
    img = cv2.imread(str(tmp_path / "overview.png"))
    assert img.shape[1] == 3 * 260 and img.shape[0] > 2 * 260  # 8 panels: 3 columns x 3 rows
    write_index_html(tmp_path, rows, counts(rows))
    page = (tmp_path / "index.html").read_text()
    assert page.count("<tr>") == 9 and "7 done, 1 failed" in page
    assert 'href="drive3/cloud.ply"' in page and 'src="drive3/preview_depth.png"' in page
    assert 'href="broken/run.json"' not in page  # no link to a file that is not there
    assert "<script" not in page and "://" not in page  # static: no script, nothing fetched
    assert not list(tmp_path.glob(".*tmp*"))


@pytest.mark.skipif(not CHROMIUM.is_file(), reason="needs Debian's chromium (/usr/bin/chromium)")
def test_index_html_in_headless_chromium(tmp_path):
    rows = _fake_fleet(tmp_path)
    write_overview_png(tmp_path / "overview.png", rows)
    write_index_html(tmp_path, rows, counts(rows))
    shot = tmp_path / "screenshot.png"
    url = (tmp_path / "index.html").as_uri()
    base = [str(CHROMIUM), "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            "--window-size=1280,1600"]
    subprocess.run([*base, f"--screenshot={shot}", url], check=True, capture_output=True, timeout=120)
    dom = subprocess.run([*base, "--dump-dom", url], check=True, capture_output=True, text=True, timeout=120).stdout
    assert "drive6" in dom and "cannot open broken.mp4" in dom
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (1600, 1280)
    # the overview picture was loaded and drawn: its red paths are on the page
    red = (img[..., 2] > 180) & (img[..., 1] < 60) & (img[..., 0] < 90)
    assert red.sum() > 500

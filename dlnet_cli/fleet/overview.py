"""The fleet overview: ``OUT/overview.png`` (every trajectory in its own panel, top view, labelled with its name and
path length; a grid of up to 6 columns) and ``OUT/index.html``, a static page (no server, no network, no script)
that shows the overview and links each video's previews, run.json, cloud and trajectory. Both written atomically."""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from dlnet_cli.io.atomic import atomic_path, write_text

MAX_COLUMNS = 6
PANEL_IN = 2.6  # inches per panel side


def load_path(run_dir: Path) -> np.ndarray | None:
    """Camera centres (N, 3) from ``run_dir/trajectory_tum.txt``; None when missing or unreadable."""
    path = run_dir / "trajectory_tum.txt"
    try:
        data = np.loadtxt(path, ndmin=2)
    except (OSError, ValueError):
        return None
    return data[:, 1:4] if data.shape[0] and data.shape[1] >= 4 else None


def write_overview_png(path: Path, rows: list[dict]) -> None:
    """One panel per video: the top view (world x right, z = first camera's forward up) of its path, start green,
    end blue; titled ``name`` and ``path length`` (m or relative units); a video without a path says its status."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(rows))
    cols = min(MAX_COLUMNS, math.ceil(math.sqrt(n)))
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(PANEL_IN * cols, PANEL_IN * nrows + 0.4), squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, r in zip(axes.ravel(), rows, strict=False):
        _panel(ax, r)
    fig.suptitle(f"dlnet fleet: {len(rows)} videos (top view, start green, end blue)", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _panel(ax, r: dict) -> None:
    """One video's panel."""
    xyz = load_path(Path(r["out"])) if r["status"] in ("done", "skipped") else None
    if xyz is None:
        ax.text(0.5, 0.5, f"{r['status']}\n{_wrap(r.get('error') or 'no trajectory')}", ha="center",
                va="center", fontsize=7, color="firebrick", wrap=True, transform=ax.transAxes)
        ax.set_title(r["name"], fontsize=8)
        return
    ax.set_axis_on()
    ax.plot(xyz[:, 0], xyz[:, 2], "-", color="crimson", lw=1.5)
    ax.plot(xyz[0, 0], xyz[0, 2], "o", color="green", ms=4)
    ax.plot(xyz[-1, 0], xyz[-1, 2], "o", color="royalblue", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=6)
    ax.grid(True, lw=0.3)
    unit = "m" if r.get("units") == "meters" else "rel. units"
    length = r.get("path_length")
    ax.set_title(f"{r['name']}\n{length:.1f} {unit}" if length is not None else r["name"], fontsize=8)


def _wrap(text: str, width: int = 34, lines: int = 4) -> str:
    """``text`` in at most ``lines`` lines of ``width`` characters (cut with ... beyond)."""
    import textwrap

    out = textwrap.wrap(text, width, break_long_words=True)
    return "\n".join(out[:lines]) + ("..." if len(out) > lines else "")


def _link(out: Path, r: dict, file: str, label: str) -> str:
    """A relative link to ``NAME/file`` when that file exists, else an empty cell."""
    target = Path(r["out"]) / file
    if not target.is_file():
        return ""
    rel = html.escape(f"{r['name']}/{file}", quote=True)
    return f'<a href="{rel}">{html.escape(label)}</a>'


def _thumb(r: dict, file: str) -> str:
    if not (Path(r["out"]) / file).is_file():
        return ""
    rel = html.escape(f"{r['name']}/{file}", quote=True)
    return f'<a href="{rel}"><img src="{rel}" alt="{html.escape(file)}" height="96"></a>'


def _row_html(out: Path, r: dict) -> str:
    fps = f"{r['frames_per_s']:.1f}" if r.get("frames_per_s") else ""
    length = f"{r['path_length']:.2f} {'m' if r.get('units') == 'meters' else 'rel.'}" if r.get("path_length") \
        is not None else ""
    links = " ".join(x for x in (_link(out, r, "run.json", "run.json"), _link(out, r, "cloud.ply", "cloud.ply"),
                                 _link(out, r, "trajectory_tum.txt", "trajectory"),
                                 _link(out, r, "mesh.ply", "mesh.ply")) if x)
    cells = [html.escape(r["name"]), f'<span class="{html.escape(r["status"])}">{html.escape(r["status"])}</span>',
             str(r.get("frames") or ""), fps, length, html.escape(str(r.get("scale_mode") or "")),
             _thumb(r, "preview_bev.png"), _thumb(r, "preview_depth.png"), links,
             html.escape(r.get("error") or "")]
    return "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"


STYLE = """body{font-family:sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse}
td,th{border:1px solid #ccc;padding:4px 8px;vertical-align:middle;font-size:14px;white-space:nowrap}
td:last-child{white-space:normal}th{background:#eee}
.done{color:#1a7f37}.skipped{color:#555}.failed,.interrupted{color:#c62828;font-weight:bold}img{display:block}"""


def write_index_html(out: Path, rows: list[dict], counts: dict) -> None:
    """``OUT/index.html``: the overview picture, the counts and one table row per video (relative links only)."""
    summary = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
    head = ["name", "status", "frames", "frames/s", "path", "scale", "top view", "depth", "files", "error"]
    body = "\n".join(_row_html(out, r) for r in rows)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>dlnet fleet: {len(rows)} videos</title>
<style>{STYLE}</style></head>
<body>
<h1>dlnet fleet: {len(rows)} videos</h1>
<p>{html.escape(summary)} &middot; <a href="fleet.json">fleet.json</a> &middot; <a href="fleet.csv">fleet.csv</a></p>
<p><a href="overview.png"><img src="overview.png" alt="all trajectories" style="max-width:100%"></a></p>
<table>
<tr>{''.join(f'<th>{h}</th>' for h in head)}</tr>
{body}
</table>
</body></html>
"""
    write_text(out / "index.html", page)

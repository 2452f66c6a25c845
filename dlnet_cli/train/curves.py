"""A run's log and curves: ``log.jsonl`` (one JSON line per step: loss terms, lr, samples/s, time; one per
validation: ``{"step", "epoch", "val": metrics}``) and ``loss.png`` drawn from it (matplotlib, Agg backend)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def append_log(path: Path, record: dict[str, Any]) -> None:
    """Append one record (a JSON line) to the log."""
    with path.open("a") as f:
        f.write(json.dumps(record) + "\n")


def trim_log(path: Path, step: int) -> None:
    """Drop the log lines after ``step`` (a resumed run continues from a checkpoint an interrupted run went past),
    and unreadable lines (a line cut short by ``kill -9``)."""
    from dlnet_cli.io.atomic import write_text

    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if r.get("step", 0) <= step:
            keep.append(line)
    write_text(path, "".join(x + "\n" for x in keep))


def update_plot(log_path: Path, png_path: Path) -> None:
    """:func:`plot_curves` when the log exists; a failure is a warning (a plot must never cost a checkpoint)."""
    if not log_path.is_file():
        return
    try:
        plot_curves(log_path, png_path)
    except Exception as exc:
        print(f"dlnet: warning: loss curve not written: {exc}")


def plot_curves(log_path: Path, png_path: Path) -> None:
    """Training loss (raw and smoothed) and validation AbsRel / delta1 against the step, as a PNG (matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dlnet_cli.io.atomic import atomic_path

    steps, loss, vsteps, vabs, va1 = [], [], [], [], []
    for line in log_path.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "val" in r:
            vsteps.append(r["step"])
            vabs.append(r["val"].get("abs_rel"))
            va1.append(r["val"].get("a1"))
        elif "loss" in r:
            steps.append(r["step"])
            loss.append(r["loss"])
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    if steps:
        ax.plot(steps, loss, color="0.75", lw=0.8, label="train loss")
        k = max(1, len(loss) // 50)
        if k > 1:
            sm = np.convolve(loss, np.ones(k) / k, mode="valid")
            ax.plot(steps[k - 1 :], sm, color="C0", lw=1.5, label=f"train loss ({k}-step mean)")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.grid(alpha=0.3)
    if vsteps:
        ax2 = ax.twinx()
        ax2.plot(vsteps, vabs, "o-", color="C3", label="val AbsRel")
        ax2.plot(vsteps, va1, "s--", color="C2", label="val delta<1.25")
        ax2.set_ylabel("validation")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8)
    elif steps:
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)

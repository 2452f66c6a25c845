"""TODO docstring."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


# --------------------------------------------------------------------------------------------- logging / plots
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

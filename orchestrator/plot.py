"""plot.png: one panel per [[plot]] entry of the scenario (else per signal, else one of every
recorded number), from results.csv."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display needed
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from orchestrator.results import read_results  # noqa: E402

MAX_POINTS = 20000  # decimate long runs: a figure cannot show more


def plot_results(csv_path: Path, system, png_path: Path, summary: dict) -> None:
    data = read_results(csv_path)
    t = data["time"]
    stride = max(1, len(t) // MAX_POINTS)
    panels = system.plots or [{"title": name, "signals": [name]} for name in system.signals]
    if not panels:      # no plot and no signal declared: one panel of every numeric recorded variable
        numeric = [n for n in data if n != "time" and np.issubdtype(np.asarray(data[n]).dtype, np.number)]
        panels = [{"title": "recorded", "signals": numeric}]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.2 * len(panels) + 0.8), sharex=True, squeeze=False)
    for ax, panel in zip(axes[:, 0], panels):
        for name in panel.get("signals", []):
            ax.plot(t[::stride], data[name][::stride], label=name, linewidth=1.0)
        ax.set_ylabel(panel.get("title", ""))
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        if summary.get("diverged_at") is not None:
            ax.axvline(summary["diverged_at"], color="red", linestyle="--", linewidth=0.8)
    axes[-1, 0].set_xlabel("time [s]")
    labels = ", ".join(f"{k} {summary[k]}" for k in ("case", "controller") if summary.get(k) is not None)
    fig.suptitle(f"{labels}  step {summary['step']:g} s, delay fwd/bwd {summary['delay_fwd']:g}/"
                 f"{summary['delay_bwd']:g} s, {summary['coupling']}, {summary['status']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)

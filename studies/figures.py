"""Figures in the layout of the paper's Figs. 5 and 6: (a) x_m, (b) x_s, (c) f_h, (d) -beta f_e,
(e) e_P, (f) e_F, the four controllers in each panel, zoom insets on the error panels."""
from __future__ import annotations

import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

STYLE = {"ndob": ("proposed (NDOB)", "tab:red", "-"), "occ": ("OCC", "tab:blue", "--"),
         "dc": ("DC", "tab:green", "-."), "mssmc": ("MSSMC", "tab:purple", ":")}
PANELS = (("(a) master position x_m [m]", "master.x"), ("(b) slave position x_s [m]", "slave.x"),
          ("(c) operator force f_h [N]", "operator.f"), ("(d) -beta f_e [N]", "minus_beta_f_e"),
          ("(e) position error e_P [m]", "e_P"), ("(f) force error e_F [N]", "e_F"))
# zoom windows (t0, t1) of the insets, where the curves overlap: Case I's first transient,
# Case II after its disturbances settle (its case file's settle_after to the end)
ZOOM_CASE_1 = {"e_P": (0.0, 0.6), "e_F": (0.0, 2.0)}


def publish(text: str, name: str, figures, out: Path, docs: Path | None) -> None:
    """A report `name` (markdown that links its figures by file name) in `out`, and, with `docs`,
    in docs/ too: the figures copied to docs/figures and the text's links to them redirected
    there (only those: other links, such as anchors, stay)."""
    (Path(out) / name).write_text(text)
    if docs is None:
        return
    (docs / "figures").mkdir(parents=True, exist_ok=True)
    for fig in figures:
        shutil.copy(fig, docs / "figures" / fig.name)
        text = text.replace(f"]({fig.name})", f"](figures/{fig.name})")
    (docs / name).write_text(text)


def paper_figure(case: int, series: dict[str, dict], path: Path) -> None:
    """series: controller -> {signal: array}; written as PNG to path."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 10))
    for ax, (title, signal) in zip(axes.flat, PANELS):
        for ctrl, data in series.items():
            label, color, style = STYLE[ctrl]
            ax.plot(data["time"], data[signal], style, color=color, label=label, linewidth=1.1)
        ax.set_title(title, fontsize=10, loc="left")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("t [s]")
        zoom = _zoom(case, data["time"]).get(signal)
        if zoom is not None:
            _inset(ax, series, signal, zoom)
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle(f"Case {'I' if case == 1 else 'II'}: co-simulation of the FMUs (Fig. {5 if case == 1 else 6} layout)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _zoom(case: int, time) -> dict:
    if case == 1:
        return ZOOM_CASE_1
    from studies.system import case_constants
    span = (case_constants(case).settle_after, float(time[-1]))
    return {"e_P": span, "e_F": span}


def _inset(ax, series, signal, zoom) -> None:
    t0, t1 = zoom
    inset = ax.inset_axes([0.45, 0.45, 0.5, 0.45])
    values = []
    for ctrl, data in series.items():
        t = np.asarray(data["time"])
        sel = (t >= t0) & (t <= t1)
        _, color, style = STYLE[ctrl]
        inset.plot(t[sel], np.asarray(data[signal])[sel], style, color=color, linewidth=1.0)
        values.append(np.asarray(data[signal])[sel])
    v = np.concatenate(values)
    v = v[np.isfinite(v)]
    if len(v):
        lo, hi = np.percentile(v, [1, 99])
        pad = 0.1 * (hi - lo) or 1e-12
        inset.set_ylim(lo - pad, hi + pad)
    inset.set_xlim(t0, t1)
    inset.tick_params(labelsize=7)
    inset.grid(True, alpha=0.3)
    inset.set_title(f"zoom {t0:g}-{t1:g} s", fontsize=7)

"""`teleop study`: the sampling and delay study at the default grid, as docs/STUDY.md.

1. Boundaries: for both cases and the four controllers, the largest stable controller sampling
   period and one-way delay (symmetric, forward only, backward only) by bisection at 1 ms.
2. Time-domain transparency: RMS e_P and e_F over (communication step, symmetric delay), and
   their degradation relative to the zero-delay, smallest-step point; heatmaps with the
   unstable points marked.
3. Frequency-domain transparency: Z_t / ((beta/alpha) Z_e), G_F and coherence for several
   delays and steps (studies.transparency), as Bode-style plots and a scalar error per point.
All points are co-simulations of the FMUs, run and cached by studies.sweep (out/points.csv).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.registry import PAPER  # noqa: E402
from studies import stability  # noqa: E402
from studies.boundaries import KINDS, find_all, with_multiple  # noqa: E402
from studies.figures import publish  # noqa: E402
from studies.sweep import Point, grid, run_sweep  # noqa: E402

CASES = (1, 2)
CONTROLLERS = PAPER
HEAT_STEPS = (5e-4, 1e-3, 2e-3)
HEAT_DELAYS = (0.0, 2e-3, 4e-3, 6e-3, 8e-3, 10e-3)
BODE = ((1e-3, 0.0), (1e-3, 2e-3), (1e-3, 4e-3), (5e-4, 0.0), (2e-3, 0.0))   # (step, symmetric delay)
TOP = 0.05


def _f(x) -> float:
    return math.nan if x in (None, "", "nan") else float(x)


def heat_points() -> list[Point]:
    return grid(CASES, CONTROLLERS, steps=HEAT_STEPS, delays=HEAT_DELAYS)


def bode_points() -> list[Point]:
    return [Point(c, k, h, delay_fwd=d, delay_bwd=d, excite=True) for c in CASES for k in CONTROLLERS for h, d in BODE]


def run_study(out: Path, workers=None, scheduler=None, progress=True, docs: Path | None = None) -> dict:
    out = Path(out)
    started = time.perf_counter()
    boundaries = find_all(CASES, CONTROLLERS, out, 1e-3, TOP, KINDS, workers, scheduler, method="both")
    # the simulation's verdict at both sides of every linear boundary (the points are cached)
    sides = [with_multiple(Point(b.case, b.controller, 1e-3), b.kind, round(v / 1e-3))
             for b in boundaries if b.method == "linear" for v in (b.largest_stable, b.smallest_unstable)
             if v is not None]
    rows = run_sweep(heat_points() + bode_points() + sides, out, workers, scheduler, progress)
    by_key = {r["key"]: r for r in rows}
    figures = []
    for case in CASES:
        figures.append(heatmaps(case, by_key, out / f"heatmap_case{case}.png"))
        figures.append(bode(case, out, out / f"bode_case{case}.png"))
    figures.append(boundary_plot(boundaries, out / "boundaries.png"))
    text = markdown(boundaries, by_key, figures)
    publish(text, "STUDY.md", figures, out, docs)
    return {"boundaries": boundaries, "rows": rows, "wall_seconds": time.perf_counter() - started}


def _metric_grid(case, controller, by_key, metric):
    values = np.full((len(HEAT_STEPS), len(HEAT_DELAYS)), np.nan)
    stable = np.zeros_like(values, dtype=bool)
    for i, h in enumerate(HEAT_STEPS):
        for j, d in enumerate(HEAT_DELAYS):
            row = by_key[Point(case, controller, h, None, d, d).key]
            values[i, j] = _f(row[metric])
            stable[i, j] = row["stable"] == "True"
    return values, stable


def degradation(case, controller, by_key, metric):
    values, stable = _metric_grid(case, controller, by_key, metric)
    return values / values[0, 0], stable   # baseline: smallest step, zero delay


def heatmaps(case: int, by_key: dict, path: Path) -> Path:
    fig, axes = plt.subplots(3, len(CONTROLLERS), figsize=(4.2 * len(CONTROLLERS), 10.0), squeeze=False,
                             constrained_layout=True)
    for col, ctrl in enumerate(CONTROLLERS):
        margins, stable = _metric_grid(case, ctrl, by_key, "factor")
        ax = axes[2, col]
        ax.imshow(np.where(stable, np.nan, 1.0), origin="lower", cmap="Greys", vmin=0, vmax=3, aspect="auto")
        shown = ax.imshow(np.where(stable, np.where(np.isfinite(margins), margins, 0.0), np.nan), origin="lower",
                          cmap="magma_r", aspect="auto", vmin=0.0, vmax=1.1)
        for i in range(len(HEAT_STEPS)):
            for j in range(len(HEAT_DELAYS)):
                value = margins[i, j]
                text = ("0" if not math.isfinite(value) else f"{value:.2f}") if stable[i, j] else "X"
                ax.text(j, i, text, ha="center", va="center", fontsize=8,
                        color="red" if not stable[i, j] else ("white" if (value if math.isfinite(value) else 0) > 0.5
                                                               else "black"))
        ax.set_xticks(range(len(HEAT_DELAYS)), [f"{d * 1e3:g}" for d in HEAT_DELAYS])
        ax.set_yticks(range(len(HEAT_STEPS)), [f"{h * 1e3:g}" for h in HEAT_STEPS])
        ax.set_xlabel("one-way delay [ms]")
        ax.set_ylabel("step [ms]")
        ax.set_title(f"{ctrl}: margin, contraction factor per period", fontsize=9)
        for row, metric in enumerate(("rms_eP", "rms_eF")):
            ax = axes[row, col]
            ratio, stable = degradation(case, ctrl, by_key, metric)
            ax.imshow(np.where(stable, np.nan, 1.0), origin="lower", cmap="Greys", vmin=0, vmax=3, aspect="auto")
            im = ax.imshow(np.where(stable, np.log10(np.maximum(ratio, 1e-3)), np.nan), origin="lower",
                           cmap="viridis", aspect="auto", vmin=-0.5, vmax=1.5)
            for i in range(len(HEAT_STEPS)):
                for j in range(len(HEAT_DELAYS)):
                    ax.text(j, i, f"{ratio[i, j]:.2g}" if stable[i, j] else "X", ha="center", va="center",
                            fontsize=8, color="white" if stable[i, j] else "red")
            ax.set_xticks(range(len(HEAT_DELAYS)), [f"{d * 1e3:g}" for d in HEAT_DELAYS])
            ax.set_yticks(range(len(HEAT_STEPS)), [f"{h * 1e3:g}" for h in HEAT_STEPS])
            ax.set_xlabel("one-way delay [ms]")
            ax.set_ylabel("step [ms]")
            ax.set_title(f"{ctrl}: {metric.replace('rms_', 'RMS ')} / baseline", fontsize=9)
    fig.colorbar(im, ax=axes[:2, :], shrink=0.7, label="log10 degradation (X: unstable)")
    fig.colorbar(shown, ax=axes[2, :], shrink=0.7, label="factor per period (0: at round-off; 1: boundary)")
    fig.suptitle(f"Case {case}: RMS error over step and symmetric delay, relative to 0.5 ms / no delay")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def bode(case: int, out: Path, path: Path) -> Path:
    fig, axes = plt.subplots(3, len(CONTROLLERS), figsize=(4 * len(CONTROLLERS), 8), squeeze=False, sharex=True)
    for col, ctrl in enumerate(CONTROLLERS):
        for h, d in BODE:
            key = Point(case, ctrl, h, delay_fwd=d, delay_bwd=d, excite=True).key
            spectra = out / "spectra" / f"{key}.npz"
            if not spectra.exists():
                continue  # the point was unstable: no frequency response
            s = np.load(spectra)
            label = f"h {h * 1e3:g} ms, T {d * 1e3:g} ms"
            axes[0, col].semilogx(s["omega"], 20 * np.log10(np.abs(s["ratio"])), ".-", label=label)
            axes[1, col].semilogx(s["omega"], np.angle(s["ratio"], deg=True), ".-")
            axes[2, col].semilogx(s["omega"], np.minimum(s["coherence_vm"], s["coherence_fh"]), ".-")
        axes[0, col].set_title(f"{ctrl}", fontsize=10)
        axes[0, col].set_ylabel("|Z_t / (beta/alpha Z_e)| [dB]")
        axes[1, col].set_ylabel("phase [deg]")
        axes[2, col].set_ylabel("coherence (min of v_m, f_h)")
        axes[2, col].set_xlabel("omega [rad/s]")
        axes[2, col].set_ylim(0, 1.05)
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        axes[0, col].legend(fontsize=7)
    fig.suptitle(f"Case {case}: transmitted impedance relative to the ideal (beta/alpha) Z_e (0 dB, 0 deg ideal)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def boundary_plot(boundaries, path: Path) -> Path:
    fig, axes = plt.subplots(1, len(CASES), figsize=(12, 4), squeeze=False)
    for ax, case in zip(axes[0], CASES):
        width = 0.2
        for i, kind in enumerate(KINDS):
            vals = [next(b for b in boundaries if (b.case, b.controller, b.kind, b.method) == (case, c, kind,
                                                                                                 "simulation")).largest_stable
                    for c in CONTROLLERS]
            ax.bar(np.arange(len(CONTROLLERS)) + (i - 1.5) * width, [1e3 * (v or 0) for v in vals], width,
                   label=kind)
        ax.set_xticks(range(len(CONTROLLERS)), CONTROLLERS)
        ax.set_ylabel("largest stable value [ms]")
        ax.set_title(f"Case {case}")
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _boundary(boundaries, case, ctrl, kind, method):
    return next((b for b in boundaries if (b.case, b.controller, b.kind, b.method) == (case, ctrl, kind, method)),
                None)


def _side(b) -> str:
    if b is None:
        return "-"
    return _ms(b.largest_stable) + (" (> top)" if b.smallest_unstable is None else "")


def _margins(b) -> str:
    if b is None:
        return "-"
    def g(x):
        return "-" if x is None or not math.isfinite(x) else f"{x:.3g}"
    return f"{g(b.margin_stable)}, {g(b.margin_unstable)}"


def _agree(a, b) -> bool:
    return a.largest_stable == b.largest_stable and a.smallest_unstable == b.smallest_unstable


def _ms(v) -> str:
    return "unstable at the smallest value" if v is None else f"{v * 1e3:.3g}"


def markdown(boundaries, by_key, figures) -> str:
    lines = [
        "# Sampling and delay study",
        "",
        "Generated by `teleop study --docs`; do not edit by hand. "
        "Every point is a co-simulation of the FMUs (Gauss-Seidel coupling, controller at the local site: the "
        "forward delay carries tau_s, the backward delay q_s, q_s', f_e, f_re').",
        "",
        "## Stability criterion",
        "",
        stability.__doc__.strip().replace("\n", "\n"),
        "",
        "The criterion is tested on runs whose verdict is known (tests/test_stability.py): zero-delay runs "
        "(stable), runs that blow up, a bounded limit cycle (OCC, Case I, 5 ms delay) and synthetic decaying, "
        "growing and sustained oscillations.",
        "",
        "## Stability boundaries",
        "",
        f"Bisection on whole multiples of 1 ms (the resolution), bracket up to {TOP * 1e3:g} ms, by two "
        "independent methods (boundaries.csv): **simulation** - co-simulations of the FMUs judged by the verdict "
        "above (margin: the contraction factor per period); **linear** - the linearised discrete-time loop "
        "(reference/loop.py, reference/linear.py: the co-simulation's one-step map from the pure models, "
        "linearised around its equilibrium (Case I) or periodic orbit (Case II after 4.5 s), margin: the spectral "
        "radius per forcing period, stable below 1). Sampling period: the controller's sampling period with the "
        "plants at 1 ms. Delays are one-way; symmetric means the same delay both ways (round trip 2T). Each cell: "
        "largest stable value by simulation / by the linear method [ms], and below it the margins at the "
        "largest stable and the smallest unstable value (simulation; linear).",
        "",
        "| case | controller | sampling period [ms] | symmetric delay [ms] | forward only [ms] | backward only [ms] |",
        "|---|---|---|---|---|---|",
    ]
    disagreements = []
    for case in CASES:
        for ctrl in CONTROLLERS:
            cells = []
            for kind in KINDS:
                sim = _boundary(boundaries, case, ctrl, kind, "simulation")
                lin = _boundary(boundaries, case, ctrl, kind, "linear")
                cells.append(f"{_side(sim)} / {_side(lin)}<br>{_margins(sim)}; {_margins(lin)}")
                if sim and lin and not _agree(sim, lin):
                    disagreements.append(f"case {case} {ctrl} {kind}: simulation {_side(sim)} ms, linear "
                                         f"{_side(lin)} ms")
            lines.append(f"| {case} | {ctrl} | {' | '.join(cells)} |")
    lines += ["", "Agreement: " + ("the two methods give the same boundary (to the 1 ms resolution) everywhere."
                                   if not disagreements else "they differ at: " + "; ".join(disagreements) +
                                   " (see Disagreements below).")]
    lines += ["", "Cross-check: the simulation's verdict at the two sides of each linear boundary "
              "(stable must go with rho < 1 and unstable with rho > 1).", "",
              "| case | controller | kind | value [ms] | rho (linear) | verdict (simulation, factor) | agree |",
              "|---|---|---|---|---|---|---|"]
    for b in (x for x in boundaries if x.method == "linear"):
        for value, rho in ((b.largest_stable, b.margin_stable), (b.smallest_unstable, b.margin_unstable)):
            if value is None:
                continue
            row = by_key.get(with_multiple(Point(b.case, b.controller, 1e-3), b.kind, round(value / 1e-3)).key, {})
            verdict = row.get("verdict") or "?"
            agree = (verdict == "stable") == (rho is not None and rho < 1) if verdict != "undecided" else "undecided"
            factor = _f(row.get("factor"))
            lines.append(f"| {b.case} | {b.controller} | {b.kind} | {value * 1e3:g} | "
                         f"{'-' if rho is None else f'{rho:.4g}'} | {verdict}"
                         f"{f' ({factor:.3g})' if math.isfinite(factor) else ''} | {agree} |")
    lines += ["", "Largest stable value; the next multiple of 1 ms is unstable.", "",
              f"![boundaries]({figures[-1].name})", "", "## Time-domain transparency", "",
              "Degradation = RMS error / RMS error of the zero-delay run at the smallest step (0.5 ms).", ""]
    for case in CASES:
        lines += [f"![heatmap case {case}]({figures[2 * (case - 1)].name})", ""]
        lines += [f"Case {case}, RMS e_P [m] / RMS e_F [N] (unstable points marked):", "",
                  "| controller | step [ms] | " + " | ".join(f"T = {d * 1e3:g} ms" for d in HEAT_DELAYS) + " |",
                  "|---|---|" + "---|" * len(HEAT_DELAYS)]
        for ctrl in CONTROLLERS:
            p_vals, stable = _metric_grid(case, ctrl, by_key, "rms_eP")
            f_vals, _ = _metric_grid(case, ctrl, by_key, "rms_eF")
            for i, h in enumerate(HEAT_STEPS):
                cells = " | ".join(f"{p_vals[i, j]:.2e} / {f_vals[i, j]:.2e}" if stable[i, j] else "unstable"
                                   for j in range(len(HEAT_DELAYS)))
                lines.append(f"| {ctrl} | {h * 1e3:g} | {cells} |")
        lines.append("")
    lines += ["## Frequency-domain transparency", "",
              "Operator force: the case's mean force plus a multisine of 14 harmonics of 2 pi / 8 s between 2 and "
              "60 rad/s, 5 N amplitude, 30 s runs; estimates from cross-spectra with the excitation over the last "
              "3 whole periods (studies/transparency.py). Per point: the felt stiffness over the ideal "
              "(beta/alpha) k_e, the felt mass and the perceptual error max |Z_t / Z_ideal - 1| over the band "
              "(docs/MODEL.md section 9; below the JND of 15 % the operator could not tell it from the ideal).", "",
              "| case | controller | " + " | ".join(f"h {h * 1e3:g} ms, T {d * 1e3:g} ms" for h, d in BODE) + " |",
              "|---|---|" + "---|" * len(BODE)]
    for case in CASES:
        for ctrl in CONTROLLERS:
            cells = []
            for h, d in BODE:
                row = by_key[Point(case, ctrl, h, delay_fwd=d, delay_bwd=d, excite=True).key]
                cells.append(f"K {_f(row['felt_K_ratio']):.3g}, m {_f(row['felt_m']):.2g} kg, "
                             f"{_f(row['perceptual_error']):.2g}" if row["stable"] == "True" else "unstable")
            lines.append(f"| {case} | {ctrl} | {' | '.join(cells)} |")
    lines += [""] + [f"![bode case {c}]({figures[2 * (c - 1) + 1].name})" for c in CASES] + [""]
    return "\n".join(lines)

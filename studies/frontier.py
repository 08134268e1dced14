"""`teleop frontier`: the transparency-stability frontier of the laws up to 1 s of delay, as
docs/DELAY.md.

For both cases, every law the registry puts in a frontier family (controllers/registry.py
FAMILIES: the paper's four, the delay-robust ones, the same with site observers, the contact
design, model mediation) over symmetric one-way delays DELAYS (constant), and at 100 ms with a random channel (10 ms
jitter, 5 % Gilbert-Elliott loss): per point the stability verdict and its margin
(studies/stability.py), the time-domain measures (RMS e_P, e_F, their delay-aware forms e_P,T,
e_F,T, e_P as a multiple of the delay's lag bound, position drift, the channel's energy) and,
from the same point under the multisine excitation, the frequency-domain ones (the felt mass,
damping and stiffness fitted to Z_t, and the perceptual error max |Z_t / Z_ideal - 1| against
the JND). The headline is T* per law: the largest delay up to which every delay of the grid is
stable and perceptually transparent. Every number is a
co-simulation of the FMUs, run and cached by studies.sweep (resumable, parallel, on Dask with
--scheduler); the time plots at 100 ms are co-simulations too.
"""
from __future__ import annotations

import math
import re
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.registry import DELAY_ROBUST, FRONTIER, LAWS, MODEL_MEDIATED  # noqa: E402
from studies.figures import publish  # noqa: E402
from studies.sweep import ENERGY_TOLERANCE, Point, read_points, run_sweep  # noqa: E402
from studies.transparency import JND  # noqa: E402

CASES = (1, 2)
CONTROLLERS = FRONTIER
DELAYS = (0.0, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3, 100e-3, 200e-3, 500e-3, 1.0)
RANDOM_DELAY = 0.1
# 10 ms jitter (FIFO) and Gilbert-Elliott loss: long-run 5 % (bad state 1/20 of the time, bursts of
# 1/0.19 = 5.3 packets on average, everything lost in the bad state), seeded
RANDOM_CHANNEL = (("jitter", 0.01), ("loss_model", "gilbert-elliott"), ("ge_p_gb", 0.01), ("ge_p_bg", 0.19),
                  ("seed", 1))
TIME_PLOT_DELAY = 0.1


def points(cases=CASES, controllers=CONTROLLERS, delays=DELAYS, random: bool = True) -> list[Point]:
    out = []
    for case in cases:
        for ctrl in controllers:
            for d in delays:
                out += [Point(case, ctrl, delay_fwd=d, delay_bwd=d), Point(case, ctrl, delay_fwd=d, delay_bwd=d,
                                                                           excite=True)]
            if random:
                out += [Point(case, ctrl, delay_fwd=RANDOM_DELAY, delay_bwd=RANDOM_DELAY, channel=RANDOM_CHANNEL),
                        Point(case, ctrl, delay_fwd=RANDOM_DELAY, delay_bwd=RANDOM_DELAY, channel=RANDOM_CHANNEL,
                              excite=True)]
    return out


def _f(x) -> float:
    return math.nan if x in (None, "", "nan") else float(x)


def run_frontier(out: Path, workers=None, scheduler=None, progress=True, docs: Path | None = None,
                 cases=CASES, controllers=CONTROLLERS, delays=DELAYS, random: bool = True, jnd: float = JND) -> dict:
    out = Path(out)
    started = time.perf_counter()
    wanted = points(cases, controllers, delays, random)
    known = {r["key"] for r in read_points(out / "points.csv")}
    cached = sum(p.key in known for p in wanted)
    rows = {r["key"]: r for r in run_sweep(wanted, out, workers, scheduler, progress)}
    table = {(p.case, p.controller, p.delay_fwd, bool(p.channel), p.excite): rows[p.key] for p in wanted}
    absolute = absolute_stabilities(out, table, cases, controllers, delays, workers, progress)
    figures = [frontier_plot(table, cases, controllers, delays, out / "frontier.png", jnd)]
    for case in cases:
        figures.append(time_plots(case, [c for c in controllers if c in DELAY_ROBUST + MODEL_MEDIATED] or list(controllers)[:3],
                                  out / f"time_case{case}_{int(TIME_PLOT_DELAY * 1e3)}ms"))
    text = markdown(table, cases, controllers, delays, random, figures, len(wanted), jnd, absolute)
    publish(text, "DELAY.md", figures, out, docs)
    # the machine's timings go to the caller (the command line prints them), not into the docs
    return {"table": table, "figures": figures, "points": len(wanted), "cached": cached, "absolute": absolute,
            "worker_seconds": _point_seconds(table), "wall_seconds": time.perf_counter() - started,
            "t_star": {(c, k): perceptually_transparent_up_to(table, c, k, delays, jnd) for c in cases
                       for k in controllers}}


def stable(row) -> bool:
    return row.get("stable") == "True"


def perceptually_transparent(row: dict, excited: dict, jnd: float) -> bool:
    """Stable, and what the operator feels within the JND of the ideal over the whole band."""
    return stable(row) and _f(excited.get("perceptual_error")) <= jnd


def perceptually_transparent_up_to(table, case, ctrl, delays, jnd: float = JND) -> float | None:
    """T*: the largest delay of the grid up to which every delay is perceptually transparent
    (None: not even the first)."""
    best = None
    for d in delays:
        if not perceptually_transparent(table[(case, ctrl, d, False, False)], table[(case, ctrl, d, False, True)],
                                        jnd):
            break
        best = d
    return best


def frontier_plot(table, cases, controllers, delays, path: Path, jnd: float = JND) -> Path:
    """Felt stiffness (over the ideal) and felt mass against the round-trip delay, per law: the
    JND band around the ideal stiffness, unstable points marked at the axis."""
    fig, axes = plt.subplots(2, len(cases), figsize=(6.5 * len(cases), 8.0), squeeze=False)
    for col, case in enumerate(cases):
        k_ax, m_ax = axes[0, col], axes[1, col]
        k_ax.axhspan(1 - jnd, 1 + jnd, color="tab:green", alpha=0.12, label=f"JND +-{jnd:.0%}")
        for ctrl in controllers:
            color, marker = LAWS[ctrl].marker
            xs, ks, ms, xu = [], [], [], []
            for d in delays:
                row, ex = table[(case, ctrl, d, False, False)], table[(case, ctrl, d, False, True)]
                rt = max(2 * d, 1e-3)              # round trip; 0 drawn at 1 ms on the log axis
                if stable(row) and math.isfinite(_f(ex.get("felt_K_ratio"))):
                    xs.append(rt)
                    ks.append(_f(ex["felt_K_ratio"]))
                    ms.append(max(abs(_f(ex["felt_m"])), 1e-3))
                else:
                    xu.append(rt)
            k_ax.plot(xs, ks, marker=marker, color=color, label=ctrl, linewidth=1.2)
            m_ax.plot(xs, ms, marker=marker, color=color, label=ctrl, linewidth=1.2)
            if xu:
                k_ax.scatter(xu, [-0.45] * len(xu), marker="x", color=color, s=24, clip_on=False)
        k_ax.set_xscale("log")
        k_ax.set_ylim(-0.5, 2.0)
        k_ax.set_ylabel("felt stiffness K / ideal (beta/alpha) k_e")
        k_ax.text(1.1e-3, -0.38, "x: unstable (or undecided)", fontsize=7, color="gray")
        m_ax.set_xscale("log")
        m_ax.set_yscale("log")
        m_ax.set_ylim(bottom=5e-4)      # below the 1 g floor; also an axis when no point is stable
        m_ax.set_ylabel("|felt mass| [kg] (ideal 0; floor 1 g)")
        for ax in (k_ax, m_ax):
            ax.set_xlabel("round-trip delay 2T [s] (0 drawn at 1 ms)")
            ax.grid(True, which="both", alpha=0.3)
        k_ax.set_title(f"Case {case}")
        k_ax.legend(fontsize=7, ncol=2, loc="upper right")
    fig.suptitle("What the operator feels against round-trip delay (stable points only)")
    fig.tight_layout()
    fig.savefig(path, dpi=95)
    plt.close(fig)
    return path


def time_plots(case: int, controllers, stem: Path) -> Path:
    """Positions and forces of each law at TIME_PLOT_DELAY, co-simulations of the FMUs."""
    from orchestrator.results import read_results
    from orchestrator.run import run_system
    from studies.system import configure
    fig, axes = plt.subplots(3, len(controllers), figsize=(4.6 * len(controllers), 7.5), squeeze=False, sharex=True)
    for col, ctrl in enumerate(controllers):
        folder = stem.parent / f"{stem.name}_{ctrl}"
        system = configure(case=case, controller=ctrl, delay=TIME_PLOT_DELAY, t_end=10.0)
        result = run_system(system, folder, progress=False, plot=False)
        data = read_results(folder / "results.csv")
        t = data["time"]
        axes[0, col].plot(t, data["master.x"], label="x_m")
        axes[0, col].plot(t, data["slave.x"], label="x_s", linestyle="--")
        axes[1, col].plot(t, data["operator.f"], label="f_h")
        axes[1, col].plot(t, data["minus_beta_f_e"], label="-beta f_e", linestyle="--")
        if "channel_energy" in data:
            axes[2, col].plot(t, data["channel_energy"], color="tab:olive")
        axes[0, col].set_title(f"{ctrl} ({result.status})", fontsize=10)
        axes[0, col].set_ylabel("position [m]")
        axes[1, col].set_ylabel("force [N]")
        axes[2, col].set_ylabel("energy in the channel [J]")
        axes[2, col].set_xlabel("t [s]")
        for ax in axes[:, col]:
            ax.grid(True, alpha=0.3)
        axes[0, col].legend(fontsize=7)
        axes[1, col].legend(fontsize=7)
    fig.suptitle(f"Case {case}, {TIME_PLOT_DELAY * 1e3:g} ms one-way delay both ways")
    fig.tight_layout()
    path = stem.with_suffix(".png")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _cell(row, key, fmt="{:.3g}") -> str:
    value = _f(row.get(key))
    return "" if not math.isfinite(value) else fmt.format(value)


def _verdict(row) -> str:
    if row.get("status") == "failed":
        return "failed"
    verdict = row.get("verdict") or "?"
    factor = _f(row.get("factor"))
    return verdict + (f" ({factor:.3g})" if math.isfinite(factor) else "")


def _ms(delay) -> str:
    return "none" if delay is None else f"{delay * 1e3:g} ms"


def absolute_stabilities(out: Path, table: dict, cases, controllers, delays, workers=None,
                         progress: bool = True) -> dict:
    """(case, law, delay) -> Llewellyn's frequency conditions (studies.transparency.llewellyn) for
    every stable constant-channel point of a law that is linear about its operating point: the
    hybrid matrix from the point's operator-excited run (the port responses in its spectra) and
    one environment-excited run (studies.hybrid.environment_column; cached beside the spectra as
    <key>.environment.npz), or {"status": ...} when that run did not complete."""
    from studies.hybrid import environment_column
    from studies.runs import run_tasks
    from studies.transparency import hybrid_of, llewellyn
    folder = Path(out) / "spectra"
    wanted = {(c, k, d): table[(c, k, d, False, True)]["key"] for c in cases for k in controllers if LAWS[k].linear
              for d in delays if stable(table[(c, k, d, False, False)])
              and (folder / f"{table[(c, k, d, False, True)]['key']}.npz").exists()}
    missing = [p for p, key in wanted.items() if not (folder / f"{key}.environment.npz").exists()]
    for point, column in zip(missing, run_tasks(environment_column, missing, workers, progress and bool(missing),
                                                desc="environment-excited runs")):
        np.savez(folder / f"{wanted[point]}.environment.npz", **{k: np.asarray(v) for k, v in column.items()
                                                                  if k != "error"})
    found = {}
    for point, key in wanted.items():
        with np.load(folder / f"{key}.environment.npz") as env, np.load(folder / f"{key}.npz") as op:
            if "status" in env.files:
                found[point] = {"status": str(env["status"])}
                continue
            operator = {name[len("port_"):]: op[name] for name in op.files if name.startswith("port_")}
            found[point] = llewellyn(hybrid_of(operator, {name: env[name] for name in env.files}))
    return found


def markdown(table, cases, controllers, delays, random, figures, n_points, jnd: float = JND,
             absolute: dict | None = None) -> str:
    absolute = absolute or {}
    lines = [
        "# Delay: the transparency-stability frontier up to 1 s",
        "",
        f"Generated by `teleop frontier --docs` ({n_points} points); do not edit by hand. Every number is a "
        "co-simulation of the FMUs (Gauss-Seidel, 1 ms steps; a two-site law's parts at "
        "their sites, a central law at the master's), judged by the stability verdict of docs/STUDY.md (the "
        "decay of the part of the errors that does not repeat with the forcing; a run over a random channel "
        "must keep that part bounded and its constant-delay twin must be stable). The laws' equations are in "
        "docs/MODEL.md, sections 3 and 4; the measures' definitions in its section on transparency.",
        "",
        f"## Perceptually transparent up to T*",
        "",
        f"T*: the largest one-way delay of the grid up to which every delay is stable and felt within the "
        f"just-noticeable difference (max over the excited band of |Z_t / Z_ideal - 1| <= {jnd:.0%}).",
        "",
        "| controller | " + " | ".join(f"Case {c} T*" for c in cases) + " |",
        "|---|" + "---|" * len(cases),
    ]
    for ctrl in controllers:
        lines.append(f"| {ctrl} | " + " | ".join(_ms(perceptually_transparent_up_to(table, c, ctrl, delays, jnd))
                                                 for c in cases) + " |")
    lines += [""] + picks(table, cases, controllers, delays, jnd)
    lines += [
        "",
        "Measures: **verdict (factor)**: stable / unstable / undecided with the contraction factor per forcing "
        "period of the non-periodic error (below 1: decaying; the margin); **RMS e_P, e_F** over the first "
        "8 s (Case I) or 12 s (Case II); **e_P / lag**: RMS e_P over the lag bound, the RMS of "
        "x_m(t) - x_m(t - T) that a slave following the master exactly T late still shows (1: as good as the "
        "delay allows); **e_P,T, e_F,T**: the delay-aware errors x_m(t - T) - alpha x_s(t) and "
        "f_h(t) + beta f_e(t - T); **drift**: mean e_P over the last forcing period; **felt m, B, K**: the "
        "least-squares fit of Z_t(jw) ~ m jw + B + K / (jw) over the excited band (2-60 rad/s), B and K with "
        "their ratios to the ideal (beta/alpha) b_e, (beta/alpha) k_e (the ideal's mass is 0), fit residual in "
        f"brackets when above 10 %; **perceptual**: max over the band of |Z_t / Z_ideal - 1| (below the JND "
        f"{jnd:.0%}: the operator could not tell it from the ideal); **energy per period**: the change of the "
        "energy held by the channel over the last forcing period (two-site laws: the work both ends' held "
        "forces did on their ports; negative: the channel generates that much energy every period, flagged !, "
        f"unless it lies above -{ENERGY_TOLERANCE:g} max(1 J, largest |energy|): round-off). Central laws have "
        "no channel port: n/a. **passivity controllers acting**: the share of the samples in the metrics "
        "window at which a passivity controller (tdpa, four-channel) takes force or velocity away; n/a for "
        "the laws without. **absolute stability**: Llewellyn's frequency conditions (Re h11 >= 0, "
        "Re h22 >= 0, eta >= 1 over the excited band) on the hybrid matrix identified from the point's "
        "excited run and a second one excited at the environment (docs/MODEL.md, section on transparency; "
        "the pole conditions are not checked); n/a for the laws that are not linear about their operating "
        "point (" + "; ".join(f"{k}: {LAWS[k].nonlinearity}" for k in controllers if not LAWS[k].linear) +
        "), which no hybrid matrix stands for. The frequency-domain columns are left empty where "
        "the plain run is not stable.",
        "",
        f"![frontier]({figures[0].name})",
        "",
    ]
    for case in cases:
        lines += [f"## Case {case}", "",
                  "| controller | one-way delay | verdict (factor) | RMS e_P [m] | e_P / lag | RMS e_P,T [m] | "
                  "RMS e_F [N] | RMS e_F,T [N] | drift [m] | felt m [kg] | felt B [N s/m] (ratio) | "
                  "felt K [N/m] (ratio) | perceptual | absolute stability | energy per period [J] | "
                  "passivity controllers acting |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for ctrl in controllers:
            settings = [(d, False) for d in delays] + ([(RANDOM_DELAY, True)] if random else [])
            for d, rnd in settings:
                row, ex = table[(case, ctrl, d, rnd, False)], table[(case, ctrl, d, rnd, True)]
                label = f"{d * 1e3:g} ms" + (" + jitter, loss" if rnd else "")
                felt = _felt_cells(ex) if stable(row) else ["", "", "", ""]
                energy = _cell(row, "energy_per_period")
                if energy and row.get("energy_generated") == "True":
                    energy += " !"
                lines.append(f"| {ctrl} | {label} | {_verdict(row)} | {_cell(row, 'rms_eP')} | "
                             f"{_cell(row, 'eP_over_lag')} | {_cell(row, 'rms_eP_T')} | {_cell(row, 'rms_eF')} | "
                             f"{_cell(row, 'rms_eF_T')} | {_cell(row, 'drift')} | " + " | ".join(felt) +
                             f" | {_absolute_cell(ctrl, None if rnd else absolute.get((case, ctrl, d)))} "
                             f"| {energy or 'n/a'} | {_share(row)} |")
        lines += ["", f"![time plots case {case}]({figures[case].name if len(figures) > case else ''})", ""]
    lines += findings(table, cases, controllers, delays, random)
    return "\n".join(lines) + "\n"


def _share(row: dict) -> str:
    share = _f(row.get("pc_share"))
    return "n/a" if not math.isfinite(share) else f"{share:.1%}"


def _absolute_cell(controller: str, verdict: dict | None) -> str:
    if not LAWS[controller].linear:
        return "n/a"
    if verdict is None:
        return ""
    if "status" in verdict:
        return f"environment-excited run {verdict['status']}"
    if verdict["frequency_conditions"]:
        return f"holds (min eta {verdict['eta_min']:.3g})"
    failing = [f"{label} {_below(verdict[key], bound)}" for label, key, bound in (("min eta", "eta_min", 1.0),
                                                                                 ("min Re h11", "re_h11_min", 0.0),
                                                                                 ("min Re h22", "re_h22_min", 0.0))
               if verdict[key] < bound]
    return "fails: " + ", ".join(failing)


def _below(value: float, bound: float) -> str:
    """A value that fails its bound, never printed as the bound itself (0.99996 as 1 - 4e-05)."""
    text = f"{value:.3g}"
    return f"{bound:g} - {bound - value:.1g}" if float(text) >= bound else text


def _felt_cells(ex: dict) -> list[str]:
    """felt m, B (ratio), K (ratio) [residual], perceptual error: an excited point's cells."""
    residual = _f(ex.get("felt_residual"))
    note = f" [fit {residual:.0%}]" if math.isfinite(residual) and residual > 0.1 else ""
    return [_cell(ex, "felt_m"), f"{_cell(ex, 'felt_B')} ({_cell(ex, 'felt_B_ratio')})",
            f"{_cell(ex, 'felt_K')} ({_cell(ex, 'felt_K_ratio')}){note}", _cell(ex, "perceptual_error")]


def _point_seconds(table) -> float:
    return sum(_f(row.get("wall_time_s")) for row in table.values() if math.isfinite(_f(row.get("wall_time_s"))))


def _verdict_words(row) -> str:
    """A failed point's verdict in a few words (its kind of instability)."""
    verdict, reason = row.get("verdict") or "?", row.get("reason") or ""
    sub = re.search(r"with (\d+) times the forcing period", reason)
    if sub:
        return f"{verdict}: a sustained oscillation of {sub.group(1)} forcing periods"
    if "sustained oscillation" in reason:
        return f"{verdict}: a sustained oscillation"
    return verdict


def picks(table, cases, controllers, delays, jnd: float = JND) -> list[str]:
    """Which law for which delay, from the table: the perceptually transparent laws by their T*
    (and what is felt there), then the laws stable at every delay that are felt otherwise."""
    out = ["Which law for which delay (from the tables below):", ""]
    for case in cases:
        t_star = {c: perceptually_transparent_up_to(table, case, c, delays, jnd) for c in controllers}
        parts = []
        for ctrl in sorted((c for c in controllers if t_star[c] is not None), key=lambda c: -t_star[c]):
            ex = table[(case, ctrl, t_star[ctrl], False, True)]
            parts.append(f"up to {_ms(t_star[ctrl])} **{ctrl}** (felt K {_f(ex.get('felt_K_ratio')):.3g} of the "
                         f"ideal, felt mass {abs(_f(ex.get('felt_m'))):.2g} kg at {_ms(t_star[ctrl])})")
        robust = [c for c in controllers if t_star[c] is None or t_star[c] < delays[-1]
                  if all(stable(table[(case, c, d, False, False)]) for d in delays)]
        costs = [f"{c} (felt K {_f(table[(case, c, TIME_PLOT_DELAY, False, True)].get('felt_K_ratio')):.2g} of the "
                 f"ideal at {_ms(TIME_PLOT_DELAY)})" for c in robust if TIME_PLOT_DELAY in delays]
        text = "; ".join(parts) or "no law is perceptually transparent at any delay of the grid"
        if costs:
            text += "; stable at every delay but not felt as the environment: " + ", ".join(costs)
        out.append(f"- Case {case}: {text}.")
    if "mmt" in controllers:
        out += ["", "mmt renders a spring-damper estimated at the slave: it needs an environment that model fits "
                "and the operator's model (docs/LIMITS.md)."]
    return out


def findings(table, cases, controllers, delays, random) -> list[str]:
    out = ["## Findings", ""]
    for case in cases:
        for ctrl in controllers:
            stable_delays = [d for d in delays if stable(table[(case, ctrl, d, False, False)])]
            bad = [d for d in delays if d not in stable_delays]
            if not bad:
                text = f"stable at every delay up to {delays[-1] * 1e3:g} ms"
            elif not stable_delays:
                text = "not stable even without delay"
            elif max(stable_delays) < bad[0]:
                text = f"stable up to {max(stable_delays) * 1e3:g} ms, not at {bad[0] * 1e3:g} ms"
            else:
                text = f"stable at every delay up to {delays[-1] * 1e3:g} ms except " + ", ".join(
                    f"{d * 1e3:g} ms ({_verdict_words(table[(case, ctrl, d, False, False)])})" for d in bad)
            if random:
                text += f"; with jitter and loss at {RANDOM_DELAY * 1e3:g} ms: " \
                        f"{table[(case, ctrl, RANDOM_DELAY, True, False)].get('verdict') or '?'}"
            generated = [d for d in delays if table[(case, ctrl, d, False, False)].get("energy_generated") == "True"]
            if generated:
                most = min(_f(table[(case, ctrl, d, False, False)]["energy_per_period"]) for d in generated)
                text += (f"; its channel generated energy at {', '.join(f'{d * 1e3:g}' for d in generated)} ms "
                         f"(up to {-most:.3g} J per forcing period)")
            out.append(f"- Case {case}, **{ctrl}**: {text}.")
        out.append("")
    out += ["The delayed springs of pd-damping are not a passive channel (section 4.4 of docs/MODEL.md). Energy "
            "is counted from 0 at the start; in Case I the springs start stretched (x_s(0) = 0.01 m) and release "
            "K_m e_P(0)^2 / 2 = 0.02 J once, which the per-period change no longer counts as generation.", "",
            "The four-channel law's passivity layer lends each port a credit E_c (section 4.8 of docs/MODEL.md): "
            "the channel never holds less than -2 E_c, but within that bound it may give up energy over several "
            "periods, which the per-period change shows as generation. From 20 ms on in Case II the four channels "
            "generate energy: the channel spends its credit (over the first 10-20 s at 20 ms), then the passivity "
            "controllers act on 5-50 % of the samples and hold a bounded oscillation that does not settle onto the "
            "forcing period (undecided or unstable by the verdict; bounded over 120 s at 20, 50 and 100 ms in the "
            "reference loop): the layer bounds the energy, it does not make the loop converge.", ""]
    return out

"""`teleop transparency`: each law's hybrid matrix, Z-width and absolute stability, identified
by co-simulation, with its felt mass, damping and stiffness; docs/TRANSPARENCY.md with --docs.

Use: `run_transparency(out, cases, controllers, delays, workers)`; per (case, law, one-way
delay) two co-simulations of the FMUs at the case's operating point, one with the operator's
force and one with the environment's carrying the same multisine (studies.sweep.EXCITATION),
give H per excited frequency (studies.transparency.hybrid_of). T* per law is
`teleop frontier`'s (docs/DELAY.md): it needs the whole delay grid.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.registry import LAWS  # noqa: E402
from studies.figures import publish  # noqa: E402
from studies.sweep import EXCITATION, EXCITE_T_END, excitation_sets  # noqa: E402

CASES = (1, 2)
DELAYS = (0.0, 0.01, 0.1)
SIDES = ("operator", "environment")
# the central-difference step in an exogenous force [N] for the linearised H (times max(1, |offset|))
EPS_FORCE = 1e-3
# Llewellyn's conditions on the linearised H: this many frequencies from DENSE_FROM rad/s to Nyquist
DENSE_FROM, DENSE_POINTS = 0.1, 200
KEEP = ("time", "master.x", "master.xd", "slave.x", "slave.xd", "operator.f", "environment.f")


def environment_sets(case: int) -> tuple[str, ...]:
    """The environment's exogenous force carries the multisine (its own offset, 0 in both cases);
    the operator pushes with the excitation's mean force, so the operating point is the
    operator-excited run's."""
    from studies.system import case_constants
    e = EXCITATION
    return ("operator.fr_profile=constant", f"operator.fr_offset={case_constants(case).excitation_offset}",
            "environment.fr_profile=multisine", "environment.fr_offset=0.0",
            f"environment.fr_amplitude={e['amplitude']}", f"environment.fr_omega={e['omega']}",
            f"environment.fr_omega_end={e['omega_end']}", f"environment.fr_count={e['count']}",
            f"environment.fr_base_period={e['base_period']}")


def experiment(case: int, controller: str, delay: float, side: str, sets: tuple[str, ...] = ()) -> dict:
    """Worker: one excited co-simulation. Its series (KEEP), status and the start values the
    identification needs."""
    from orchestrator.run import Simulation
    from studies.system import configure
    excite = excitation_sets(case) if side == "operator" else environment_sets(case)
    system = configure(case=case, controller=controller, delay=delay, t_end=EXCITE_T_END, sets=sets + excite)
    run = Simulation(system, None, progress=False, plot=False, keep=KEEP)
    status = run.advance(EXCITE_T_END)
    data = run.series()
    run.finish()
    return {"status": status, "series": {k: np.asarray(v) for k, v in data.items()},
            "start": {c.name: dict(c.start) for c in system.components
                      if c.name in ("operator", "environment", "controller")}}


def environment_column(case: int, controller: str, delay: float) -> dict:
    """Worker: the environment-excited column of the hybrid matrix at a point (port responses,
    studies.transparency.port_responses), or {"status": ...} when its run did not complete."""
    from studies.transparency import excitation_spec, port_responses
    run = experiment(case, controller, delay, "environment")
    if run["status"] != "completed":
        return {"status": run["status"]}
    return port_responses(run["series"], excitation_spec(run["start"]["environment"]))


def identify_point(operator_run: dict, environment_run: dict) -> dict:
    """H, Z-width, Llewellyn's frequency conditions and the felt impedance of one point."""
    from studies.transparency import excitation_spec, hybrid_of, identify, llewellyn, port_responses, z_width
    start = operator_run["start"]
    env, ctrl = start["environment"], start["controller"]
    felt = identify(operator_run["series"], start["operator"], env["b"], env["k"], ctrl["alpha"], ctrl["beta"])
    h = hybrid_of(felt.pop("ports"), port_responses(environment_run["series"],
                                                     excitation_spec(environment_run["start"]["environment"])))
    free, wall = z_width(h)
    return {"h": h, "z_free": free, "z_wall": wall, "llewellyn": llewellyn(h), "felt": felt}


def linearised_hybrid(case: int, controller: str, delay: float, omega, sets: tuple[str, ...] = ()) -> dict:
    """H at the frequencies `omega` exactly from the linearised co-simulation (reference/linear.py)
    about the excited runs' operating point: the equilibrium with the operator's mean force and no
    environment force. That needs constant inputs (Case I; Case II's disturbances make its
    linearisation periodic in time, with no single H) and every component at the base step h.
    About the equilibrium x*, one round is x_k+1 = A x_k + b r(t_k+1) + d r'(t_k+1) per exogenous
    force r (the operator's, the environment's: it enters the row it is published in, and the
    paper's laws also read its derivative, f_r_dot): A is the analysis's one-round monodromy, b and
    d central differences of one round in r's value and in its derivative. For r = e^(jwt) a port
    signal c x_k (a velocity: l (z - 1) / h times q's, the step's mean as in held_ports) responds
    with c (zI - A)^-1 (b + jw d) z at z = e^(jwh): per side one column of port responses, and
    H = Y X^-1 (studies.transparency.hybrid_from_columns). Returns omega, h11..h22, the
    equilibrium's stability and the loop's spectral radius per step."""
    from reference.linear import analyse
    from reference.loop import Loop
    from studies.system import case_constants, configure
    from studies.transparency import hybrid_from_columns
    constants = case_constants(case)
    offsets = {"operator": constants.excitation_offset, "environment": 0.0}
    forces = tuple(f"{side}.fr_{k}={v}" for side, f in offsets.items()
                   for k, v in (("profile", "constant"), ("offset", f)))
    loop = Loop(configure(case=case, controller=controller, delay=delay, sets=sets + forces))
    a = analyse(loop.system, constants.period, constants.settle_after, loop=loop)
    if a.kind != "equilibrium":
        raise ValueError(f"case {case} {controller}: periodic inputs (a periodic orbit): the linearisation is "
                         "periodic in time and has no single H")
    if a.grid_rounds != 1:
        raise ValueError(f"case {case} {controller}: a component steps every {a.grid_rounds} base steps: the "
                         "linearised loop repeats only over that many, with no single H at the base step")
    A, eye = a.monodromy * np.exp(a.log_scale), np.eye(loop.size)
    w = np.asarray(omega, dtype=float)
    z = np.exp(1j * w * loop.h)
    ports = {"F_h": ("operator.f", np.ones_like(z)), "V_h": ("master.q", loop.teleop.master.params.l * (z - 1) / loop.h),
             "V_s": ("slave.q", loop.teleop.slave.params.l * (z - 1) / loop.h), "F_e": ("environment.f", -np.ones_like(z))}
    columns = []
    for side, offset in offsets.items():
        contact = next(c.model for c in loop.comps if c.name == side)

        def round_with(value: float, derivative: float) -> np.ndarray:
            contact.value, contact.derivative = (lambda t: offset + value), (lambda t: derivative)
            return loop.step(a.start_round, a.x)

        eps = EPS_FORCE * max(1.0, abs(offset))
        try:
            b = (round_with(eps, 0.0) - round_with(-eps, 0.0)) / (2 * eps)
            d = (round_with(0.0, eps) - round_with(0.0, -eps)) / (2 * eps)
        finally:
            contact.value, contact.derivative = contact.scalar
        x = np.stack([np.linalg.solve(zi * eye - A, (b + 1j * wi * d) * zi) for zi, wi in zip(z, w)])
        columns.append({port: factor * x[:, loop.slot(column)] for port, (column, factor) in ports.items()})
    return {"omega": w, **hybrid_from_columns(*columns), "stable": a.stable, "rho_step": a.rho_step}


def linear_point(case: int, controller: str, delay: float, point: dict) -> dict:
    """The linearised H of a point where it applies (a law linear about its operating point that
    the linearised loop handles, about an equilibrium): at the identified frequencies, its
    difference from the identified H (studies.transparency.hybrid_difference, scale |Z_ideal|),
    and Llewellyn's frequency conditions on DENSE_POINTS frequencies up to the Nyquist frequency.
    Else the reason it does not."""
    from reference.loop import UnsupportedSystem
    from studies.transparency import hybrid_difference, llewellyn
    if not LAWS[controller].linear:
        return {"reason": LAWS[controller].nonlinearity}
    from studies.system import configure
    step = configure(case=case, controller=controller, delay=delay).step
    dense = np.geomspace(DENSE_FROM, 0.999 * math.pi / step, DENSE_POINTS)
    w = point["h"]["omega"] if "h" in point else np.zeros(0)
    try:
        both = linearised_hybrid(case, controller, delay, np.concatenate([w, dense]))
    except (UnsupportedSystem, ValueError) as err:
        return {"reason": str(err).split(": ", 1)[-1]}
    except RuntimeError as err:        # reference.linear: the loop runs away from any steady state
        if "diverged" not in str(err):
            raise
        return {"reason": "unstable: the linearised loop diverges"}
    if not both["stable"]:
        return {"reason": f"unstable about its equilibrium ({both['rho_step']:.6g} per step)"}
    exact, at_w = ({n: v[part] if isinstance(v, np.ndarray) else v for n, v in both.items()}
                   for part in (slice(len(w), None), slice(0, len(w))))
    out = {"h_dense": exact, "llewellyn": llewellyn(exact), "stable": exact["stable"]}
    if "h" in point:
        out["difference"] = hybrid_difference(at_w, point["h"], np.abs(point["felt"]["z_ideal"]))
    return out


def run_transparency(out: Path, cases=CASES, controllers=tuple(LAWS), delays=DELAYS, workers=None,
                     progress: bool = True, docs: Path | None = None) -> dict:
    from studies.runs import run_tasks
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in controllers:
        if name not in LAWS:
            raise ValueError(f"controller = {name!r}: expected one of {', '.join(LAWS)}")
    tasks = [(c, k, d, side) for c in cases for k in controllers for d in delays for side in SIDES]
    runs = dict(zip(tasks, run_tasks(experiment, tasks, workers, progress, desc="excited co-simulations")))
    points = {}
    for c in cases:
        for k in controllers:
            for d in delays:
                pair = runs[(c, k, d, "operator")], runs[(c, k, d, "environment")]
                ok = all(r["status"] == "completed" for r in pair)
                points[(c, k, d)] = identify_point(*pair) if ok else {"status": [r["status"] for r in pair]}
                points[(c, k, d)]["linear"] = linear_point(c, k, d, points[(c, k, d)])
    _write_csv(points, out / "hybrid.csv")
    figures = [f for c in cases for f in (bode_plot(points, c, controllers, delays, out / f"hybrid_case{c}.png"),
                                          z_width_plot(points, c, controllers, delays, out / f"zwidth_case{c}.png"),
                                          eta_plot(points, c, controllers, delays, out / f"eta_case{c}.png"))]
    publish(markdown(points, cases, controllers, delays, figures), "TRANSPARENCY.md", figures, out, docs)
    return points


def _write_csv(points: dict, path: Path) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["case", "controller", "delay", "omega"] +
                        [f"{n}_{part}" for n in ("h11", "h12", "h21", "h22") for part in ("re", "im")] + ["eta"])
        for (c, k, d), p in points.items():
            if "h" not in p:
                continue
            h = p["h"]
            for i, w in enumerate(h["omega"]):
                writer.writerow([c, k, d, repr(float(w))] + [repr(float(getattr(h[n][i], part)))
                                                             for n in ("h11", "h12", "h21", "h22")
                                                             for part in ("real", "imag")]
                                + [repr(float(p["llewellyn"]["eta"][i]))])


def _style(controller: str):
    return LAWS[controller].marker


def _identified(points, case, controllers, delay):
    return [(k, points[(case, k, delay)]) for k in controllers if "h" in points[(case, k, delay)]]


def bode_plot(points, case, controllers, delays, path: Path) -> Path:
    """|h_ij| and arg h_ij against frequency, per law, at the first delay of the list."""
    fig, axes = plt.subplots(4, 2, figsize=(11, 12), sharex=True)
    for k, p in _identified(points, case, controllers, delays[0]):
        color, marker = _style(k)
        w = p["h"]["omega"]
        for row, name in enumerate(("h11", "h12", "h21", "h22")):
            axes[row, 0].loglog(w, np.abs(p["h"][name]), marker=marker, color=color, label=k, markersize=3)
            axes[row, 1].semilogx(w, np.degrees(np.angle(p["h"][name])), marker=marker, color=color, markersize=3)
    units = {"h11": "N s/m", "h12": "-", "h21": "-", "h22": "m/(N s)"}
    for row, name in enumerate(("h11", "h12", "h21", "h22")):
        axes[row, 0].set_ylabel(f"|{name}| [{units[name]}]")
        axes[row, 1].set_ylabel(f"arg {name} [deg]")
        for ax in axes[row]:
            ax.grid(True, which="both", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("w [rad/s]")
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.suptitle(f"Case {case}: hybrid matrix, {delays[0] * 1e3:g} ms one-way delay "
                 "([F_h; -V_s] = H [V_h; F_e]; ideal h11 = h22 = 0, h12 h21 = -beta/alpha)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def z_width_plot(points, case, controllers, delays, path: Path) -> Path:
    """Per delay, the band between |Z_t| at Z_e = 0 and at Z_e -> infinity, per law."""
    fig, axes = plt.subplots(1, len(delays), figsize=(5.2 * len(delays), 4.4), squeeze=False, sharey=True)
    for ax, d in zip(axes[0], delays):
        for k, p in _identified(points, case, controllers, d):
            color, _ = _style(k)
            w = p["h"]["omega"]
            ax.fill_between(w, np.abs(p["z_free"]), np.abs(p["z_wall"]), color=color, alpha=0.15)
            ax.loglog(w, np.abs(p["z_free"]), color=color, label=k)
            ax.loglog(w, np.abs(p["z_wall"]), color=color, linestyle="--")
        ax.set_title(f"{d * 1e3:g} ms one-way")
        ax.set_xlabel("w [rad/s]")
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("|Z_t| [N s/m]: solid Z_e = 0, dashed Z_e -> inf")
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.suptitle(f"Case {case}: Z-width (wide is good: free motion feels free, a wall feels hard)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def eta_plot(points, case, controllers, delays, path: Path) -> Path:
    """Llewellyn's eta(w) per linear law and delay (eta >= 1 with Re h11, Re h22 >= 0: the
    frequency conditions of absolute stability): markers from the identified H over the excited
    band, lines from the linearised loop's up to the Nyquist frequency where it applies."""
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    styles = ("-", "--", ":", "-.")
    for i, d in enumerate(delays):
        for k, p in _identified(points, case, controllers, d):
            if not LAWS[k].linear:
                continue
            color, marker = _style(k)
            ax.semilogx(p["h"]["omega"], p["llewellyn"]["eta"], color=color, linestyle="none", marker=marker,
                        markersize=3)
            exact = p.get("linear", {}).get("h_dense")
            if exact is not None:      # the linearised loop's, up to the Nyquist frequency
                ax.semilogx(exact["omega"], p["linear"]["llewellyn"]["eta"], color=color,
                            linestyle=styles[i % len(styles)], linewidth=0.9, label=f"{k}, {d * 1e3:g} ms")
    ax.axhline(1.0, color="black", linewidth=0.8)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("w [rad/s]")
    ax.set_ylabel("eta(w) (>= 1 needed)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    ax.set_title(f"Case {case}: Llewellyn's eta (markers: identified; lines: linearised loop)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _g(x) -> str:
    return f"{x:.3g}" if isinstance(x, (int, float)) and math.isfinite(x) else ""


def absolute_stability(controller: str, p: dict) -> str:
    if not LAWS[controller].linear:
        return f"n/a: {LAWS[controller].nonlinearity}"
    ll = p["llewellyn"]
    verdict = "holds" if ll["frequency_conditions"] else "fails"
    return (f"{verdict} (min eta {_g(ll['eta_min'])}, min Re h11 {_g(ll['re_h11_min'])}, "
            f"min Re h22 {_g(ll['re_h22_min'])})")


def linearised_cell(controller: str, p: dict) -> str:
    lin = p.get("linear", {})
    if "reason" in lin:
        return f"n/a: {lin['reason']}"
    ll = lin["llewellyn"]
    top = float(lin["h_dense"]["omega"][-1])
    agree = f"differs from the identified by {lin['difference']:.1e}; " if "difference" in lin else ""
    verdict = "holds" if ll["frequency_conditions"] else "fails"
    return (f"{agree}{verdict} to {top:.0f} rad/s (min eta {_g(ll['eta_min'])}, min Re h11 {_g(ll['re_h11_min'])}, "
            f"min Re h22 {_g(ll['re_h22_min'])})")


def _not_identified(statuses) -> str:
    """Why a point has no hybrid matrix: the two runs' outcomes in a few words."""
    if "failed" in statuses:
        return "a run failed"
    return "diverged (not stable)" if set(statuses) & {"diverged", "discarded"} else " / ".join(statuses)


def markdown(points, cases, controllers, delays, figures) -> str:
    lines = [
        "# Transparency: hybrid matrix, Z-width, absolute stability",
        "",
        "Generated by `teleop transparency --docs`; do not edit by hand. Per case, law and one-way delay (both "
        "ways) two co-simulations of the FMUs (Gauss-Seidel, 1 ms steps, 30 s) at the case's operating point: "
        "the operator's force and then the environment's carry the multisine of docs/MODEL.md section 9; the "
        "hybrid matrix [F_h; -V_s] = H [V_h; F_e] follows per excited frequency from the two (section 9, "
        "hybrid matrix). Z-width: Z_t at Z_e = 0 (h11) and at Z_e -> infinity (h11 - h12 h21 / h22). "
        "Absolute stability: Llewellyn's frequency conditions (Re h11 >= 0, Re h22 >= 0, eta >= 1 over the "
        "band); the pole conditions cannot be checked from identified responses, and a law that is not linear "
        "about its operating point (switching, passivity controllers) has no hybrid matrix that holds for "
        "every operator and environment: n/a. The last column: H exactly from the linearised loop about the "
        "equilibrium (Case I; docs/MODEL.md section 9), its largest difference from the identified H relative "
        "to the largest entry (h11 and h22 scaled by |Z_ideal|), and Llewellyn's frequency conditions on it up to "
        "the Nyquist frequency; n/a with the reason where it does not apply. T* per law is in docs/DELAY.md.",
        "",
    ]
    for case in cases:
        lines += [f"## Case {case}", "",
                  "| controller | one-way delay | felt m [kg] | felt B [N s/m] (ratio) | felt K [N/m] (ratio) | "
                  "perceptual | \\|h11\\| at 2 rad/s | \\|h12 h21\\| at 2 rad/s | absolute stability | "
                  "linearised loop: H, absolute stability |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for k in controllers:
            for d in delays:
                p = points[(case, k, d)]
                if "h" not in p:
                    lines.append(f"| {k} | {d * 1e3:g} ms | {_not_identified(p['status'])} | | | | | | | "
                                 f"{linearised_cell(k, p)} |")
                    continue
                f, h = p["felt"], p["h"]
                lines.append(f"| {k} | {d * 1e3:g} ms | {_g(f['felt_m'])} | {_g(f['felt_B'])} "
                             f"({_g(f['felt_B_ratio'])}) | {_g(f['felt_K'])} ({_g(f['felt_K_ratio'])}) | "
                             f"{_g(f['perceptual_error'])} | {_g(float(abs(h['h11'][0])))} | "
                             f"{_g(float(abs(h['h12'][0] * h['h21'][0])))} | {absolute_stability(k, p)} | "
                             f"{linearised_cell(k, p)} |")
        names = [f.name for f in figures if f.stem.endswith(f"case{case}")]
        lines += [""] + [f"![{n}]({n})" for n in names] + [""]
    return "\n".join(lines) + "\n"

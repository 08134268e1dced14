"""`teleop`: the orchestrator's commands for teleoperation systems, plus the studies built on them.

The orchestrator's own CLI (`python -m orchestrator`) knows nothing of robots; this one puts
the teleoperation choices on the same commands (`--case`, `--controller` from the registry,
`--placement`, `--controller-step`, shipped scenario names, FMUs by name in build/fmus) and
adds the studies (`paper`, `sweep`, `boundaries`, `study`).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from controllers.registry import LAWS, PAPER
from orchestrator import cli as base
from studies.system import DEFAULT_FMU_DIR, SCENARIO_DIR, configure
from studies.transparency import JND

DOCS = Path(__file__).resolve().parent.parent / "docs"
# what `teleop run` prints (then summary.json has everything)
SUMMARY_KEYS = ("case", "controller", "step", "controller_step", "delay_fwd", "delay_bwd", "coupling", "t_end",
                "n_steps", "rms_eP", "rms_eF", "max_abs_eP", "max_abs_eF", "final_abs_eP", "final_abs_eF",
                "diverged", "wall_time_s")


def system_arguments(p: argparse.ArgumentParser) -> None:
    base.system_arguments(p, required=False)
    p.add_argument("--case", type=int, choices=(1, 2), help="the paper's simulation case")
    p.add_argument("--controller", choices=tuple(LAWS), help="bilateral controller (default: the scenario's)")
    p.add_argument("--placement", choices=("local", "remote"), help="site of a central controller (default: local)")
    p.add_argument("--controller-step", type=float, help="controller sampling period, a multiple of the step [s]")


def configure_system(args):
    if args.system is None and args.case is None:
        raise base.UsageError("give a scenario file (or a shipped scenario name) or --case N")
    return configure(args.system, args.case, args.controller, args.placement, args.controller_step,
                     **base.generic_options(args))


def cmd_list(args) -> int:
    print("scenarios:")
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        head = next((line.lstrip("# ").strip() for line in path.read_text().splitlines() if line.startswith("#")), "")
        print(f"  {path.stem:12s} {head}")
    print("controllers (--controller):")
    for entry in LAWS.values():
        parts = "local + remote parts" if entry.two_site else "central"
        print(f"  {entry.name:12s} {entry.title} [{parts}]")
    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else DEFAULT_FMU_DIR
    print(f"FMUs in {fmu_dir}:")
    from fmpy import read_model_description
    fmus = sorted(fmu_dir.glob("*.fmu"))
    for path in fmus:
        md = read_model_description(str(path))
        print(f"  {path.name:28s} {(md.description or '')[:90]}")
    if not fmus:
        print("  (none: run `make fmus`)")
    return base.EXIT_OK


def cmd_paper(args) -> int:
    from studies.paper import run_paper
    out = Path(args.out)
    report = run_paper(out, step=args.step, workers=args.workers, progress=not args.no_progress,
                       docs=None if args.no_docs else DOCS)
    for claim in report["claims"]:
        print(f"case {claim['case']}: {claim['verdict']:15s} {claim['claim']}")
    print(f"figures, metrics.(md|csv|json), claims.(md|json), REPRODUCTION.md in {out}"
          + ("" if args.no_docs else f"; {DOCS / 'REPRODUCTION.md'} updated"), file=sys.stderr)
    return base.EXIT_OK


def _list(kind):
    def parse(text: str):
        try:
            return tuple(None if v == "base" else kind(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of {kind.__name__}") from None
    return parse


GRID_KEYS = {"case": int, "controller": str, "step": float, "controller_step": float, "delay": float,
             "delay_fwd": float, "delay_bwd": float, "coupling": str}


def _grid(args):
    """The sweep grid: a TOML file's lists, overridden by the command line's."""
    from orchestrator.system import InvalidSystem
    from studies.sweep import grid
    settings = {}
    if args.grid:
        import tomllib
        try:
            data = tomllib.loads(Path(args.grid).read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise InvalidSystem([f"grid file {args.grid}: {err}"]) from None
        unknown = sorted(set(data) - set(GRID_KEYS) - {"t_end"})
        if unknown:
            raise InvalidSystem([f"grid file {args.grid}: unknown keys {', '.join(unknown)} "
                                 f"(expected {', '.join(GRID_KEYS)}, t_end)"])
        settings = {k: tuple(v) if isinstance(v, list) else (v,) for k, v in data.items() if k != "t_end"}
        settings["t_end"] = data.get("t_end")
    for key in GRID_KEYS:
        if getattr(args, key) is not None:
            settings[key] = getattr(args, key)
    if args.t_end is not None:
        settings["t_end"] = args.t_end
    problems = []
    if "delay" in settings and ("delay_fwd" in settings or "delay_bwd" in settings):
        problems.append("give either --delay (symmetric) or --delay-fwd/--delay-bwd, not both")
    for c in settings.get("case", (1,)):
        if c not in (1, 2):
            problems.append(f"case = {c!r}: expected 1 or 2")
    for k in settings.get("controller", ("ndob",)):
        if k not in tuple(LAWS):
            problems.append(f"controller = {k!r}: expected one of {', '.join(tuple(LAWS))}")
    if problems:
        raise InvalidSystem(problems)
    return grid(settings.get("case", (1,)), settings.get("controller", ("ndob",)), settings.get("step", (1e-3,)),
                settings.get("controller_step", (None,)), settings.get("delay"), settings.get("delay_fwd", (0.0,)),
                settings.get("delay_bwd", (0.0,)), settings.get("coupling", ("gauss-seidel",)),
                settings.get("t_end"))


def cmd_sweep(args) -> int:
    from studies.sweep import run_sweep
    points = _grid(args)
    rows = run_sweep(points, Path(args.out), args.workers, args.scheduler, progress=not args.no_progress)
    keys = {p.key for p in points}
    mine = [r for r in rows if r["key"] in keys]
    failed = [r for r in mine if r["status"] == "failed"]
    unstable = [r for r in mine if r["stable"] == "False"]
    print(f"{len(mine)} points ({len(unstable)} unstable, {len(failed)} failed) in {Path(args.out) / 'points.csv'}",
          file=sys.stderr)
    for r in failed:
        print(f"  failed: case {r['case']} {r['controller']} step {r['step']} delay {r['delay_fwd']}/"
              f"{r['delay_bwd']}: {r['error']}", file=sys.stderr)
    return base.EXIT_FAILED if failed else base.EXIT_OK


def cmd_boundaries(args) -> int:
    from reference.loop import UnsupportedSystem
    from studies.boundaries import KINDS, find_all
    try:
        found = find_all(args.case or (1, 2), args.controller or PAPER, Path(args.out), args.step, args.top,
                         KINDS, args.workers, args.scheduler, args.method)
    except UnsupportedSystem as err:
        raise base.UsageError(f"--method {args.method}: {err} (--method simulation judges any system)") from None
    print("case controller kind method largest_stable_s smallest_unstable_s margin_stable margin_unstable")
    for b in found:
        print(b.case, b.controller, b.kind, b.method, b.largest_stable, b.smallest_unstable,
              "" if b.margin_stable is None else f"{b.margin_stable:.4g}",
              "" if b.margin_unstable is None else f"{b.margin_unstable:.4g}")
    print(f"boundaries.csv in {args.out}", file=sys.stderr)
    return base.EXIT_OK


def cmd_study(args) -> int:
    from studies.study import run_study
    run_study(Path(args.out), args.workers, args.scheduler, not args.no_progress, None if args.no_docs else DOCS)
    print(f"STUDY.md, points.csv/json and figures in {args.out}"
          + ("" if args.no_docs else f"; {DOCS / 'STUDY.md'} updated"), file=sys.stderr)
    return base.EXIT_OK


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a fraction between 0 and 1 (e.g. 0.15)")
    return value


def cmd_frontier(args) -> int:
    from studies.frontier import run_frontier
    run_frontier(Path(args.out), args.workers, args.scheduler, not args.no_progress, None if args.no_docs else DOCS,
                 jnd=args.jnd)
    print(f"DELAY.md, points.csv/json and figures in {args.out}"
          + ("" if args.no_docs else f"; {DOCS / 'DELAY.md'} updated"), file=sys.stderr)
    return base.EXIT_OK


def _execution_args(p, out):
    p.add_argument("--out", default=out, help=f"output folder (default: {out}); reruns resume from its points.csv")
    p.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the points on a Dask cluster instead")


def parser():
    p = base.parser("teleop", configure_system, system_arguments, DEFAULT_FMU_DIR)
    p.set_defaults(summary_keys=SUMMARY_KEYS)
    sub = next(a for a in p._actions if a.dest == "command")
    lst = sub.add_parser("list", help="shipped scenarios, the controllers of the registry, built FMUs")
    lst.add_argument("--fmu-dir")
    lst.set_defaults(execute=cmd_list)
    sw = sub.add_parser("sweep", help="grid of co-simulations: stability and transparency per point")
    sw.add_argument("grid", nargs="?", help="TOML file with lists: case, controller, step, controller_step, delay, "
                                            "delay_fwd, delay_bwd, coupling (and t_end)")
    sw.add_argument("--case", type=_list(int))
    sw.add_argument("--controller", type=_list(str))
    sw.add_argument("--step", type=_list(float))
    sw.add_argument("--controller-step", dest="controller_step", type=_list(float), help="'base': the step")
    sw.add_argument("--delay", type=_list(float), help="symmetric one-way delays [s]")
    sw.add_argument("--delay-fwd", dest="delay_fwd", type=_list(float))
    sw.add_argument("--delay-bwd", dest="delay_bwd", type=_list(float))
    sw.add_argument("--coupling", type=_list(str))
    sw.add_argument("--t-end", type=float, help="stop time (default: 8 s Case I, 12 s Case II)")
    sw.add_argument("--no-progress", action="store_true")
    _execution_args(sw, "out/sweep")
    sw.set_defaults(execute=cmd_sweep)
    bd = sub.add_parser("boundaries", help="largest stable sampling period and delays, by bisection")
    bd.add_argument("--case", type=_list(int))
    bd.add_argument("--controller", type=_list(str))
    bd.add_argument("--step", type=float, default=1e-3, help="resolution and base step [s]")
    bd.add_argument("--top", type=float, default=0.05, help="top of the bisection bracket [s]")
    bd.add_argument("--method", choices=("simulation", "linear", "both"), default="simulation",
                    help="co-simulations judged by the stability verdict, the linearised loop's spectral radius, "
                         "or both")
    _execution_args(bd, "out/sweep")
    bd.set_defaults(execute=cmd_boundaries)
    st = sub.add_parser("study", help="the sampling and delay study: docs/STUDY.md")
    st.add_argument("--no-docs", action="store_true", help="do not rewrite docs/STUDY.md")
    st.add_argument("--no-progress", action="store_true")
    _execution_args(st, "out/study")
    st.set_defaults(execute=cmd_study)
    fr = sub.add_parser("frontier", help="the seven laws up to 1 s of delay, with jitter and loss: docs/DELAY.md")
    fr.add_argument("--no-docs", action="store_true", help="do not rewrite docs/DELAY.md")
    fr.add_argument("--no-progress", action="store_true")
    fr.add_argument("--jnd", type=_fraction, default=JND, metavar="FRACTION",
                    help=f"just-noticeable difference of |Z_t / Z_ideal - 1| for T* (default {JND:g}: 15 %%, "
                         "the Weber fraction for stiffness)")
    _execution_args(fr, "out/frontier")
    fr.set_defaults(execute=cmd_frontier)
    paper = sub.add_parser("paper", help="reproduce the paper's Section V (Figs. 5, 6, claims) by co-simulation")
    paper.add_argument("--out", default="out/paper", help="output folder (default: out/paper)")
    paper.add_argument("--step", type=float, default=1e-4, help="communication step of the main runs [s]")
    paper.add_argument("--workers", type=int, help="parallel worker processes (default: all cores)")
    paper.add_argument("--no-docs", action="store_true", help="do not rewrite docs/REPRODUCTION.md")
    paper.add_argument("--no-progress", action="store_true")
    paper.set_defaults(execute=cmd_paper)
    return p


def main(argv=None) -> int:
    return base.main(argv, parser())


if __name__ == "__main__":
    sys.exit(main())

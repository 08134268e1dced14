"""`teleop`: the orchestrator's commands for teleoperation systems, plus the studies built on them.

The orchestrator's own CLI (`python -m orchestrator`) knows nothing of robots; this one puts
the teleoperation choices on the same commands (`--case`, `--controller` from the registry,
`--placement`, `--controller-step`, shipped scenario names, FMUs by name in build/fmus) and
adds the studies (`paper`, `sweep`, `boundaries`, `study`).
"""
from __future__ import annotations

import argparse
import math
import os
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


def _listed(name: str, width: int, text: str) -> str:
    """One entry of `teleop list`: the name, then its whole description wrapped at word boundaries."""
    import textwrap
    return textwrap.fill(text, LIST_WIDTH, initial_indent=f"  {name:{width}s} ", subsequent_indent=" " * (width + 3))


LIST_WIDTH = 110
# a grid larger than this asks for --max-points; a point costs a few seconds of one core
MAX_POINTS, POINT_SECONDS = 1000, 5.0


def cmd_list(args) -> int:
    print("scenarios:")
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        lines = path.read_text().splitlines()
        head = " ".join(line.lstrip("# ").strip() for line in lines[:next((i for i, line in enumerate(lines)
                                                                            if not line.startswith("#")), len(lines))])
        print(_listed(path.stem, 12, head))
    print("controllers (--controller):")
    for entry in LAWS.values():
        parts = "local + remote parts" if entry.two_site else "central"
        print(_listed(entry.name, 12, f"{entry.title} [{parts}]"))
    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else DEFAULT_FMU_DIR
    print(f"FMUs in {fmu_dir}:")
    from orchestrator.unpack import model_description
    fmus = sorted(fmu_dir.glob("*.fmu"))
    for path in fmus:
        print(_listed(path.name, 29, model_description(path).description or ""))
    if not fmus:
        print("  (none: run `make fmus`)")
    return base.EXIT_OK


def cmd_paper(args) -> int:
    from studies.paper import run_paper
    out = Path(args.out)
    report = run_paper(out, step=args.step, workers=args.workers, progress=not args.no_progress,
                       docs=DOCS if args.docs else None)
    for claim in report["claims"]:
        print(f"case {claim['case']}: {claim['verdict']:15s} {claim['claim']}")
    print(f"figures, metrics.(md|csv|json), claims.(md|json), REPRODUCTION.md in {out}"
          + (f"; {DOCS / 'REPRODUCTION.md'} updated" if args.docs else "")
          + f" ({report['wall_time_s']:.0f} s)", file=sys.stderr)
    return base.EXIT_OK


def _list(kind):
    def parse(text: str):
        try:
            return tuple(None if v == "base" else kind(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of {kind.__name__}") from None
    return parse


# the sweep's options beyond a comma-separated list of values (studies.sweep.DIMENSIONS)
GRID_HELP = {"controller_step": "'base': the step", "delay": "symmetric one-way delays [s]"}


def _grid(args):
    """The sweep grid: a TOML file's lists, overridden by the command line's."""
    from orchestrator.system import InvalidSystem
    from studies.sweep import dimension_types, grid
    keys = dimension_types()
    settings = {}
    if args.grid:
        import tomllib
        try:
            data = tomllib.loads(Path(args.grid).read_text())
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise InvalidSystem([f"grid file {args.grid}: {err}"]) from None
        unknown = sorted(set(data) - set(keys) - {"t_end"})
        if unknown:
            raise InvalidSystem([f"grid file {args.grid}: unknown keys {', '.join(unknown)} "
                                 f"(expected {', '.join(keys)}, t_end)"])
        settings = {k: tuple(v) if isinstance(v, list) else (v,) for k, v in data.items() if k != "t_end"}
        settings["t_end"] = data.get("t_end")
    for key in keys:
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
    return grid(t_end=settings.pop("t_end", None), **settings)


def cmd_sweep(args) -> int:
    from studies.sweep import run_sweep
    points = _grid(args)
    if not points:
        raise base.UsageError("the grid has no point: every list of values given is empty")
    if len(points) > args.max_points:
        raise base.UsageError(f"the grid has {len(points)} points, more than --max-points {args.max_points} "
                              f"(about {len(points) * POINT_SECONDS / 60 / (args.workers or os.cpu_count() or 1):.0f} "
                              "min at a few seconds each): give a larger --max-points to run it")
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
    done = run_study(Path(args.out), args.workers, args.scheduler, not args.no_progress, DOCS if args.docs else None)
    print(f"STUDY.md, points.csv/json and figures in {args.out}"
          + (f"; {DOCS / 'STUDY.md'} updated" if args.docs else "") + f" ({done['wall_seconds']:.0f} s)",
          file=sys.stderr)
    return base.EXIT_OK


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a fraction between 0 and 1 (e.g. 0.15)")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a time > 0 in s")
    return value


def _laws(text: str) -> list[str]:
    names = [t for t in text.split(",") if t]
    for name in names:
        if name not in LAWS:
            raise argparse.ArgumentTypeError(f"{name!r}: expected one of {', '.join(LAWS)}")
    return names


def _cases(text: str) -> list[int]:
    names = [t for t in text.split(",") if t]
    if not names or any(t not in ("1", "2") for t in names):
        raise argparse.ArgumentTypeError(f"{text!r}: expected 1, 2 or 1,2")
    return [int(t) for t in names]


def _count(what: str):
    """An argparse type: a whole number >= 1 of `what`."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a number of {what} >= 1")
        return value
    return parse


_processes = _count("worker processes")


def cmd_transparency(args) -> int:
    from studies.hybrid import run_transparency
    run_transparency(Path(args.out), tuple(args.cases), tuple(args.controllers), tuple(args.delays), args.workers,
                     not args.no_progress, DOCS if args.docs else None)
    print(f"TRANSPARENCY.md, hybrid.csv and figures in {args.out}" + (" (and docs/)" if args.docs else ""))
    return 0


def _delay(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a one-way delay >= 0 in s")
    return value


def cmd_frontier(args) -> int:
    from studies.frontier import run_frontier
    done = run_frontier(Path(args.out), args.workers, args.scheduler, not args.no_progress,
                        DOCS if args.docs else None, jnd=args.jnd)
    print(f"DELAY.md, points.csv/json and figures in {args.out}" + (f"; {DOCS / 'DELAY.md'} updated" if args.docs else "")
          + f" ({done['points']} points, {done['cached']} from the cache; {done['wall_seconds']:.0f} s, "
            f"{done['worker_seconds']:.0f} s of worker time)", file=sys.stderr)
    return base.EXIT_OK


def _execution_args(p, out):
    p.add_argument("--out", default=out, help=f"output folder (default: {out}); reruns resume from its points.csv")
    p.add_argument("--workers", type=_processes, help="worker processes (default: all cores)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the points on a Dask cluster instead")


def parser():
    p = base.parser("teleop", configure_system, system_arguments, DEFAULT_FMU_DIR)
    p.set_defaults(summary_keys=SUMMARY_KEYS)
    sub = next(a for a in p._actions if a.dest == "command")
    lst = sub.add_parser("list", help="shipped scenarios, the controllers of the registry, built FMUs")
    lst.add_argument("--fmu-dir")
    lst.set_defaults(execute=cmd_list)
    sw = sub.add_parser("sweep", help="grid of co-simulations: stability and transparency per point")
    from studies.sweep import dimension_types
    dimensions = dimension_types()
    sw.add_argument("grid", nargs="?", help=f"TOML file with lists: {', '.join(dimensions)} (and t_end)")
    for name, kind in dimensions.items():
        sw.add_argument("--" + name.replace("_", "-"), dest=name, type=_list(kind), help=GRID_HELP.get(name))
    sw.add_argument("--t-end", type=float, help="stop time of the metrics window (default: 8 s Case I, 12 s Case "
                                                "II); a run goes on until the stability verdict decides")
    sw.add_argument("--max-points", type=_count("points"), default=MAX_POINTS, metavar="N",
                    help=f"refuse a grid of more points (default {MAX_POINTS})")
    sw.add_argument("--no-progress", action="store_true")
    _execution_args(sw, "out/sweep")
    sw.set_defaults(execute=cmd_sweep)
    bd = sub.add_parser("boundaries", help="largest stable sampling period and delays, by bisection")
    bd.add_argument("--case", type=_cases)
    bd.add_argument("--controller", type=_laws, help="comma-separated laws of the registry (default: the paper's)")
    bd.add_argument("--step", type=_seconds, default=1e-3, help="resolution and base step [s]")
    bd.add_argument("--top", type=_seconds, default=0.05, help="top of the bisection bracket [s]")
    bd.add_argument("--method", choices=("simulation", "linear", "both"), default="simulation",
                    help="co-simulations judged by the stability verdict, the linearised loop's spectral radius, "
                         "or both")
    _execution_args(bd, "out/sweep")
    bd.set_defaults(execute=cmd_boundaries)
    st = sub.add_parser("study", help="the sampling and delay study (docs/STUDY.md with --docs)")
    st.add_argument("--docs", action="store_true", help="also write docs/STUDY.md and its figures")
    st.add_argument("--no-progress", action="store_true")
    _execution_args(st, "out/study")
    st.set_defaults(execute=cmd_study)
    fr = sub.add_parser("frontier", help="the paper's and the delay-robust laws (with and without site observers) up to 1 s of delay, with jitter and loss "
                                         "(docs/DELAY.md with --docs)")
    fr.add_argument("--docs", action="store_true", help="also write docs/DELAY.md and its figures")
    fr.add_argument("--no-progress", action="store_true")
    fr.add_argument("--jnd", type=_fraction, default=JND, metavar="FRACTION",
                    help=f"just-noticeable difference of |Z_t / Z_ideal - 1| for T* (default {JND:g}: 15 %%, "
                         "the Weber fraction for stiffness)")
    _execution_args(fr, "out/frontier")
    fr.set_defaults(execute=cmd_frontier)
    tr = sub.add_parser("transparency", help="hybrid matrix, Z-width and absolute stability of each law "
                                             "(docs/TRANSPARENCY.md with --docs)")
    tr.add_argument("--cases", type=int, nargs="+", choices=(1, 2), default=[1, 2], metavar="N")
    tr.add_argument("--controllers", nargs="+", choices=list(LAWS), default=list(LAWS), metavar="LAW")
    tr.add_argument("--delays", type=_delay, nargs="+", default=[0.0, 0.01, 0.1], metavar="T",
                    help="one-way delays both ways [s] (default 0 0.01 0.1)")
    tr.add_argument("--docs", action="store_true", help="also write docs/TRANSPARENCY.md and its figures")
    tr.add_argument("--no-progress", action="store_true")
    tr.add_argument("--out", default="out/transparency", help="output folder (default: out/transparency)")
    tr.add_argument("--workers", type=_processes, help="worker processes (default: all cores)")
    tr.set_defaults(execute=cmd_transparency)
    paper = sub.add_parser("paper", help="reproduce the paper's Section V (Figs. 5, 6, claims) by co-simulation")
    paper.add_argument("--out", default="out/paper", help="output folder (default: out/paper)")
    paper.add_argument("--step", type=float, default=1e-4, help="communication step of the main runs [s]")
    paper.add_argument("--workers", type=_processes, help="parallel worker processes (default: all cores)")
    paper.add_argument("--docs", action="store_true", help="also write docs/REPRODUCTION.md and its figures")
    paper.add_argument("--no-progress", action="store_true")
    paper.set_defaults(execute=cmd_paper)
    return p


def main(argv=None) -> int:
    from studies.sweep import OutputInUse
    try:
        return base.main(argv, parser())
    except OutputInUse as err:
        print(f"teleop: {err}", file=sys.stderr)
        return base.EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())

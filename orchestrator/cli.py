"""`teleop`: the command line, a thin map onto library functions.

Exit codes: 0 done, 1 simulation failed or diverged, 2 usage, 3 invalid system.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from orchestrator.fmu import FmuCallError
from orchestrator.scenario import SCENARIO_DIR, InvalidSystem, configure

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INVALID = 0, 1, 2, 3
DEFAULT_FMU_DIR = SCENARIO_DIR.parent / "build" / "fmus"
CONTROLLERS = ("ndob", "occ", "dc", "mssmc")


def _system_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", help="scenario TOML file or shipped scenario name (default: case{N}), "
                   "or an SSP system (.ssp archive, folder with SystemStructure.ssd, .ssd file)")
    p.add_argument("--case", type=int, choices=(1, 2), help="the paper's simulation case")
    p.add_argument("--controller", choices=CONTROLLERS, help="bilateral controller (default: the scenario's)")
    p.add_argument("--placement", choices=("local", "remote"), help="site of the controller (default: local)")
    p.add_argument("--step", type=float, help="base communication step H [s]")
    p.add_argument("--controller-step", type=float, help="controller sampling period, a multiple of H [s]")
    p.add_argument("--delay", type=float, help="one-way delay, both directions [s]")
    p.add_argument("--delay-fwd", type=float, help="one-way delay local -> remote [s]")
    p.add_argument("--delay-bwd", type=float, help="one-way delay remote -> local [s]")
    p.add_argument("--coupling", choices=("jacobi", "gauss-seidel"))
    p.add_argument("--t-end", type=float, help="stop time [s]")
    p.add_argument("--fmu-dir", help=f"folder of the FMUs (default: the scenario's, {DEFAULT_FMU_DIR})")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="INSTANCE.VAR=VALUE",
                   help="start value of a parameter or input, repeatable")
    p.add_argument("--record-every", type=int, metavar="N", help="write every N-th step to results.csv")
    p.add_argument("--window", dest="windows", action="append", default=[], metavar="T0:T1",
                   help="extra metrics window (T0, T1] in seconds, repeatable")


def _configure(args, **overrides):
    from orchestrator.run import variable_problems
    options = dict(coupling=args.coupling, channel_fmus=getattr(args, "channel_fmus", False))
    options.update(overrides)
    return configure(args.scenario, args.case, args.controller, args.placement, args.step, args.controller_step,
                     args.delay, args.delay_fwd, args.delay_bwd, options["coupling"], args.t_end, args.fmu_dir,
                     tuple(args.sets), tuple(args.windows), args.record_every, check=variable_problems,
                     channel_fmus=options["channel_fmus"])


def cmd_run(args) -> int:
    from orchestrator.run import SUMMARY_KEYS, run_system
    system = _configure(args)
    out = Path(args.out) if args.out else Path("out") / Path(system.source).stem
    progress = None if args.progress is None else args.progress
    try:
        result = run_system(system, out, progress=progress, plot=not args.no_plot)
    except FmuCallError as err:
        print(f"teleop: simulation failed: {err}\n(partial results in {out})", file=sys.stderr)
        return EXIT_FAILED
    s = result.summary
    print(json.dumps({k: s.get(k) for k in SUMMARY_KEYS}, indent=None))
    if result.status != "completed":
        what = f"diverged at t = {s['diverged_at']:.6g} s"
        if s.get("diverged_signal"):
            what += f" ({s['diverged_signal']} out of bounds)"
        if s.get("discarded_by"):
            what += f"; {s['discarded_by']} discarded its step at t = {s['discarded_at']:.6g} s (non-finite state)"
        print(f"teleop: the loop {what}; results kept in {out}", file=sys.stderr)
        return EXIT_FAILED
    print(f"results in {out}/ (results.csv, summary.json, plot.png)", file=sys.stderr)
    return EXIT_OK


def cmd_export_ssp(args) -> int:
    from orchestrator.ssp import export_ssp, is_ssp
    from orchestrator.scenario import resolve_scenario_path
    source_is_ssp = args.scenario is not None and is_ssp(resolve_scenario_path(args.scenario))
    # SSP has no connection delays: they go into Channel FMUs; the importers are Jacobi masters
    coupling = args.coupling or (None if source_is_ssp else "jacobi")
    system = _configure(args, coupling=coupling, channel_fmus=not source_is_ssp)
    out = export_ssp(system, Path(args.out))
    channels = f", delays in {', '.join(system.channel_fmus)}" if system.channel_fmus else ""
    print(f"{out}: {len(system.components)} components, {len(system.connections)} connections{channels}; "
          f"step {system.step!r} s, {system.start_time!r} to {system.stop_time!r} s, exported for {system.coupling}",
          file=sys.stderr)
    if system.coupling == "jacobi":
        print("Jacobi importers (libcosim, ecos, fmpy.ssp) and `teleop run` of this file reproduce "
              "`teleop run ... --coupling jacobi`", file=sys.stderr)
    elif system.channel_fmus:
        print("warning: its Channel FMUs are set for a Gauss-Seidel master (input_at_step_end = true); "
              "a Jacobi importer (libcosim, ecos, fmpy.ssp) runs them one step short", file=sys.stderr)
    return EXIT_OK


def cmd_doctor(args) -> int:
    from orchestrator.doctor import diagnose, report
    checks = diagnose(Path(args.fmu_dir) if args.fmu_dir else DEFAULT_FMU_DIR, python=args.python)
    print(report(checks))
    return EXIT_OK if all(c.ok or not c.required for c in checks) else EXIT_FAILED


def cmd_validate(args) -> int:
    system = _configure(args)  # raises InvalidSystem with every problem
    print(f"{system.source}: valid ({len(system.components)} components, {len(system.connections)} connections, "
          f"{system.coupling}, order {' -> '.join(system.order)})")
    return EXIT_OK


def cmd_list(args) -> int:
    print("scenarios:")
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        head = next((l.lstrip("# ").strip() for l in path.read_text().splitlines() if l.startswith("#")), "")
        print(f"  {path.stem:12s} {head}")
    fmu_dir = Path(args.fmu_dir) if args.fmu_dir else DEFAULT_FMU_DIR
    print(f"FMUs in {fmu_dir}:")
    from fmpy import read_model_description
    fmus = sorted(fmu_dir.glob("*.fmu"))
    for path in fmus:
        md = read_model_description(str(path))
        print(f"  {path.name:22s} {(md.description or '')[:90]}")
    if not fmus:
        print("  (none: run `make fmus`)")
    return EXIT_OK


def variable_table(path: Path) -> str:
    """The FMU's variables as a Markdown table (the README's tables are these)."""
    from orchestrator.fmu import describe
    lines = ["| name | causality | unit | default | description |", "|---|---|---|---|---|"]
    for v in describe(path).values():
        start = "" if v.start is None else str(v.start)
        lines.append(f"| `{v.name}` | {v.causality} | {v.unit} | {start} | {v.description.replace('|', '/')} |")
    return "\n".join(lines)


def cmd_info(args) -> int:
    from orchestrator.fmu import describe
    path = _fmu_path(args.fmu)
    if args.markdown:
        print(variable_table(path))
        return EXIT_OK
    rows = describe(path).values()
    print(f"{path}")
    print(f"{'name':18s} {'causality':10s} {'variability':11s} {'type':8s} {'start':>12s} {'unit':12s} description")
    for v in rows:
        start = "" if v.start is None else str(v.start)
        print(f"{v.name:18s} {v.causality:10s} {v.variability:11s} {v.type:8s} {start:>12s} {v.unit:12s} {v.description}")
    return EXIT_OK


def _fmu_path(name: str) -> Path:
    path = Path(name)
    if not path.exists() and (DEFAULT_FMU_DIR / name).exists():
        path = DEFAULT_FMU_DIR / name
    if not path.exists() and (DEFAULT_FMU_DIR / f"{name}.fmu").exists():
        path = DEFAULT_FMU_DIR / f"{name}.fmu"
    if not path.is_file():
        raise InvalidSystem([f"FMU {name!r} not found (as a path or in {DEFAULT_FMU_DIR})"])
    return path


def cmd_simulate(args) -> int:
    from orchestrator.single import simulate_one
    path = _fmu_path(args.fmu)
    out = Path(args.out) if args.out else Path("out") / path.stem
    try:
        csv = simulate_one(path, args.inputs, args.params, args.t_end, args.step, out)
    except FmuCallError as err:
        print(f"teleop: simulation failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    print(f"results in {csv}", file=sys.stderr)
    return EXIT_OK


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop", description="Bilateral teleoperation co-simulation with FMI 2.0 FMUs")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a system (a scenario file, or --case/--controller)")
    _system_args(run)
    run.add_argument("--out", help="output folder (default: out/<scenario>)")
    run.add_argument("--no-plot", action="store_true", help="do not write plot.png")
    run.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar (default: on a terminal for long runs)")
    run.add_argument("--channel-fmus", action="store_true",
                     help="carry the delays in Channel FMUs instead of the master's connection delays (same results)")
    run.set_defaults(execute=cmd_run)
    val = sub.add_parser("validate", help="check a system without running it")
    _system_args(val)
    val.add_argument("--channel-fmus", action="store_true", help="as for run")
    val.set_defaults(execute=cmd_validate)
    exp = sub.add_parser("export-ssp", help="write a system as an SSP 1.0 archive for other FMI tools")
    _system_args(exp)
    exp.add_argument("--out", required=True, help="the SSP archive (*.ssp) or folder to write")
    exp.set_defaults(execute=cmd_export_ssp)
    doc = sub.add_parser("doctor", help="can this machine run the FMUs? what is missing, and how to fix it")
    doc.add_argument("--fmu-dir", help=f"folder of the FMUs to try (default: {DEFAULT_FMU_DIR})")
    doc.add_argument("--python", help="the host interpreter to try the FMUs in (default: this one)")
    doc.set_defaults(execute=cmd_doctor)
    lst = sub.add_parser("list", help="list shipped scenarios and built FMUs")
    lst.add_argument("--fmu-dir")
    lst.set_defaults(execute=cmd_list)
    info = sub.add_parser("info", help="variables of an FMU")
    info.add_argument("fmu")
    info.add_argument("--markdown", action="store_true", help="as a Markdown table")
    info.set_defaults(execute=cmd_info)
    sim = sub.add_parser("simulate", help="run one FMU on its own with given inputs")
    sim.add_argument("fmu")
    sim.add_argument("--input", dest="inputs", action="append", default=[], metavar="NAME=VALUE|CSV",
                     help="input held at VALUE, or read from a CSV file (columns time, value); repeatable")
    sim.add_argument("--param", dest="params", action="append", default=[], metavar="NAME=VALUE",
                     help="parameter start value; repeatable")
    sim.add_argument("--t-end", type=float, default=1.0)
    sim.add_argument("--step", type=float, default=1e-3)
    sim.add_argument("--out", help="output folder (default: out/<FMU name>)")
    sim.set_defaults(execute=cmd_simulate)
    return p


def main(argv=None, command_parser: argparse.ArgumentParser | None = None) -> int:
    args = (command_parser or parser()).parse_args(argv)
    try:
        return args.execute(args)
    except InvalidSystem as err:
        print(f"teleop: {err}", file=sys.stderr)
        return EXIT_INVALID
    except KeyboardInterrupt:
        print("teleop: interrupted; partial results are in the output folder", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())

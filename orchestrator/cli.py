"""`python -m orchestrator`: run any FMI 2.0 or 3.0 co-simulation system from the command line.

A thin map onto library functions: each subcommand's flags are the keyword arguments of one
function (configure, run_system, simulate_one, export_ssp, describe, diagnose). The `teleop`
command (studies/cli.py) is this parser with the teleoperation flags added.

Exit codes: 0 done, 1 simulation failed or diverged, 2 usage, 3 invalid system (also a component
that refuses its start values when it initialises).
"""
from __future__ import annotations

import argparse
import zipfile
import sys
from pathlib import Path

from orchestrator import jsonio
from orchestrator.fmu import FmuCallError, describe, fmi_version
from orchestrator.system import InvalidSystem

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INVALID = 0, 1, 2, 3


class UsageError(Exception):
    """A command line that cannot mean anything: exit 2 with the usage."""


# -- the options every system command has (the keywords of orchestrator.configure.apply_overrides)
GENERIC = ("step", "t_end", "coupling", "delay", "delay_fwd", "delay_bwd", "fmu_dir", "sets", "windows",
           "record_every", "channel_fmus", "channel", "events")


def system_arguments(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("system", nargs=None if required else "?",
                   help="system file (TOML) or SSP system (.ssp archive, folder with SystemStructure.ssd, .ssd)")
    p.add_argument("--step", type=float, help="base communication step H [s]")
    p.add_argument("--t-end", type=float, help="stop time [s]")
    p.add_argument("--coupling", choices=("jacobi", "gauss-seidel"))
    p.add_argument("--delay", type=float, help="one-way delay of links between the sites, both directions [s]")
    p.add_argument("--delay-fwd", type=float, help="one-way delay local -> remote [s]")
    p.add_argument("--delay-bwd", type=float, help="one-way delay remote -> local [s]")
    p.add_argument("--channel", action="append", default=[], metavar="KEY=VALUE",
                   help="network model of the channel, repeatable: jitter, variation, variation_period, reorder, "
                        "loss, loss_model, ge_p_gb, ge_p_bg, ge_loss_good, ge_loss_bad, packet_period, seed")
    p.add_argument("--channel-fmus", action="store_true",
                   help="carry the delays in Channel FMUs instead of the master's connections (same results)")
    p.add_argument("--fmu-dir", help="folder of the FMUs (default: the system file's fmu_dir)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="INSTANCE.VAR=VALUE",
                   help="start value of a parameter or input, repeatable")
    p.add_argument("--event", dest="events", action="append", default=[], metavar="TIME[+DURATION]:INSTANCE.VAR=VALUE",
                   help="from TIME on (for DURATION, else for good) set a tunable parameter or hold an input at "
                        "VALUE, repeatable: e.g. 5:environment.k=40000, 2+0.2:controller.f_e=0")
    p.add_argument("--record-every", type=int, metavar="N", help="write every N-th step to results.csv")
    p.add_argument("--window", dest="windows", action="append", default=[], metavar="T0:T1",
                   help="extra metrics window (T0, T1] in seconds, repeatable")


def generic_options(args) -> dict:
    return {k: (tuple(v) if isinstance(v, list) else v) for k in GENERIC if (v := getattr(args, k, None)) is not None}


def configure_system(args):
    from orchestrator.configure import configure
    return configure(args.system, **generic_options(args))


def run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", help="output folder (default: out/<system name>)")
    p.add_argument("--no-plot", action="store_true", help="do not write plot.png")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: on a terminal for long runs)")


def cmd_run(args) -> int:
    from orchestrator.run import SUMMARY_KEYS, metric_keys, run_system
    system = args.configure(args)
    out = Path(args.out) if args.out else Path("out") / Path(system.source).stem
    try:
        result = run_system(system, out, progress=args.progress, plot=not args.no_plot)
    except FmuCallError as err:
        print(f"{args.prog}: simulation failed: {err}\n(partial results in {out})", file=sys.stderr)
        return EXIT_FAILED
    s = result.summary
    for line in s.get("warnings", []):
        print(f"{args.prog}: FMU warning: {line}", file=sys.stderr)
    keys = getattr(args, "summary_keys", None) or SUMMARY_KEYS + tuple(metric_keys(system))
    print(jsonio.dumps({k: s.get(k) for k in dict.fromkeys(keys)}, indent=None))
    written = ["results.csv", "summary.json", "system.toml"] + (["plot.png"] if not args.no_plot and
                                                                 (out / "plot.png").exists() else [])
    if result.status != "completed":
        what = f"diverged at t = {s['diverged_at']:.6g} s"
        if s.get("diverged_signal"):
            what += f" ({s['diverged_signal']} out of bounds)"
        if s.get("discarded_by"):
            what += f"; {s['discarded_by']} discarded its step at t = {s['discarded_at']:.6g} s (non-finite state)"
        print(f"{args.prog}: the run {what}; results kept in {out}/ ({', '.join(written)})", file=sys.stderr)
        return EXIT_FAILED
    print(f"results in {out}/ ({', '.join(written)})", file=sys.stderr)
    return EXIT_OK


def cmd_validate(args) -> int:
    from orchestrator.checks import algebraic_loops, input_warnings
    system = args.configure(args)   # raises InvalidSystem with every problem
    for line in input_warnings(system) + algebraic_loops(system):
        print(f"{args.prog}: warning: {line}", file=sys.stderr)
    print(f"{system.source}: valid ({len(system.components)} components, {len(system.connections)} connections, "
          f"{system.coupling}, order {' -> '.join(system.order)})")
    return EXIT_OK


def cmd_export_ssp(args) -> int:
    from orchestrator.ssp import export_ssp, is_ssp
    source_is_ssp = is_ssp(Path(args.system)) if args.system else False
    # SSP has no connection delays: they go into Channel FMUs; the importers are Jacobi masters
    if args.coupling is None and not source_is_ssp:
        args.coupling = "jacobi"
    args.channel_fmus = not source_is_ssp
    system = args.configure(args)
    out = export_ssp(system, Path(args.out))
    channels = f", delays in {', '.join(system.channel_fmus)}" if system.channel_fmus else ""
    print(f"{out}: {len(system.components)} components, {len(system.connections)} connections{channels}; "
          f"step {system.step!r} s, {system.start_time!r} to {system.stop_time!r} s, exported for {system.coupling}",
          file=sys.stderr)
    if system.coupling == "jacobi":
        print(f"Jacobi importers (libcosim, ecos, fmpy.ssp) and `{args.prog} run` of this file reproduce "
              f"`{args.prog} run ... --coupling jacobi`", file=sys.stderr)
    elif system.channel_fmus:
        print("warning: its Channel FMUs are set for a Gauss-Seidel master (input_at_step_end = true); "
              "a Jacobi importer (libcosim, ecos, fmpy.ssp) runs them one step short", file=sys.stderr)
    return EXIT_OK


def cmd_doctor(args) -> int:
    from orchestrator.doctor import diagnose, report
    checks = diagnose(Path(args.fmu_dir) if args.fmu_dir else args.default_fmu_dir, python=args.python)
    print(report(checks))
    return EXIT_OK if all(c.ok or not c.required for c in checks) else EXIT_FAILED


def variable_table(path: Path) -> str:
    """The FMU's variables as a Markdown table."""
    lines = ["| name | causality | type | unit | default | description |", "|---|---|---|---|---|---|"]
    for v in describe(path).values():
        start = "" if v.start is None else str(v.start)
        lines.append(f"| `{v.name}` | {v.causality} | {v.type} | {v.unit} | {start} | "
                     f"{v.description.replace('|', '/')} |")
    return "\n".join(lines)


def fmu_path(args, name: str) -> Path:
    """An FMU given by path (or, in `teleop`, by name in the default FMU folder)."""
    path = Path(name)
    folder = getattr(args, "default_fmu_dir", None)
    for candidate in ([folder / name, folder / f"{name}.fmu"] if folder else []):
        if not path.exists() and candidate.exists():
            path = candidate
    if not path.is_file():
        where = f" (as a path or in {folder})" if folder else ""
        raise InvalidSystem([f"FMU {name!r} not found{where}"])
    if not zipfile.is_zipfile(path):
        raise InvalidSystem([f"{path} is not an FMU: expected a zip archive with a modelDescription.xml"])
    return path


def cmd_info(args) -> int:
    path = fmu_path(args, args.fmu)
    if args.markdown:
        print(variable_table(path))
        return EXIT_OK
    print(f"{path} (FMI {fmi_version(path)})")
    print(f"{'name':18s} {'causality':10s} {'variability':11s} {'type':8s} {'start':>12s} {'unit':12s} description")
    for v in describe(path).values():
        start = "" if v.start is None else str(v.start)
        print(f"{v.name:18s} {v.causality:10s} {v.variability:11s} {v.type:8s} {start:>12s} {v.unit:12s} {v.description}")
    return EXIT_OK


def cmd_simulate(args) -> int:
    from orchestrator.single import simulate_one
    path = fmu_path(args, args.fmu)
    out = Path(args.out) if args.out else Path("out") / path.stem
    try:
        csv = simulate_one(path, args.inputs, args.params, args.t_end, args.step, out)
    except FmuCallError as err:
        print(f"{args.prog}: simulation failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    print(f"results in {csv}", file=sys.stderr)
    return EXIT_OK


def parser(prog: str = "python -m orchestrator", configure=configure_system, system_args=system_arguments,
           default_fmu_dir: Path | None = None) -> argparse.ArgumentParser:
    """The parser; `configure(args) -> System` and `system_args(parser)` let the teleop CLI
    put its own flags and system assembly on the same commands."""
    p = argparse.ArgumentParser(prog=prog, description="Run FMI 2.0 and 3.0 co-simulation systems (TOML or SSP)")
    p.set_defaults(prog=prog, configure=configure, default_fmu_dir=default_fmu_dir)
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a system")
    system_args(run)
    run_arguments(run)
    run.set_defaults(execute=cmd_run)
    val = sub.add_parser("validate", help="check a system without running it: every problem at once")
    system_args(val)
    val.set_defaults(execute=cmd_validate)
    exp = sub.add_parser("export-ssp", help="write a system as an SSP 1.0 archive for other FMI tools")
    system_args(exp)
    exp.add_argument("--out", required=True, help="the SSP archive (*.ssp) or folder to write")
    exp.set_defaults(execute=cmd_export_ssp)
    info = sub.add_parser("info", help="variables of an FMU")
    info.add_argument("fmu")
    info.add_argument("--markdown", action="store_true", help="as a Markdown table")
    info.set_defaults(execute=cmd_info)
    sim = sub.add_parser("simulate", help="run one FMU on its own with given inputs")
    sim.add_argument("fmu")
    sim.add_argument("--input", dest="inputs", action="append", default=[], metavar="NAME=VALUE|CSV",
                     help="input held at VALUE (a number, true/false, a text), or read from a CSV file "
                          "(columns time, value); repeatable")
    sim.add_argument("--param", dest="params", action="append", default=[], metavar="NAME=VALUE",
                     help="parameter start value; repeatable")
    sim.add_argument("--t-end", type=float, default=1.0)
    sim.add_argument("--step", type=float, default=1e-3)
    sim.add_argument("--out", help="output folder (default: out/<FMU name>)")
    sim.set_defaults(execute=cmd_simulate)
    doc = sub.add_parser("doctor", help="can this machine run the FMUs? what is missing, and how to fix it")
    doc.add_argument("--fmu-dir", required=default_fmu_dir is None,
                     help="folder of the FMUs to try" + (f" (default: {default_fmu_dir})" if default_fmu_dir else ""))
    doc.add_argument("--python", help="the host interpreter to try the FMUs in (default: this one)")
    doc.set_defaults(execute=cmd_doctor)
    return p


def main(argv=None, command_parser: argparse.ArgumentParser | None = None) -> int:
    p = command_parser or parser()
    args = p.parse_args(argv)
    try:
        return args.execute(args)
    except UsageError as err:
        p.print_usage(sys.stderr)
        print(f"{args.prog}: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except InvalidSystem as err:
        print(f"{args.prog}: {err}", file=sys.stderr)
        return EXIT_INVALID
    except KeyboardInterrupt:
        print(f"{args.prog}: interrupted; partial results are in the output folder", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())

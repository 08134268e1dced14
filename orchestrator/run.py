"""Run a System: check it against its FMUs, drive the master, write results, summary and plot.

Output folder:
  results.csv    time, every recorded variable, every derived signal (one row per step)
  summary.json   settings and metrics (the stable keys listed in SUMMARY_KEYS, then details)
  plot.png       the scenario's plot panels
"""
from __future__ import annotations

import json
import math
import sys
import time as wallclock
from dataclasses import dataclass
from pathlib import Path

from orchestrator.fmu import FmuCallError, FmuComponent, describe
from orchestrator.master import Link, MasterAlgorithm
from orchestrator.results import Recorder
from orchestrator.scenario import InvalidSystem, System, whole_multiple

SUMMARY_KEYS = ("case", "controller", "step", "controller_step", "delay_fwd", "delay_bwd", "coupling", "t_end",
                "n_steps", "rms_eP", "rms_eF", "max_abs_eP", "max_abs_eF", "final_abs_eP", "final_abs_eF",
                "diverged", "wall_time_s")
TYPES = {"Real": (int, float), "Integer": (int,), "Boolean": (bool,), "String": (str,), "Enumeration": (int,)}


def check_variables(system: System) -> None:
    """Raise InvalidSystem with every variable-level problem of `system`."""
    problems = variable_problems(system)
    if problems:
        raise InvalidSystem(problems)


def variable_problems(system: System) -> list[str]:
    """Checks against each FMU's model description: variables exist, causalities fit
    (outputs drive inputs), every input is connected or given a start value, start values
    have the right type, recorded variables are outputs. Parts that are broken already
    (missing FMU, unknown instance) are skipped: the structural checks report them."""
    problems: list[str] = []
    described: dict[str, dict] = {}
    for comp in system.components:
        if comp.fmu.is_file():
            try:
                described[comp.name] = describe(comp.fmu)
            except Exception as err:  # fmpy raises various types for unreadable archives
                problems.append(f"{comp.name}: cannot read {comp.fmu}: {err}")

    def var(instance: str, name: str, where: str):
        if instance not in described:
            return None
        v = described[instance].get(name)
        if v is None:
            problems.append(f"{where}: {instance} has no variable '{name}'")
        return v

    for c in system.connections:
        src, dst = var(c.source, c.output, c.label), var(c.target, c.input, c.label)
        if src is not None and src.causality != "output":
            problems.append(f"{c.label}: {c.source}.{c.output} is {_a(src.causality)}, not an output")
        if dst is not None and dst.causality != "input":
            kind = "output wired to output" if dst.causality == "output" else f"target is {_a(dst.causality)}"
            problems.append(f"{c.label}: {kind}: {c.target}.{c.input} is not an input")
        if src is not None and dst is not None and (src.type, dst.type) != ("Real", "Real"):
            problems.append(f"{c.label}: only Real connections are supported ({src.type} -> {dst.type})")
    connected = {(c.target, c.input) for c in system.connections}
    for comp in system.components:
        for name, value in comp.start.items():
            v = var(comp.name, name, f"components.{comp.name}.start")
            if v is None:
                continue
            if v.causality not in ("parameter", "input"):
                problems.append(f"components.{comp.name}.start.{name}: {_a(v.causality)} cannot be given a start value")
            elif isinstance(value, bool) != (v.type == "Boolean") or not isinstance(value, TYPES.get(v.type, object)):
                problems.append(f"components.{comp.name}.start.{name} = {value!r}: expected a {v.type} value")
        for name, v in described.get(comp.name, {}).items():
            if v.causality == "input" and (comp.name, name) not in connected and name not in comp.start:
                problems.append(f"input {comp.name}.{name} is not connected (connect it or give it a start value)")
    for ref in recorded_variables(system):
        inst, _, name = ref.partition(".")
        v = var(inst, name, "record")
        if v is not None and v.causality != "output":
            problems.append(f"record: {ref} is {_a(v.causality)}; only outputs can be recorded")
    return problems


def _a(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


def recorded_variables(system: System) -> list[str]:
    """The recorded variables plus every variable a derived signal uses."""
    out = list(system.record)
    for terms in system.signals.values():
        out += [ref for ref in terms if ref not in out]
    return out


@dataclass
class RunResult:
    summary: dict
    out_dir: Path | None
    status: str                 # completed | diverged | discarded | failed

    @property
    def ok(self) -> bool:
        return self.status == "completed"


def _links(system: System) -> list[Link]:
    links = []
    for c in system.connections:
        lag = whole_multiple(c.delay, system.step)
        links.append(Link(c.source, c.output, c.target, c.input, lag))
    return links


def build_master(system: System) -> MasterAlgorithm:
    """FMU components and the master algorithm, wired as the system says (not yet initialized)."""
    record = recorded_variables(system)
    needed: dict[str, list[str]] = {c.name: [] for c in system.components}
    for ref in [f"{c.source}.{c.output}" for c in system.connections] + record:
        inst, _, name = ref.partition(".")
        if name not in needed[inst]:
            needed[inst].append(name)
    by_name = {c.name: c for c in system.components}
    components = []
    try:
        for name in system.order:
            comp = by_name[name]
            inputs = [c.input for c in system.connections if c.target == name]
            start = {k: v for k, v in comp.start.items()}
            components.append(FmuComponent(name, comp.fmu, inputs, needed[name], start))
    except Exception:
        for comp in components:
            comp.close()
        raise
    rates = {c.name: c.steps for c in system.components}
    return MasterAlgorithm(components, _links(system), rates, system.coupling, system.step, system.start_time)


def summarize(system: System, recorder: Recorder, status: str, wall: float, rounds: int, extra: dict) -> dict:
    metrics = recorder.metrics()
    summary = {key: system.labels.get(key) for key in ("case", "controller")}
    ctrl = next((c for c in system.components if c.name == "controller"), None)
    summary.update(
        step=system.step, controller_step=ctrl.steps * system.step if ctrl else None,
        delay_fwd=system.channel["forward"], delay_bwd=system.channel["backward"], coupling=system.coupling,
        t_end=system.stop_time, n_steps=rounds)
    for name in system.metrics.signals:
        key = name.replace("_", "")
        run = metrics[name]["run"]
        for m in ("rms", "max_abs", "final_abs"):
            summary[f"{m}_{key}"] = run[m]
    summary["diverged"] = status in ("diverged", "discarded")
    summary["wall_time_s"] = round(wall, 3)
    summary.update(status=status, diverged_at=recorder.diverged_at, diverged_signal=recorder.diverged_signal,
                   labels=system.labels, order=list(system.order), delays_via=system.delays_via,
                   channel_fmus=list(system.channel_fmus), scenario=system.source, metrics=metrics)
    summary.update(extra)
    return summary


def run_system(system: System, out_dir: Path | None = None, progress: bool | None = None, plot: bool = True) -> RunResult:
    """Run `system`; write results.csv, summary.json (and plot.png) to out_dir if given.

    Raises InvalidSystem before anything runs; FmuCallError after writing the partial results.
    """
    check_variables(system)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
    master = build_master(system)
    recorder = Recorder(master.names, recorded_variables(system), system.signals, system.metrics,
                        system.start_time, system.stop_time, system.step, system.divergence_limit,
                        system.divergence_limits, out_dir / "results.csv" if out_dir else None,
                        system.record_every)
    started = wallclock.perf_counter()
    status, extra, error = "completed", {}, None
    bar = _progress(system, progress)
    try:
        row = master.initialize(system.stop_time)
        recorder(0, system.start_time, row)
        observe = recorder if bar is None else _with_progress(recorder, bar)
        outcome = master.run(system.n_steps, observe)
        if outcome.discarded_by is not None:
            status = "discarded"
            extra = {"discarded_by": outcome.discarded_by, "discarded_at": outcome.time,
                     "log": [line for p in master.plans for line in getattr(p.comp, "log", [])][-20:]}
        rounds = outcome.rounds
    except FmuCallError as err:
        status, error, rounds = "failed", err, master.k
        extra = {"error": str(err)}
    finally:
        if bar is not None:
            bar.close()
        recorder.close()
        master.close()
    if recorder.diverged_at is not None and status == "completed":
        status = "diverged"
    if status == "discarded" and recorder.diverged_at is None:
        # our plants discard a step when their state stops being finite: a divergence too
        recorder.diverged_at = extra["discarded_at"]
    summary = summarize(system, recorder, status, wallclock.perf_counter() - started, rounds, extra)
    if out_dir is not None:
        (out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
        if plot and recorder.rows > 1:
            from orchestrator.plot import plot_results
            plot_results(out_dir / "results.csv", system, out_dir / "plot.png", summary)
    if error is not None:
        raise error
    return RunResult(summary, out_dir, status)


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _progress(system: System, progress: bool | None):
    if progress is None:
        progress = sys.stderr.isatty() and system.n_steps >= 2000
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=system.n_steps, unit="step", desc=system.labels.get("controller", "run"), leave=False)


def _with_progress(recorder: Recorder, bar):
    every = max(1, bar.total // 200)

    def observe(k, t, row):
        if k % every == 0:
            bar.update(k - bar.n)
        return recorder(k, t, row)

    return observe

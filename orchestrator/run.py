"""Run a System: check it against its FMUs, drive the master, write results, summary and plot.

Output folder:
  results.csv    time, every recorded variable, every derived signal (one row per step)
  summary.json   settings, metrics and outcome (the keys of SUMMARY_KEYS, then details)
  system.toml    the system as it ran, resolved (`python -m orchestrator run` reruns it)
  plot.png       the system's plot panels

`run_system` runs to the stop time. A `Simulation` can also be continued: `advance(t)` to a
later time (up to the system's horizon) on the same co-simulation, looking at the series in
between (`series()`), then `finish()`.
"""
from __future__ import annotations

import sys
import time as wallclock
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from orchestrator import jsonio
from orchestrator.checks import check_variables, recorded_variables
from orchestrator.fmu import FmuCallError, FmuComponent, StringTable, describe, kind_of
from orchestrator.events import manipulators
from orchestrator.links import build_links
from orchestrator.master import MasterAlgorithm
from orchestrator.results import Recorder
from orchestrator.scenario import write_system
from orchestrator.system import InvalidSystem, System, tidy, whole_multiple

# summary.json's stable keys (then come the details); rms_<signal> and friends follow for
# every metrics signal of the system
SUMMARY_KEYS = ("status", "step", "coupling", "t_end", "n_steps", "delay_fwd", "delay_bwd", "diverged",
                "wall_time_s")


@dataclass
class RunResult:
    summary: dict
    out_dir: Path | None
    status: str                 # completed | diverged | discarded | failed

    @property
    def ok(self) -> bool:
        return self.status == "completed"


def build_master(system: System, strings: StringTable | None = None) -> tuple[MasterAlgorithm, dict]:
    """FMU components and the master algorithm, wired as the system says (not yet
    initialized), and the statistics of the connections' network models."""
    strings = strings or StringTable()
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
            components.append(FmuComponent(name, comp.fmu, inputs, needed[name], dict(comp.start), strings))
    except Exception:
        for comp in components:
            comp.close()
        raise
    rates = {c.name: c.steps for c in system.components}
    links, stats = build_links(system)
    master = MasterAlgorithm(components, links, rates, system.coupling, system.step, system.start_time,
                             horizon=system.horizon_steps, manipulators=manipulators(system.events, components))
    return master, stats


def _kinds(system: System) -> dict[str, str]:
    out = {}
    described = {}
    for ref in recorded_variables(system):
        inst, _, name = ref.partition(".")
        comp = system.component(inst)
        described.setdefault(inst, describe(comp.fmu))
        out[ref] = kind_of(described[inst][name].type)
    return out


def metric_keys(system: System) -> list[str]:
    """The flat summary keys of the metrics signals: rms_eP, max_abs_eP, final_abs_eP, ..."""
    return [f"{m}_{name.replace('_', '')}" for name in system.metrics.signals for m in ("rms", "max_abs", "final_abs")]


class Simulation:
    """One co-simulation of a System, run in pieces: advance(t) ..., then finish()."""

    def __init__(self, system: System, out_dir: Path | None = None, progress: bool | None = None,
                 plot: bool = True, keep: tuple[str, ...] = ()):
        check_variables(system)
        self.system, self.plot = system, plot
        self.out_dir = Path(out_dir) if out_dir is not None else None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        self.strings = StringTable()
        self.master, self.channel_stats = build_master(system, self.strings)
        self.recorder = Recorder(self.master.names, recorded_variables(system), system.signals, system.metrics,
                                 system.start_time, system.stop_time, system.step, system.divergence_limit,
                                 system.divergence_limits,
                                 self.out_dir / "results.csv" if self.out_dir else None, system.record_every,
                                 kinds=_kinds(system), strings=self.strings, keep=keep)
        self.started = wallclock.perf_counter()
        self.status, self.extra, self.error = "completed", {}, None
        self.refused: FmuCallError | None = None    # a component that failed before the first step
        self.progress = progress
        self.t_end = system.start_time
        try:
            row = self.master.initialize(system.stop_time if system.horizon is None else system.horizon)
            self.recorder(0, system.start_time, row)
        except FmuCallError as err:
            self._fail(err)
            self.refused = err

    @property
    def running(self) -> bool:
        return self.status == "completed" and self.recorder.diverged_at is None

    @property
    def time(self) -> float:
        return self.master.time_of(self.master.k)

    def _fail(self, err: FmuCallError) -> None:
        self.status, self.error = "failed", err
        self.extra = {"error": str(err)}

    def advance(self, t_end: float) -> str:
        """Run on to t_end (a whole number of steps, within the horizon); the status so far."""
        system = self.system
        self.t_end = max(self.t_end, t_end)
        if not self.running:
            return self.status
        rounds = whole_multiple(t_end - self.time, system.step)
        if rounds is None or rounds < 0:
            raise ValueError(f"t_end = {t_end!r}: expected a whole number of steps of {system.step!r} s after "
                             f"{tidy(self.time)!r} s")
        bar = _progress(system, self.progress, rounds)
        observe = self.recorder if bar is None else _with_progress(self.recorder, bar)
        try:
            outcome = self.master.run(rounds, observe)
            if outcome.discarded_by is not None:
                self.status = "discarded"
                self.extra = {"discarded_by": outcome.discarded_by, "discarded_at": outcome.time,
                              "log": [line for p in self.master.plans for line in getattr(p.comp, "log", [])][-20:]}
        except FmuCallError as err:
            self._fail(err)
        finally:
            if bar is not None:
                bar.close()
        self.recorder.flush()
        if self.recorder.diverged_at is not None and self.status == "completed":
            self.status = "diverged"
        if self.status == "discarded" and self.recorder.diverged_at is None:
            # a model that discards its step has left the finite numbers: a divergence too
            self.recorder.diverged_at = self.extra["discarded_at"]
        return self.status

    def series(self) -> dict[str, np.ndarray]:
        """The kept columns (`keep`) so far, with time."""
        return self.recorder.kept()

    def finish(self) -> RunResult:
        """Close the FMUs, write summary.json (and plot.png); raise FmuCallError if a call failed."""
        self.recorder.close()
        self.master.close()
        summary = self.summary(wallclock.perf_counter() - self.started)
        if self.out_dir is not None:
            jsonio.write(self.out_dir / "summary.json", summary)
            write_system(self.system, self.out_dir / "system.toml")
            if self.plot and self.recorder.rows > 1:
                from orchestrator.plot import plot_results
                plot_results(self.out_dir / "results.csv", self.system, self.out_dir / "plot.png", summary)
        if self.error is not None:
            raise self.error
        return RunResult(summary, self.out_dir, self.status)

    def abandon(self) -> InvalidSystem:
        """A run whose component refused to start (instantiation or initialisation failed: in
        practice a start value out of the model's range): close the FMUs, remove the results
        file that holds no row, and return the InvalidSystem that says which and why."""
        err = self.refused
        self.recorder.close()
        self.master.close()
        if self.out_dir is not None:
            (self.out_dir / "results.csv").unlink(missing_ok=True)
        reasons = [line.split("] ", 1)[-1].removeprefix(f"{err.instance}: ") for line in err.log
                   if line.startswith("[error]")] or [str(err)]
        return InvalidSystem([f"{err.instance} refused to start ({err.function}): {r}" for r in reasons])

    def summary(self, wall: float) -> dict:
        system, recorder = self.system, self.recorder
        metrics = recorder.metrics()
        summary = {"status": self.status, "system": system.source, "description": system.description,
                   "step": system.step, "coupling": system.coupling, "start_time": system.start_time,
                   "t_end": self.t_end, "n_steps": self.master.k,
                   "delay_fwd": system.channel["forward"], "delay_bwd": system.channel["backward"]}
        summary.update({k: v for k, v in {**system.labels, **system.notes}.items() if k not in summary})
        for name in system.metrics.signals:
            key = name.replace("_", "")
            run = metrics[name]["run"]
            for m in ("rms", "max_abs", "final_abs"):
                summary[f"{m}_{key}"] = run[m]
        summary["diverged"] = self.status in ("diverged", "discarded")
        summary["wall_time_s"] = round(wall, 3)
        summary.update(
            diverged_at=recorder.diverged_at, diverged_signal=recorder.diverged_signal, labels=system.labels,
            order=list(system.order), delays_via=system.delays_via, channel_fmus=list(system.channel_fmus),
            components={c.name: {"fmu": c.fmu.name, "site": c.site, "step": tidy(c.steps * system.step)}
                        for c in system.components},
            channel=self.channel_report(), metrics=metrics,
            warnings=[line for p in self.master.plans for line in getattr(p.comp, "log", [])
                      if line.startswith("[warning]")])
        summary.update(self.extra)
        return summary

    def channel_report(self) -> dict:
        """Per direction with a network model: its settings and what it did over the run."""
        report = {}
        for c in self.system.connections:
            if c.channel is None or c.channel.stream in report:
                continue
            stats = self.channel_stats.get(c.channel.stream)
            report[c.channel.stream] = {"model": dict(c.channel.__dict__),
                                        "realised": stats.summary(until=self.t_end) if stats else None}
        return report


def run_system(system: System, out_dir: Path | None = None, progress: bool | None = None,
               plot: bool = True) -> RunResult:
    """Run `system` to its stop time; write results.csv, summary.json (and plot.png) to out_dir.

    Raises InvalidSystem before anything runs, also when a component refuses to start (its
    initialisation fails: a parameter out of its range); FmuCallError after writing the partial
    results of a run that failed later.
    """
    run = Simulation(system, out_dir, progress, plot)
    if run.refused is not None:
        raise run.abandon()
    run.advance(system.stop_time)
    return run.finish()


def _progress(system: System, progress: bool | None, rounds: int):
    if progress is None:
        progress = sys.stderr.isatty() and rounds >= 2000
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=rounds, unit="step", desc=system.labels.get("controller") or Path(system.source).stem or "run",
                leave=False)


def _with_progress(recorder: Recorder, bar):
    every = max(1, bar.total // 200)
    start = None

    def observe(k, t, row):
        nonlocal start
        if start is None:
            start = k - 1
        if (k - start) % every == 0:
            bar.update(k - start - bar.n)
        return recorder(k, t, row)

    return observe

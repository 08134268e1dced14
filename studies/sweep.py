"""`teleop sweep`: grids of co-simulations over case, controller, step, controller sampling
period, one-way delays and coupling, with a stability verdict and transparency metrics per
point.

Execution: every point is a co-simulation of the FMUs in a worker (a local process pool by
default, whose workers are forked from a fork server that never loads an FMU, see
worker_context; or a Dask cluster with `scheduler`). Each finished
point is appended to points.csv at once, so an interrupted sweep loses nothing; running the
same command again skips the points already in the file (a point is identified by the hash of
its settings, of studies.stability.VERDICT_VERSION and of the FMUs' build stamps: a point judged
by an earlier version of the verdict, or simulated with FMUs built from other model sources, is
run again). A failing point is recorded with its error and does not stop the sweep.
Identical settings give identical rows (the co-simulation is deterministic; only wall_time_s
varies).
"""
from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from orchestrator import jsonio
from orchestrator.system import tidy
from studies.stability import VERDICT_VERSION
from studies.system import DEFAULT_FMU_DIR, case_constants

# the grid's dimensions: the Point fields a sweep varies, named alike as command-line options,
# grid-file keys, grid() keywords and the first columns of points.csv; and the symmetric delay,
# which sets delay_fwd = delay_bwd
DIMENSIONS = ("case", "controller", "step", "controller_step", "delay_fwd", "delay_bwd", "coupling")
SYMMETRIC_DELAY = "delay"
COLUMNS = DIMENSIONS + ("channel",
           "stable", "verdict", "factor", "factor_sigma", "rate", "needed_s", "simulated_s", "diverged",
           "rms_eP", "rms_eF", "max_abs_eP", "max_abs_eF", "final_abs_eP", "final_abs_eF", "reason",
           "factor_eP", "factor_eF", "transparency_error", "transparency_error_magnitude",
           "felt_m", "felt_B", "felt_K", "felt_sigma_m", "felt_sigma_B", "felt_sigma_K", "felt_residual",
           "ideal_B", "ideal_K", "felt_B_ratio", "felt_K_ratio", "perceptual_error",
           "rms_eP_T", "rms_eF_T", "lag_bound", "eP_over_lag", "drift", "energy_min", "energy_max", "energy_final",
           "energy_per_period", "energy_generated", "pc_share", "t_end", "excite",
           "status", "error", "wall_time_s", "key")
# the row's measures; a cached point measured by an earlier version is run again
# (2: felt impedance, perceptual error, delay-aware errors and the lag bound; 3: energy per
# forcing period; 4: Z_t with the steps' mean velocity, studies.transparency.held_ports; 5: the
# hybrid matrix's operator column in the spectra; 6: the share of samples the passivity
# controllers act on)
MEASURES_VERSION = 6
# the verdict's cap: a point still undecided at this simulated time is reported undecided
CAP_S = 120.0


def fmus_version(folder: Path = DEFAULT_FMU_DIR) -> str:
    """Hash of the build stamps of the FMUs a sweep runs (fmus/build.py: a stamp changes with the
    model sources bundled into the FMU): a cached point is only reused for the same models."""
    digest = hashlib.sha1()
    for stamp in sorted(Path(folder).glob(".*.stamp")):
        digest.update(stamp.name.encode() + b"=" + stamp.read_bytes())
    return digest.hexdigest()[:12]


@dataclass(frozen=True)
class Point:
    case: int
    controller: str
    step: float = 1e-3
    controller_step: float | None = None       # None: the base step
    delay_fwd: float = 0.0
    delay_bwd: float = 0.0
    coupling: str = "gauss-seidel"
    t_end: float | None = None                # None: the case's study_stop_time (scenarios/caseN.toml)
    excite: bool = False                      # multisine operator force for frequency-domain transparency
    sets: tuple[str, ...] = field(default_factory=tuple)
    channel: tuple[tuple[str, object], ...] = ()   # network model of the channel (KEY, VALUE), e.g. jitter
    fmus: str = field(default_factory=fmus_version, compare=False)   # read where the point is made, not in a worker

    @property
    def stop_time(self) -> float:
        """The first stop time (and the metrics' window): a run whose verdict is undecided by
        then goes on, up to CAP_S."""
        return EXCITE_T_END if self.excite else (self.t_end or case_constants(self.case).study_stop_time)

    @property
    def key(self) -> str:
        """Hash of every setting the row depends on (also the defaults it resolves to), of the
        version of the stability verdict that judges it and of the FMUs that simulate it."""
        settings = {**asdict(self), "stop_time": self.stop_time, "excitation": EXCITATION if self.excite else None,
                    "verdict_version": VERDICT_VERSION, "measures_version": MEASURES_VERSION}
        return hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]


# what a grid takes for a dimension it is not given: Point's defaults, and Case I with the
# paper's controller
GRID_DEFAULTS = {"case": 1, "controller": "ndob"}


def dimension_types() -> dict[str, type]:
    """Each dimension's value type, from Point's annotations ("float | None": a float, or None
    for the base step), and the symmetric delay's."""
    types = {f.name: {"int": int, "str": str}.get(f.type, float) for f in fields(Point) if f.name in DIMENSIONS}
    return {**types, SYMMETRIC_DELAY: float}


def grid(t_end: float | None = None, excite: bool = False, **values) -> list[Point]:
    """The Cartesian product of the dimensions' values (keywords DIMENSIONS, each a sequence; one
    not given takes its default); `delay` (symmetric) replaces the delay_fwd x delay_bwd pairs."""
    unknown = set(values) - set(DIMENSIONS) - {SYMMETRIC_DELAY}
    if unknown:
        raise TypeError(f"grid(): unknown dimensions {', '.join(sorted(unknown))} (expected {', '.join(DIMENSIONS)}, "
                        f"{SYMMETRIC_DELAY})")
    defaults = {**{f.name: f.default for f in fields(Point) if f.name in DIMENSIONS}, **GRID_DEFAULTS}
    axes = {name: tuple(values[name]) if values.get(name) is not None else (defaults[name],) for name in DIMENSIONS}
    symmetric = values.get(SYMMETRIC_DELAY)
    pairs = [(d, d) for d in symmetric] if symmetric is not None else \
        list(itertools.product(axes["delay_fwd"], axes["delay_bwd"]))
    return [Point(c, k, h, hc, f, b, cp, t_end, excite)
            for c, k, h, hc, (f, b), cp in itertools.product(axes["case"], axes["controller"], axes["step"],
                                                              axes["controller_step"], pairs, axes["coupling"])]


# -- excitation for frequency-domain transparency ------------------------------------------------
EXCITATION = {"amplitude": 5.0, "omega": 2.0, "omega_end": 60.0, "count": 14, "base_period": 8.0}
# three 8 s periods of the multisine (the stability test and the estimate use them) after 6 s:
# Case II's disturbance switches at 4.5 s and needs time to settle
EXCITE_T_END = 30.0


def excitation_sets(case: int) -> tuple[str, ...]:
    """Operator force: the case's mean force plus a harmonic multisine (Case II: mean 50 N)."""
    mean = case_constants(case).excitation_offset
    e = EXCITATION
    return ("operator.fr_profile=multisine", f"operator.fr_offset={mean}", f"operator.fr_amplitude={e['amplitude']}",
            f"operator.fr_omega={e['omega']}", f"operator.fr_omega_end={e['omega_end']}",
            f"operator.fr_count={e['count']}", f"operator.fr_base_period={e['base_period']}")


def point_system(point: Point):
    """The System a point runs (InvalidSystem if it cannot be one)."""
    from studies.system import configure
    first = point.stop_time
    return configure(case=point.case, controller=point.controller, step=point.step,
                     controller_step=point.controller_step, delay_fwd=point.delay_fwd, delay_bwd=point.delay_bwd,
                     coupling=point.coupling, t_end=first, sets=point.sets + (excitation_sets(point.case) if point.excite
                                                                              else ()),
                     windows=(f"0:{first}",), horizon=first if point.excite else max(first, CAP_S),
                     channel=tuple(f"{k}={_literal(v)}" for k, v in point.channel))


def check_points(points: list[Point]) -> None:
    """InvalidSystem naming every point of a grid that cannot run, before any of them does: a
    value that can never run is refused, not cached as a failed point."""
    from orchestrator.system import InvalidSystem
    problems = []
    for p in dict.fromkeys(points):
        try:
            point_system(p)
        except InvalidSystem as err:
            problems += [f"{_label(p)}: {problem}" for problem in err.problems]
    if problems:
        raise InvalidSystem(problems)


# -- one point (runs in a worker) ----------------------------------------------------------------
def evaluate(point: Point) -> dict:
    """Co-simulate one point and return its row (never raises: errors become the row's error)."""
    started = time.perf_counter()
    try:
        row = {**_settings_row(point), **_simulate(point)}
    except Exception as err:  # one bad point must not stop a sweep: record what went wrong
        row = failed_row(point, err)
    row["wall_time_s"] = round(time.perf_counter() - started, 3)
    return row


def _settings_row(point: Point) -> dict:
    row = {k: getattr(point, k) for k in ("case", "controller", "step", "delay_fwd", "delay_bwd", "coupling",
                                          "excite")}
    row["channel"] = " ".join(f"{k}={_literal(v)}" for k, v in point.channel)
    row.update(controller_step=point.controller_step or point.step, key=point.key, t_end=point.stop_time)
    return row


def failed_row(point: Point, err: BaseException) -> dict:
    return {**_settings_row(point), "status": "failed", "stable": None,
            "error": f"{type(err).__name__}: {err}".replace("\n", " ")}


KEEP = ("time", "master.x", "master.xd", "slave.x", "operator.f", "environment.f", "e_P", "e_F")


def _simulate(point: Point) -> dict:
    """One point: a co-simulation continued until the stability verdict decides (or CAP_S);
    the metrics are taken over (0, stop_time], the same window for every point."""
    import numpy as np

    from orchestrator.run import Simulation
    from studies.stability import judge

    constants = case_constants(point.case)
    first = point.stop_time
    cap = first if point.excite else max(first, CAP_S)
    system = point_system(point)
    passivity = _passivity_outputs(system)
    keep = KEEP + (("channel_energy",) if "channel_energy" in system.signals else ()) + passivity
    run = Simulation(system, None, progress=False, plot=False, keep=keep)
    if run.refused is not None:         # a start value the model refuses: the point can never run
        raise run.abandon()
    sampling = sorted({c.steps * point.step for c in system.components} - {point.step}) or None
    verdict = None
    random = any(c.channel is not None and not c.channel.is_constant for c in system.connections)
    status = run.advance(cap if random and not point.excite else first)
    while not point.excite and not random:
        data = run.series()
        scales = {"e_P": float(np.max(np.abs(data["master.x"]))) or 1.0,
                  "e_F": float(np.max(np.abs(data["operator.f"]))) or 1.0}
        verdict = judge(data["time"], {"e_P": data["e_P"], "e_F": data["e_F"]}, scales, constants.period,
                        diverged=status != "completed", settle_after=constants.settle_after,
                        sampling_period=sampling, final=run.time >= cap - 1e-9)
        if verdict.decided or run.time >= cap - 1e-9:
            break
        status = run.advance(min(cap, run.time + EXTEND_PERIODS * constants.period))
    data = run.series()
    result = run.finish()
    if random and not point.excite:
        from studies.stability import judge_random
        twin = evaluate(deterministic_twin(point, system))
        verdict = judge_random(data["time"], {"e_P": data["e_P"], "e_F": data["e_F"]},
                               {"e_P": float(np.max(np.abs(data["master.x"]))) or 1.0,
                                "e_F": float(np.max(np.abs(data["operator.f"]))) or 1.0},
                               constants.period, _twin_verdict(twin), diverged=status != "completed",
                               settle_after=constants.settle_after)
    s, window = result.summary, f"0-{first:g}"
    row = {f"{m}_{sig.replace('_', '')}": s["metrics"][sig][window][m] for sig in ("e_P", "e_F")
           for m in ("rms", "max_abs", "final_abs")}
    row.update(diverged=bool(s["diverged"]), status=result.status, error="", simulated_s=run.time)
    if not point.excite:
        row.update(_time_measures(data, constants, first))
        if passivity:
            row["pc_share"] = passivity_share(data, passivity, first)
        ctrl = system.component("controller").start
        row.update(delay_aware_errors(data, first, point.delay_fwd, point.delay_bwd, point.step, ctrl["alpha"],
                                      ctrl["beta"]))
    if verdict is not None:
        row.update(stable=verdict.stable, verdict=verdict.verdict, reason=verdict.reason, factor=verdict.factor,
                   factor_sigma=verdict.factor_sigma, rate=verdict.rate, needed_s=verdict.needed_s,
                   factor_eP=verdict.signals["e_P"].factor if "e_P" in verdict.signals else None,
                   factor_eF=verdict.signals["e_F"].factor if "e_F" in verdict.signals else None)
    if point.excite and not row["diverged"]:
        from studies.transparency import identify
        env, ctrl = system.component("environment").start, system.component("controller").start
        ident = identify(data, system.component("operator").start, env["b"], env["k"], ctrl["alpha"], ctrl["beta"])
        row["transparency_error"] = ident["error"]
        row["transparency_error_magnitude"] = ident["error_magnitude"]
        row.update({k: ident[k] for k in COLUMNS if k.startswith(("felt_", "ideal_")) or k == "perceptual_error"})
        # and the operator-excited column of the hybrid matrix, for its absolute stability (frontier)
        ports = ident.pop("ports")
        row["_spectra"] = {**ident, **{f"port_{k}": v for k, v in ports.items()}}
    return row


def _passivity_outputs(system) -> tuple[str, ...]:
    """The recorded outputs by which a law's passivity controllers report what they took away
    (`pc_force`, `pc_velocity` of tdpa and four-channel)."""
    from orchestrator.checks import recorded_variables
    return tuple(name for name in recorded_variables(system) if name.split(".")[-1] in ("pc_force", "pc_velocity"))


def passivity_share(data: dict, names: tuple[str, ...], window_end: float) -> float:
    """The share of the samples in (0, window_end] at which some passivity controller acts (one
    of `names` is not 0)."""
    import numpy as np
    t = np.asarray(data["time"])
    window = (t > 0) & (t <= window_end + 1e-9)
    acting = np.zeros(int(np.count_nonzero(window)), dtype=bool)
    for name in names:
        acting |= np.asarray(data[name])[window] != 0.0
    return float(np.mean(acting)) if len(acting) else 0.0


ENERGY_TOLERANCE = 1e-9   # of the largest |energy|: below this a negative channel energy is round-off


def _time_measures(data: dict, constants, window_end: float) -> dict:
    """Position drift (the mean of e_P over the last forcing period: what the position error
    keeps once the motion repeats) and the channel's energy over the run (when the law has a
    channel port on both ends): a channel that holds negative energy has generated it."""
    import numpy as np
    t = data["time"]
    last = t > t[-1] - constants.period + 1e-12
    out = {"drift": float(np.mean(data["e_P"][last])) if last.any() else None}
    if "channel_energy" in data and len(data["channel_energy"]):
        e = data["channel_energy"]
        # once the motion repeats, what the channel gains or loses over one forcing period: a
        # channel that generates energy loses it every period (the minimum over the run would
        # grow with the run's length, which the verdict chose)
        per_period = float(e[-1] - e[last][0]) if last.any() else None
        tolerance = ENERGY_TOLERANCE * max(1.0, float(np.max(np.abs(e))))
        out.update(energy_min=float(np.min(e)), energy_max=float(np.max(e)), energy_final=float(e[-1]),
                   energy_per_period=per_period,
                   energy_generated=bool(per_period is not None and per_period < -tolerance))
    return out


def delayed(x, shift: int):
    """x(t - shift steps), holding the first value before the start."""
    import numpy as np
    x = np.asarray(x)
    return x if shift == 0 else np.concatenate([np.full(min(shift, len(x)), x[0]), x[:len(x) - shift]])


def delay_aware_errors(data: dict, window_end: float, delay_fwd: float, delay_bwd: float, step: float,
                       alpha: float, beta: float) -> dict:
    """RMS over (0, window_end] of the errors a delay leaves the slave and the operator at best
    (docs/MODEL.md, section "Transparency"):

        e_P,T(t) = x_m(t - T_fwd) - alpha x_s(t)        (the slave can follow x_m only T_fwd late)
        e_F,T(t) = f_h(t) + beta f_e(t - T_bwd)         (the operator can feel f_e only T_bwd late)
        lag bound = RMS of x_m(t) - x_m(t - T_fwd)      (e_P of a slave that follows x_m(t - T_fwd) exactly)

    and e_P's RMS as a multiple of the lag bound (1: as good as the delay allows; nan at T = 0)."""
    import numpy as np
    t = np.asarray(data["time"])
    window = (t > 0) & (t <= window_end + 1e-9)
    fwd, bwd = round(delay_fwd / step), round(delay_bwd / step)
    x_m, x_s = np.asarray(data["master.x"]), np.asarray(data["slave.x"])

    def rms(e):
        return float(np.sqrt(np.mean(np.square(e[window]))))

    lag = rms(x_m - delayed(x_m, fwd))
    e_p = rms(x_m - alpha * x_s)
    return {"rms_eP_T": rms(delayed(x_m, fwd) - alpha * x_s),
            "rms_eF_T": rms(np.asarray(data["operator.f"]) + beta * delayed(data["environment.f"], bwd)),
            "lag_bound": lag, "eP_over_lag": e_p / lag if lag > 0 else float("nan")}


def with_twin_verdict(row: dict, twin: dict) -> dict:
    """An excited point's row with the verdict of the same point without excitation: the
    excitation is an input, not a change of the loop (and 30 s with an 8 s excitation period
    could not decide)."""
    return {**row, **{k: twin.get(k) for k in ("stable", "verdict", "factor", "factor_sigma", "rate", "needed_s",
                                              "factor_eP", "factor_eF")},
            "reason": f"from the same point without excitation: {twin.get('reason')}"}


def deterministic_twin(point: Point, system) -> Point:
    """The point with the channel's largest delay (delay + variation + jitter, up to whole base
    steps) as a constant delay and no loss: what judge_random compares a random run with."""
    def largest(direction: str) -> float:
        model = next((c.channel for c in system.connections if c.channel is not None
                      and c.channel.stream == direction), None)
        if model is None:
            return system.channel[direction]
        return tidy(math.ceil((model.delay + model.variation + model.jitter) / point.step - 1e-9) * point.step)
    return replace(point, delay_fwd=largest("forward"), delay_bwd=largest("backward"), channel=())


def _twin_verdict(row: dict):
    from studies.stability import UNDECIDED, Verdict
    verdict = row.get("verdict") or UNDECIDED
    reason = row.get("reason") or row.get("error") or "no verdict"
    nan = math.nan
    return Verdict(verdict, f"{reason}; twin delays {row['delay_fwd']:g}/{row['delay_bwd']:g} s", nan, nan, nan, nan,
                   0.0, None, nan, nan, {})


def _literal(value) -> str:
    """A channel setting as the command line writes it (TOML literal)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return f'"{value}"' if isinstance(value, str) else repr(value)


EXTEND_PERIODS = 4   # an undecided run goes on by this many forcing periods at a time


# -- executing points ----------------------------------------------------------------------------
class OutputInUse(Exception):
    """Another process holds the output folder's points.lock."""


class PointStore:
    """points.csv as a cache: rows by key; add() appends a row and flushes it to disk at once.
    One store per folder at a time: it holds an exclusive lock on points.lock until close()
    (or until its process ends), and a second one raises OutputInUse instead of computing the
    same points again and appending duplicate rows."""

    def __init__(self, out: Path):
        import fcntl
        import threading
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._lockfile = open(self.out / "points.lock", "a")
        try:
            fcntl.flock(self._lockfile, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lockfile.close()
            raise OutputInUse(f"{self.out} is in use by another sweep (it holds {self.out / 'points.lock'}): "
                              "wait for it to finish, or give another --out") from None
        self.path = self.out / "points.csv"
        self.rows = {row["key"]: row for row in read_points(self.path)}
        self._lock = threading.Lock()
        if self.path.exists() and _header(self.path) != list(COLUMNS):
            # written by a version with other columns: rewritten with these, what it lacks empty,
            # so that the rows appended below line up with the header (whole or not at all)
            partial = self.path.with_suffix(".csv.partial")
            with open(partial, "w", newline="") as handle:
                writer = csv.DictWriter(handle, fieldnames=COLUMNS, extrasaction="ignore")
                writer.writeheader()
                writer.writerows(self.rows.values())
            os.replace(partial, self.path)
        fresh = not self.path.exists()
        self._handle = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._handle, fieldnames=COLUMNS, extrasaction="ignore")
        if fresh:
            self._writer.writeheader()
            self._handle.flush()

    def add(self, row: dict) -> dict:
        spectra = row.pop("_spectra", None)
        with self._lock:
            if spectra is not None:
                _save_spectra(self.out, row["key"], spectra)
            cells = {k: _cell(row.get(k)) for k in COLUMNS}
            self._writer.writerow(cells)
            self._handle.flush()
            os.fsync(self._handle.fileno())
            self.rows[row["key"]] = {k: str(v) for k, v in cells.items()}
        return self.rows[row["key"]]

    def close(self) -> list[dict]:
        """points.json from points.csv, and the lock released; the rows of the file."""
        self._handle.close()
        rows = read_points(self.path)
        if not self._lockfile.closed:
            jsonio.write(self.out / "points.json", [_typed(r) for r in rows])
            self._lockfile.close()
        return rows


class Executor:
    """Where points run: a local process pool (default) or a Dask cluster (`scheduler`).

    The local pool holds at most `workers` processes for the whole run: at most `workers` tasks
    are in flight (submit waits for a free slot), and a pool is retired only when it is idle.
    Every POOL_TASKS tasks per worker the pool is replaced: every FMU instance leaves a little
    memory behind in its interpreter (fmus/fmisupport/bootstrap.py keeps the script's globals
    alive), and CPython 3.11's `max_tasks_per_child` can hang the pool when workers are replaced
    (seen here). A pool broken by a dead worker is replaced the same way; `imap` runs the tasks
    that were in flight once more. The workers exit when the process that started them dies
    (kill -9 included), instead of finishing runs nobody will read.
    """

    POOL_TASKS = 24

    def __init__(self, workers: int | None = None, scheduler: str | None = None):
        import threading
        self.scheduler = scheduler
        self.workers = workers or os.cpu_count() or 1
        self._cond = threading.Condition()
        self._pool, self._count, self._running, self._broken = None, 0, 0, False
        if scheduler:
            from distributed import Client
            self.client = Client(scheduler)

    def submit(self, fn, *args):
        if self.scheduler:
            return self.client.submit(fn, *args, pure=False)
        from concurrent.futures import ProcessPoolExecutor
        with self._cond:
            self._cond.wait_for(lambda: self._running < self.workers)
            if self._pool is None or self._broken or self._count >= self.POOL_TASKS * self.workers:
                self._cond.wait_for(lambda: self._running == 0)      # retire an idle pool only
                if self._pool is not None:
                    self._pool.shutdown(wait=True)
                self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=worker_context(),
                                                 initializer=exit_with_parent, initargs=(os.getpid(),))
                self._count, self._broken = 0, False
            self._running += 1
            self._count += 1
            try:
                future = self._pool.submit(fn, *args)
            except Exception:
                self._running -= 1
                raise
        future.add_done_callback(self._finished)
        return future

    def _finished(self, future) -> None:
        from concurrent.futures.process import BrokenProcessPool
        with self._cond:
            self._running -= 1
            if not future.cancelled() and isinstance(future.exception(), BrokenProcessPool):
                self._broken = True
            self._cond.notify_all()

    def imap(self, fn, tasks):
        """(index, future) of every task of `tasks` (argument tuples) as it completes, with at most
        `workers` in flight: the caller sees progress from the first result on. A task whose
        worker died (BrokenProcessPool) runs once more in a new pool before its failure counts."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool
        if self.scheduler:
            from distributed import as_completed
            futures = {self.submit(fn, *task): i for i, task in enumerate(tasks)}
            for future in as_completed(futures):
                yield futures[future], future
            return
        queue, pending, retried = list(enumerate(tasks))[::-1], {}, set()
        while queue or pending:
            while queue and len(pending) < self.workers:
                i, task = queue.pop()
                pending[self.submit(fn, *task)] = (i, task)
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                i, task = pending.pop(future)
                if isinstance(future.exception(), BrokenProcessPool) and i not in retried:
                    retried.add(i)
                    queue.append((i, task))
                else:
                    yield i, future

    def close(self) -> None:
        if self.scheduler:
            self.client.close()
        elif self._pool is not None:
            self._pool.shutdown(cancel_futures=True)


# what every run in a worker imports: loaded once in the fork server, so that a new worker is a
# fork of an interpreter that has them (a spawned one spent about 1 s of CPU importing them)
WORKER_PRELOAD = ["numpy", "fmpy", "orchestrator.run", "studies.system", "studies.runs", "studies.sweep",
                  "studies.transparency", "reference.continuous", "reference.linear"]


def worker_context():
    """Workers forked from a fork server of this process (a fresh interpreter, never this one:
    no FMU of this process is copied into a worker), with WORKER_PRELOAD imported there."""
    import multiprocessing
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(WORKER_PRELOAD)
    return context


def alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:        # no /proc: os.kill's answer stands
        return True


def exit_with_parent(parent: int) -> None:
    """Worker initializer: exit as soon as `parent`, the process whose pool this worker serves,
    has ended. (The worker's own parent is the fork server, which every worker keeps alive: it
    holds the server's liveness pipe.)"""
    import threading

    def watch():
        while alive(parent):
            time.sleep(PARENT_POLL)
        os._exit(1)
    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


PARENT_POLL = 0.5   # s between a worker's looks at its parent


def run_sweep(points: list[Point], out: Path, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> list[dict]:
    """Evaluate the points not yet in out/points.csv; returns every row of the file. Raises
    InvalidSystem before any run if a point cannot be configured (check_points), and after the
    others if a model refused a point's start values when it initialised; such a point is not
    cached."""
    check_points(points)
    store = PointStore(out)
    wanted = list(dict.fromkeys(points))
    # an excited point takes the verdict of its twin without excitation: the twins go first
    twins = {p.key: replace(p, excite=False) for p in wanted if p.excite}
    plain = list(dict.fromkeys([p for p in wanted if not p.excite] + list(twins.values())))
    phases = ([p for p in plain if p.key not in store.rows], [p for p in wanted if p.excite and p.key not in store.rows])
    bar = _bar(sum(map(len, phases)), progress)
    executor = Executor(workers, scheduler) if any(phases) else None
    refused: list[str] = []
    try:
        for phase in phases:
            if executor is None or not phase:
                continue
            for i, future in executor.imap(evaluate, [(p,) for p in phase]):
                try:
                    row = future.result()
                except Exception as err:   # its worker died twice (evaluate itself never raises)
                    row = failed_row(phase[i], err)
                if row["status"] == "failed" and row["error"].startswith(REFUSED):
                    refused.append(f"{_label(phase[i])}: {row['error'][len(REFUSED):].strip().lstrip('- ')}")
                    continue                # never cached: it can never run
                if row.get("excite") and row["key"] in twins:
                    row = with_twin_verdict(row, store.rows[twins[row["key"]].key])
                store.add(row)
                if bar is not None:
                    bar.update(1)
    finally:
        if executor is not None:
            executor.close()
        if bar is not None:
            bar.close()
        rows = store.close()        # also when interrupted: points.json and the lock
    if refused:
        from orchestrator.system import InvalidSystem
        raise InvalidSystem(refused)
    return rows


REFUSED = "InvalidSystem: invalid system:"


def _label(p: Point) -> str:
    return f"case {p.case} {p.controller} step {p.step!r} delay {p.delay_fwd!r}/{p.delay_bwd!r}" + \
        (f" {' '.join(p.sets)}" if p.sets else "")


def _header(path: Path) -> list[str]:
    with open(path, newline="") as handle:
        return next(csv.reader(handle), [])


def read_points(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _bar(total: int, progress: bool):
    if not progress or total == 0:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="point", desc="sweep")


def _cell(value):
    if isinstance(value, float) and not math.isfinite(value):
        return "inf" if value > 0 else ("-inf" if value < 0 else "nan")
    return "" if value is None else value


def _typed(row: dict) -> dict:
    out = {}
    for k, v in row.items():
        if v in ("True", "False"):
            out[k] = v == "True"
        elif v == "":
            out[k] = None
        else:
            try:
                out[k] = int(v) if k == "case" else float(v)
            except ValueError:
                out[k] = v
    return out


def _save_spectra(out: Path, key: str, spectra: dict) -> None:
    import numpy as np
    folder = Path(out) / "spectra"
    folder.mkdir(exist_ok=True)
    np.savez(folder / f"{key}.npz", **{k: np.asarray(v) for k, v in spectra.items() if k != "error"})

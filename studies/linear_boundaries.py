"""Stability boundaries from the linearised loop (reference/linear.py) instead of co-simulations.

For one case and controller: the largest controller sampling period ("sampling"), symmetric
one-way delay ("delay"), forward delay ("delay_fwd") or backward delay ("delay_bwd") at which the
spectral radius of the linearised co-simulation is below 1, searched on whole multiples of the
base step `step` as studies/boundaries.py does with co-simulations (sampling: the base step is
`step` and the controller samples every n steps; delays: the controller runs at the base step).
One crossing is assumed (stable below, unstable above; both ends are evaluated first, a top that
is still stable is reported as "> top"), and the rho of both sides is reported.

A point is stable when its `Analysis.stable` holds (rho per period < 1, no growing autonomous
block); its `converged` says whether Newton reached its tolerance: a point that did not is
reported unstable if rho > 1 at its best iterate (far from any orbit of a loop that unstable,
every neighbour runs away: top-of-bracket points such as Case II NDOB at 50 ms forward delay,
rho ~ 1e31), and raises otherwise (no verdict). A point whose loop blows up within a shooting segment even with the
shortest segments has no steady state the method can reach: it is reported unstable with
rho = inf and the reason (the loop itself, the co-simulation's discretisation, has blown up). The exact method's cost is proportional to the grid period (the sampling period not dividing the
forcing period P: the smallest common multiple); sampling periods whose grid period is more than
`max_grid_multiple` forcing periods (default 64, as studies/stability.py) are left out of the
search, which then runs on the remaining values; the values between the two sides it could not
evaluate are reported (`unresolved`). At 1 ms and P = 2 s no period up to 50 ms is left out (at
most 49 P); at 0.1 ms many are (12.7 ms: 127 P).

Parallel: with `workers` > 1 (default: every core) each round of the search evaluates `workers`
points of the bracket at once in a process pool (the bracket shrinks by workers + 1 per round
instead of 2); the workers come from the sweeps' fork server (studies.sweep.worker_context), which
imports the caller's main module as spawn does, so a script that calls this must guard its
main code (`if __name__ == "__main__":`); `workers=1` runs in the caller. `find_all` runs the
boundaries one after the other on one pool.

API:
  linear_point(case, controller, step, controller_step, delay_fwd, delay_bwd, sets) -> Point
  linear_boundaries(case, controller, kind, step=1e-3, top=0.05, bracket=None, workers=None, ...)
      -> LinearBoundary (largest_stable, smallest_unstable [s], rho_stable, rho_unstable, points)
  find_all(cases, controllers, kinds=KINDS, step, top, workers) -> [LinearBoundary]
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

from orchestrator.system import tidy

KINDS = ("sampling", "delay", "delay_fwd", "delay_bwd")


@dataclass(frozen=True)
class Point:
    case: int
    controller: str
    step: float
    controller_step: float | None
    delay_fwd: float
    delay_bwd: float
    stable: bool
    rho: float                  # spectral radius per forcing period (inf: diverged before the steady state)
    rate: float                 # ln(rho) / P [1/s]
    kind: str                   # equilibrium | periodic orbit | diverged
    grid_period: float | None
    residual: float | None
    converged: bool | None      # Newton reached its tolerance
    frequency_hz: float | None  # of the dominant multiplier (modulo 1 / grid period)
    wall_time_s: float
    cpu_time_s: float
    reason: str = ""


@dataclass(frozen=True)
class LinearBoundary:
    case: int
    controller: str
    kind: str
    step: float
    top: float
    largest_stable: float | None     # seconds; None: unstable already at the smallest value
    smallest_unstable: float | None  # seconds; None: still stable at the top of the bracket
    rho_stable: float | None         # rho per period at largest_stable
    rho_unstable: float | None       # at smallest_unstable
    evaluations: int
    wall_time_s: float
    points: tuple = field(default=(), repr=False)   # every Point evaluated, by value
    unresolved: tuple = ()           # values between the sides left out (grid period too long)

    def describe(self) -> str:
        def ms(x):
            return "-" if x is None else f"{x * 1e3:g} ms"
        hi = f"> {ms(self.top)}" if self.smallest_unstable is None else ms(self.smallest_unstable)
        rs = "-" if self.rho_stable is None else f"{self.rho_stable:.4g}"
        ru = "-" if self.rho_unstable is None else f"{self.rho_unstable:.4g}"
        gap = f", {len(self.unresolved)} value(s) between left out" if self.unresolved else ""
        return (f"case {self.case} {self.controller} {self.kind}: largest stable {ms(self.largest_stable)} "
                f"(rho {rs}), smallest unstable {hi} (rho {ru}){gap}; {self.evaluations} points, "
                f"{self.wall_time_s:.1f} s at {self.step * 1e3:g} ms resolution")


def linear_point(case: int, controller: str, step: float = 1e-3, controller_step: float | None = None,
                 delay_fwd: float = 0.0, delay_bwd: float = 0.0, sets: tuple[str, ...] = (),
                 max_grid_multiple: int | None = None, placement: str | None = None) -> Point:
    """The linearised loop of one point (runs in a worker)."""
    from reference.linear import MAX_GRID_MULTIPLE, analyse
    from studies.system import case_constants, configure
    started, cpu = time.perf_counter(), time.process_time()
    constants = case_constants(case)
    system = configure(case=case, controller=controller, step=step, controller_step=controller_step,
                       delay_fwd=delay_fwd, delay_bwd=delay_bwd, sets=tuple(sets), placement=placement)
    common = dict(case=case, controller=controller, step=step, controller_step=controller_step,
                  delay_fwd=delay_fwd, delay_bwd=delay_bwd)
    try:
        a = analyse(system, constants.period, constants.settle_after,
                    max_grid_multiple=max_grid_multiple or MAX_GRID_MULTIPLE)
    except RuntimeError as err:    # the loop blew up before or during the search for the steady state
        if "diverged" not in str(err):
            raise
        return Point(**common, stable=False, rho=math.inf, rate=math.inf, kind="diverged", grid_period=None,
                     residual=None, converged=None, frequency_hz=None,
                     wall_time_s=round(time.perf_counter() - started, 3),
                     cpu_time_s=round(time.process_time() - cpu, 3), reason=str(err))
    if not a.converged and a.stable:
        raise RuntimeError(f"{common}: Newton did not converge (residual {a.residual:.2g}) and the best iterate "
                           f"has rho = {a.rho:.4g} < 1: no verdict")
    dominant = a.multipliers[0].frequency_hz if a.multipliers else None
    return Point(**common, stable=a.stable, rho=a.rho, rate=a.rate, kind=a.kind, grid_period=a.grid_period,
                 residual=a.residual, converged=a.converged, frequency_hz=dominant,
                 wall_time_s=round(time.perf_counter() - started, 3), cpu_time_s=round(time.process_time() - cpu, 3),
                 reason=a.summary())


def _settings(kind: str, n: int, step: float) -> dict:
    value = tidy(n * step)
    if kind == "sampling":
        return {"controller_step": value}
    if kind == "delay":
        return {"delay_fwd": value, "delay_bwd": value}
    if kind == "delay_fwd":
        return {"delay_fwd": value}
    if kind == "delay_bwd":
        return {"delay_bwd": value}
    raise ValueError(f"kind = {kind!r}: expected one of {', '.join(KINDS)}")


def _evaluate(args) -> Point:
    case, controller, kind, n, step, sets, max_grid_multiple, placement = args
    try:
        return linear_point(case, controller, step, sets=sets, max_grid_multiple=max_grid_multiple,
                            placement=placement, **_settings(kind, n, step))
    except Exception as err:      # name the point: the traceback comes from another process
        raise RuntimeError(f"the linearised loop of case {case}, {controller}, {kind} = {n} steps of {step:g} s: "
                           f"{type(err).__name__}: {err}") from err


class _Pool:
    """Points in worker processes (studies.sweep.worker_context), or in this one."""

    def __init__(self, workers: int | None):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.pool = None
        if self.workers > 1:
            from studies.sweep import worker_context
            self.pool = ProcessPoolExecutor(self.workers, mp_context=worker_context())

    def map(self, jobs: list) -> list[Point]:
        if self.pool is None:
            return [_evaluate(j) for j in jobs]
        return list(self.pool.map(_evaluate, jobs))

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()


def _interior(lo: int, hi: int, count: int, cost=None) -> list[int]:
    """Up to `count` distinct whole numbers strictly between lo and hi, evenly spread; with
    `cost(n)`, each is the cheapest within a quarter of the spacing of its even place (nearest
    to it among equals): a sampling period that divides the forcing period costs one period of
    shooting, one that does not costs the grid period."""
    spacing = (hi - lo) / (count + 1)
    points = set()
    for i in range(1, count + 1):
        ideal = lo + spacing * i
        if cost is None:
            points.add(round(ideal))
            continue
        reach = max(0, math.floor(spacing / 4))
        candidates = [n for n in range(round(ideal) - reach, round(ideal) + reach + 1) if lo < n < hi]
        if candidates:
            points.add(min(candidates, key=lambda n: (cost(n), abs(n - ideal))))
    points = sorted(n for n in points if lo < n < hi)
    return points or ([(lo + hi) // 2] if hi - lo > 1 else [])


def _search(evaluate, values: list[int], width: int, cost=None):
    """(largest stable n, smallest unstable n, points): k-section of the sorted whole numbers
    `values` with `width` points per round (cost(n): see _interior), one crossing assumed."""
    seen: dict[int, Point] = {}

    def run(ns):
        todo = [n for n in ns if n not in seen]
        for n, p in zip(todo, evaluate(todo)):
            seen[n] = p

    lo, hi = 0, len(values) - 1
    run([values[lo], values[hi]])
    if not seen[values[lo]].stable:
        return None, values[lo], seen
    if seen[values[hi]].stable:
        return values[hi], None, seen
    by_index = None if cost is None else (lambda i: cost(values[i]))
    while hi - lo > 1:
        inner = _interior(lo, hi, width, by_index)
        run([values[i] for i in inner])
        unstable = [i for i in inner if not seen[values[i]].stable]
        hi = min(unstable + [hi])
        lo = max([i for i in inner if seen[values[i]].stable and i < hi] + [lo])
    return values[lo], values[hi], seen


def linear_boundaries(case: int, controller: str, kind: str, step: float = 1e-3, top: float = 0.05,
                      bracket: tuple[float, float] | None = None, workers: int | None = None,
                      sets: tuple[str, ...] = (), max_grid_multiple: int | None = None,
                      placement: str | None = None, pool: _Pool | None = None) -> LinearBoundary:
    """The boundary of `kind` (KINDS) for one case and controller, at the resolution `step`
    (module docstring). `bracket` = (low, high) in seconds narrows the search (e.g. around the
    boundary found at a coarser step); default (smallest value, top). With periodic inputs, the
    sampling periods whose grid period is more than `max_grid_multiple` (default 64) forcing
    periods are left out of the search: `unresolved` lists those between the two sides."""
    from reference.linear import MAX_GRID_MULTIPLE, constant_inputs
    from reference.loop import Loop
    from studies.system import case_constants, configure
    if kind not in KINDS:
        raise ValueError(f"kind = {kind!r}: expected one of {', '.join(KINDS)}")
    started = time.perf_counter()
    lowest = 1 if kind == "sampling" else 0
    if bracket is None:
        lo, hi = lowest, max(lowest + 1, math.floor(top / step + 1e-9))
    else:
        lo = max(lowest, math.floor(bracket[0] / step + 1e-9))
        hi = max(lo + 1, math.ceil(bracket[1] / step - 1e-9))
        top = hi * step
    values, cost = list(range(lo, hi + 1)), None
    limit = max_grid_multiple or MAX_GRID_MULTIPLE
    if kind == "sampling" and not constant_inputs(Loop(configure(case=case, controller=controller, step=step,
                                                                 sets=tuple(sets), placement=placement))):
        n_p = round(case_constants(case).period / step)
        cost = lambda n: n // math.gcd(n_p, n)      # grid period / forcing period
        values = [n for n in values if cost(n) <= limit]
    own = pool is None
    pool = pool or _Pool(workers)
    try:
        def evaluate(ns):
            return pool.map([(case, controller, kind, n, step, tuple(sets), limit, placement) for n in ns])
        lo_n, hi_n, seen = _search(evaluate, values, pool.workers, cost)
    finally:
        if own:
            pool.close()
    unresolved = ()
    if lo_n is not None and hi_n is not None:
        unresolved = tuple(tidy(n * step) for n in range(lo_n + 1, hi_n))
    return LinearBoundary(case, controller, kind, step, tidy(top),
                          None if lo_n is None else tidy(lo_n * step), None if hi_n is None else tidy(hi_n * step),
                          None if lo_n is None else seen[lo_n].rho, None if hi_n is None else seen[hi_n].rho,
                          len(seen), round(time.perf_counter() - started, 3),
                          tuple(seen[n] for n in sorted(seen)), unresolved)


def find_all(cases=(1, 2), controllers=("ndob", "occ", "dc", "mssmc"), kinds=KINDS, step: float = 1e-3,
             top: float = 0.05, workers: int | None = None) -> list[LinearBoundary]:
    """Every boundary, one after the other, each search using the whole pool."""
    pool = _Pool(workers)
    try:
        return [linear_boundaries(c, k, kind, step, top, pool=pool) for c in cases for k in controllers
                for kind in kinds]
    finally:
        pool.close()

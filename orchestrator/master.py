"""The master algorithm: fixed base step, Jacobi or Gauss-Seidel, multi-rate, delay lines.

Components are anything with the `Component` shape (an FMU, or a fake in the tests):
`input_names`, `output_names`, numpy arrays `inputs` / `outputs`, and the calls, in this order:
setup(t0, t_end); exit_initialization() (after its inputs are written); then per step
exchange(t, h) -> bool: write `inputs` into the model, step, and read `outputs` back (False:
the step was discarded, outputs not read); close().

Time is t_k = t0 + k h from the integer round counter k, never accumulated.

History. Row r of the ring buffer H holds every component's published outputs at t_r. A
component with rate n steps over n base steps; its new outputs are published at the round its
step ends (held before that). Rows before t0 hold the initial outputs, so a receiver sees the
sender's initial output until the first delayed value arrives.

Round k (from t_k to t_{k+1}), components visited in `order`:
  jacobi        a component due at k (k % n == 0) steps over [t_k, t_k + n h] with inputs from
                row k - lag (lag = delay / h): every link adds one step of delay.
  gauss-seidel  a component due at k ((k + 1) % n == 0) steps over [t_{k+1-n}, t_{k+1}]; an
                input from a component earlier in the order reads row k + 1 - lag (the value
                just published), from a later one row k - lag. In the right order (plants,
                then the feedthrough components that read them) no link adds delay.
After its turn a component publishes into row k + 1 (new outputs if its step ended, else held).
Initialization runs in `order` for both couplings: each component's inputs are written from
the outputs published so far, then it leaves initialization mode and publishes.

Observers and manipulators (libcosim's two extension points): `run`'s observe(k, t_k, row)
sees each completed round (recording, divergence and progress are observers, orchestrator/run.py);
a manipulator of a component acts on it before each of its steps, after its inputs are gathered
(`before_step(first)`, first: the round its step starts at): it may override an input or set a
parameter (orchestrator/events.py: the system's timed events).

A link with a network model (orchestrator/links.py) reads, in round k, the row its schedule
names (`Link.rows[k]`: the newest packet arrived by then) instead of row k + f - lag.

The history is only as deep as the run can need: `horizon` is the number of rounds the master
may run, so a lag beyond it (a delayed value that cannot arrive within the run) reads the
initial outputs from a buffer of horizon + 3 rows, not of lag + 2.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np


class Component(Protocol):
    name: str
    input_names: list[str]
    output_names: list[str]
    inputs: np.ndarray
    outputs: np.ndarray

    def setup(self, start_time: float, stop_time: float) -> None: ...
    def exit_initialization(self) -> None: ...
    def exchange(self, time: float, step: float) -> bool: ...
    def close(self) -> None: ...


class Manipulator(Protocol):
    component: str                                  # the name of the component it acts on

    def before_step(self, first: int) -> None: ...  # first: the round the component's step starts at


@dataclass(frozen=True, eq=False)
class Link:
    """output `source.output` -> input `target.input`, delayed by `lag` base steps, or read
    from the rows of a schedule (the row to read in round k, for k up to the horizon)."""

    source: str
    output: str
    target: str
    input: str
    lag: int = 0
    rows: np.ndarray | None = None


@dataclass(frozen=True)
class Outcome:
    rounds: int                 # rounds completed
    time: float                 # time reached
    discarded_by: str | None    # component whose step was discarded, if any
    stopped: bool               # an observer asked to stop


class _Plan:
    """Per component: where its outputs live in a history row, and where its inputs come from."""

    def __init__(self, comp: Component, start: int, rate: int):
        self.comp, self.rate = comp, rate
        self.start, self.stop = start, start + len(comp.output_names)
        self.columns = slice(self.start, self.stop)
        self.src: np.ndarray = np.zeros(0, dtype=np.intp)
        self.offset: np.ndarray = np.zeros(0, dtype=np.intp)   # row = (k + offset) % depth
        self.common_offset: int | None = None                   # all inputs from one row (the usual case)
        self.scheduled: list[tuple[int, int, np.ndarray]] = []  # (input position, column, rows by round)
        self.phase = 0                                          # due at rounds k with (k + phase) % rate == 0
        self.pending = np.zeros(len(comp.output_names))
        self.arrival = -1
        self.gather = self.exchange = self.outputs = None   # bound in initialize, after the setup
        self.manipulators: list[Manipulator] = []


class MasterAlgorithm:
    def __init__(self, components: Sequence[Component], links: Sequence[Link], rates: dict[str, int],
                 coupling: str, step: float, start_time: float, horizon: int | None = None,
                 manipulators: Sequence[Manipulator] = ()):
        if coupling not in ("jacobi", "gauss-seidel"):
            raise ValueError(f"coupling = {coupling!r}: expected 'jacobi' or 'gauss-seidel'")
        self.coupling, self.step, self.start_time = coupling, step, start_time
        self.horizon = horizon
        self.components = list(components)
        self.plans: list[_Plan] = []
        column = 0
        for comp in self.components:
            self.plans.append(_Plan(comp, column, rates.get(comp.name, 1)))
            column += len(comp.output_names)
        by_name = {p.comp.name: p for p in self.plans}
        for m in manipulators:
            if m.component not in by_name:
                raise ValueError(f"a manipulator of {m.component!r}: no such component")
            by_name[m.component].manipulators.append(m)
        self.width = column
        self.names = [f"{p.comp.name}.{o}" for p in self.plans for o in p.comp.output_names]
        index = {name: i for i, name in enumerate(self.names)}
        position = {c.name: i for i, c in enumerate(self.components)}
        def lag_of(link: Link) -> int:
            # a value older than the whole run is the initial output whatever the exact lag
            return link.lag if horizon is None else min(link.lag, horizon + 1)

        def age_of(link: Link) -> int:
            if link.rows is None:
                return lag_of(link)
            if horizon is None or len(link.rows) < horizon:
                raise ValueError(f"{link.target}.{link.input}: a scheduled link needs rows for the whole horizon")
            return int(np.max(np.arange(len(link.rows)) + 1 - link.rows, initial=0))

        self.depth = max((age_of(link) for link in links), default=0) + 2
        for plan in self.plans:
            mine = {link.input: link for link in links if link.target == plan.comp.name}
            missing = [n for n in plan.comp.input_names if n not in mine]
            if missing:
                raise ValueError(f"{plan.comp.name}: inputs without a link: {', '.join(missing)}")
            ordered = [mine[n] for n in plan.comp.input_names]
            plan.src = np.array([index[f"{l.source}.{l.output}"] for l in ordered], dtype=np.intp)
            fresh = [coupling == "gauss-seidel" and position[l.source] < position[plan.comp.name] for l in ordered]
            plan.offset = np.array([int(f) - lag_of(l) for f, l in zip(fresh, ordered)], dtype=np.intp)
            plan.scheduled = [(i, int(plan.src[i]), l.rows) for i, l in enumerate(ordered) if l.rows is not None]
            if len(set(plan.offset.tolist())) == 1 and not plan.scheduled:
                plan.common_offset = int(plan.offset[0])
            plan.phase = 0 if coupling == "jacobi" else 1
        self.history = np.zeros((self.depth, self.width))
        self.k = 0

    def time_of(self, k: int) -> float:
        return self.start_time + k * self.step

    def _gatherer(self, plan: _Plan) -> Callable[[int], None]:
        """gather(k): write the component's inputs for round k from the history (bound once per
        run: the master's cost per step is mostly Python's per-call overhead)."""
        history, depth, inputs = self.history, self.depth, plan.comp.inputs
        if plan.common_offset is not None:
            offset, src = plan.common_offset, plan.src

            def gather(k: int) -> None:
                history[(k + offset) % depth].take(src, out=inputs)
            return gather
        offsets, src, scheduled = plan.offset, plan.src, plan.scheduled

        def gather(k: int) -> None:
            if len(src):
                inputs[:] = history[(k + offsets) % depth, src]
            for i, column, rows in scheduled:
                inputs[i] = history[rows[k] % depth, column]
        return gather

    def initialize(self, stop_time: float) -> np.ndarray:
        """Set up every component and return the outputs published at t0."""
        for plan in self.plans:
            plan.comp.setup(self.start_time, stop_time)
            # bound after setup: a component may choose its exchange there (FmuComponent does)
            plan.gather = self._gatherer(plan)
            plan.exchange, plan.outputs = plan.comp.exchange, plan.comp.outputs
        row = self.history[0]
        for plan in self.plans:
            if len(plan.src):
                plan.comp.inputs[:] = row[plan.src]
            plan.comp.exit_initialization()
            row[plan.start:plan.stop] = plan.comp.outputs
        self.history[:] = row
        return self.history[0]

    def round(self) -> str | None:
        """Advance one base step; returns the name of a component that discarded, else None."""
        k, depth, history = self.k, self.depth, self.history
        nxt = history[(k + 1) % depth]
        now = history[k % depth]
        for plan in self.plans:
            columns = plan.columns
            if (k + plan.phase) % plan.rate == 0:  # due this round
                first = k + plan.phase - plan.rate if plan.phase else k
                plan.gather(k)
                for m in plan.manipulators:
                    m.before_step(first)
                if not plan.exchange(self.start_time + first * self.step, plan.rate * self.step):
                    return plan.comp.name
                plan.arrival = first + plan.rate
                if plan.arrival == k + 1:
                    nxt[columns] = plan.outputs
                    continue
                plan.pending[:] = plan.outputs
            if plan.arrival == k + 1:
                nxt[columns] = plan.pending
            else:
                nxt[columns] = now[columns]
        self.k = k + 1
        return None

    def run(self, rounds: int, observe: Callable[[int, float, np.ndarray], bool] | None = None) -> Outcome:
        """`rounds` more base steps; observe(k, t_k, row) after each, returning True to stop.
        A run may be continued by calling run again, up to the horizon."""
        if self.horizon is not None and self.k + rounds > self.horizon:
            raise ValueError(f"{rounds} more rounds from round {self.k} go beyond the horizon of {self.horizon} "
                             "rounds the master was built for")
        for _ in range(rounds):
            culprit = self.round()
            if culprit is not None:
                return Outcome(self.k, self.time_of(self.k), culprit, False)
            if observe is not None and observe(self.k, self.time_of(self.k), self.history[self.k % self.depth]):
                return Outcome(self.k, self.time_of(self.k), None, True)
        return Outcome(self.k, self.time_of(self.k), None, False)

    def close(self) -> None:
        for plan in self.plans:
            plan.comp.close()

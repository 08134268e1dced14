"""The system model: components, connections, sites, the System, and its problems.

A leaf module: it imports nothing of the project. Loaders (TOML: orchestrator/scenario.py,
SSP: orchestrator/ssp.py) turn files into plain data, orchestrator/build.py turns that data
into a System and reports every structural problem at once, orchestrator/checks.py checks the
System against its FMUs.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

SITES = ("local", "remote")
COUPLINGS = ("jacobi", "gauss-seidel")
DELAYS_VIA = ("connections", "fmu")
STEP_TOLERANCE = 1e-9  # relative tolerance for "a whole multiple of the step"


class InvalidSystem(Exception):
    """An invalid system: `problems` lists every problem found, not just the first."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("invalid system:\n" + "\n".join(f"  - {p}" for p in self.problems))

    def __reduce__(self):   # rebuilt from its problems when it crosses a process boundary
        return type(self), (self.problems,)


@dataclass(frozen=True)
class Component:
    name: str
    fmu: Path
    site: str
    steps: int                         # communication step = steps * base step
    start: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    source: str
    output: str
    target: str
    input: str
    delay: float                       # seconds (the constant part of the link's delay)
    channel: Any = None                # a channel model of the link (orchestrator.links), None: constant delay

    @property
    def label(self) -> str:
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


@dataclass(frozen=True)
class Event:
    """From round `start` on (t = t0 + start h), `instance.variable` takes `value`: a tunable
    parameter is set, an input is held at the value whatever its connection delivers; for
    `rounds` rounds (then the parameter gets back its value, the input its connection) or, with
    rounds None, for good."""
    instance: str
    variable: str
    value: Any
    start: int
    rounds: int | None = None
    where: str = ""                    # how the system data names it ("events[2]"), for messages

    @property
    def label(self) -> str:
        return f"{self.instance}.{self.variable} = {self.value!r} from round {self.start}" + \
            ("" if self.rounds is None else f" for {self.rounds} rounds")


@dataclass(frozen=True)
class MetricsSpec:
    signals: tuple[str, ...] = ()
    bands: dict[str, float] = field(default_factory=dict)
    final_window: float = 0.5
    windows: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class System:
    source: str
    description: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    coupling: str
    order: tuple[str, ...]
    start_time: float
    stop_time: float
    step: float
    channel: dict[str, Any]            # forward, backward [s]; the channel models by direction
    record: tuple[str, ...]
    record_every: int                  # results.csv keeps every n-th step (metrics use all)
    signals: dict[str, dict[str, float]]
    metrics: MetricsSpec
    divergence_limit: float
    divergence_limits: dict[str, float]
    plots: tuple[dict, ...]
    labels: dict[str, Any]
    delays_via: str = "connections"    # what carries the delays: the master's connections or Channel FMUs
    channel_fmus: tuple[str, ...] = ()  # the Channel instances inserted for delays_via = "fmu"
    horizon: float | None = None       # the latest time a run may be continued to (None: stop_time)
    notes: dict[str, Any] = field(default_factory=dict)   # [summary]: fixed values for summary.json
    events: tuple[Event, ...] = ()     # [[events]]: timed changes of parameters and inputs

    def component(self, name: str) -> Component:
        return next(c for c in self.components if c.name == name)

    @property
    def n_steps(self) -> int:
        return round((self.stop_time - self.start_time) / self.step)

    @property
    def horizon_steps(self) -> int:
        """Rounds up to the horizon: what a delay line must be able to deliver within."""
        end = self.stop_time if self.horizon is None else max(self.horizon, self.stop_time)
        return round((end - self.start_time) / self.step)


def whole_multiple(value: float, unit: float) -> int | None:
    """value / unit if it is a whole number (within STEP_TOLERANCE), else None."""
    ratio = value / unit
    n = round(ratio)
    return n if abs(ratio - n) <= STEP_TOLERANCE * max(1.0, abs(ratio)) else None


def tidy(x: float) -> float:
    """x without the binary noise of a product such as 9 * 0.001 (0.009000000000000001 -> 0.009):
    times are printed as a user would type them."""
    return float(f"{x:.12g}")


def nearest(name: str, candidates, what: str = "", listing: bool = True) -> str:
    """' (did you mean 'x'?)' for the closest candidates, else (with `listing`) the candidates."""
    candidates = sorted(set(candidates))
    close = difflib.get_close_matches(name, candidates, n=3, cutoff=0.6)
    if close:
        return " (did you mean " + " or ".join(repr(c) for c in close) + "?)"
    if not listing:
        return ""
    if not candidates:
        return f" (no {what or 'names'} at all)"
    shown = ", ".join(candidates[:12]) + (", ..." if len(candidates) > 12 else "")
    return f" ({what or 'valid names'}: {shown})"


def number(problems: list, where: str, value, default=None, positive=False, nonnegative=False):
    """`value` as a float, or `default` with a problem that names it and what was expected."""
    if value is None:
        value = default
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append(f"{where} = {value!r}: expected a finite number")
        return default if default is not None else 0.0
    if positive and value <= 0:
        problems.append(f"{where} = {value!r}: expected a number > 0")
    if nonnegative and value < 0:
        problems.append(f"{where} = {value!r}: expected a number >= 0")
    return float(value)


def split_ref(problems: list, where: str, ref) -> tuple[str, str] | None:
    """('instance', 'variable') of "instance.variable", or None with a problem."""
    if not isinstance(ref, str) or ref.count(".") < 1:
        problems.append(f"{where} = {ref!r}: expected 'instance.variable'")
        return None
    instance, _, variable = ref.partition(".")
    return instance, variable

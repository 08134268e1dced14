"""Fake components with the `Component` shape of orchestrator.master, no FMU involved.

They behave like the FmuComponent the master drives: the master writes `inputs`, `push_inputs`
hands them to the "model", `do_step` advances the model, and only `pull_outputs` makes the new
outputs visible in `outputs` (so a master that forgot a call would read stale values).

Every call is recorded twice: in the component's own `calls` and, with the component name in
front, in a `log` list that can be shared by several components to check the global call order.
"""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np


class FakeComponent:
    """Base fake: no dynamics (outputs stay at `initial`); subclasses override `_initial_outputs`
    and `_advance`."""

    def __init__(self, name: str, inputs: Sequence[str] = (), outputs: Sequence[str] = (),
                 log: list | None = None, discard_at: int | None = None):
        self.name = name
        self.input_names = list(inputs)
        self.output_names = list(outputs)
        self.inputs = np.zeros(len(self.input_names))
        self.outputs = np.zeros(len(self.output_names))
        self.log = log if log is not None else []
        self.calls: list[tuple] = []
        self.discard_at = discard_at          # index of the do_step call that returns False
        self.start_time: float | None = None
        self.stop_time: float | None = None
        self.init_inputs: np.ndarray | None = None   # inputs seen by exit_initialization
        self.pushed: list[np.ndarray] = []           # inputs at every push_inputs
        self.steps: list[tuple[float, float]] = []   # (time, step) of every do_step
        self._model_in = np.zeros(len(self.input_names))
        self._model_out = np.zeros(len(self.output_names))
        self.closed = 0

    # -- bookkeeping ----------------------------------------------------------------------------
    def _record(self, call: str, *args) -> None:
        self.calls.append((call, *args))
        self.log.append((self.name, call, *args))

    # -- the Component protocol -----------------------------------------------------------------
    def setup(self, start_time: float, stop_time: float) -> None:
        self._record("setup", start_time, stop_time)
        self.start_time, self.stop_time = start_time, stop_time

    def exit_initialization(self) -> None:
        self.init_inputs = self.inputs.copy()
        self._record("exit_initialization", tuple(self.init_inputs))
        self._model_in = self.inputs.copy()
        self._model_out = np.asarray(self._initial_outputs(self._model_in), dtype=float)
        self.outputs[:] = self._model_out   # like FmuComponent: outputs are read on exit

    def push_inputs(self) -> None:
        self._model_in = self.inputs.copy()
        self.pushed.append(self._model_in.copy())
        self._record("push_inputs", tuple(self._model_in))

    def do_step(self, time: float, step: float) -> bool:
        self._record("do_step", time, step)
        index = len(self.steps)
        self.steps.append((time, step))
        if self.discard_at is not None and index == self.discard_at:
            return False
        self._model_out = np.asarray(self._advance(time, step, self._model_in), dtype=float)
        return True

    def pull_outputs(self) -> None:
        self._record("pull_outputs")
        self.outputs[:] = self._model_out

    def exchange(self, time: float, step: float) -> bool:
        self.push_inputs()
        if not self.do_step(time, step):
            return False
        self.pull_outputs()
        return True

    def close(self) -> None:
        self._record("close")
        self.closed += 1

    # -- dynamics -------------------------------------------------------------------------------
    def _initial_outputs(self, u: np.ndarray) -> np.ndarray:
        return self._model_out

    def _advance(self, time: float, step: float, u: np.ndarray) -> np.ndarray:
        return self._model_out


class Source(FakeComponent):
    """No inputs; output `y` at the communication point t_j = t0 + j*h is `f(j)`.

    j is recovered from the end of each step as round((t + step - t0) / h), so the output is a
    function of the communication point the master says the step ends at (h is the base step
    the source is told about, not necessarily its own communication step).
    """

    def __init__(self, name: str, f: Callable[[int], float], base_step: float, **kw):
        super().__init__(name, (), ("y",), **kw)
        self.f, self.base_step = f, base_step

    def index(self, t: float) -> int:
        return round((t - self.start_time) / self.base_step)

    def _initial_outputs(self, u):
        return [self.f(0)]

    def _advance(self, time, step, u):
        return [self.f(self.index(time + step))]


class Constant(FakeComponent):
    """No inputs; output `y` is always `value`."""

    def __init__(self, name: str, value: float, **kw):
        super().__init__(name, (), ("y",), **kw)
        self.value = value

    def _initial_outputs(self, u):
        return [self.value]

    def _advance(self, time, step, u):
        return [self.value]


class PassThrough(FakeComponent):
    """Direct feedthrough: y = gain * u, computed from the inputs set (at initialization, and at
    the end of every do_step from the inputs pushed before it)."""

    def __init__(self, name: str, gain: float = 1.0, **kw):
        super().__init__(name, ("u",), ("y",), **kw)
        self.gain = gain

    def _initial_outputs(self, u):
        return self.gain * u

    def _advance(self, time, step, u):
        return self.gain * u


class Integrator(FakeComponent):
    """State x, no feedthrough: x(t + step) = x(t) + step * u (u held over the step); y = x."""

    def __init__(self, name: str, x0: float = 0.0, **kw):
        super().__init__(name, ("u",), ("y",), **kw)
        self.x = x0

    def _initial_outputs(self, u):
        return [self.x]

    def _advance(self, time, step, u):
        self.x = self.x + step * float(u[0])
        return [self.x]


class Sink(FakeComponent):
    """Recorder-like: inputs only; logs (time, inputs) at every do_step in `received`."""

    def __init__(self, name: str, inputs: Sequence[str] = ("u",), **kw):
        super().__init__(name, inputs, (), **kw)
        self.received: list[tuple[float, tuple[float, ...]]] = []

    def _advance(self, time, step, u):
        self.received.append((time, tuple(u)))
        return self._model_out

"""FMI 2.0 co-simulation FMUs driven through fmpy's ctypes bindings.

`FmuComponent` resolves value references by name once, from modelDescription.xml, keeps
preallocated ctypes buffers (numpy views on them are what the master algorithm reads and
writes), and makes one fmi2SetReal and one fmi2GetReal per step. Every FMI status is
translated in one place, `_check`: error and fatal raise FmuCallError naming the instance, the
function, the simulation time, the status and the FMU's log; discard is reported to the caller
as a normal early end.
"""
from __future__ import annotations

import ctypes
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi1 import FMICallException
from fmpy import calloc, free

STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
OK, WARNING, DISCARD = 0, 1, 2


class FmuCallError(RuntimeError):
    """A failed FMI call, with everything needed to find out why."""

    def __init__(self, instance: str, function: str, time: float, status: int, log: list[str]):
        self.instance, self.function, self.time, self.status, self.log = instance, function, time, status, log
        label = STATUS[status] if 0 <= status < len(STATUS) else f"illegal status {status}"
        text = f"{instance}: {function} failed at t = {time:.9g} s with status {label}"
        if log:
            text += "\n  FMU log:\n" + "\n".join(f"    {line}" for line in log[-20:])
        super().__init__(text)


@dataclass(frozen=True)
class VariableInfo:
    name: str
    causality: str
    variability: str
    type: str
    start: object
    unit: str
    description: str


def describe(path: Path) -> dict[str, VariableInfo]:
    """The FMU's variables by name."""
    md = read_model_description(str(path))
    return {v.name: VariableInfo(v.name, v.causality, v.variability, v.type, v.start,
                                 v.unit or "", v.description or "") for v in md.modelVariables}


class FmuComponent:
    """One FMU instance with a fixed list of connected inputs and needed outputs."""

    def __init__(self, name: str, path: Path, inputs: list[str], outputs: list[str], start: dict):
        self.name, self.path = name, Path(path)
        self.input_names, self.output_names = list(inputs), list(outputs)
        self.log: list[str] = []
        self.time = 0.0
        md = read_model_description(str(self.path))
        self.variables = {v.name: v for v in md.modelVariables}
        self._unzipdir = extract(str(self.path))
        self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzipdir,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(self._on_log)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._start = dict(start)
        n_in, n_out = len(self.input_names), len(self.output_names)
        self._vr_in = (ctypes.c_uint * n_in)(*[self.variables[n].valueReference for n in self.input_names])
        self._vr_out = (ctypes.c_uint * n_out)(*[self.variables[n].valueReference for n in self.output_names])
        self._buf_in = (ctypes.c_double * n_in)()
        self._buf_out = (ctypes.c_double * n_out)()
        self.inputs = np.ctypeslib.as_array(self._buf_in) if n_in else np.zeros(0)
        self.outputs = np.ctypeslib.as_array(self._buf_out) if n_out else np.zeros(0)
        self._instantiated = False

    def _on_log(self, env, instance, status, category, message):
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        self.log.append(f"[{label}] {message.decode('utf-8', 'replace') if message else ''}")

    def _check(self, function: str, status: int) -> int:
        if status > DISCARD or (status == DISCARD and function != "fmi2DoStep"):
            raise FmuCallError(self.name, function, self.time, status, self.log)
        return status

    def _call(self, function: str, *args) -> int:
        try:
            return self._check(function, getattr(self._fmu, function)(*args) or OK)
        except FMICallException as err:
            raise FmuCallError(self.name, function, self.time, err.status, self.log) from None
        except FmuCallError:
            raise
        except Exception as err:  # e.g. "Failed to instantiate model"
            raise FmuCallError(self.name, function, self.time, 4, self.log + [str(err)]) from None

    # -- life cycle (the master's call order: setup, enter, exit, steps, terminate) -----------
    def setup(self, start_time: float, stop_time: float) -> None:
        self.time = start_time
        try:
            self._fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as err:
            raise FmuCallError(self.name, "fmi2Instantiate", start_time, 4,
                               self.log + [str(err), "a Python FMU needs its imports (numpy) installed "
                                           "in the host interpreter; `teleop doctor` checks"]) from None
        self._instantiated = True
        self._call("setupExperiment", None, start_time, stop_time)
        self._apply_start_values()
        self._call("enterInitializationMode")
        self._dll = self._fmu.dll
        self._c = self._fmu.component

    def _apply_start_values(self) -> None:
        for name, value in self._start.items():
            v = self.variables[name]
            if v.type == "Real":
                self._call("setReal", [v.valueReference], [float(value)])
            elif v.type in ("Integer", "Enumeration"):
                self._call("setInteger", [v.valueReference], [int(value)])
            elif v.type == "Boolean":
                self._call("setBoolean", [v.valueReference], [bool(value)])
            else:
                self._call("setString", [v.valueReference], [str(value)])

    def exit_initialization(self) -> None:
        self.push_inputs()
        self._call("exitInitializationMode")
        self.pull_outputs()

    def push_inputs(self) -> None:
        if self.input_names:
            self._check("fmi2SetReal", self._dll.fmi2SetReal(self._c, self._vr_in, len(self.input_names), self._buf_in))

    def pull_outputs(self) -> None:
        if self.output_names:
            self._check("fmi2GetReal",
                        self._dll.fmi2GetReal(self._c, self._vr_out, len(self.output_names), self._buf_out))

    def do_step(self, time: float, step: float) -> bool:
        """One communication step; False when the FMU discards it (a normal early end)."""
        self.time = time
        status = self._check("fmi2DoStep", self._dll.fmi2DoStep(self._c, time, step, 1))
        return status != DISCARD

    def close(self) -> None:
        if self._instantiated:
            self._instantiated = False
            try:
                self._fmu.terminate()
            except FMICallException as err:  # after a failed call terminate may fail too: keep it in the log
                self.log.append(f"[close] {err}")
            self._fmu.freeInstance()
        shutil.rmtree(self._unzipdir, ignore_errors=True)

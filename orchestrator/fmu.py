"""FMI 2.0 and FMI 3.0 co-simulation FMUs driven through fmpy's ctypes bindings, every FMI type.

`FmuComponent` resolves value references by name once, from modelDescription.xml, and keeps
preallocated ctypes buffers: one fmi2SetX / fmi2GetX (FMI 3.0: fmi3SetX / fmi3GetX) call per
C type and step. The FMI version comes from the model description's fmiVersion, so a system may
mix FMI 2.0 and FMI 3.0 FMUs; what differs between the versions lives in `_Fmi2` and `_Fmi3`.
The master algorithm sees one float array of inputs and one of outputs: integers and Booleans
(0/1) are exact in a double (up to 2**53 for FMI 3.0's 64-bit integers), Strings travel as
indices into a `StringTable` shared by the components of a run. When every variable is a
double (Real, Float64), the arrays are views on the ctypes buffers (no copy).

The master's type of a variable (`kind_of`): Real (FMI 2.0 Real; FMI 3.0 Float64, Float32),
Integer (Integer, Enumeration; Int8 ... UInt64, Enumeration), Boolean, String. FMI 3.0 arrays,
Binary and Clock variables are not supported (reported when such a variable is used).

Every FMI status is translated in one place, `_check`: error and fatal raise FmuCallError
naming the instance, the function, the simulation time, the status and the FMU's log; discard
is reported to the caller as a normal early end (and so is an FMI 3.0 FMU's
terminateSimulation).
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import calloc, free
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

from orchestrator.unpack import model_description, named_values, release, unpacked

STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
OK, WARNING, DISCARD, FATAL = 0, 1, 2, 4
KINDS = ("Real", "Integer", "Boolean", "String")   # the master's four types (FMI 2.0's C interface)
FMI2_C_TYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int, "String": ctypes.c_char_p}
FMI3_C_TYPES = {"Float64": ctypes.c_double, "Float32": ctypes.c_float, "Int8": ctypes.c_int8,
                "UInt8": ctypes.c_uint8, "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16,
                "Int32": ctypes.c_int32, "UInt32": ctypes.c_uint32, "Int64": ctypes.c_int64,
                "UInt64": ctypes.c_uint64, "Boolean": ctypes.c_bool, "String": ctypes.c_char_p}
# the master's type of every model-description type of both versions
MASTER_TYPES = {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
                "String": "String", "Float64": "Real", "Float32": "Real",
                **{t: "Integer" for t in ("Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")}}
# FMI 3.0 types that are the same values as an FMI 2.0 type: a connection between the two is
# exact (IEEE double, 32-bit signed integer). Any other pair of different types is a mismatch.
FMI2_EQUIVALENT = {"Float64": "Real", "Int32": "Integer"}


def kind_of(type_name: str) -> str:
    """The master's type (Real, Integer, Boolean, String) of a model-description type of either
    FMI version (Enumeration -> Integer, Float64 -> Real, Int32 -> Integer, ...)."""
    return MASTER_TYPES.get(type_name, type_name)


def same_type(a: str, b: str) -> bool:
    """Whether an output of type `a` may drive an input of type `b`: the same type, or an FMI 3.0
    type and the FMI 2.0 type with the same values (Float64 ~ Real, Int32 ~ Integer)."""
    return FMI2_EQUIVALENT.get(a, a) == FMI2_EQUIVALENT.get(b, b)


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
    type: str           # as the model description says: Real, Float64, Int32, ...
    start: object
    unit: str
    description: str
    fmi_version: str = "2.0"
    shape: tuple = ()   # FMI 3.0 arrays: their dimensions (not supported by the master)
    items: tuple = ()   # the (name, value) pairs of an Integer with named values, or an Enumeration's

    @property
    def kind(self) -> str:
        """The type in FMI 2.0's names (Real, Integer, Enumeration, Boolean, String): what the
        checks and the start values go by, whatever the FMI version."""
        return self.type if self.type == "Enumeration" else kind_of(self.type)


def fmi_version(path: Path) -> str:
    """"2.0" or "3.0" (the model description's fmiVersion)."""
    return model_description(path).fmiVersion


def describe(path: Path) -> dict[str, VariableInfo]:
    """The FMU's variables by name."""
    md = model_description(path)
    named = named_values(path)
    return {v.name: VariableInfo(v.name, v.causality, v.variability, v.type, v.start,
                                 v.unit or "", v.description or "", md.fmiVersion, tuple(v.shape or ()),
                                 tuple(value_names(v, named).items()))
            for v in md.modelVariables}


def value_names(variable, named: dict[str, dict[str, int]]) -> dict[str, int]:
    """The names of a variable's values (fmpy's model variable): an Enumeration's items, or an
    Integer's named values (`orchestrator.unpack.named_values`); {} for any other."""
    if variable.type == "Enumeration":
        return {item.name: int(item.value) for item in getattr(variable.declaredType, "items", None) or []}
    return named.get(variable.name, {})


def named_value(value, names: dict[str, int]) -> int | None:
    """The value of a variable with named values, given by name or as the value itself; None if
    neither (a system file names it: `d_profile = "step"`; SSP files and fmpy give the number)."""
    if isinstance(value, str):
        return names.get(value)
    if isinstance(value, int) and not isinstance(value, bool) and (not names or value in names.values()):
        return value
    return None


def names_listing(names) -> str:
    return ", ".join(f"{name!r} ({value})" for name, value in dict(names).items())


class StringTable:
    """Strings as numbers: the index of each distinct text, shared by the components of a run."""

    def __init__(self):
        self.texts: list[str] = []
        self._index: dict[str, int] = {}

    def index(self, text: str) -> int:
        found = self._index.get(text)
        if found is None:
            found = self._index[text] = len(self.texts)
            self.texts.append(text)
        return found

    def text(self, index: float) -> str:
        return self.texts[int(index)]


class _Typed:
    """The variables of one C type among a component's inputs or outputs: their positions in
    the float array, value references and a ctypes buffer."""

    def __init__(self, kind: str, positions: list[int], refs: list[int], c_type):
        self.kind, self.n = kind, len(positions)
        self.positions = np.array(positions, dtype=np.intp)
        self.refs = (ctypes.c_uint * self.n)(*refs)
        self.buffer = (c_type * self.n)()
        self.view = np.ctypeslib.as_array(self.buffer) if kind != "String" else None


class _Fmi2:
    """What is FMI 2.0 about driving a co-simulation FMU."""
    version, prefix, real = "2.0", "fmi2", "Real"
    c_types = FMI2_C_TYPES

    def __init__(self, comp: "FmuComponent", md):
        self.comp = comp
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=comp._unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=comp.name)
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self.on_log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def on_log(self, env, instance, status, category, message):
        self.comp._log_line(status, message)

    @staticmethod
    def c_kind(variable) -> str:
        return kind_of(variable.type)

    def instantiate(self) -> None:
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=True)

    def before_start_values(self, start_time: float, stop_time: float | None) -> None:
        self.comp._call("setupExperiment", None, start_time, stop_time)

    def enter_initialization(self, start_time: float, stop_time: float | None) -> None:
        self.comp._call("enterInitializationMode")

    def setter_name(self, kind: str) -> str:
        return {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString"}[kind]

    def set_call(self, function, c, typed: _Typed) -> int:
        return function(c, typed.refs, typed.n, typed.buffer)

    get_call = set_call

    def do_step(self, c, time: float, step: float) -> tuple[int, bool]:
        return self.comp._dll.fmi2DoStep(c, time, step, 1), False


class _Fmi3:
    """What is FMI 3.0 about driving a co-simulation FMU: instantiation with a logMessage
    callback, start values set in the Instantiated state, the start time given to
    fmi3EnterInitializationMode, fmi3Get/SetX with a value count, fmi3DoStep's out-arguments."""
    version, prefix, real = "3.0", "fmi3", "Float64"
    c_types = FMI3_C_TYPES

    def __init__(self, comp: "FmuComponent", md):
        from fmpy.fmi3 import FMU3Slave
        self.comp = comp
        if md.coSimulation is None:
            raise ValueError(f"{comp.path.name} is not a co-simulation FMU")
        self.fmu = FMU3Slave(guid=md.guid, unzipDirectory=comp._unzipdir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=comp.name)
        self.flags = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool())   # eventHandlingNeeded, terminate, early
        self.last_time = ctypes.c_double()
        self.flag_refs = tuple(ctypes.byref(f) for f in self.flags) + (ctypes.byref(self.last_time),)

    def on_log(self, env, status, category, message):
        self.comp._log_line(status, message)

    @staticmethod
    def c_kind(variable) -> str:
        if variable.type not in FMI3_C_TYPES and variable.type != "Enumeration":
            raise ValueError(f"{variable.name}: FMI 3.0 type {variable.type} is not supported by the orchestrator")
        if variable.shape:
            raise ValueError(f"{variable.name}: FMI 3.0 arrays are not supported by the orchestrator")
        return "Int64" if variable.type == "Enumeration" else variable.type   # FMI 3.0: enumerations are Int64

    def instantiate(self) -> None:
        self.fmu.instantiate(loggingOn=True, logMessage=self.on_log)

    def before_start_values(self, start_time: float, stop_time: float | None) -> None:
        pass

    def enter_initialization(self, start_time: float, stop_time: float | None) -> None:
        self.comp._call("enterInitializationMode", None, start_time, stop_time)

    def setter_name(self, kind: str) -> str:
        return "set" + kind

    def set_call(self, function, c, typed: _Typed) -> int:
        return function(c, typed.refs, typed.n, typed.buffer, typed.n)

    get_call = set_call

    def do_step(self, c, time: float, step: float) -> tuple[int, bool]:
        status = self.comp._dll.fmi3DoStep(c, time, step, True, *self.flag_refs)
        return status, bool(self.flags[1].value)


class FmuComponent:
    """One FMU instance (FMI 2.0 or 3.0) with a fixed list of connected inputs and needed outputs."""

    def __init__(self, name: str, path: Path, inputs: list[str], outputs: list[str], start: dict,
                 strings: StringTable | None = None):
        self.name, self.path = name, Path(path)
        self.input_names, self.output_names = list(inputs), list(outputs)
        self.log: list[str] = []
        self.time = 0.0
        self.strings = strings or StringTable()
        md = model_description(self.path)
        self.fmi_version = md.fmiVersion
        self.variables = {v.name: v for v in md.modelVariables}
        unzipdir, self._private_unzipdir = unpacked(self.path)
        self._unzipdir = str(unzipdir)
        try:
            self._api = (_Fmi3 if md.fmiVersion.startswith("3.") else _Fmi2)(self, md)
            self._in = self._group(self.input_names)
            self._out = self._group(self.output_names)
        except ValueError as err:
            release(unzipdir, self._private_unzipdir)
            raise FmuCallError(name, "(reading the model description)", 0.0, 4, [str(err)]) from None
        self._fmu = self._api.fmu
        self._start = dict(start)
        self._fatal = False        # an FMI call returned fatal
        # initialised and no call failed since: FMI allows fmi2Terminate/fmi3Terminate only then
        self._terminable = False
        real = self._api.real
        # all doubles: the master reads and writes the ctypes buffers themselves
        self._real_only_in = set(self._in) <= {real}
        self._real_only_out = set(self._out) <= {real}
        self.inputs = self._in[real].view if self._real_only_in and self._in else np.zeros(len(self.input_names))
        self.outputs = self._out[real].view if self._real_only_out and self._out else np.zeros(len(self.output_names))
        self._instantiated = False

    def _group(self, names: list[str]) -> dict[str, _Typed]:
        by_kind: dict[str, tuple[list[int], list[int]]] = {}
        for i, name in enumerate(names):
            v = self.variables[name]
            positions, refs = by_kind.setdefault(self._api.c_kind(v), ([], []))
            positions.append(i)
            refs.append(v.valueReference)
        c_types = self._api.c_types
        return {kind: _Typed(kind, *by_kind[kind], c_types[kind]) for kind in c_types if kind in by_kind}

    def _log_line(self, status, message) -> None:
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        self.log.append(f"[{label}] {message.decode('utf-8', 'replace') if message else ''}")

    def _check(self, function: str, status: int) -> int:
        if status == FATAL:
            self._fatal = True
        if status > DISCARD:
            self._terminable = False
        if status > DISCARD or (status == DISCARD and not function.endswith("DoStep")):
            raise FmuCallError(self.name, function, self.time, status, self.log)
        return status

    def _call(self, function: str, *args) -> int:
        try:
            return self._check(function, getattr(self._fmu, function)(*args) or OK)
        except FMICallException as err:
            self._fatal = self._fatal or err.status == FATAL
            self._terminable = self._terminable and err.status <= DISCARD
            raise FmuCallError(self.name, function, self.time, err.status, self.log) from None
        except FmuCallError:
            raise
        except Exception as err:  # e.g. "Failed to instantiate model"
            raise FmuCallError(self.name, function, self.time, 4, self.log + [str(err)]) from None

    # -- life cycle (the master's call order: setup, enter, exit, steps, terminate) -----------
    def setup(self, start_time: float, stop_time: float | None) -> None:
        self.time = start_time
        prefix = self._api.prefix
        try:
            self._api.instantiate()
        except Exception as err:
            function = "fmi2Instantiate" if prefix == "fmi2" else "fmi3InstantiateCoSimulation"
            raise FmuCallError(self.name, function, start_time, 4,
                               self.log + [str(err), "`teleop doctor` checks whether this machine can load the "
                                           "FMUs and says what is missing"]) from None
        self._instantiated = True
        self._api.before_start_values(start_time, stop_time)
        self._apply_start_values()
        self._api.enter_initialization(start_time, stop_time)
        self._dll = self._fmu.dll
        self._c = self._fmu.component
        # per C type: buffers, the C function and its name (for errors), fixed for the run
        self._push = [(typed, getattr(self._dll, f"{prefix}Set{k}"), f"{prefix}Set{k}") for k, typed in self._in.items()]
        self._pull = [(typed, getattr(self._dll, f"{prefix}Get{k}"), f"{prefix}Get{k}") for k, typed in self._out.items()]
        self._step_function = f"{prefix}DoStep"
        if prefix == "fmi2" and list(self._in) == ["Real"] and list(self._out) == ["Real"]:
            self.exchange = self._doubles_exchange()

    def _apply_start_values(self) -> None:
        for name, value in self._start.items():
            self.set_value(name, value)

    def set_value(self, name: str, value) -> None:
        """One variable set now: a start value, or during the run a tunable parameter or an
        input that no connection drives (the checks say which may be set when)."""
        v = self.variables[name]
        kind = self._api.c_kind(v)
        setter = self._api.setter_name(kind)
        master = kind_of(kind)
        if master == "Real":
            self._call(setter, [v.valueReference], [float(value)])
        elif master == "Integer" and isinstance(value, str):   # a named value (checked by validate)
            names = value_names(v, named_values(self.path))
            self._call(setter, [v.valueReference], [named_value(value, names)])
        elif master == "Integer":
            self._call(setter, [v.valueReference], [int(value)])
        elif master == "Boolean":
            self._call(setter, [v.valueReference], [bool(value)])
        else:
            self._call(setter, [v.valueReference], [str(value)])

    def get_value(self, name: str):
        """One variable's value now, as the FMU gives it."""
        v = self.variables[name]
        getter = "get" + self._api.setter_name(self._api.c_kind(v))[3:]
        try:
            return getattr(self._fmu, getter)([v.valueReference])[0]
        except FMICallException as err:
            raise FmuCallError(self.name, getter, self.time, err.status, self.log) from None

    def exit_initialization(self) -> None:
        self.push_inputs()
        self._call("exitInitializationMode")
        self._terminable = True
        self.pull_outputs()

    def push_inputs(self) -> None:
        call, c = self._api.set_call, self._c
        for typed, setter, function in self._push:
            if typed.kind == "String":
                for j, i in enumerate(typed.positions):
                    typed.buffer[j] = self.strings.text(self.inputs[i]).encode("utf-8")
            elif not self._real_only_in:
                # integer and Boolean values arrive as exact whole numbers in the float array
                typed.view[:] = self.inputs[typed.positions]
            status = call(setter, c, typed)
            if status:
                self._check(function, status)

    def pull_outputs(self) -> None:
        call, c = self._api.get_call, self._c
        for typed, getter, function in self._pull:
            status = call(getter, c, typed)
            if status:
                self._check(function, status)
            if typed.kind == "String":
                for j, i in enumerate(typed.positions):
                    self.outputs[i] = self.strings.index((typed.buffer[j] or b"").decode("utf-8", "replace"))
            elif typed.kind == "Boolean":
                self.outputs[typed.positions] = typed.view != 0
            elif not self._real_only_out:
                self.outputs[typed.positions] = typed.view

    def do_step(self, time: float, step: float) -> bool:
        """One communication step; False when the FMU discards it or (FMI 3.0) asks to end the
        simulation: a normal early end."""
        self.time = time
        status, terminate = self._api.do_step(self._c, time, step)
        if status:
            status = self._check(self._step_function, status)
        return status != DISCARD and not terminate

    def exchange(self, time: float, step: float) -> bool:
        """push_inputs, do_step and, if the step was taken, pull_outputs: the master's one call
        per step (replaced by a leaner one of the same meaning for FMI 2.0 doubles, `setup`)."""
        self.push_inputs()
        if not self.do_step(time, step):
            return False
        self.pull_outputs()
        return True

    def _doubles_exchange(self):
        """exchange for an FMI 2.0 FMU whose connected inputs and needed outputs are all Real:
        the three C calls on the fixed buffers, everything bound once (the master's cost per
        step is mostly Python's per-call overhead)."""
        (inputs, set_real, set_name), = self._push
        (outputs, get_real, get_name), = self._pull
        do_step, check = self._dll.fmi2DoStep, self._check
        # fmi2Set/GetReal without ctypes' conversion of each argument (0.6 us a call): called
        # with ctypes objects only
        set_real, get_real = (ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(f, ctypes.c_void_p).value)
                              for f in (set_real, get_real))
        c, bare_c = self._c, ctypes.c_void_p(self._c)
        refs_in, n_in, buf_in = inputs.refs, ctypes.c_size_t(inputs.n), inputs.buffer
        refs_out, n_out, buf_out = outputs.refs, ctypes.c_size_t(outputs.n), outputs.buffer

        def exchange(time: float, step: float) -> bool:
            self.time = time
            status = set_real(bare_c, refs_in, n_in, buf_in)
            if status:
                check(set_name, status)
            status = do_step(c, time, step, 1)
            if status and check("fmi2DoStep", status) == DISCARD:
                return False
            status = get_real(bare_c, refs_out, n_out, buf_out)
            if status:
                check(get_name, status)
            return True
        return exchange

    def close(self) -> None:
        if self._instantiated and self._fatal:
            # FMI 2.0 and 3.0: after Fatal no function may be called. (pythonfmu 0.7 and pythonfmu3
            # 0.3.4 release the model's Python objects when a Python exception reaches them, and
            # their Terminate and FreeInstance would then use and release them again: a crash
            # under PYTHONMALLOC=debug, tests/test_fmi3.py)
            self._instantiated = False
            self.log.append("[close] not terminated nor freed: the FMU returned Fatal")
        if self._instantiated:
            self._instantiated = False
            if self._terminable:
                try:
                    self._fmu.terminate()
                except FMICallException as err:  # keep it in the log
                    self.log.append(f"[close] {err}")
            self._fmu.freeInstance()
        release(Path(self._unzipdir), self._private_unzipdir)

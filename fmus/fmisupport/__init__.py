"""Thin pythonfmu / pythonfmu3 glue shared by the teleoperation FMUs: variables from dataclass
fields, units in the model description, and one place that turns model errors into FMI errors.

Every variable is declared once, here and in the adapters, as a version-neutral `Variable`
(fmisupport/fmi.py); `fmu_class` glues an adapter to pythonfmu's Fmi2Slave (FMI 2.0) or to
pythonfmu3's Fmi3Slave (FMI 3.0), whichever the FMU class derives from.

Bundled into every FMU next to `plant` and `controllers`; it holds no equations.
"""
from __future__ import annotations

import abc
import math
import sys
import weakref
from dataclasses import MISSING, fields
from operator import attrgetter
from xml.etree.ElementTree import Element

from fmisupport.exit_guard import release_at_exit
from fmisupport.fmi import Choices, Variable, backend_for, choices_annotation

# where a new FMI 2.0 slave names itself to the native loader (its FAST_ATTRIBUTE)
NEW_SLAVE_ATTRIBUTE = "_teleop_fmu_new_slave"


class ModelError(Exception):
    """Raised at initialization with a message that names the bad value and what is allowed."""


class StepRefused(Exception):
    """Raised by an adapter's do_step for a step it will not do (more work than its bound):
    answered like a doStep in the wrong state, with the message, and the state unchanged."""


def _field_default(f):
    if f.default is not MISSING:
        return f.default
    return f.default_factory()


class Adapter:
    """The model side of one FMU: declares the variables on the pythonfmu slave, builds the
    pure model at initialization and steps it. Errors are translated here, in one place."""

    def __init__(self, slave):
        self.slave = slave
        self.backend = backend_for(type(slave))
        self.units: list[str] = []
        self.real_names: dict[int, str] = {}  # value reference -> attribute, for get/set of Reals
        self.choices: dict[str, Choices] = {}  # the Integers with named values, by variable name
        self._getters: dict = {}               # retuned's attribute getters, by record type and prefix
        self.start_time = 0.0

    # -- registration -------------------------------------------------------------------------
    def _unit(self, unit: str) -> str:
        if unit and unit not in self.units:
            self.units.append(unit)
        return unit

    def declare(self, var: Variable, value) -> None:
        """Register `var` on the slave, with `value` as its start value (the slave's attribute)."""
        setattr(self.slave, var.name, float(value) if var.kind == "Real" else value)
        if var.kind == "Real":
            self._unit(var.unit)
        if var.choices is not None:
            self.choices[var.name] = var.choices
        variable = self.backend.make(var)
        self.slave.register_variable(variable)
        if var.kind == "Real":
            self.real_names[variable.value_reference] = var.name

    def _real(self, name: str, value: float, unit: str, causality: str, variability: str, description: str,
              initial: str | None = None) -> None:
        self.declare(Variable(name, "Real", causality, variability, description, unit, initial), value)

    def add_parameters(self, record_cls, prefix: str = "", defaults=None, describe: str = "",
                       signal_unit: str = "", skip: tuple[str, ...] = (), tunable: bool = False) -> None:
        """One FMI parameter per field of the dataclass `record_cls` (but those in `skip`),
        named prefix + field; fields whose unit is "signal" get `signal_unit`; a field with
        `choices` in its metadata, (type name, names), is an Integer valued 1, 2, ... for those
        names (the names in the description and in the annotation: fmisupport.fmi). `tunable`:
        a host may set them between steps (the adapter takes them up: `retuned`)."""
        for f in fields(record_cls):
            if f.name in skip:
                continue
            name = prefix + f.name
            value = getattr(defaults, f.name) if defaults is not None else _field_default(f)
            description = (describe + f.metadata.get("description", "")).strip()
            if "choices" in f.metadata:
                choices = Choices(*f.metadata["choices"])
                self.declare(Variable(name, "Integer", "parameter", "fixed", f"{description}: {choices.listing()}",
                                      choices=choices), choices.value(value))
                continue
            if isinstance(value, bool):
                kind = "Boolean"
            elif isinstance(value, int) and f.type in ("int", int):
                kind = "Integer"
            elif isinstance(value, str):
                kind = "String"
            else:
                kind = "Real"
            unit = f.metadata.get("unit", "") if kind == "Real" else ""
            self.declare(Variable(name, kind, "parameter", "tunable" if tunable else "fixed", description,
                                  signal_unit if unit == "signal" else unit), value)

    def add_parameter(self, name: str, value: float, unit: str, description: str) -> None:
        self._real(name, value, unit, "parameter", "fixed", description)

    def add_input(self, name: str, unit: str, description: str, start: float = 0.0) -> None:
        self._real(name, start, unit, "input", "continuous", description)

    def add_output(self, name: str, unit: str, description: str) -> None:
        # initial=exact with a start value: fmpy validate then accepts the ModelStructure
        self._real(name, 0.0, unit, "output", "continuous", description, initial="exact")

    def add_port(self, name: str, unit: str, description: str, kind: str, causality: str) -> None:
        """An input or output of any FMI type (Real, Integer, Boolean, String)."""
        if kind == "Real":
            (self.add_input if causality == "input" else self.add_output)(name, unit, description)
            return
        start = {"Integer": 0, "Boolean": False, "String": ""}[kind]
        self.declare(Variable(name, kind, causality, "discrete", description,
                              initial="exact" if causality == "output" else None), start)

    def read_record(self, record_cls, prefix: str = "", **nested):
        """The dataclass `record_cls` built from the current parameter values (validates them)."""
        values = {f.name: self._named(prefix + f.name) for f in fields(record_cls) if f.name not in nested}
        return record_cls(**values, **nested)

    def _named(self, name: str):
        """The parameter's value, one with choices as its name."""
        value = getattr(self.slave, name)
        if name not in self.choices:
            return value
        try:
            return self.choices[name].name(value)
        except ValueError as err:
            raise ModelError(f"{name} = {value!r}: {err}") from None

    def retuned(self, record, prefix: str = ""):
        """`record` (read from tunable parameters) read again if the host changed any of them since:
        the step is refused, with the range expected, if a new value is out of range. Called at
        every step: the comparison is two attribute getters, made once."""
        key = (type(record), prefix)
        if key not in self._getters:
            names = [f.name for f in fields(record)]
            self._getters[key] = (attrgetter(*(prefix + n for n in names)), attrgetter(*names))
        of_slave, of_record = self._getters[key]
        if of_slave(self.slave) == of_record(record):
            return record
        try:
            return self.read_record(type(record), prefix)
        except ValueError as err:
            raise StepRefused(f"invalid parameter: {err}") from None

    def describe(self, root: Element) -> Element:
        """The model description with the units the variables use, the named values and the
        outputs' dependencies."""
        # No output depends on an input at the same communication point: outputs change in
        # doStep only (in initialisation mode they follow the inputs, FMI's initial unknowns).
        # Undeclared, an importer must assume every output depends on every input: every
        # feedback of the system would look like an algebraic loop.
        for output in (*root.iterfind("ModelStructure/Outputs/Unknown"), *root.iterfind("ModelStructure/Output")):
            output.set("dependencies", "")
        if self.units:
            root.insert(1, self.backend.unit_definitions(self.units))  # schema order: after CoSimulation
        if self.choices:
            fmi3 = self.backend.version == "3.0"
            annotation = choices_annotation(self.choices, fmi3)
            # schema order: FMI 2.0's VendorAnnotations before ModelVariables, FMI 3.0's Annotations last
            root.insert(len(root) if fmi3 else list(root).index(root.find("ModelVariables")), annotation)
        return root

    def log(self, message: str, status: str) -> None:
        """A message to the importer's logger with status "ok", "warning", "discard", "error"."""
        self.slave.log(message, self.backend.status[status])

    # -- life cycle and errors ----------------------------------------------------------------
    def preview(self) -> None:
        """Outputs from the parameters and inputs as they are now, for an importer that reads
        them in initialization mode (libcosim and ecos propagate start values that way, FMI
        2.0 allows it). Invalid parameters are left to exit_initialization to report."""
        try:
            self.initialize()
        except (ValueError, ArithmeticError, ModelError):
            pass

    def exit_initialization(self) -> None:
        try:
            self.initialize()
        except (ValueError, ModelError) as err:
            message = f"{self.slave.instance_name}: invalid parameter: {err}"
            self.log(message, "error")
            raise ModelError(message) from None

    def initialize(self) -> None:
        """Build the model from the parameters and compute the outputs at the start time."""
        raise NotImplementedError

    def do_step(self, current_time: float, step_size: float) -> bool:
        raise NotImplementedError

    def discard_if_not_finite(self, time: float, **values: float) -> bool:
        """False (discard, with a log message) if any value is NaN or infinite."""
        bad = {k: v for k, v in values.items() if not math.isfinite(v)}
        if bad:
            listed = ", ".join(f"{k} = {v!r}" for k, v in bad.items())
            self.log(f"{self.slave.instance_name}: non-finite value at t = {time:.9g} s: {listed}; "
                     "step discarded", "discard")
            return False
        return True


# FMI 3.0: why a first step from another time than 0 is refused
TIME_NOTE = {"3.0": " (the FMI 3.0 builds start at t = 0 only: pythonfmu3 0.3.4 does not pass "
                    "fmi3EnterInitializationMode's startTime to the model)"}

# FMI 3.0 only: the independent variable, registered after the model's variables
TIME = Variable("time", "Real", "independent", "continuous", "simulation time (the independent variable)", "s")


def fmu_class(adapter_cls, **options):
    """Class decorator: an Fmi2Slave or Fmi3Slave whose behaviour is `adapter_cls(slave, **options)`.

    Composition keeps every FMU script down to its class line and its defaults, and keeps the
    slave subclass in each script unique, as the builders require. The FMI version is the
    class's base: pythonfmu's Fmi2Slave or pythonfmu3's Fmi3Slave.
    """
    def decorate(cls):
        backend = backend_for(cls)
        base = next(b for b in cls.__mro__[1:] if b.__name__ in ("Fmi2Slave", "Fmi3Slave"))

        def __init__(self, **kwargs):
            base.__init__(self, **kwargs)
            self.author, self.license = "teleop-fmi", "MIT"
            self.description = (cls.__doc__ or "").strip()
            self.adapter = adapter_cls(self, **options)
            self.initializing = False
            self.phase = "instantiated"       # then "initialization", "step", "terminated" or "error"
            self.clock = 0.0                  # where the next step must start
            if backend.version == "3.0":  # FMI 3.0 requires exactly one independent variable (FMI 2.0 none)
                self.adapter.declare(TIME, self.adapter.start_time)
                release_at_exit(kwargs.get("resources"), cls.__name__)
            else:
                # the native loader calls this slave's set_real and get_real itself, without
                # pythonfmu's per-call overhead (fmus/native/loader.c, take_fast)
                setattr(sys, NEW_SLAVE_ATTRIBUTE, weakref.ref(self))

        def enter_initialization_mode(self):
            self.initializing, self.phase = True, "initialization"

        def exit_initialization_mode(self):
            self.initializing = False
            try:
                self.adapter.exit_initialization()
            except ModelError:
                # logged as an error, which the native loader answers with fmi2Error/fmi3Error; an
                # exception would make pythonfmu release this slave's Python objects (Fatal)
                self.phase = "error"
                return
            self.phase, self.clock = "step", self.adapter.start_time

        def terminate(self):
            self.phase = "terminated"

        def refusal(self, current_time, step_size) -> str | None:
            """Why this doStep cannot be done, or None. The loaders in front of both builds
            refuse the same calls before they get here (fmus/native/loader.c, loader3.c); this
            is the check for pythonfmu's and pythonfmu3's libraries used alone."""
            if self.phase != "step":
                return f"doStep: not allowed in the {self.phase} state (only after initialization, before terminate)"
            if not (math.isfinite(step_size) and step_size > 0):
                return f"doStep: communicationStepSize = {step_size!r} s: expected a positive, finite step"
            if not math.isfinite(current_time) or abs(current_time - self.clock) > 1e-9 * max(1.0, abs(self.clock)):
                return (f"doStep: currentCommunicationPoint = {current_time!r} s, but the FMU is at t = "
                        f"{self.clock!r} s: each step starts where the last one ended (this FMU cannot skip or "
                        "roll back time)" + TIME_NOTE.get(backend.version, ""))
            return None

        def step(self, current_time, step_size):
            """True (done), False (discarded) or the reason it was refused (str)."""
            try:
                return self.adapter.do_step(current_time, step_size)
            except StepRefused as err:
                return str(err)
            except (ArithmeticError, ValueError) as err:  # e.g. cos(inf): the state left the finite numbers
                self.adapter.log(f"{self.instance_name}: non-finite state in the step from t = {current_time:.9g} s "
                                 f"({err}); step discarded", "discard")
                return False

        def to_xml(self, model_options=dict()):
            return self.adapter.describe(base.to_xml(self, model_options))

        def get_real(self, vrs):
            # pythonfmu's version type-checks and goes through a lambda per variable; ours
            # reads the attributes directly (every variable here is attribute-backed)
            if self.initializing:
                self.adapter.preview()
            names = self.adapter.real_names
            return [getattr(self, names[vr]) for vr in vrs]

        def set_real(self, vrs, values):
            names = self.adapter.real_names
            for vr, value in zip(vrs, values):
                setattr(self, names[vr], value)

        def advance(self, current_time, step_size):
            """do_step of both versions: the loader answers a refusal with Error (the message is an
            error), so the model logs it and returns normally."""
            outcome = refusal(self, current_time, step_size) or step(self, current_time, step_size)
            if isinstance(outcome, str):
                self.adapter.log(f"{self.instance_name}: {outcome}; the call had no effect", "error")
                return False
            if outcome:
                self.clock = current_time + step_size
            return outcome

        if backend.version == "2.0":
            def setup_experiment(self, start_time, stop_time, tolerance):
                self.adapter.start_time = start_time

            do_step = advance
        else:
            # pythonfmu3 0.3.4 calls neither setup_experiment nor anything else with the start time
            # of fmi3EnterInitializationMode (its fmi3EnterInitializationMode drops the arguments):
            # the model assumes 0 and refuses a first step from any other time
            def setup_experiment(self, start_time):
                self.adapter.start_time = start_time

            def do_step(self, current_time, step_size):
                done = advance(self, current_time, step_size)
                if done:
                    self.time = self.clock
                return done

        methods = {"__init__": __init__, "setup_experiment": setup_experiment,
                   "enter_initialization_mode": enter_initialization_mode,
                   "exit_initialization_mode": exit_initialization_mode, "terminate": terminate,
                   "do_step": do_step, "to_xml": to_xml,
                   backend.real_getter: get_real, backend.real_setter: set_real}
        for name, method in methods.items():
            method.__name__ = name
            setattr(cls, name, method)
        abc.update_abstractmethods(cls)
        return cls

    return decorate

"""What a controller part is: a discrete-time system with declared ports, parameters and site.

A control law has one part (central: it sees both robots, and runs at one site) or two (local,
beside the master, and remote, beside the slave, which talk only through the channel). Each
part is one FMU. A part class declares

  inputs, outputs   Ports: name, unit, description, FMI type, and where it is wired in the
                    teleoperation system: an input's source ("master.q", "environment.f", or
                    "peer.NAME", an output of the law's other part), an output's target
                    ("master.tau", or "" when it only reports)
  parameters        ParameterGroups: a dataclass of parameters (one FMU parameter per field,
                    named prefix + field), and where its defaults come from in the system
                    (`same_as`: the same-named start values of a plant instance; a field's own
                    metadata "same_as" = "instance.variable"; `shared`: the other part's value)
  from_parameters   a classmethod building the part from its parameter records
  start(y)          -> (state, outputs) at the first sample, y the input values in port order
  step(state, y, dt) -> (state, outputs) at every later sample, dt after the previous one
  warnings()        messages for the host at initialization (a condition that does not hold)

States are explicit (nothing hides in the object), dt comes from the caller, and the same part
runs in its FMU (fmus/fmisupport/controller_fmu.py) and in the pure-Python references
(reference/), so the equations are written once.

Mathematics: `import math` and call `math.sin(...)`, never `from math import sin`. The
reference loop evaluates the models on arrays by pointing each model module's `math` at numpy's
ufuncs for a while (reference.loop.array_math); a name imported from math would stay scalar
(tests/test_architecture.py fails on one).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from controllers import sampled
from controllers.common import COMMAND_UNITS, MEASUREMENT_UNITS, Commands, Measurements, TeleopModel
from plant.robot import RobotParams


@dataclass(frozen=True)
class Port:
    name: str
    unit: str
    description: str
    wire: str = ""          # input: its source; output: its target ("" for none)
    type: str = "Real"
    record: bool = True     # recorded in results.csv of a teleoperation run


@dataclass(frozen=True)
class ParameterGroup:
    record: type
    prefix: str = ""
    describe: str = ""      # put before each field's description
    same_as: str = ""       # defaults follow this instance's start values of the same names
    nested: tuple[str, ...] = ()   # fields filled by other groups (not parameters themselves)
    shared: bool = False    # in a two-site law: the remote part's values follow the local part's

    def names(self) -> list[str]:
        return [self.prefix + f.name for f in fields(self.record) if f.name not in self.nested]

    def links(self) -> dict[str, str]:
        """parameter name -> "instance.variable" whose start value it takes by default."""
        out = {}
        for f in fields(self.record):
            if f.name in self.nested:
                continue
            ref = f.metadata.get("same_as") or (f"{self.same_as}.{f.name}" if self.same_as else "")
            if ref:
                out[self.prefix + f.name] = ref
        return out


class Part:
    """Base of the controller parts (see the module docstring)."""

    inputs: tuple[Port, ...] = ()
    outputs: tuple[Port, ...] = ()
    parameters: tuple[ParameterGroup, ...] = ()
    # why the linearised loop (reference/linear.py) does not apply to this part, if it does not
    not_linearisable: str = ""

    @classmethod
    def from_parameters(cls, read) -> "Part":
        """`read(record_cls, prefix="", **nested)` gives a parameter record from the values."""
        raise NotImplementedError

    def start(self, y: tuple):
        raise NotImplementedError

    def step(self, state, y: tuple, dt: float):
        raise NotImplementedError

    def warnings(self) -> list[str]:
        """What the host should be told at initialization (e.g. a stability condition that
        does not hold for the parameters): logged as FMI warnings."""
        return []


# -- the paper's four laws: continuous-time, central, one FMU each ---------------------------------
MEASUREMENT_SOURCES = {"q_m": "master.q", "qd_m": "master.qd", "q_s": "slave.q", "qd_s": "slave.qd",
                       "f_h": "operator.f", "f_e": "environment.f", "f_rh_dot": "operator.f_r_dot",
                       "f_re_dot": "environment.f_r_dot"}
COMMAND_TARGETS = {"tau_m": "master.tau", "tau_s": "slave.tau"}
# a law's model of each robot, its parameters linked to the plant's (every law, central or two-site)
MASTER_MODEL = ParameterGroup(RobotParams, "master_", "controller's model of the master: ", same_as="master")
SLAVE_MODEL = ParameterGroup(RobotParams, "slave_", "controller's model of the slave: ", same_as="slave")
MODEL_GROUPS = (
    MASTER_MODEL,
    SLAVE_MODEL,
    ParameterGroup(TeleopModel, nested=("master", "slave")),
)


def read_model(read) -> TeleopModel:
    """The controller's model of the plant from the MODEL_GROUPS parameters."""
    return read(TeleopModel, "", master=read(RobotParams, "master_"), slave=read(RobotParams, "slave_"))


def continuous(law_cls, gains_cls) -> type:
    """A central part of a continuous-time law (controllers.common.Law), sampled with the
    exact zero-order-hold discretisation of controllers.sampled."""
    estimates = dict(zip(("dist_hat_1", "dist_hat_2"), law_cls.estimates))
    units = {**COMMAND_UNITS, **estimates}

    class ContinuousPart(Part):
        inputs = tuple(Port(name, *MEASUREMENT_UNITS[name], wire=MEASUREMENT_SOURCES[name])
                       for name in Measurements._fields)
        outputs = tuple(Port(name, *units[name], wire=COMMAND_TARGETS.get(name, ""),
                             record=name not in ("e_P", "e_F"))   # the true e_P, e_F are the system's signals
                        for name in Commands._fields)
        parameters = (ParameterGroup(gains_cls),) + MODEL_GROUPS

        def __init__(self, law):
            self.law = law

        @classmethod
        def from_parameters(cls, read):
            return cls(law_cls(read_model(read), read(gains_cls)))

        def start(self, y):
            state, commands = sampled.start(self.law, Measurements(*y))
            return state, commands   # a named tuple: the outputs in their order

        def step(self, state, y, dt):
            state, commands = sampled.step(self.law, state, Measurements(*y), dt)
            return state, commands   # a named tuple: the outputs in their order

    ContinuousPart.__name__ = ContinuousPart.__qualname__ = f"{law_cls.__name__}Part"
    ContinuousPart.__doc__ = law_cls.__doc__
    return ContinuousPart


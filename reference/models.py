"""The pure models of a teleoperation scenario, with the parameters its FMUs would get.

Each component's parameters are its FMU's start values (modelDescription.xml, i.e. the FMU's
defaults) overridden by the scenario's start values, so the references see exactly what the
co-simulation sees. Roles are known by instance name: master, slave, operator, environment,
controller (the shipped topology).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from controllers.common import SCALAR_MODEL_FIELDS, TeleopModel
from controllers.laws import LAWS
from orchestrator.fmu import describe
from orchestrator.scenario import System
from plant.interaction import ImpedanceParams
from plant.profiles import Profile, ProfileSpec, make_profile
from plant.robot import RobotParams


@dataclass(frozen=True)
class Robot:
    params: RobotParams
    disturbance: Profile
    q0: float
    qd0: float
    h_int: float


@dataclass(frozen=True)
class Contact:
    params: ImpedanceParams
    force: Profile


@dataclass(frozen=True)
class Teleop:
    master: Robot
    slave: Robot
    operator: Contact
    environment: Contact
    law: object          # a controllers.common.Law
    law_name: str


def parameters(system: System, name: str) -> dict:
    comp = system.component(name)
    values = {n: v.start for n, v in describe(comp.fmu).items() if v.causality == "parameter"}
    values.update(comp.start)
    return values


def _record(cls, values: dict, prefix: str = "", **nested):
    return cls(**{f.name: _typed(f, values[prefix + f.name]) for f in fields(cls) if f.name not in nested}, **nested)


def _typed(f, value):
    if f.type in ("float", float):
        return float(value)
    if f.type in ("int", int):
        return int(value)
    if f.type in ("bool", bool):
        return value in (True, "true", 1)
    return value


def robot(values: dict) -> Robot:
    return Robot(_record(RobotParams, values), make_profile(_record(ProfileSpec, values, "d_")),
                 float(values["q0"]), float(values["qd0"]), float(values["h_int"]))


def contact(values: dict) -> Contact:
    return Contact(_record(ImpedanceParams, values), make_profile(_record(ProfileSpec, values, "fr_")))


def law_of(system: System):
    """The controller's law and its name (from the controller FMU's model identifier)."""
    values = parameters(system, "controller")
    name = next(n for n in LAWS if system.component("controller").fmu.stem.lower() == f"controller{n}")
    law_cls, gains_cls = LAWS[name]
    model = TeleopModel(master=_record(RobotParams, values, "master_"), slave=_record(RobotParams, values, "slave_"),
                        **{k: float(values[k]) for k in SCALAR_MODEL_FIELDS})
    return law_cls(model, _record(gains_cls, values)), name


def teleop(system: System) -> Teleop:
    law, name = law_of(system)
    return Teleop(robot(parameters(system, "master")), robot(parameters(system, "slave")),
                  contact(parameters(system, "operator")), contact(parameters(system, "environment")), law, name)

"""The pure models of a teleoperation scenario, with the parameters its FMUs would get.

Each component's parameters are its FMU's start values (modelDescription.xml, i.e. the FMU's
defaults) overridden by the scenario's start values, so the references see exactly what the
co-simulation sees. Roles are known by instance name: master, slave, operator, environment,
and the controller's parts as the registry names them ("controller", "controller_remote").
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from controllers.registry import LAWS, LawEntry
from orchestrator.fmu import describe
from orchestrator.system import System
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
    parts: dict          # role -> the controller part (controllers.parts.Part), as its FMU builds it
    law_name: str
    alpha: float         # the scalings of e_P = x_m - alpha x_s and e_F = f_h + beta f_e (the controller's)
    beta: float

    @property
    def entry(self) -> LawEntry:
        return LAWS[self.law_name]

    @property
    def law(self):
        """The continuous-time law of a central part of the paper's family (controllers.common.Law)."""
        law = getattr(self.parts.get("central"), "law", None)
        if law is None:
            raise ValueError(f"{self.law_name} is not a continuous-time central law: it has no continuous reference")
        return law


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


def law_name(system: System) -> str:
    """The registry's law of the system: its label, else the one whose FMU the controller is."""
    name = system.labels.get("controller")
    if name in LAWS:
        return name
    fmu = system.component("controller").fmu.stem
    return next(e.name for e in LAWS.values() for role in e.roles if e.fmu_name(role) == fmu)


def parts_of(system: System) -> dict:
    """Every part of the system's controller, built from the parameters its FMU gets."""
    entry = LAWS[law_name(system)]
    out = {}
    for role, part_cls in entry.parts.items():
        values = parameters(system, entry.instance(role))
        out[role] = part_cls.from_parameters(lambda cls, prefix="", **nested: _record(cls, values, prefix, **nested))
    return out


def teleop(system: System) -> Teleop:
    scaling = parameters(system, "controller")
    return Teleop(robot(parameters(system, "master")), robot(parameters(system, "slave")),
                  contact(parameters(system, "operator")), contact(parameters(system, "environment")),
                  parts_of(system), law_name(system), float(scaling["alpha"]), float(scaling["beta"]))

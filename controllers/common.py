"""Signals, model knowledge and the modal transformation shared by the paper's four control laws.

Every law has the same interface, so that the controller FMUs are interchangeable:

inputs (Measurements)  q_m, qd_m, q_s, qd_s [rad, rad/s]; f_h, f_e [N]; f_rh_dot, f_re_dot [N/s]
outputs (Commands)     tau_m, tau_s [N m]; e_P [m], e_F [N] as the controller sees them;
                       dist_hat_1, dist_hat_2: the law's disturbance estimates (see each law)

A law is written once, in continuous time, as first-order state equations of one shape:

    xc_i' = -lambda_i xc_i + r_i(xc, y)          (lambda_i >= 0 constant, r_i the "forcing")

`evaluate(xc, y)` returns the commands and the forcing r at one instant. controllers.sampled
turns that into a sampled-data controller (exact discretisation for a held forcing) and into the
right-hand side of the continuous-time reference, so the equations are not written twice.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import NamedTuple

from plant.params import Checked, param
from plant.robot import RobotParams


# built at every controller step: immutable named tuples (a frozen dataclass's __init__, one
# object.__setattr__ per field, costs 4 times as much)
class Measurements(NamedTuple):
    q_m: float = 0.0
    qd_m: float = 0.0
    q_s: float = 0.0
    qd_s: float = 0.0
    f_h: float = 0.0
    f_e: float = 0.0
    f_rh_dot: float = 0.0
    f_re_dot: float = 0.0


MEASUREMENT_UNITS = {
    "q_m": ("rad", "master joint angle"), "qd_m": ("rad/s", "master joint velocity"),
    "q_s": ("rad", "slave joint angle"), "qd_s": ("rad/s", "slave joint velocity"),
    "f_h": ("N", "operator force on the master"), "f_e": ("N", "environment force on the slave"),
    "f_rh_dot": ("N/s", "time derivative of the operator's exogenous force"),
    "f_re_dot": ("N/s", "time derivative of the environment's exogenous force"),
}


class Commands(NamedTuple):   # per step, like Measurements
    tau_m: float
    tau_s: float
    e_P: float
    e_F: float
    dist_hat_1: float
    dist_hat_2: float


COMMAND_UNITS = {
    "tau_m": ("N.m", "control torque for the master"), "tau_s": ("N.m", "control torque for the slave"),
    "e_P": ("m", "position tracking error x_m - alpha x_s from the controller's inputs"),
    "e_F": ("N", "force tracking error f_h + beta f_e from the controller's inputs"),
}


@dataclass(frozen=True)
class Scaling(Checked):
    """The control objectives' scalings (7): e_P = x_m - alpha x_s -> 0, e_F = f_h + beta f_e -> 0.
    The paper's values are the defaults; every law takes them from here."""

    alpha: float = param(1.0, "1", "position scaling alpha in e_P = x_m - alpha x_s", "positive")
    beta: float = param(0.2, "1", "force scaling beta in e_F = f_h + beta f_e", "positive")


_SCALING = {f.name: f for f in fields(Scaling)}


@dataclass(frozen=True)
class TeleopModel(Checked):
    """What a model-based controller knows of the plant: robots, contact models, scalings (7).
    Its defaults for the contact parameters follow the operator and environment models of the
    system (metadata same_as), its scalings are Scaling's."""

    master: RobotParams = field(default_factory=RobotParams)
    slave: RobotParams = field(default_factory=RobotParams)
    b_h: float = param(200.0, "N.s/m", "operator damping b_h (used by C_F = k_F / b_h and the NDOB)", "positive",
                       same_as="operator.b")
    k_h: float = param(100.0, "N/m", "operator stiffness k_h", "nonnegative", same_as="operator.k")
    b_e: float = param(200.0, "N.s/m", "environment damping b_e", "nonnegative", same_as="environment.b")
    k_e: float = param(100.0, "N/m", "environment stiffness k_e", "nonnegative", same_as="environment.k")
    alpha: float = field(default=_SCALING["alpha"].default, metadata=_SCALING["alpha"].metadata)
    beta: float = field(default=_SCALING["beta"].default, metadata=_SCALING["beta"].metadata)


SCALAR_MODEL_FIELDS = tuple(f.name for f in fields(TeleopModel) if f.name not in ("master", "slave"))


class Modal:
    """J_t = [[1, -alpha], [1, beta]] of (11) and its inverse."""

    def __init__(self, alpha: float, beta: float):
        self.alpha, self.beta = alpha, beta
        self.det = alpha + beta

    def to_modal(self, a: float, b: float) -> tuple[float, float]:
        return a - self.alpha * b, a + self.beta * b

    def from_modal(self, X: float, F: float) -> tuple[float, float]:
        """J_t^-1 [X; F] = [beta X + alpha F; F - X] / (alpha + beta)."""
        return (self.beta * X + self.alpha * F) / self.det, (F - X) / self.det

    def mass_matrix(self, mass_m: float, mass_s: float) -> tuple[float, float, float, float]:
        """J_t diag(mass_m, mass_s) J_t^-1 as (m11, m12, m21, m22)."""
        a, b, al, be, det = mass_m, mass_s, self.alpha, self.beta, self.det
        return (a * be + al * b) / det, al * (a - b) / det, be * (a - b) / det, (a * al + be * b) / det


class TaskSpace(NamedTuple):   # per step, like Measurements
    """Task-space and modal quantities of one measurement (eq. 3, 11)."""

    x_m: float
    xd_m: float
    x_s: float
    xd_s: float
    x_X: float   # modal position state x~_X = x_m - alpha x_s = e_P
    xd_X: float
    x_F: float   # modal force-channel state x~_F = x_m + beta x_s
    xd_F: float
    f_F: float   # f~_F = f_h + beta f_e = e_F

    @staticmethod
    def of(model: TeleopModel, modal: Modal, y: Measurements) -> "TaskSpace":
        x_m, xd_m = model.master.l * y.q_m, model.master.l * y.qd_m
        x_s, xd_s = model.slave.l * y.q_s, model.slave.l * y.qd_s
        x_X, x_F = modal.to_modal(x_m, x_s)
        xd_X, xd_F = modal.to_modal(xd_m, xd_s)
        return TaskSpace(x_m, xd_m, x_s, xd_s, x_X, xd_X, x_F, xd_F, y.f_h + model.beta * y.f_e)


def position_feedback(k_PP: float, k_PD: float, ts: TaskSpace) -> float:
    """C_P(s) x~_X = -k_PP x~_X - k_PD x~_X' (14); velocities are measured."""
    return -k_PP * ts.x_X - k_PD * ts.xd_X


def force_feedback(k_F: float, b_h: float, ts: TaskSpace) -> float:
    """C_F(s) f~_F = (k_F / b_h) f~_F (14). The text prints 'kFbh'; the closed loops (15), (17),
    (22), (23) of the paper only hold for k_F / b_h, which is the reading taken."""
    return k_F / b_h * ts.f_F


class Law:
    """Base of the four control laws: model knowledge + gains, no mutable state."""

    name = ""
    state_names: tuple[str, ...] = ()
    estimates: tuple[tuple[str, str], tuple[str, str]] = (("", ""), ("", ""))  # (unit, description)

    def __init__(self, model: TeleopModel, gains):
        self.model, self.gains = model, gains
        self.modal = Modal(model.alpha, model.beta)

    def decay(self) -> tuple[float, ...]:
        """lambda_i of every state equation xc_i' = -lambda_i xc_i + r_i."""
        raise NotImplementedError

    def initial_state(self, y: Measurements) -> tuple[float, ...]:
        raise NotImplementedError

    def evaluate(self, xc: tuple[float, ...], y: Measurements) -> tuple[Commands, tuple[float, ...]]:
        raise NotImplementedError

    def commands(self, ts: TaskSpace, f_m: float, f_s: float, est1: float, est2: float) -> Commands:
        """Commands from task-space forces f_m, f_s (tau_i = l_i f_i, eq. 8)."""
        return Commands(self.model.master.l * f_m, self.model.slave.l * f_s, ts.x_X, ts.f_F, est1, est2)

"""1-DOF robot of eq. (1)-(3) (master or slave), as plain functions.

    m(q) q'' + c(q, q') q' + g(q) + d(t) + l f_ext = tau        (1), (2): tau_ext = l f_ext
    x = l q,  x' = l q'                                         (3)

state   (q [rad], q' [rad/s])
inputs  tau [N m] control torque, f_ext [N] interaction force at the end effector (f_h or f_e),
        d(t) [N m] disturbance torque (from a profile, evaluated at the model's own time)
outputs q, q', x = l q, x' = l q'
params  m(q) = m0 + m1 cos q,  c(q, q') = c_q q + c_qd q',  g(q) = g0 + g1 sin q,  l
        (the paper's cases use m1 = g1 = 0; the extra terms make the model general)

Signs are taken literally from (1): tau_ext and d stand on the left-hand side.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from plant.integrate import substeps
from plant.params import Checked, ParameterError, param


@dataclass(frozen=True)
class RobotParams(Checked):
    m0: float = param(5.0, "kg.m2", "inertia m(q) = m0 + m1 cos(q): constant part", "positive")
    m1: float = param(0.0, "kg.m2", "inertia m(q) = m0 + m1 cos(q): amplitude, |m1| < m0")
    c_q: float = param(-8.0, "N.m.s/rad2", "Coriolis/centrifugal c(q, qd) = c_q q + c_qd qd: q coefficient")
    c_qd: float = param(-20.0, "N.m.s2/rad2", "Coriolis/centrifugal c(q, qd) = c_q q + c_qd qd: qd coefficient")
    g0: float = param(1.0, "N.m", "gravity torque g(q) = g0 + g1 sin(q): constant part")
    g1: float = param(0.0, "N.m", "gravity torque g(q) = g0 + g1 sin(q): amplitude")
    l: float = param(0.5, "m", "lever arm: distance from the shaft to the contact point", "positive")

    def __post_init__(self):
        super().__post_init__()
        if abs(self.m1) >= self.m0:
            raise ParameterError(f"m1 = {self.m1!r}: expected |m1| < m0 = {self.m0!r} so that m(q) > 0")


def inertia(p: RobotParams, q: float) -> float:
    return p.m0 + p.m1 * math.cos(q)


def coriolis(p: RobotParams, q: float, qd: float) -> float:
    """c(q, q'); the torque it produces is coriolis(...) * q'."""
    return p.c_q * q + p.c_qd * qd


def gravity(p: RobotParams, q: float) -> float:
    return p.g0 + p.g1 * math.sin(q)


def passive_torque(p: RobotParams, q: float, qd: float, f_ext: float) -> float:
    """l f_ext + c(q, q') q' + g(q): every known torque on the left of (1) except d."""
    return p.l * f_ext + coriolis(p, q, qd) * qd + gravity(p, q)


def acceleration(p: RobotParams, q: float, qd: float, tau: float, f_ext: float, d: float) -> float:
    """q'' from (1)."""
    return (tau - passive_torque(p, q, qd, f_ext) - d) / inertia(p, q)


def nominal_task_mass(p: RobotParams) -> float:
    """Constant part of m_bar = m(q) / l^2 (eq. 8-9): the nominal task-space mass."""
    return p.m0 / p.l ** 2


def task_mass(p: RobotParams, q: float) -> float:
    """m_bar(q) = m(q) / l^2 (eq. 8)."""
    return inertia(p, q) / p.l ** 2


def advance(p: RobotParams, disturbance, t0: float, q: float, qd: float, tau: float, f_ext: float,
            interval: float, max_step: float) -> tuple[float, float]:
    """Integrate (1) over [t0, t0 + interval] with tau and f_ext held, classic RK4.

    `disturbance(t)` is d(t), evaluated at each stage time; internal steps are equal and no
    longer than max_step, their times t0 + i*h come from the step counter i.

    This is `acceleration` inlined into the four stages, with every operation in the same order
    (tests/test_plant.py holds it bitwise to outputs saved from the plain version): the
    plant's integration is most of an FMU step's cost. `math` is read at call time, so the
    reference loop's array evaluation (reference/loop.py) still reaches it.
    """
    n = substeps(interval, max_step)
    h = interval / n
    half, sixth = 0.5 * h, h / 6.0
    sin, cos = math.sin, math.cos
    m0, m1, c_q, c_qd, g0, g1 = p.m0, p.m1, p.c_q, p.c_qd, p.g0, p.g1
    lf = p.l * f_ext
    for i in range(n):
        t = t0 + i * h
        tm = t + half
        d0, dm, d1 = disturbance(t), disturbance(tm), disturbance(t + h)
        a1 = (tau - (lf + (c_q * q + c_qd * qd) * qd + (g0 + g1 * sin(q))) - d0) / (m0 + m1 * cos(q))
        q2, v2 = q + half * qd, qd + half * a1
        a2 = (tau - (lf + (c_q * q2 + c_qd * v2) * v2 + (g0 + g1 * sin(q2))) - dm) / (m0 + m1 * cos(q2))
        q3, v3 = q + half * v2, qd + half * a2
        a3 = (tau - (lf + (c_q * q3 + c_qd * v3) * v3 + (g0 + g1 * sin(q3))) - dm) / (m0 + m1 * cos(q3))
        q4, v4 = q + h * v3, qd + h * a3
        a4 = (tau - (lf + (c_q * q4 + c_qd * v4) * v4 + (g0 + g1 * sin(q4))) - d1) / (m0 + m1 * cos(q4))
        q, qd = q + sixth * (qd + 2 * v2 + 2 * v3 + v4), qd + sixth * (a1 + 2 * a2 + 2 * a3 + a4)
    return q, qd

"""Operator and environment interaction forces, eq. (4), as plain functions.

    f = f_r(t) - b x' - k (x - x0)

Operator: f = f_h, x = x_m, f_r = f_rh;  environment: f = f_e, x = x_s, f_r = f_re.
The model has no state: the force is an algebraic function of time and the robot's position
and velocity (direct feedthrough).
"""
from __future__ import annotations

from dataclasses import dataclass

from plant.params import Checked, param


@dataclass(frozen=True)
class ImpedanceParams(Checked):
    b: float = param(200.0, "N.s/m", "damping of the spring-damper contact model", "nonnegative")
    k: float = param(100.0, "N/m", "stiffness of the spring-damper contact model", "nonnegative")
    x0: float = param(0.0, "m", "balance position where the contact force is zero")


def interaction_force(p: ImpedanceParams, f_r: float, x: float, xd: float) -> float:
    """Eq. (4)."""
    return f_r - p.b * xd - p.k * (x - p.x0)

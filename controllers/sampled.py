"""One law, two time bases: a sampled-data controller and a continuous-time right-hand side.

Every law's states obey xc_i' = -lambda_i xc_i + r_i (controllers.common). Between two samples
the controller holds its output and its forcing r (zero-order hold), for which the state
equation has the exact solution

    xc_i(t + T) = e^{-lambda_i T} xc_i(t) + (1 - e^{-lambda_i T}) / lambda_i * r_i   (T r_i if lambda_i = 0)

so a long sampling period T is still a faithful sampled-data controller, not a forward-Euler
approximation. The call order of a sampled controller is: `start` at the first sample, then
`step(dt)` at every later one, where dt is the time since the previous sample.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from controllers.common import Commands, Law, Measurements


class ControllerState(NamedTuple):   # per step, like controllers.common.Measurements
    xc: tuple[float, ...]       # law states at the last sample
    forcing: tuple[float, ...]  # r held since the last sample


def start(law: Law, y: Measurements) -> tuple[ControllerState, Commands]:
    """First sample: initial states from the first measurement, then the first command."""
    xc = law.initial_state(y)
    commands, forcing = law.evaluate(xc, y)
    return ControllerState(xc, forcing), commands


def hold_advance(decay: tuple[float, ...], xc: tuple[float, ...], forcing: tuple[float, ...], dt: float):
    """Exact solution of xc' = -lambda xc + r over dt with r held."""
    out = []
    for lam, x, r in zip(decay, xc, forcing):
        if lam == 0.0:
            out.append(x + dt * r)
        else:
            # expm1: exact to rounding also when lam * dt is tiny
            out.append(math.exp(-lam * dt) * x - math.expm1(-lam * dt) / lam * r)
    return tuple(out)


def step(law: Law, state: ControllerState, y: Measurements, dt: float) -> tuple[ControllerState, Commands]:
    """Next sample, dt after the previous one: advance the held states, then sample y."""
    xc = hold_advance(law.decay(), state.xc, state.forcing, dt)
    commands, forcing = law.evaluate(xc, y)
    return ControllerState(xc, forcing), commands


def derivative(law: Law, xc: tuple[float, ...], y: Measurements) -> tuple[Commands, list[float]]:
    """Continuous time: the commands and xc' at one instant (for the reference solution)."""
    commands, forcing = law.evaluate(xc, y)
    return commands, [r - lam * x for lam, x, r in zip(law.decay(), xc, forcing)]

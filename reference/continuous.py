"""The closed loop in continuous time: plants (1)-(4) and the control law's state equations
integrated together by scipy's solve_ivp at tight tolerances. The yardstick every
co-simulation is measured against.

Integration restarts at the profiles' break points (Case II: t = 2 and t = 4.5, where the
disturbance's slope jumps), so the solver never steps across a kink.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from controllers import sampled
from controllers.common import Measurements
from plant.interaction import interaction_force
from plant.robot import acceleration, coriolis, gravity, inertia
from reference.models import Teleop
from reference.monolithic import COLUMNS


def _slave_acceleration_literal(p, q_s, qd_s, q_m, qd_m, tau, f_ext, d):
    """Table I/II printed literally: c_s(q_m, q_m') q_s' (the reading we do not take by default)."""
    return (tau - p.l * f_ext - coriolis(p, q_m, qd_m) * qd_s - gravity(p, q_s) - d) / inertia(p, q_s)


def simulate(sys: Teleop, times: np.ndarray, breakpoints=(), rtol: float = 1e-10, atol: float = 1e-12,
             literal_slave_coriolis: bool = False, torques: bool = True) -> np.ndarray:
    """Rows of reference.monolithic.COLUMNS at `times` (increasing, starting at the initial time).
    torques=False leaves tau_m, tau_s NaN: the other columns need no evaluation of the law, which
    at 100001 rows costs more than the integration."""
    m, s, op, env, law = sys.master, sys.slave, sys.operator, sys.environment, sys.law

    def measure(t, y) -> Measurements:
        q_m, qd_m, q_s, qd_s = y[:4]
        f_h = interaction_force(op.params, op.force.value(t), m.params.l * q_m, m.params.l * qd_m)
        f_e = interaction_force(env.params, env.force.value(t), s.params.l * q_s, s.params.l * qd_s)
        return Measurements(q_m, qd_m, q_s, qd_s, f_h, f_e, op.force.derivative(t), env.force.derivative(t))

    def rhs(t, y):
        meas = measure(t, y)
        cmd, dxc = sampled.derivative(law, tuple(y[4:]), meas)
        q_m, qd_m, q_s, qd_s = y[:4]
        a_m = acceleration(m.params, q_m, qd_m, cmd.tau_m, meas.f_h, m.disturbance.value(t))
        if literal_slave_coriolis:
            a_s = _slave_acceleration_literal(s.params, q_s, qd_s, q_m, qd_m, cmd.tau_s, meas.f_e, s.disturbance.value(t))
        else:
            a_s = acceleration(s.params, q_s, qd_s, cmd.tau_s, meas.f_e, s.disturbance.value(t))
        return [qd_m, a_m, qd_s, a_s, *dxc]

    t0, t_end = float(times[0]), float(times[-1])
    plant0 = [m.q0, m.qd0, s.q0, s.qd0]
    y = np.array(plant0 + list(law.initial_state(measure(t0, plant0))))
    edges = [t0] + sorted(b for b in breakpoints if t0 < b < t_end) + [t_end]
    states = np.empty((len(times), len(y)))
    for a, b in zip(edges, edges[1:]):
        sel = (times >= a) & (times <= b)
        grid = np.union1d(times[sel], [b])
        sol = solve_ivp(rhs, (a, b), y, method="DOP853", t_eval=grid, rtol=rtol, atol=atol)
        if sol.status != 0:
            raise RuntimeError(f"reference integration failed on [{a}, {b}]: {sol.message}")
        states[sel] = sol.y.T[np.searchsorted(grid, times[sel])]
        y = sol.y[:, -1]
    out = np.empty((len(times), len(COLUMNS)))
    for i, (t, y) in enumerate(zip(times, states)):
        meas = measure(t, y)
        tau_m = tau_s = math.nan
        if torques:
            cmd, _ = sampled.derivative(law, tuple(y[4:]), meas)
            tau_m, tau_s = cmd.tau_m, cmd.tau_s
        x_m, x_s = m.params.l * y[0], s.params.l * y[2]
        out[i] = (t, x_m, x_s, meas.f_h, meas.f_e, tau_m, tau_s, x_m - sys.alpha * x_s, meas.f_h + sys.beta * meas.f_e)
    return out

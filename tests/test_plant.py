"""Unit tests of the pure plant models: plant.robot, plant.integrate, plant.interaction, plant.params.

Expected values come from closed forms (constant / polynomial accelerations, the Riccati-type
tanh solution of q'' = (A + K q'^2)/m0), from an independent high-accuracy integrator
(scipy's DOP853) or from mathematical properties (RK4's fourth-order convergence).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant.integrate import substeps
from plant.interaction import ImpedanceParams, interaction_force
from plant.params import ParameterError
from plant.profiles import ProfileSpec, make_profile
from plant.robot import (RobotParams, acceleration, advance, coriolis, gravity, inertia,
                         nominal_task_mass, passive_torque, task_mass)


# --------------------------------------------------------------------------------------------
# plant.robot: the integrator against closed forms
# --------------------------------------------------------------------------------------------

def _poly_disturbance_solution(p: RobotParams, tau, f_ext, d0, d1, d2, t0, q0, qd0, tau_len):
    """Exact q, q' at t0 + tau_len for c = 0, m1 = g1 = 0 and d(t) = d0 + d1 t + d2 t^2.

    q'' = (A - d1 t - d2 t^2) / m0 with A = tau - l f_ext - g0 - d0, integrated from t0:
    int_0^T (t0 + s)^n ds and int_0^T (T - s)(t0 + s)^n ds for n = 0, 1, 2.
    """
    T = tau_len
    A = tau - p.l * f_ext - p.g0 - d0
    v_int = (A * T - d1 * (t0 * T + T ** 2 / 2) - d2 * (t0 ** 2 * T + t0 * T ** 2 + T ** 3 / 3)) / p.m0
    q_int = (A * T ** 2 / 2 - d1 * (t0 * T ** 2 / 2 + T ** 3 / 6)
             - d2 * (t0 ** 2 * T ** 2 / 2 + t0 * T ** 3 / 3 + T ** 4 / 12)) / p.m0
    return q0 + qd0 * T + q_int, qd0 + v_int


@pytest.mark.parametrize("interval,max_step", [(0.37, 0.37), (1.0, 0.01), (2.5, 0.3)])
def test_advance_constant_acceleration_matches_closed_form(interval, max_step):
    # c = 0 (c_q = c_qd = 0), g constant, m1 = 0, f_ext and d constant -> q'' = a constant,
    # q(t) = q0 + qd0 t + a t^2 / 2; RK4 is exact for this (up to rounding).
    p = RobotParams(m0=3.0, m1=0.0, c_q=0.0, c_qd=0.0, g0=1.5, g1=0.0, l=0.4)
    tau, f_ext, d = 7.0, -2.0, 0.5
    q0, qd0, t0 = 0.3, -1.2, 1.7
    a = (tau - p.l * f_ext - p.g0 - d) / p.m0
    q, qd = advance(p, lambda t: d, t0, q0, qd0, tau, f_ext, interval, max_step)
    q_exact = q0 + qd0 * interval + a * interval ** 2 / 2
    qd_exact = qd0 + a * interval
    assert abs(q - q_exact) <= 1e-12 * abs(q_exact)
    assert abs(qd - qd_exact) <= 1e-12 * abs(qd_exact)


def test_advance_evaluates_disturbance_at_stage_times():
    # With a quadratic d(t), q'' is quadratic in t and q is quartic; RK4 with the disturbance
    # sampled at t, t + h/2, t + h reproduces it exactly (Simpson's rule on the velocity and
    # h^2/6 (a(t) + 2 a(t + h/2)) = int_0^h (h - s) a(t + s) ds for quadratic a). Evaluating d
    # at wrong stage times (e.g. held at t) would break this.
    p = RobotParams(m0=2.0, m1=0.0, c_q=0.0, c_qd=0.0, g0=-0.5, g1=0.0, l=0.8)
    tau, f_ext, d0, d1, d2 = 1.0, 0.25, 0.3, -0.7, 0.4
    t0, q0, qd0, interval = 0.9, 0.1, 0.2, 1.3
    q, qd = advance(p, lambda t: d0 + d1 * t + d2 * t * t, t0, q0, qd0, tau, f_ext, interval, 0.1)
    q_exact, qd_exact = _poly_disturbance_solution(p, tau, f_ext, d0, d1, d2, t0, q0, qd0, interval)
    assert abs(q - q_exact) <= 1e-12 * abs(q_exact)
    assert abs(qd - qd_exact) <= 1e-12 * abs(qd_exact)


def _rhs(p: RobotParams, tau, f_ext, disturbance):
    """(1) as a first-order system, written out from docs/MODEL.md (not through plant.robot)."""
    def f(t, y):
        q, qd = y
        m = p.m0 + p.m1 * math.cos(q)
        c = p.c_q * q + p.c_qd * qd
        g = p.g0 + p.g1 * math.sin(q)
        return [qd, (tau - p.l * f_ext - c * qd - g - disturbance(t)) / m]
    return f


def test_advance_velocity_squared_torque_matches_solve_ivp_and_tanh_solution():
    # c = c_qd q' (c_q = 0): the torque c_qd q'^2 is nonlinear. With the paper's c_qd = -20,
    # q'' = (A + K q'^2) / m0, K = -c_qd > 0, A = tau - l f - g0 - d < 0, whose exact solution is
    #   q' = -s tanh(kappa t + phi0),  s = sqrt(-A/K), kappa = K s / m0, tanh(phi0) = -q'(0)/s
    #   q  = q0 - (m0/K) (ln cosh(kappa t + phi0) - ln cosh(phi0)).
    p = RobotParams(m0=5.0, m1=0.0, c_q=0.0, c_qd=-20.0, g0=1.0, g1=0.0, l=0.5)
    tau, f_ext, d = 0.5, 1.0, 0.3
    q0, qd0, t0, T = 0.05, 0.1, 0.0, 2.0
    q, qd = advance(p, lambda t: d, t0, q0, qd0, tau, f_ext, T, 1e-3)

    sol = solve_ivp(_rhs(p, tau, f_ext, lambda t: d), (t0, t0 + T), [q0, qd0], method="DOP853",
                    rtol=1e-13, atol=1e-15)
    assert sol.success
    assert abs(q - sol.y[0, -1]) <= 1e-9 * abs(sol.y[0, -1])
    assert abs(qd - sol.y[1, -1]) <= 1e-9 * abs(sol.y[1, -1])

    A, K = tau - p.l * f_ext - p.g0 - d, -p.c_qd
    s = math.sqrt(-A / K)
    kappa = K * s / p.m0
    phi0 = math.atanh(-qd0 / s)
    qd_exact = -s * math.tanh(kappa * T + phi0)
    q_exact = q0 - p.m0 / K * (math.log(math.cosh(kappa * T + phi0)) - math.log(math.cosh(phi0)))
    assert abs(q - q_exact) <= 1e-9 * abs(q_exact)
    assert abs(qd - qd_exact) <= 1e-9 * abs(qd_exact)


def test_advance_rk4_is_fourth_order_on_a_nonlinear_case():
    # Every nonlinear term switched on (m1, g1, c_q, c_qd) and a time-varying disturbance.
    p = RobotParams(m0=2.0, m1=0.8, c_q=1.5, c_qd=-0.6, g0=0.4, g1=3.0, l=0.6)
    tau, f_ext = 1.2, -0.8
    dist = lambda t: 0.5 * math.sin(3.0 * t) + 0.2
    q0, qd0, t0, T = 0.4, -0.5, 0.2, 2.0
    ref = solve_ivp(_rhs(p, tau, f_ext, dist), (t0, t0 + T), [q0, qd0], method="DOP853",
                    rtol=1e-13, atol=1e-15)
    assert ref.success
    errors = []
    for h in (0.1, 0.05, 0.025):
        q, qd = advance(p, dist, t0, q0, qd0, tau, f_ext, T, h)
        errors.append(math.hypot(q - ref.y[0, -1], qd - ref.y[1, -1]))
    # the reference must be far more accurate than the finest RK4 run for the ratio to mean anything
    assert errors[-1] > 1e-9
    for coarse, fine in zip(errors, errors[1:]):
        assert 12.0 <= coarse / fine <= 20.0, errors


def test_advance_zero_interval_is_identity():
    p = RobotParams()
    assert advance(p, lambda t: 0.5, 0.0, 0.1, -0.2, 3.0, 1.0, 0.0, 1e-3) == (0.1, -0.2)


def test_advance_step_count_uses_substeps():
    # Count the disturbance evaluations: 3 per internal RK4 step (t, t + h/2, t + h).
    p = RobotParams()
    calls = []

    def dist(t):
        calls.append(t)
        return 0.0

    t0, interval, max_step = 2.0, 0.01, 0.003
    advance(p, dist, t0, 0.0, 0.0, 1.0, 0.0, interval, max_step)
    n = substeps(interval, max_step)
    assert n == 4  # ceil(0.01 / 0.003)
    assert len(calls) == 3 * n
    h = interval / n
    # stage times come from the step counter: t0 + i h, t0 + (i + 1/2) h, t0 + (i + 1) h
    expected = [t for i in range(n) for t in (t0 + i * h, t0 + i * h + 0.5 * h, t0 + i * h + h)]
    assert calls == pytest.approx(expected, rel=0, abs=1e-15)
    assert calls[-1] == pytest.approx(t0 + interval, rel=0, abs=1e-15)


# --------------------------------------------------------------------------------------------
# plant.integrate.substeps
# --------------------------------------------------------------------------------------------

def test_substeps_exact_multiples_give_exact_counts():
    for max_step in (1e-3, 1e-4, 0.1, 0.25, 1 / 3):
        for k in (1, 2, 3, 7, 10, 100, 1000):
            assert substeps(k * max_step, max_step) == k, (k, max_step)


def test_substeps_no_step_longer_than_max_step_and_minimal():
    rng = np.random.default_rng(1)
    for _ in range(2000):
        max_step = 10 ** rng.uniform(-5, 0)
        interval = max_step * 10 ** rng.uniform(-2, 3)
        n = substeps(interval, max_step)
        assert n >= 1
        # substeps tolerates a relative 1e-12 excess so that rounding in interval/max_step
        # does not add a step; beyond that, no internal step is longer than max_step
        assert interval / n <= max_step * (1 + 1e-12)
        # and n is the smallest such count
        if n > 1:
            assert interval / (n - 1) > max_step


def test_substeps_just_above_a_multiple_adds_a_step():
    # an interval a relative 1e-10 longer than k max_step does not fit in k steps
    for max_step in (1e-3, 0.1, 1 / 3):
        for k in (1, 3, 10, 1000):
            assert substeps(k * max_step * (1 + 1e-10), max_step) == k + 1, (k, max_step)


def test_substeps_at_least_one_step():
    assert substeps(0.0, 1e-3) == 1
    assert substeps(1e-9, 1e-3) == 1


# --------------------------------------------------------------------------------------------
# plant.robot: model functions and parameters
# --------------------------------------------------------------------------------------------

def test_model_terms_follow_the_parameterisation():
    p = RobotParams(m0=4.0, m1=1.5, c_q=-3.0, c_qd=2.0, g0=0.7, g1=-1.1, l=0.3)
    q, qd, tau, f, d = 0.8, -1.3, 2.2, 0.9, -0.4
    assert inertia(p, q) == pytest.approx(4.0 + 1.5 * math.cos(q), rel=1e-15)
    assert coriolis(p, q, qd) == pytest.approx(-3.0 * q + 2.0 * qd, rel=1e-15)
    assert gravity(p, q) == pytest.approx(0.7 - 1.1 * math.sin(q), rel=1e-15)
    # (1)-(2) with tau_ext = l f and d on the left-hand side, taken literally
    P = p.l * f + (-3.0 * q + 2.0 * qd) * qd + 0.7 - 1.1 * math.sin(q)
    assert passive_torque(p, q, qd, f) == pytest.approx(P, rel=1e-14)
    assert acceleration(p, q, qd, tau, f, d) == pytest.approx((tau - P - d) / (4.0 + 1.5 * math.cos(q)), rel=1e-14)


def test_task_mass_and_nominal_task_mass():
    p = RobotParams(m0=5.0, m1=2.0, l=0.5)
    assert nominal_task_mass(p) == pytest.approx(5.0 / 0.25, rel=1e-15)
    for q in (0.0, 0.7, math.pi / 2, math.pi, -2.0):
        assert task_mass(p, q) == pytest.approx((5.0 + 2.0 * math.cos(q)) / 0.25, rel=1e-15)
    # task_mass equals the nominal one where cos q = 0, and for m1 = 0 everywhere
    assert task_mass(p, math.pi / 2) == pytest.approx(nominal_task_mass(p), rel=1e-15)
    p0 = RobotParams(m0=5.0, m1=0.0, l=0.5)
    assert task_mass(p0, 1.234) == nominal_task_mass(p0)


def test_task_space_equation_8_holds():
    # m_bar x'' = f - f_d with m_bar = m/l^2, f = tau/l, f_d = f_ext + (c q' + g + d)/l (m1 = 0)
    p = RobotParams(m0=5.0, m1=0.0, c_q=-8.0, c_qd=-20.0, g0=1.0, l=0.5)
    q, qd, tau, f, d = 0.03, 0.2, 1.7, 0.9, 0.5
    xdd = p.l * acceleration(p, q, qd, tau, f, d)
    f_d = f + ((p.c_q * q + p.c_qd * qd) * qd + p.g0 + d) / p.l
    assert task_mass(p, q) * xdd == pytest.approx(tau / p.l - f_d, rel=1e-13)


@pytest.mark.parametrize("kwargs,name,value,phrase", [
    ({"m0": -1.0}, "m0", "-1.0", "> 0"),
    ({"m0": 0.0}, "m0", "0.0", "> 0"),
    ({"l": 0.0}, "l", "0.0", "> 0"),
    ({"l": -0.5}, "l", "-0.5", "> 0"),
    ({"m0": float("nan")}, "m0", "nan", "> 0"),
    ({"l": float("inf")}, "l", "inf", "> 0"),
    ({"c_q": float("nan")}, "c_q", "nan", "a finite number"),
    ({"g1": float("-inf")}, "g1", "-inf", "a finite number"),
])
def test_robot_parameter_errors_name_parameter_value_and_range(kwargs, name, value, phrase):
    with pytest.raises(ParameterError) as err:
        RobotParams(**kwargs)
    msg = str(err.value)
    assert msg.startswith(f"{name} = {value}")
    assert phrase in msg


@pytest.mark.parametrize("m0,m1", [(5.0, 5.0), (5.0, -5.0), (2.0, 3.5), (2.0, -7.0)])
def test_robot_rejects_inertia_amplitude_not_below_m0(m0, m1):
    with pytest.raises(ParameterError) as err:
        RobotParams(m0=m0, m1=m1)
    msg = str(err.value)
    assert msg.startswith(f"m1 = {m1!r}")
    assert "|m1| < m0" in msg and repr(m0) in msg


def test_robot_accepts_inertia_amplitude_below_m0():
    p = RobotParams(m0=5.0, m1=-4.999)
    assert min(inertia(p, q) for q in np.linspace(-4, 4, 101)) > 0


def test_parameter_error_is_a_value_error():
    with pytest.raises(ValueError):
        RobotParams(m0=-1.0)


# --------------------------------------------------------------------------------------------
# plant.interaction
# --------------------------------------------------------------------------------------------

def test_interaction_force_eq_4():
    rng = np.random.default_rng(2)
    for _ in range(50):
        b, k = rng.uniform(0, 500), rng.uniform(0, 2e4)
        x0, f_r, x, xd = rng.normal(size=4)
        p = ImpedanceParams(b=b, k=k, x0=x0)
        assert interaction_force(p, f_r, x, xd) == pytest.approx(f_r - b * xd - k * (x - x0), rel=1e-13, abs=1e-12)


def test_interaction_force_properties():
    p = ImpedanceParams(b=200.0, k=100.0, x0=0.01)
    # at rest at the balance position the force is the exogenous part only
    assert interaction_force(p, 3.0, 0.01, 0.0) == 3.0
    # linear in x and xd with slopes -k and -b
    assert interaction_force(p, 0.0, 0.02, 0.0) - interaction_force(p, 0.0, 0.01, 0.0) == pytest.approx(-1.0, rel=1e-12)
    slope_xd = interaction_force(p, 0.0, 0.01, 0.5) - interaction_force(p, 0.0, 0.01, 0.0)
    assert slope_xd == pytest.approx(-100.0, rel=1e-15)


@pytest.mark.parametrize("kwargs,name", [({"b": -1.0}, "b"), ({"k": -0.1}, "k"),
                                         ({"b": float("nan")}, "b"), ({"x0": float("inf")}, "x0")])
def test_impedance_rejects_bad_parameters(kwargs, name):
    with pytest.raises(ParameterError) as err:
        ImpedanceParams(**kwargs)
    assert str(err.value).startswith(f"{name} = ")


def test_impedance_accepts_zero_damping_and_stiffness():
    p = ImpedanceParams(b=0.0, k=0.0)
    assert interaction_force(p, 2.0, 5.0, 7.0) == 2.0


def test_the_lean_rk4_is_bitwise_the_plain_one():
    """plant.robot.advance inlines `acceleration` for speed; its outputs equal, bit for bit, those
    the plain version (acceleration called per stage) gave, saved once in tests/data."""
    saved = json.loads((Path(__file__).with_name("data") / "robot_advance_reference.json").read_text())
    params = [RobotParams(), RobotParams(m0=2.0, m1=0.7, c_q=1.5, c_qd=-3.0, g0=0.4, g1=2.5, l=0.3)]
    profiles = [ProfileSpec(profile="constant", offset=0.5),
                ProfileSpec(profile="piecewise_sine", amplitude=3.0, omega=2 * math.pi, t1=0.3, t2=0.9),
                ProfileSpec(profile="raised_cosine", offset=1.0, amplitude=2.0, omega=math.pi)]
    names = ("t0", "q", "qd", "tau", "f_ext", "interval", "max_step")
    assert len(saved["cases"]) == 240
    for case in saved["cases"]:
        args = {k: float.fromhex(case[k]) for k in names}
        q, qd = advance(params[case["params"]], make_profile(profiles[case["profile"]]).value, **args)
        assert (q.hex(), qd.hex()) == (case["q_out"], case["qd_out"]), case

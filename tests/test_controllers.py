"""Unit tests of the four control laws and of their sampled-data / continuous-time wrappers.

Expected values come from the equations of docs/MODEL.md section 3 written out again here with numpy
(J_t, its inverse, the mass matrices), from the plant equations (1)-(4) and (8) evaluated with
plant.robot's accelerations, from closed forms (the ZOH solution of x' = -lam x + r, checked
against a matrix exponential) and from the observers' defining error dynamics
(d^' = l (d - d^) for a disturbance observer of gain l).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from controllers import sampled
from controllers.common import Commands, Measurements, Modal, TaskSpace, TeleopModel
from controllers.dc import DC, DCGains
from controllers.mssmc import MSSMC, MSSMCGains
from controllers.ndob import NDOB, NDOBGains, torques, virtual_controls
from controllers.occ import OCC, OCCGains
from controllers.registry import LAWS, law as registry_law
from plant.interaction import ImpedanceParams, interaction_force
from plant.params import ParameterError
from plant.robot import RobotParams, acceleration, advance

CENTRAL = sorted(name for name, entry in LAWS.items() if not entry.two_site)   # one law object each

# --------------------------------------------------------------------------------------------
# models and helpers
# --------------------------------------------------------------------------------------------

CASE_I_ROBOT = RobotParams(m0=5.0, m1=0.0, c_q=-8.0, c_qd=-20.0, g0=1.0, g1=0.0, l=0.5)
CASE_I = TeleopModel(master=CASE_I_ROBOT, slave=CASE_I_ROBOT, b_h=200.0, k_h=100.0, b_e=200.0, k_e=100.0,
                     alpha=1.0, beta=0.2)
# different robots, every nonlinear term on, non-unit scalings
GENERAL = TeleopModel(
    master=RobotParams(m0=5.0, m1=1.2, c_q=-8.0, c_qd=-20.0, g0=2.0, g1=0.7, l=0.5),
    slave=RobotParams(m0=10.0, m1=-3.0, c_q=-20.0, c_qd=-40.0, g0=4.0, g1=-1.1, l=0.4),
    b_h=200.0, k_h=5000.0, b_e=500.0, k_e=20000.0, alpha=1.3, beta=0.4)
# different robots with constant inertia (m1 = 0): nominal task masses are the true ones
CONST_MASS = TeleopModel(
    master=RobotParams(m0=5.0, m1=0.0, c_q=-8.0, c_qd=-20.0, g0=2.0, g1=0.7, l=0.5),
    slave=RobotParams(m0=10.0, m1=0.0, c_q=-20.0, c_qd=-40.0, g0=4.0, g1=-1.1, l=0.4),
    b_h=200.0, k_h=5000.0, b_e=500.0, k_e=20000.0, alpha=1.3, beta=0.4)


def J(model):
    return np.array([[1.0, -model.alpha], [1.0, model.beta]])


def random_measurements(rng, scale=1.0):
    q_m, qd_m, q_s, qd_s = rng.uniform(-0.5, 0.5, 4) * scale
    f_h, f_e, f_rh_dot, f_re_dot = rng.uniform(-20, 20, 4) * scale
    return Measurements(q_m, qd_m, q_s, qd_s, f_h, f_e, f_rh_dot, f_re_dot)


def random_state(rng, law, scale=1.0):
    return tuple(rng.uniform(-5, 5, len(law.state_names)) * scale)


def task_space_disturbance(p: RobotParams, q, qd, f, d):
    """f_d = f + (c(q, q') q' + g(q) + d) / l (eq. 8), written out from docs/MODEL.md section 1."""
    return f + ((p.c_q * q + p.c_qd * qd) * qd + p.g0 + p.g1 * math.sin(q) + d) / p.l


def plant_rates(model, y, cmd, d_m, d_s):
    """Time derivative of every measurement from the plant (1) and the contact models (4).

    Returns (q_m'', q_s'', f_h', f_e'); f_rh' and f_re' are the measured y.f_rh_dot, y.f_re_dot.
    """
    m, s = model.master, model.slave
    qdd_m = acceleration(m, y.q_m, y.qd_m, cmd.tau_m, y.f_h, d_m)
    qdd_s = acceleration(s, y.q_s, y.qd_s, cmd.tau_s, y.f_e, d_s)
    f_h_dot = y.f_rh_dot - model.b_h * m.l * qdd_m - model.k_h * m.l * y.qd_m
    f_e_dot = y.f_re_dot - model.b_e * s.l * qdd_s - model.k_e * s.l * y.qd_s
    return qdd_m, qdd_s, f_h_dot, f_e_dot


def estimate_rates(law, xc, y, d_m, d_s, h=1e-5):
    """d/dt of (dist_hat_1, dist_hat_2) along the continuous closed loop at (xc, y).

    Central difference along the tangent (xc + s xc', y + s y'): the estimates of all four laws
    are affine in the states and in the measured velocities, positions and forces, so this is
    exact up to rounding.
    """
    cmd, xdot = sampled.derivative(law, xc, y)
    qdd_m, qdd_s, f_h_dot, f_e_dot = plant_rates(law.model, y, cmd, d_m, d_s)
    rate = Measurements(y.qd_m, qdd_m, y.qd_s, qdd_s, f_h_dot, f_e_dot, 0.0, 0.0)

    def at(sgn):
        xs = tuple(x + sgn * h * v for x, v in zip(xc, xdot))
        ys = Measurements(*(a + sgn * h * b for a, b in zip(y, rate)))
        c, _ = law.evaluate(xs, ys)
        return np.array([c.dist_hat_1, c.dist_hat_2])

    return cmd, (at(1) - at(-1)) / (2 * h), (qdd_m, qdd_s, f_h_dot, f_e_dot)


# --------------------------------------------------------------------------------------------
# (b) the modal transformation
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("alpha,beta", [(1.0, 0.2), (1.3, 0.4), (0.25, 3.0)])
def test_modal_round_trip_and_matrices(alpha, beta):
    rng = np.random.default_rng(10)
    modal = Modal(alpha, beta)
    Jt = np.array([[1.0, -alpha], [1.0, beta]])
    Ji = np.linalg.inv(Jt)
    for _ in range(20):
        a, b = rng.normal(size=2) * 10
        X, F = modal.to_modal(a, b)
        assert (X, F) == pytest.approx(tuple(Jt @ [a, b]), rel=1e-14, abs=1e-13)
        assert modal.from_modal(X, F) == pytest.approx((a, b), rel=1e-13, abs=1e-13)
        assert modal.from_modal(a, b) == pytest.approx(tuple(Ji @ [a, b]), rel=1e-13, abs=1e-13)
        mass_m, mass_s = rng.uniform(1, 50, 2)
        expected = Jt @ np.diag([mass_m, mass_s]) @ Ji
        assert modal.mass_matrix(mass_m, mass_s) == pytest.approx(tuple(expected.ravel()), rel=1e-13, abs=1e-12)
    # equal masses: the modal mass matrix is diagonal (no coupling between the channels)
    m11, m12, m21, m22 = modal.mass_matrix(7.0, 7.0)
    assert (m12, m21) == (0.0, 0.0) and m11 == pytest.approx(7.0) and m22 == pytest.approx(7.0)


def test_task_space_of_measurements():
    y = Measurements(0.1, -0.2, 0.3, 0.4, 5.0, -3.0)
    ts = TaskSpace.of(GENERAL, Modal(GENERAL.alpha, GENERAL.beta), y)
    x_m, x_s = 0.5 * 0.1, 0.4 * 0.3
    assert ts.x_X == pytest.approx(x_m - 1.3 * x_s, rel=1e-15)
    assert ts.x_F == pytest.approx(x_m + 0.4 * x_s, rel=1e-15)
    assert ts.xd_X == pytest.approx(0.5 * -0.2 - 1.3 * 0.4 * 0.4, rel=1e-15)
    assert ts.f_F == pytest.approx(5.0 + 0.4 * -3.0, rel=1e-15)


# --------------------------------------------------------------------------------------------
# (a) the NDOB law's torque map (31) and virtual controls (28)-(29)
# --------------------------------------------------------------------------------------------

def test_ndob_torques_invert_virtual_controls():
    rng = np.random.default_rng(11)
    for model in (CASE_I, GENERAL):
        m, s = model.master, model.slave
        for _ in range(50):
            q_m, q_s = rng.uniform(-3, 3, 2)
            u_P, u_F = rng.normal(size=2) * 100
            m_m, m_s = m.m0 + m.m1 * math.cos(q_m), s.m0 + s.m1 * math.cos(q_s)
            tau_m, tau_s = torques(model, m_m, m_s, u_P, u_F)
            assert virtual_controls(model, q_m, q_s, tau_m, tau_s) == pytest.approx((u_P, u_F), rel=1e-11, abs=1e-11)
            # (28)-(29) as a linear map tau -> u, solved independently
            a_m, a_s = m.l / m_m, s.l / m_s
            A = np.array([[a_m, -model.alpha * a_s], [-model.b_h * a_m, -model.beta * model.b_e * a_s]])
            assert (tau_m, tau_s) == pytest.approx(tuple(np.linalg.solve(A, [u_P, u_F])), rel=1e-11, abs=1e-11)
            # and the other way round
            t_m, t_s = rng.normal(size=2) * 10
            assert virtual_controls(model, q_m, q_s, t_m, t_s) == pytest.approx(tuple(A @ [t_m, t_s]),
                                                                                rel=1e-13, abs=1e-12)
            assert torques(model, m_m, m_s, *virtual_controls(model, q_m, q_s, t_m, t_s)) == pytest.approx(
                (t_m, t_s), rel=1e-11, abs=1e-11)


# --------------------------------------------------------------------------------------------
# the laws against the equations of docs/MODEL.md, written out with numpy
# --------------------------------------------------------------------------------------------

def _feedback(gains, model, y):
    x_m, x_s = model.master.l * y.q_m, model.slave.l * y.q_s
    xd = J(model) @ [model.master.l * y.qd_m, model.slave.l * y.qd_s]
    x = J(model) @ [x_m, x_s]
    f_F = y.f_h + model.beta * y.f_e
    C_P = -gains.k_PP * x[0] - gains.k_PD * xd[0]
    C_F = gains.k_F / model.b_h * f_F
    return x, xd, f_F, C_P, C_F


def test_occ_law_eq_13():
    rng = np.random.default_rng(12)
    for model in (CASE_I, GENERAL):
        law = OCC(model, OCCGains(g_m=90.0, g_s=120.0, k_PD=35.0, k_PP=300.0, k_F=80.0))
        g = law.gains
        m_n = np.array([model.master.m0 / model.master.l ** 2, model.slave.m0 / model.slave.l ** 2])
        mt = J(model) @ np.diag(m_n) @ np.linalg.inv(J(model))
        M1, M2 = mt[0, 0] - mt[0, 1] * mt[1, 0] / mt[1, 1], mt[0, 1] / mt[1, 1]
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law, 50)
            cmd, _ = law.evaluate(xc, y)
            x, xd, f_F, C_P, C_F = _feedback(g, model, y)
            xd_task = np.array([model.master.l * y.qd_m, model.slave.l * y.qd_s])
            fd_hat = np.array(xc) - np.array([g.g_m, g.g_s]) * m_n * xd_task
            f = np.linalg.solve(J(model), [M1 * C_P + M2 * C_F, C_F]) + fd_hat
            tau = (model.master.l * f[0], model.slave.l * f[1])
            assert (cmd.tau_m, cmd.tau_s) == pytest.approx(tau, rel=1e-12, abs=1e-10)
            assert (cmd.dist_hat_1, cmd.dist_hat_2) == pytest.approx(tuple(fd_hat), rel=1e-12, abs=1e-10)
            assert (cmd.e_P, cmd.e_F) == pytest.approx((x[0], f_F), rel=1e-14, abs=1e-14)


def test_dc_law_eq_21():
    rng = np.random.default_rng(13)
    for model in (CASE_I, GENERAL):
        law = DC(model, DCGains(g_X=90.0, g_F=120.0, k_PD=35.0, k_PP=300.0, k_F=80.0))
        g = law.gains
        m_n = np.array([model.master.m0 / model.master.l ** 2, model.slave.m0 / model.slave.l ** 2])
        mt = J(model) @ np.diag(m_n) @ np.linalg.inv(J(model))
        m_Xn, m_Fn = mt[0, 0], mt[1, 1]
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law, 50)
            cmd, _ = law.evaluate(xc, y)
            x, xd, f_F, C_P, C_F = _feedback(g, model, y)
            fd_X = xc[0] - g.g_X * m_Xn * xd[0]
            fd_F = xc[1] - g.g_F * m_Fn * xd[1]
            f = np.linalg.solve(J(model), [m_Xn * C_P + fd_X, C_F + fd_F])
            tau = (model.master.l * f[0], model.slave.l * f[1])
            assert (cmd.tau_m, cmd.tau_s) == pytest.approx(tau, rel=1e-12, abs=1e-10)
            assert (cmd.dist_hat_1, cmd.dist_hat_2) == pytest.approx((fd_X, fd_F), rel=1e-12, abs=1e-10)


def test_mssmc_law_eq_25():
    rng = np.random.default_rng(14)
    for model in (CASE_I, GENERAL):
        law = MSSMC(model, MSSMCGains(eta_X=80.0, eta_F=120.0, k_PD=35.0, k_PP=300.0, k_F=25.0))
        g = law.gains
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law)
            x_X0, xd_X0, xd_F0, int_x_X, int_f_F = xc
            cmd, forcing = law.evaluate(xc, y)
            x, xd, f_F, C_P, C_F = _feedback(g, model, y)
            S_X = (xd[0] - xd_X0) + g.k_PD * (x[0] - x_X0) + g.k_PP * int_x_X
            S_F = (xd[1] - xd_F0) - g.k_F / model.b_h * int_f_F
            m, s = model.master, model.slave
            mbar = np.diag([(m.m0 + m.m1 * math.cos(y.q_m)) / m.l ** 2, (s.m0 + s.m1 * math.cos(y.q_s)) / s.l ** 2])
            Ji = np.linalg.inv(J(model))
            f = Ji @ (J(model) @ mbar @ Ji) @ [C_P - g.eta_X * S_X, C_F - g.eta_F * S_F]
            assert (cmd.tau_m, cmd.tau_s) == pytest.approx((m.l * f[0], s.l * f[1]), rel=1e-11, abs=1e-9)
            assert (cmd.dist_hat_1, cmd.dist_hat_2) == pytest.approx((S_X, S_F), rel=1e-12, abs=1e-12)
            # the held constants do not move; the integrators integrate x~_X and f~_F
            assert forcing == pytest.approx((0.0, 0.0, 0.0, x[0], f_F), rel=1e-14, abs=1e-14)
            assert law.decay() == (0.0,) * 5


def _spec_FP_FF(model, y, knows):
    """F_P, F_F of (28)-(29), from the formulas of docs/MODEL.md."""
    m, s = model.master, model.slave
    m_m, m_s = m.m0 + m.m1 * math.cos(y.q_m), s.m0 + s.m1 * math.cos(y.q_s)
    P_m = m.l * y.f_h + (m.c_q * y.q_m + m.c_qd * y.qd_m) * y.qd_m + m.g0 + m.g1 * math.sin(y.q_m)
    P_s = s.l * y.f_e + (s.c_q * y.q_s + s.c_qd * y.qd_s) * y.qd_s + s.g0 + s.g1 * math.sin(y.q_s)
    al, be = model.alpha, model.beta
    F_P = -(m.l / m_m) * P_m + al * (s.l / m_s) * P_s
    F_F = (model.b_h * (m.l / m_m) * P_m + be * model.b_e * (s.l / m_s) * P_s
           - model.k_h * m.l * y.qd_m - be * model.k_e * s.l * y.qd_s)
    if knows:
        F_F += y.f_rh_dot + be * y.f_re_dot
    return F_P, F_F


@pytest.mark.parametrize("knows", [True, False])
def test_ndob_law_eq_34(knows):
    rng = np.random.default_rng(15)
    for model in (CASE_I, GENERAL):
        law = NDOB(model, NDOBGains(l1=100.0, l2=70.0, k_PD=35.0, k_PP=300.0, k_F=25.0, knows_f_r_dot=knows))
        g = law.gains
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law, 100)
            cmd, _ = law.evaluate(xc, y)
            F_P, F_F = _spec_FP_FF(model, y, knows)
            e_P = model.master.l * y.q_m - model.alpha * model.slave.l * y.q_s
            eP_dot = model.master.l * y.qd_m - model.alpha * model.slave.l * y.qd_s
            e_F = y.f_h + model.beta * y.f_e
            d1_hat, d2_hat = xc[0] + g.l1 * eP_dot, xc[1] + g.l2 * e_F   # (32), (33)
            u_P = -F_P - g.k_PD * eP_dot - g.k_PP * e_P - d1_hat
            u_F = -F_F - g.k_F * e_F - d2_hat
            assert (cmd.dist_hat_1, cmd.dist_hat_2) == pytest.approx((d1_hat, d2_hat), rel=1e-12, abs=1e-10)
            got = virtual_controls(model, y.q_m, y.q_s, cmd.tau_m, cmd.tau_s)
            assert got == pytest.approx((u_P, u_F), rel=1e-10, abs=1e-8)
            assert (cmd.e_P, cmd.e_F) == pytest.approx((e_P, e_F), rel=1e-14, abs=1e-14)


# --------------------------------------------------------------------------------------------
# observers: their defining error dynamics, at any instant of the continuous closed loop
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("knows", [True, False])
def test_ndob_error_dynamics_and_closed_loop(knows):
    # (32)-(33) are built so that d^' = l (d - d^) with d_1, d_2 of (28)-(29); with (34) the
    # tracking errors obey e_P'' = -k_PD e_P' - k_PP e_P + (d_1 - d_1^), e_F' = -k_F e_F + (d_2 - d_2^).
    # Without f_r' in F_F, NDOB2's disturbance is d_2 + f_rh' + beta f_re'.
    rng = np.random.default_rng(16)
    for model in (CASE_I, GENERAL):
        law = NDOB(model, NDOBGains(l1=100.0, l2=70.0, k_PD=35.0, k_PP=300.0, k_F=25.0, knows_f_r_dot=knows))
        g, m, s = law.gains, model.master, model.slave
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law, 100)
            d_m, d_s = rng.uniform(-5, 5, 2)
            cmd, rates, (qdd_m, qdd_s, f_h_dot, f_e_dot) = estimate_rates(law, xc, y, d_m, d_s)
            a_m, a_s = m.l / (m.m0 + m.m1 * math.cos(y.q_m)), s.l / (s.m0 + s.m1 * math.cos(y.q_s))
            d_1 = -a_m * d_m + model.alpha * a_s * d_s
            d_2 = model.b_h * a_m * d_m + model.beta * model.b_e * a_s * d_s
            if not knows:
                d_2 += y.f_rh_dot + model.beta * y.f_re_dot
            scale = g.l1 * (abs(d_1) + abs(cmd.dist_hat_1)) + g.l2 * (abs(d_2) + abs(cmd.dist_hat_2))
            assert rates[0] == pytest.approx(g.l1 * (d_1 - cmd.dist_hat_1), rel=1e-7, abs=1e-9 * scale)
            assert rates[1] == pytest.approx(g.l2 * (d_2 - cmd.dist_hat_2), rel=1e-7, abs=1e-9 * scale)
            eP_dot = m.l * y.qd_m - model.alpha * s.l * y.qd_s
            eP_ddot = m.l * qdd_m - model.alpha * s.l * qdd_s
            eF_dot = f_h_dot + model.beta * f_e_dot
            assert eP_ddot == pytest.approx(-g.k_PD * eP_dot - g.k_PP * cmd.e_P + d_1 - cmd.dist_hat_1,
                                            rel=1e-9, abs=1e-9 * scale)
            assert eF_dot == pytest.approx(-g.k_F * cmd.e_F + d_2 - cmd.dist_hat_2, rel=1e-9, abs=1e-9 * scale)


def test_wdob_error_dynamics():
    # m_n x'' = f - f_d (eq. 8, nominal = true mass for m1 = 0) makes the WDOB a first-order
    # low-pass of the lumped disturbance: f_d^' = g (f_d - f_d^), f_d = f_h + (c q' + g + d) / l
    rng = np.random.default_rng(17)
    for model in (CASE_I, CONST_MASS):
        law = OCC(model, OCCGains(g_m=100.0, g_s=60.0))
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law, 50)
            d_m, d_s = rng.uniform(-5, 5, 2)
            cmd, rates, _ = estimate_rates(law, xc, y, d_m, d_s)
            f_dM = task_space_disturbance(model.master, y.q_m, y.qd_m, y.f_h, d_m)
            f_dS = task_space_disturbance(model.slave, y.q_s, y.qd_s, y.f_e, d_s)
            scale = 100 * (abs(f_dM) + abs(cmd.dist_hat_1) + abs(f_dS) + abs(cmd.dist_hat_2))
            assert rates[0] == pytest.approx(100.0 * (f_dM - cmd.dist_hat_1), rel=1e-7, abs=1e-9 * scale)
            assert rates[1] == pytest.approx(60.0 * (f_dS - cmd.dist_hat_2), rel=1e-7, abs=1e-9 * scale)


def test_mdob_error_dynamics():
    # Modal model of channel k: m_kn x~_k'' = (J_t f)_k - f_dk. With the true modal dynamics
    # J_t diag(m_bar) J_t^-1 x~'' = J_t f - J_t f_d, the lumped modal disturbance is
    # f_d,k = (J_t f_d)_k + (m~ x~'')_k - m_kn x~_k'' (coupling through m~12, m~21 included),
    # and each MDOB obeys f_dk^' = g_k (f_dk - f_dk^).
    rng = np.random.default_rng(18)
    for model in (CASE_I, CONST_MASS):
        law = DC(model, DCGains(g_X=100.0, g_F=70.0))
        Jt = J(model)
        m_n = [model.master.m0 / model.master.l ** 2, model.slave.m0 / model.slave.l ** 2]
        mt = Jt @ np.diag(m_n) @ np.linalg.inv(Jt)
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law, 50)
            d_m, d_s = rng.uniform(-5, 5, 2)
            cmd, rates, (qdd_m, qdd_s, _, _) = estimate_rates(law, xc, y, d_m, d_s)
            f_d = [task_space_disturbance(model.master, y.q_m, y.qd_m, y.f_h, d_m),
                   task_space_disturbance(model.slave, y.q_s, y.qd_s, y.f_e, d_s)]
            xdd = Jt @ [model.master.l * qdd_m, model.slave.l * qdd_s]
            f_mod = Jt @ f_d + mt @ xdd - np.diag(mt) * xdd
            scale = 100 * (np.abs(f_mod).sum() + abs(cmd.dist_hat_1) + abs(cmd.dist_hat_2))
            assert rates[0] == pytest.approx(100.0 * (f_mod[0] - cmd.dist_hat_1), rel=1e-7, abs=1e-9 * scale)
            assert rates[1] == pytest.approx(70.0 * (f_mod[1] - cmd.dist_hat_2), rel=1e-7, abs=1e-9 * scale)


def test_mssmc_integrated_sliding_variables_integrate_sigma():
    # S' = sigma (24): sigma_X = x~_X'' - C_P x~_X = x~_X'' + k_PP x~_X + k_PD x~_X',
    # sigma_F = x~_F'' - (k_F / b_h) f~_F
    rng = np.random.default_rng(19)
    for model in (CASE_I, GENERAL):
        law = MSSMC(model, MSSMCGains(eta_X=80.0, eta_F=120.0, k_PD=35.0, k_PP=300.0, k_F=25.0))
        g = law.gains
        for _ in range(10):
            y, xc = random_measurements(rng), random_state(rng, law)
            d_m, d_s = rng.uniform(-5, 5, 2)
            cmd, rates, (qdd_m, qdd_s, _, _) = estimate_rates(law, xc, y, d_m, d_s)
            x = J(model) @ [model.master.l * y.q_m, model.slave.l * y.q_s]
            xd = J(model) @ [model.master.l * y.qd_m, model.slave.l * y.qd_s]
            xdd = J(model) @ [model.master.l * qdd_m, model.slave.l * qdd_s]
            sigma_X = xdd[0] + g.k_PP * x[0] + g.k_PD * xd[0]
            sigma_F = xdd[1] - g.k_F / model.b_h * (y.f_h + model.beta * y.f_e)
            assert rates[0] == pytest.approx(sigma_X, rel=1e-7, abs=1e-9 * (abs(xdd[0]) + 1))
            assert rates[1] == pytest.approx(sigma_F, rel=1e-7, abs=1e-9 * (abs(xdd[1]) + 1))


# --------------------------------------------------------------------------------------------
# (c) the zero-order-hold discretisation
# --------------------------------------------------------------------------------------------

def test_hold_advance_is_the_exact_solution():
    rng = np.random.default_rng(20)
    for _ in range(30):
        lam, x0, r = rng.uniform(0.1, 300), rng.normal() * 10, rng.normal() * 100
        dt = 10 ** rng.uniform(-4, 0)
        (got,) = sampled.hold_advance((lam,), (x0,), (r,), dt)
        # closed form e^{-lam dt} x0 + (1 - e^{-lam dt}) r / lam, via the matrix exponential of
        # the augmented system d/dt [x; r] = [[-lam, 1], [0, 0]] [x; r]
        expected = (expm(np.array([[-lam, 1.0], [0.0, 0.0]]) * dt) @ [x0, r])[0]
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12 * (abs(x0) + abs(r) / lam))
    sol = solve_ivp(lambda t, x: [-40.0 * x[0] + 3.0], (0.0, 0.2), [1.5], method="DOP853", rtol=1e-13, atol=1e-15)
    assert sampled.hold_advance((40.0,), (1.5,), (3.0,), 0.2)[0] == pytest.approx(sol.y[0, -1], rel=1e-11)


def test_hold_advance_without_decay_is_a_pure_integrator():
    assert sampled.hold_advance((0.0,), (2.0,), (3.0,), 0.25) == (2.75,)
    assert sampled.hold_advance((0.0, 0.0), (1.0, -1.0), (0.0, 4.0), 0.5) == (1.0, 1.0)


def test_hold_advance_vector_channels_are_independent():
    lam, xc, r = (5.0, 0.0, 100.0), (1.0, 2.0, 3.0), (-1.0, 0.5, 7.0)
    out = sampled.hold_advance(lam, xc, r, 0.01)
    for i in range(3):
        assert out[i] == sampled.hold_advance((lam[i],), (xc[i],), (r[i],), 0.01)[0]


def test_hold_advance_split_step_exact_only_for_constant_forcing():
    lam, x0, dt = (100.0, 0.0, 3.0), (1.0, -2.0, 0.5), 0.02
    r = (7.0, 4.0, -3.0)
    one = sampled.hold_advance(lam, x0, r, dt)
    half = sampled.hold_advance(lam, sampled.hold_advance(lam, x0, r, dt / 2), r, dt / 2)
    assert half == pytest.approx(one, rel=1e-13, abs=1e-14)
    # the forcing changes at dt/2: the two halves differ from one step by exactly
    # (1 - e^{-lam dt/2}) / lam * (r2 - r1)  (or dt/2 * (r2 - r1) for lam = 0)
    r2 = (1.0, -6.0, 2.0)
    split = sampled.hold_advance(lam, sampled.hold_advance(lam, x0, r, dt / 2), r2, dt / 2)
    for i, (l, a, b) in enumerate(zip(lam, r, r2)):
        gain = (1 - math.exp(-l * dt / 2)) / l if l else dt / 2
        assert split[i] - one[i] == pytest.approx(gain * (b - a), rel=1e-10)
        assert split[i] != pytest.approx(one[i], rel=1e-6)


def test_hold_advance_is_accurate_for_tiny_decay():
    for lam in (1e-6, 1e-8, 1e-10):
        got = sampled.hold_advance((lam,), (0.0,), (1.0,), 1e-3)[0]
        expected = -math.expm1(-lam * 1e-3) / lam
        assert got == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("name", CENTRAL)
def test_step_advances_the_held_forcing_then_samples(name):
    rng = np.random.default_rng(21)
    law = registry_law(name).make(GENERAL)
    y0, y1 = random_measurements(rng), random_measurements(rng)
    state0, cmd0 = sampled.start(law, y0)
    assert state0.xc == law.initial_state(y0)
    assert (cmd0, state0.forcing) == law.evaluate(state0.xc, y0)
    dt = 2e-3
    state1, cmd1 = sampled.step(law, state0, y1, dt)
    assert state1.xc == sampled.hold_advance(law.decay(), state0.xc, state0.forcing, dt)
    assert (cmd1, state1.forcing) == law.evaluate(state1.xc, y1)


# --------------------------------------------------------------------------------------------
# (f) continuous-time derivative vs. the discrete step
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", CENTRAL)
def test_derivative_matches_discrete_step(name):
    rng = np.random.default_rng(22)
    law = registry_law(name).make(GENERAL)
    eps = np.finfo(float).eps
    for _ in range(5):
        y = random_measurements(rng)
        xc = random_state(rng, law, 20)
        state = sampled.ControllerState(xc, law.evaluate(xc, y)[1])
        cmd_c, xdot = sampled.derivative(law, xc, y)
        assert cmd_c == law.evaluate(xc, y)[0]
        for dt in (1e-6, 1e-7):
            new, _ = sampled.step(law, state, y, dt)
            for lam, x, r, x1, v in zip(law.decay(), xc, state.forcing, new.xc, xdot):
                fd = (x1 - x) / dt
                # Taylor: (x(dt) - x)/dt - x'(0) = x''(0) dt / 2 + ..., |x''| = lam |x'| <= lam (lam |x| + |r|)
                tol = lam * dt * (lam * abs(x) + abs(r)) + 8 * eps * (abs(x) + abs(r) * dt) / dt
                assert abs(fd - v) <= tol, (name, dt, fd, v)
                assert v == pytest.approx(r - lam * x, rel=1e-15, abs=1e-15 * abs(r))


# --------------------------------------------------------------------------------------------
# (e) initial estimates
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["ndob", "occ", "dc"])
@pytest.mark.parametrize("model", [CASE_I, GENERAL], ids=["case_I", "general"])
def test_observers_start_with_zero_estimates(name, model):
    rng = np.random.default_rng(23)
    law = registry_law(name).make(model)
    for _ in range(10):
        y = random_measurements(rng, scale=3.0)   # nonzero velocities and forces
        _, cmd = sampled.start(law, y)
        assert cmd.dist_hat_1 == pytest.approx(0.0, abs=1e-12)
        assert cmd.dist_hat_2 == pytest.approx(0.0, abs=1e-12)


def test_ndob_initial_state_spec():
    y = Measurements(0.1, 0.3, -0.2, 0.5, 4.0, -2.0)
    law = NDOB(GENERAL, NDOBGains())
    eP_dot = 0.5 * 0.3 - 1.3 * 0.4 * 0.5
    e_F = 4.0 + 0.4 * -2.0
    assert law.initial_state(y) == pytest.approx((-100.0 * eP_dot, -100.0 * e_F), rel=1e-14)


@pytest.mark.parametrize("model", [CASE_I, GENERAL], ids=["case_I", "general"])
def test_mssmc_sliding_integrals_start_at_zero(model):
    rng = np.random.default_rng(24)
    law = registry_law("mssmc").make(model)
    for _ in range(10):
        y = random_measurements(rng, scale=3.0)
        state, cmd = sampled.start(law, y)
        assert (cmd.dist_hat_1, cmd.dist_hat_2) == pytest.approx((0.0, 0.0), abs=1e-13)
        assert state.xc[3:] == (0.0, 0.0)


# --------------------------------------------------------------------------------------------
# (d) observers converge in a sampled closed loop (Case I)
# --------------------------------------------------------------------------------------------

OPERATOR_I = ImpedanceParams(b=200.0, k=100.0, x0=0.0)
ENVIRONMENT_I = ImpedanceParams(b=200.0, k=100.0, x0=0.01)


def closed_loop_case_I(law, dt, T, d_m, d_s, f_rh=1.0):
    """Plants (RK4, one internal step per sample), contact forces and the sampled controller,
    with the co-simulation's hold semantics: tau and f are held over [t_k, t_k + dt].

    Returns the measurement, command and lumped disturbances f_dM, f_dS (eq. 8) at the last two
    samples.
    """
    rob = CASE_I_ROBOT
    q_m, qd_m, q_s, qd_s = 0.0, 0.0, 0.02, 0.0

    def measure():
        f_h = interaction_force(OPERATOR_I, f_rh, rob.l * q_m, rob.l * qd_m)
        f_e = interaction_force(ENVIRONMENT_I, 0.0, rob.l * q_s, rob.l * qd_s)
        return Measurements(q_m, qd_m, q_s, qd_s, f_h, f_e, 0.0, 0.0)

    def lumped(y):
        return (task_space_disturbance(rob, y.q_m, y.qd_m, y.f_h, d_m),
                task_space_disturbance(rob, y.q_s, y.qd_s, y.f_e, d_s))

    y = measure()
    state, cmd = sampled.start(law, y)
    first = (y, cmd, lumped(y))
    n = round(T / dt)
    prev = None
    for k in range(n):
        t = k * dt
        q_m, qd_m = advance(rob, lambda t: d_m, t, q_m, qd_m, cmd.tau_m, y.f_h, dt, dt)
        q_s, qd_s = advance(rob, lambda t: d_s, t, q_s, qd_s, cmd.tau_s, y.f_e, dt, dt)
        prev = (y, cmd, lumped(y))
        y = measure()
        state, cmd = sampled.step(law, state, y, dt)
    return first, prev, (y, cmd, lumped(y))


def assert_converged(errors, lags, scales, dt_ratio_tol=0.05):
    """errors[j][i], lags[j][i]: channel i at sampling period dt (j = 0) and dt / 2 (j = 1).

    The continuous-time observer error is the filter lag (-target'/g); what remains is the
    sampled-data bias, which must be first order in dt: halving dt halves it (Richardson: the
    extrapolated bias 2 b(dt/2) - b(dt) vanishes up to the O(dt^2) term, relative size ~ g dt / 2).
    """
    for i, scale in enumerate(scales):
        e1, e2 = errors[0][i], errors[1][i]
        b1, b2 = e1 - lags[0][i], e2 - lags[1][i]
        # converged: at least three orders of magnitude below the initial error (estimates start at 0)
        assert abs(e1) <= 1e-3 * scale and abs(e2) <= 1e-3 * scale, (i, e1, e2, scale)
        assert abs(2 * b2 - b1) <= dt_ratio_tol * abs(b1) + 1e-12 * scale, (i, b1, b2)


@pytest.mark.parametrize("d_m,d_s", [(0.5, 0.5), (0.5, -0.3)])
def test_ndob_estimates_converge_to_the_true_disturbances(d_m, d_s):
    # docs/MODEL.md 3.4: d_1 = -(l_m/m_m) d_m + alpha (l_s/m_s) d_s,  d_2 = b_h (l_m/m_m) d_m + beta b_e (l_s/m_s) d_s
    a = CASE_I_ROBOT.l / CASE_I_ROBOT.m0
    d_1 = -a * d_m + 1.0 * a * d_s
    d_2 = 200.0 * a * d_m + 0.2 * 200.0 * a * d_s
    errors = []
    for dt in (1e-3, 5e-4):
        first, _, (_, cmd, _) = closed_loop_case_I(NDOB(CASE_I, NDOBGains()), dt, 3.0, d_m, d_s)
        assert (first[1].dist_hat_1, first[1].dist_hat_2) == (0.0, 0.0)
        errors.append((cmd.dist_hat_1 - d_1, cmd.dist_hat_2 - d_2))
    # constant disturbances: no lag; scale of each channel: its largest term (d_1 may cancel to 0)
    scales = [max(a * abs(d_m), a * abs(d_s)), max(200.0 * a * abs(d_m), 0.2 * 200.0 * a * abs(d_s))]
    assert_converged(errors, [(0.0, 0.0)] * 2, scales)


def test_occ_wdob_estimates_track_the_lumped_disturbances():
    # nominal masses = true ones (Case I); f_dM = f_h + (c_m q_m' + g_m + d_m)/l_m on the trajectory
    g = OCCGains().g_m
    errors, lags, scales = [], [], None
    for dt in (1e-3, 5e-4):
        first, prev, last = closed_loop_case_I(OCC(CASE_I), dt, 3.0, 0.5, -0.3)
        _, cmd, f_d = last
        f_d_prev = prev[2]
        errors.append((cmd.dist_hat_1 - f_d[0], cmd.dist_hat_2 - f_d[1]))
        lags.append(tuple(-(a - b) / dt / g for a, b in zip(f_d, f_d_prev)))
        scales = [abs(v) for v in first[2]]
        assert (first[1].dist_hat_1, first[1].dist_hat_2) == (0.0, 0.0)
    assert_converged(errors, lags, scales)


def test_dc_mdob_estimates_track_the_modal_disturbances():
    # identical robots: m~ = m_bar I (no coupling), so the modal disturbances are J_t [f_dM; f_dS]
    g = DCGains().g_X
    errors, lags, scales = [], [], None
    for dt in (1e-3, 5e-4):
        first, prev, last = closed_loop_case_I(DC(CASE_I), dt, 3.0, 0.5, -0.3)
        _, cmd, f_d = last
        f_d_prev = prev[2]
        target = J(CASE_I) @ f_d
        target_prev = J(CASE_I) @ f_d_prev
        errors.append((cmd.dist_hat_1 - target[0], cmd.dist_hat_2 - target[1]))
        lags.append(tuple(-(a - b) / dt / g for a, b in zip(target, target_prev)))
        scales = [abs(v) for v in J(CASE_I) @ first[2]]
    assert_converged(errors, lags, scales)


# --------------------------------------------------------------------------------------------
# (g) NDOB with / without knowledge of f_r'
# --------------------------------------------------------------------------------------------

def test_ndob_f_r_dot_knowledge_matters_only_when_f_r_dot_is_nonzero():
    rng = np.random.default_rng(25)
    model = GENERAL
    known, unknown = NDOB(model, NDOBGains(knows_f_r_dot=True)), NDOB(model, NDOBGains(knows_f_r_dot=False))
    den = model.beta * model.b_e + model.alpha * model.b_h
    for _ in range(10):
        y, xc = random_measurements(rng), random_state(rng, known, 100)
        y0 = y._replace(f_rh_dot=0.0, f_re_dot=0.0)
        assert known.evaluate(xc, y0) == unknown.evaluate(xc, y0)
        (ck, rk), (cu, ru) = known.evaluate(xc, y), unknown.evaluate(xc, y)
        # the estimates and the observer forcing do not depend on the switch (F_F + u_F cancels) ...
        assert (ck.dist_hat_1, ck.dist_hat_2) == (cu.dist_hat_1, cu.dist_hat_2)
        assert rk == pytest.approx(ru, rel=1e-12, abs=1e-9)
        # ... the torques do: u_F differs by -(f_rh' + beta f_re'), mapped through (31)
        delta = y.f_rh_dot + model.beta * y.f_re_dot
        m_m = model.master.m0 + model.master.m1 * math.cos(y.q_m)
        m_s = model.slave.m0 + model.slave.m1 * math.cos(y.q_s)
        assert ck.tau_m - cu.tau_m == pytest.approx(m_m * model.alpha * delta / (model.master.l * den), rel=1e-8)
        assert ck.tau_s - cu.tau_s == pytest.approx(m_s * delta / (model.slave.l * den), rel=1e-8)
        assert abs(ck.tau_m - cu.tau_m) > 0


# --------------------------------------------------------------------------------------------
# (h) construction and validation
# --------------------------------------------------------------------------------------------

def test_make_law_rejects_unknown_names():
    with pytest.raises(ValueError) as err:
        registry_law("pid")
    msg = str(err.value)
    assert "'pid'" in msg
    for name in ("ndob", "occ", "dc", "mssmc"):
        assert name in msg


def test_make_law_builds_each_law_with_the_paper_gains():
    # the paper's gains (docs/MODEL.md section 3)
    expected = {
        "occ": (OCC, dict(g_m=100.0, g_s=100.0, k_PD=40.0, k_PP=400.0, k_F=100.0)),
        "dc": (DC, dict(g_X=100.0, g_F=100.0, k_PD=40.0, k_PP=400.0, k_F=100.0)),
        "mssmc": (MSSMC, dict(eta_X=100.0, eta_F=100.0, k_PD=40.0, k_PP=400.0, k_F=20.0)),
        "ndob": (NDOB, dict(l1=100.0, l2=100.0, k_PD=40.0, k_PP=400.0, k_F=20.0, knows_f_r_dot=True)),
    }
    for name, (cls, gains) in expected.items():
        law = registry_law(name).make(CASE_I)
        assert type(law) is cls and law.name == name
        for key, value in gains.items():
            assert getattr(law.gains, key) == value, (name, key)
    assert registry_law("ndob").make(CASE_I, l1=50.0, knows_f_r_dot=False).gains.l1 == 50.0
    with pytest.raises(TypeError):
        registry_law("occ").make(CASE_I, l1=50.0)


def test_default_model_is_case_I():
    model = TeleopModel()
    scalars = (model.b_h, model.k_h, model.b_e, model.k_e, model.alpha, model.beta)
    assert scalars == (200.0, 100.0, 200.0, 100.0, 1.0, 0.2)
    assert model.master == CASE_I_ROBOT and model.slave == CASE_I_ROBOT


GAIN_CASES = [(cls, f.name, f.metadata["allowed"]) for cls in (OCCGains, DCGains, MSSMCGains, NDOBGains)
              for f in dataclasses.fields(cls) if f.metadata.get("allowed")]


@pytest.mark.parametrize("cls,name,allowed", GAIN_CASES, ids=[f"{c.__name__}.{n}" for c, n, _ in GAIN_CASES])
def test_gains_reject_negative_and_non_finite_values(cls, name, allowed):
    for bad in (-1.0, float("nan"), float("inf"), float("-inf")):
        with pytest.raises(ParameterError) as err:
            cls(**{name: bad})
        assert str(err.value).startswith(f"{name} = {bad!r}: expected")
    if allowed == "positive":
        with pytest.raises(ParameterError):
            cls(**{name: 0.0})
    else:
        assert getattr(cls(**{name: 0.0}), name) == 0.0


def test_every_gain_is_range_checked():
    # every real gain (all but the NDOB's switch) carries a range
    for cls in (OCCGains, DCGains, MSSMCGains, NDOBGains):
        for f in dataclasses.fields(cls):
            assert f.metadata.get("allowed") or f.name == "knows_f_r_dot", (cls.__name__, f.name)


@pytest.mark.parametrize("kwargs,name", [({"b_h": 0.0}, "b_h"), ({"b_e": -1.0}, "b_e"), ({"alpha": 0.0}, "alpha"),
                                         ({"beta": float("nan")}, "beta"), ({"k_h": -5.0}, "k_h")])
def test_teleop_model_rejects_bad_values(kwargs, name):
    with pytest.raises(ParameterError) as err:
        TeleopModel(**kwargs)
    assert str(err.value).startswith(f"{name} = ")


def test_commands_are_immutable():
    c = Commands(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    with pytest.raises(AttributeError):
        c.tau_m = 0.0

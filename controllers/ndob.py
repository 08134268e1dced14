"""The paper's composite nonlinear controller with nonlinear disturbance observers, eq. (27)-(34).

e_P = x_m - alpha x_s,  e_P' = l_m q_m' - alpha l_s q_s',  e_F = f_h + beta f_e           (27)
e_P'' = u_P + F_P + d_1,   e_F' = u_F + F_F + d_2                                        (28), (29)
  with a_i = l_i / m_i(q_i) and P_i = l_i f_i + c_i(q_i, q_i') q_i' + g_i(q_i) (plant.robot):
  u_P = a_m tau_m - alpha a_s tau_s,            F_P = -a_m P_m + alpha a_s P_s
  u_F = -b_h a_m tau_m - beta b_e a_s tau_s,    F_F = b_h a_m P_m + beta b_e a_s P_s
                                                      + f_rh' + beta f_re' - k_h l_m q_m' - beta k_e l_s q_s'
NDOB1 z_1' = -l_1 z_1 - l_1 (l_1 e_P' + F_P + u_P),  d_1^ = z_1 + l_1 e_P'                (32)
NDOB2 z_2' = -l_2 z_2 - l_2 (l_2 e_F + F_F + u_F),   d_2^ = z_2 + l_2 e_F                 (33)
law   u_P = -F_P - k_PD e_P' - k_PP e_P - d_1^,  u_F = -F_F - k_F e_F - d_2^             (34)
      tau_m =  m_m / (l_m (beta b_e + alpha b_h)) (beta b_e u_P - alpha u_F)              (31)
      tau_s = -m_s / (l_s (beta b_e + alpha b_h)) (u_F + b_h u_P)
Readings: (31) is printed with the baseline u_P0, u_F0 of (30); the composite law feeds it with
u_P, u_F of (34). NDOBs start with zero estimates: z_1(0) = -l_1 e_P'(0), z_2(0) = -l_2 e_F(0).
knows_f_r_dot = false drops f_rh' + beta f_re' from F_F; NDOB2 then has to absorb it in d_2.
dist_hat_1, dist_hat_2 = d_1^ [m/s2], d_2^ [N/s]
"""
from __future__ import annotations

from dataclasses import dataclass, field

from controllers.common import Commands, Law, Measurements, TaskSpace
from plant.params import Checked, param
from plant.robot import inertia, passive_torque


@dataclass(frozen=True)
class NDOBGains(Checked):
    l1: float = param(100.0, "rad/s", "gain of NDOB1 (position channel)", "positive")
    l2: float = param(100.0, "rad/s", "gain of NDOB2 (force channel)", "positive")
    k_PD: float = param(40.0, "1/s", "position controller derivative gain", "nonnegative")
    k_PP: float = param(400.0, "1/s2", "position controller proportional gain", "nonnegative")
    k_F: float = param(20.0, "1/s", "force controller gain", "nonnegative")
    knows_f_r_dot: bool = field(default=True, metadata={
        "unit": "", "description": "true: F_F uses the measured f_rh' and f_re' (the paper); "
                                   "false: NDOB2 must absorb them"})


class NDOB(Law):
    name = "ndob"

    def __init__(self, model, gains: NDOBGains = NDOBGains()):
        super().__init__(model, gains)
    state_names = ("z_1", "z_2")
    estimates = (("m/s2", "NDOB1 estimate d_1^ of the position-channel disturbance"),
                 ("N/s", "NDOB2 estimate d_2^ of the force-channel disturbance"))

    def decay(self):
        return self.gains.l1, self.gains.l2

    def initial_state(self, y: Measurements):
        ts = TaskSpace.of(self.model, self.modal, y)  # e_P' = x~_X', e_F = f~_F
        return -self.gains.l1 * ts.xd_X, -self.gains.l2 * ts.f_F

    def evaluate(self, xc, y: Measurements):
        g, m, ts = self.gains, self.model, TaskSpace.of(self.model, self.modal, y)
        alpha, beta = m.alpha, m.beta
        e_P, eP_dot, e_F = ts.x_X, ts.xd_X, ts.f_F
        m_m, m_s = inertia(m.master, y.q_m), inertia(m.slave, y.q_s)
        a_m, a_s = m.master.l / m_m, m.slave.l / m_s
        P_m = passive_torque(m.master, y.q_m, y.qd_m, y.f_h)
        P_s = passive_torque(m.slave, y.q_s, y.qd_s, y.f_e)
        F_P = -a_m * P_m + alpha * a_s * P_s
        F_F = (m.b_h * a_m * P_m + beta * m.b_e * a_s * P_s
               - m.k_h * m.master.l * y.qd_m - beta * m.k_e * m.slave.l * y.qd_s)
        if g.knows_f_r_dot:
            F_F += y.f_rh_dot + beta * y.f_re_dot
        d1_hat = xc[0] + g.l1 * eP_dot
        d2_hat = xc[1] + g.l2 * e_F
        u_P = -F_P - g.k_PD * eP_dot - g.k_PP * e_P - d1_hat
        u_F = -F_F - g.k_F * e_F - d2_hat
        tau_m, tau_s = torques(m, m_m, m_s, u_P, u_F)
        forcing = (-g.l1 * (g.l1 * eP_dot + F_P + u_P), -g.l2 * (g.l2 * e_F + F_F + u_F))
        return Commands(tau_m, tau_s, e_P, e_F, d1_hat, d2_hat), forcing


def torques(m, m_m: float, m_s: float, u_P: float, u_F: float) -> tuple[float, float]:
    """(31): the joint torques that realise the virtual controls u_P, u_F."""
    den = m.beta * m.b_e + m.alpha * m.b_h
    tau_m = m_m / (m.master.l * den) * (m.beta * m.b_e * u_P - m.alpha * u_F)
    tau_s = -m_s / (m.slave.l * den) * (u_F + m.b_h * u_P)
    return tau_m, tau_s


def virtual_controls(m, q_m: float, q_s: float, tau_m: float, tau_s: float) -> tuple[float, float]:
    """u_P, u_F of (28)-(29) produced by joint torques (the inverse of `torques`)."""
    a_m, a_s = m.master.l / inertia(m.master, q_m), m.slave.l / inertia(m.slave, q_s)
    return a_m * tau_m - m.alpha * a_s * tau_s, -m.b_h * a_m * tau_m - m.beta * m.b_e * a_s * tau_s


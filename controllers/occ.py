"""Oblique coordinate control with workspace disturbance observers (OCC + WDOB), eq. (10)-(14).

state    w_m, w_s: WDOB low-pass filter states
WDOB     f_d^ = g/(s+g) [f + g m_n x'] - g m_n x'  realised as
         w' = -g w + g (f + g m_n x'),  f_d^ = w - g m_n x',  w(0) = g m_n x'(0) so f_d^(0) = 0
law (13) [f_m; f_s] = J_t^-1 [M1 C_P x~_X + M2 C_F f~_F ; C_F f~_F] + [f_dm^; f_ds^]
         m~ = J_t diag(m_mn, m_sn) J_t^-1, M1 = m~11 - m~12 m~21 / m~22, M2 = m~12 / m~22
         m_mn, m_sn: constant parts of m_bar (m0 / l^2)
dist_hat_1, dist_hat_2 = f_dm^, f_ds^ [N]
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Law, Measurements, TaskSpace, force_feedback, position_feedback
from plant.params import Checked, param
from plant.robot import nominal_task_mass


@dataclass(frozen=True)
class OCCGains(Checked):
    g_m: float = param(100.0, "rad/s", "WDOB gain (cut-off) of the master", "positive")
    g_s: float = param(100.0, "rad/s", "WDOB gain (cut-off) of the slave", "positive")
    k_PD: float = param(40.0, "1/s", "position controller derivative gain", "nonnegative")
    k_PP: float = param(400.0, "1/s2", "position controller proportional gain", "nonnegative")
    k_F: float = param(100.0, "1/s", "force controller gain k_F (C_F = k_F / b_h)", "nonnegative")


class OCC(Law):
    name = "occ"
    state_names = ("w_m", "w_s")
    estimates = (("N", "WDOB estimate f_dm^ of the master's lumped task-space disturbance"),
                 ("N", "WDOB estimate f_ds^ of the slave's lumped task-space disturbance"))

    def __init__(self, model, gains: OCCGains = OCCGains()):
        super().__init__(model, gains)
        self.m_mn, self.m_sn = nominal_task_mass(model.master), nominal_task_mass(model.slave)
        m11, m12, m21, m22 = self.modal.mass_matrix(self.m_mn, self.m_sn)
        self.M1, self.M2 = m11 - m12 * m21 / m22, m12 / m22

    def decay(self):
        return self.gains.g_m, self.gains.g_s

    def initial_state(self, y: Measurements):
        ts = TaskSpace.of(self.model, self.modal, y)
        return self.gains.g_m * self.m_mn * ts.xd_m, self.gains.g_s * self.m_sn * ts.xd_s

    def evaluate(self, xc, y: Measurements):
        g, ts = self.gains, TaskSpace.of(self.model, self.modal, y)
        fd_m = xc[0] - g.g_m * self.m_mn * ts.xd_m
        fd_s = xc[1] - g.g_s * self.m_sn * ts.xd_s
        cp, cf = position_feedback(g.k_PP, g.k_PD, ts), force_feedback(g.k_F, self.model.b_h, ts)
        ref_m, ref_s = self.modal.from_modal(self.M1 * cp + self.M2 * cf, cf)
        f_m, f_s = ref_m + fd_m, ref_s + fd_s
        forcing = (g.g_m * (f_m + g.g_m * self.m_mn * ts.xd_m), g.g_s * (f_s + g.g_s * self.m_sn * ts.xd_s))
        return self.commands(ts, f_m, f_s, fd_m, fd_s), forcing

"""Diagonalization control with modal-space disturbance observers (DC + MDOB), eq. (18)-(21).

state    w_X, w_F: MDOB low-pass filter states, one per modal channel
MDOB     f_dk^ = g_k/(s+g_k) [(J_t f)_k + g_k m_kn x~_k'] - g_k m_kn x~_k', k in {X, F}, realised as
         w_k' = -g_k w_k + g_k ((J_t f)_k + g_k m_kn x~_k'),  f_dk^ = w_k - g_k m_kn x~_k',
         w_k(0) = g_k m_kn x~_k'(0) so that f_dk^(0) = 0
law (21) [f_m; f_s] = J_t^-1 [m_Xn C_P x~_X + f_dX^ ; C_F f~_F + f_dF^]
         m_Xn, m_Fn: m_bar11, m_bar22 of J_t diag(m_bar_m, m_bar_s) J_t^-1 at the nominal
         (constant) task masses m0 / l^2
dist_hat_1, dist_hat_2 = f_dX^, f_dF^ [N]
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Law, Measurements, TaskSpace, force_feedback, position_feedback
from plant.params import Checked, param
from plant.robot import nominal_task_mass


@dataclass(frozen=True)
class DCGains(Checked):
    g_X: float = param(100.0, "rad/s", "MDOB gain (cut-off) of the position channel X", "positive")
    g_F: float = param(100.0, "rad/s", "MDOB gain (cut-off) of the force channel F", "positive")
    k_PD: float = param(40.0, "1/s", "position controller derivative gain", "nonnegative")
    k_PP: float = param(400.0, "1/s2", "position controller proportional gain", "nonnegative")
    k_F: float = param(100.0, "1/s", "force controller gain k_F (C_F = k_F / b_h)", "nonnegative")


class DC(Law):
    name = "dc"
    state_names = ("w_X", "w_F")
    estimates = (("N", "MDOB estimate f_dX^ of the position-channel disturbance"),
                 ("N", "MDOB estimate f_dF^ of the force-channel disturbance"))

    def __init__(self, model, gains: DCGains = DCGains()):
        super().__init__(model, gains)
        m11, _, _, m22 = self.modal.mass_matrix(nominal_task_mass(model.master), nominal_task_mass(model.slave))
        self.m_Xn, self.m_Fn = m11, m22

    def decay(self):
        return self.gains.g_X, self.gains.g_F

    def initial_state(self, y: Measurements):
        ts = TaskSpace.of(self.model, self.modal, y)
        return self.gains.g_X * self.m_Xn * ts.xd_X, self.gains.g_F * self.m_Fn * ts.xd_F

    def evaluate(self, xc, y: Measurements):
        g, ts = self.gains, TaskSpace.of(self.model, self.modal, y)
        fd_X = xc[0] - g.g_X * self.m_Xn * ts.xd_X
        fd_F = xc[1] - g.g_F * self.m_Fn * ts.xd_F
        cmd_X = self.m_Xn * position_feedback(g.k_PP, g.k_PD, ts) + fd_X
        cmd_F = force_feedback(g.k_F, self.model.b_h, ts) + fd_F
        f_m, f_s = self.modal.from_modal(cmd_X, cmd_F)
        # J_t [f_m; f_s] is the modal command itself, the MDOB's input
        forcing = (g.g_X * (cmd_X + g.g_X * self.m_Xn * ts.xd_X), g.g_F * (cmd_F + g.g_F * self.m_Fn * ts.xd_F))
        return self.commands(ts, f_m, f_s, fd_X, fd_F), forcing

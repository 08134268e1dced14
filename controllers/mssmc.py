"""Modal-space sliding mode control (MSSMC), eq. (24)-(25).

sigma_X = x~_X'' - C_P x~_X,  sigma_F = x~_F'' - C_F f~_F                              (24)
law (25) [f_m; f_s] = J_t^-1 m_bar(q_m, q_s) [C_P x~_X - eta_X S_X ; C_F f~_F - eta_F S_F]
         with m_bar(q_m, q_s) = J_t diag(m_bar_m(q_m), m_bar_s(q_s)) J_t^-1 (the full model) and
         S_X = int_0^t sigma_X = (x~_X' - x~_X'(0)) + k_PD (x~_X - x~_X(0)) + k_PP int x~_X
         S_F = int_0^t sigma_F = (x~_F' - x~_F'(0)) - (k_F / b_h) int f~_F
         (integrating by parts: no acceleration is measured or differentiated)
state    x~_X(0), x~_X'(0), x~_F'(0) (held constants), I_X = int x~_X, I_F = int f~_F
dist_hat_1, dist_hat_2 = S_X [m/s], S_F [m/s]: the integrated sliding variables
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Law, Measurements, TaskSpace, force_feedback, position_feedback
from plant.params import Checked, param
from plant.robot import task_mass


@dataclass(frozen=True)
class MSSMCGains(Checked):
    eta_X: float = param(100.0, "1/s", "sliding gain of the position channel", "nonnegative")
    eta_F: float = param(100.0, "1/s", "sliding gain of the force channel", "nonnegative")
    k_PD: float = param(40.0, "1/s", "position controller derivative gain", "nonnegative")
    k_PP: float = param(400.0, "1/s2", "position controller proportional gain", "nonnegative")
    k_F: float = param(20.0, "1/s", "force controller gain k_F (C_F = k_F / b_h)", "nonnegative")


class MSSMC(Law):
    name = "mssmc"

    def __init__(self, model, gains: MSSMCGains = MSSMCGains()):
        super().__init__(model, gains)
    state_names = ("x_X0", "xd_X0", "xd_F0", "int_x_X", "int_f_F")
    estimates = (("m/s", "integrated position sliding variable S_X = int sigma_X"),
                 ("m/s", "integrated force sliding variable S_F = int sigma_F"))

    def decay(self):
        return 0.0, 0.0, 0.0, 0.0, 0.0

    def initial_state(self, y: Measurements):
        ts = TaskSpace.of(self.model, self.modal, y)
        return ts.x_X, ts.xd_X, ts.xd_F, 0.0, 0.0

    def evaluate(self, xc, y: Measurements):
        g, model, ts = self.gains, self.model, TaskSpace.of(self.model, self.modal, y)
        x_X0, xd_X0, xd_F0, int_x_X, int_f_F = xc
        s_X = (ts.xd_X - xd_X0) + g.k_PD * (ts.x_X - x_X0) + g.k_PP * int_x_X
        s_F = (ts.xd_F - xd_F0) - g.k_F / model.b_h * int_f_F
        a_X = position_feedback(g.k_PP, g.k_PD, ts) - g.eta_X * s_X
        a_F = force_feedback(g.k_F, model.b_h, ts) - g.eta_F * s_F
        m11, m12, m21, m22 = self.modal.mass_matrix(task_mass(model.master, y.q_m), task_mass(model.slave, y.q_s))
        f_m, f_s = self.modal.from_modal(m11 * a_X + m12 * a_F, m21 * a_X + m22 * a_F)
        forcing = (0.0, 0.0, 0.0, ts.x_X, ts.f_F)
        return self.commands(ts, f_m, f_s, s_X, s_F), forcing

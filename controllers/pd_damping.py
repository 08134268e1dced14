"""Delayed position-position PD with damping injection (`pd-damping`; Lee & Spong 2006, Nuno,
Ortega, Basanez, Hill 2008-2011).

Each site compensates its robot (controllers/twosite.py) and couples it to the other robot's
delayed position with a spring, and damps its own velocity:

    local:   f_m' = -K_m (x_m - alpha x_s~) - B_m x_m'             sends x_m
    remote:  f_s' = -K_s (x_s - x_m~ / alpha) - B_s x_s'           sends x_s
             (~: as received, i.e. delayed)

Force scaling by the springs: in a steady state f_h = K_m (x_m - alpha x_s) and
f_e = -K_s (x_s - x_m / alpha), so e_F = f_h + beta f_e = 0 needs K_s = alpha K_m / beta; the
default K_m = 400 N/m, K_s = 2000 N/m does that for alpha = 1, beta = 0.2. With constant delays
the loop with a passive operator and environment is stable for any positive dampings; with
variable delays bounded by T_fwd*, T_bwd* it needs the damping condition

    4 B_m B_s > (T_fwd*^2 + T_bwd*^2) K_m K_s

(the survey's 4 B_l B_r > (*T_l^2 + *T_r^2) K^2 for equal gains; for unequal gains we take the
product K_m K_s, our reading). The local part checks it at initialization from its
`delay_fwd_max`, `delay_bwd_max` parameters (0: constant delays, nothing to check; a
teleoperation system sets them from its channel: delay + variation + jitter) and logs a warning
when it does not hold; its Boolean output `damping_condition` says the same.

Energy: the channel here is the delayed spring pair. The power the master puts into it is
K_m (x_m - alpha x_s~) x_m', the slave's (in channel units, the environment seen scaled by
alpha beta) alpha beta K_s (x_s - x_m~ / alpha) x_s'; without delay their sum is the rate of the
springs' stored energy K_m (x_m - alpha x_s)^2 / 2 (with K_s = alpha K_m / beta), never
negative; with delay it is not bound to stay so (the dampings, not the channel, keep the loop
stable): `port_energy` is each end's work, its held spring force times the displacement of its
port over the step (controllers.twosite.WorkPort); the study flags a channel that generates energy.
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Scaling
from controllers.parts import MASTER_MODEL, SLAVE_MODEL, ParameterGroup, Port
from controllers.twosite import SCALING, WorkPort, site_torque
from plant.params import Checked, param
from plant.robot import RobotParams


@dataclass(frozen=True)
class CouplingGains(Checked):
    K_m: float = param(400.0, "N/m", "spring to the slave's delayed position, at the master (task space)",
                       "nonnegative")
    K_s: float = param(2000.0, "N/m", "spring to the master's delayed position, at the slave (task space)",
                       "nonnegative")
    B_m: float = param(100.0, "N.s/m", "damping injected at the master", "nonnegative")
    B_s: float = param(200.0, "N.s/m", "damping injected at the slave", "nonnegative")


@dataclass(frozen=True)
class DelayBounds(Checked):
    delay_fwd_max: float = param(0.0, "s", "upper bound of a variable forward delay (0: constant delays)",
                                 "nonnegative")
    delay_bwd_max: float = param(0.0, "s", "upper bound of a variable backward delay (0: constant delays)",
                                 "nonnegative")


COUPLING = ParameterGroup(CouplingGains, shared=True)


def damping_margin(g: CouplingGains, bounds: DelayBounds) -> float:
    """4 B_m B_s / ((T_fwd*^2 + T_bwd*^2) K_m K_s): the condition holds when this is > 1."""
    need = (bounds.delay_fwd_max ** 2 + bounds.delay_bwd_max ** 2) * g.K_m * g.K_s
    return float("inf") if need == 0 else 4.0 * g.B_m * g.B_s / need


class Local(WorkPort):
    inputs = (Port("q_m", "rad", "master joint angle", "master.q"),
              Port("qd_m", "rad/s", "master joint velocity", "master.qd"),
              Port("f_h", "N", "operator force, measured at the master", "operator.f"),
              Port("x_s_rx", "m", "slave position as received from the remote part", "peer.x_s_tx"))
    outputs = (Port("tau_m", "N.m", "control torque for the master", "master.tau"),
               Port("x_m_tx", "m", "master position sent to the remote part"),
               Port("damping_condition", "", "true when 4 B_m B_s > (T_fwd*^2 + T_bwd*^2) K_m K_s holds for the "
                    "configured delay bounds (always with constant delays)", type="Boolean"),
               Port("port_energy", "J", "energy put into the channel (the delayed springs) at the master's port"))
    parameters = (COUPLING, ParameterGroup(DelayBounds), MASTER_MODEL, SCALING)

    def __init__(self, gains: CouplingGains, bounds: DelayBounds, master: RobotParams, scaling: Scaling):
        self.gains, self.bounds, self.master, self.scaling = gains, bounds, master, scaling
        self.margin = damping_margin(gains, bounds)

    @classmethod
    def from_parameters(cls, read):
        return cls(read(CouplingGains), read(DelayBounds), read(RobotParams, "master_"), read(Scaling))

    def warnings(self) -> list[str]:
        if self.margin > 1:
            return []
        b, g = self.bounds, self.gains
        return [f"damping condition 4 B_m B_s > (T_fwd*^2 + T_bwd*^2) K_m K_s does not hold for the delay bounds "
                f"{b.delay_fwd_max:g} s, {b.delay_bwd_max:g} s: 4 B_m B_s = {4 * g.B_m * g.B_s:.6g}, "
                f"(T_fwd*^2 + T_bwd*^2) K_m K_s = {(b.delay_fwd_max ** 2 + b.delay_bwd_max ** 2) * g.K_m * g.K_s:.6g}"
                "; stability under these variable delays is not guaranteed"]

    def _position(self, y):
        return self.master.l * y[0]

    def _outputs(self, energy, y, own):
        q_m, qd_m, f_h, x_s_rx = y
        p, g = self.master, self.gains
        x_m, xd_m = p.l * q_m, p.l * qd_m
        spring = -g.K_m * (x_m - self.scaling.alpha * x_s_rx)
        outputs = (site_torque(p, q_m, qd_m, f_h, spring - g.B_m * xd_m), x_m, self.margin > 1, energy)
        return outputs, -spring, own


class Remote(WorkPort):
    inputs = (Port("q_s", "rad", "slave joint angle", "slave.q"),
              Port("qd_s", "rad/s", "slave joint velocity", "slave.qd"),
              Port("f_e", "N", "environment force, measured at the slave", "environment.f"),
              Port("x_m_rx", "m", "master position as received from the local part", "peer.x_m_tx"))
    outputs = (Port("tau_s", "N.m", "control torque for the slave", "slave.tau"),
               Port("x_s_tx", "m", "slave position sent to the local part"),
               Port("port_energy", "J", "energy put into the channel (the delayed springs) at the slave's port"))
    parameters = (COUPLING, SLAVE_MODEL, SCALING)

    def __init__(self, gains: CouplingGains, slave: RobotParams, scaling: Scaling):
        self.gains, self.slave, self.scaling = gains, slave, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(CouplingGains), read(RobotParams, "slave_"), read(Scaling))

    def _position(self, y):
        return self.slave.l * y[0]

    def _outputs(self, energy, y, own):
        q_s, qd_s, f_e, x_m_rx = y
        p, g, s = self.slave, self.gains, self.scaling
        x_s, xd_s = p.l * q_s, p.l * qd_s
        spring = -g.K_s * (x_s - x_m_rx / s.alpha)
        return (site_torque(p, q_s, qd_s, f_e, spring - g.B_s * xd_s), x_s, energy), \
            -s.alpha * s.beta * spring, own

"""Position-force PD: the plainest two-site bilateral law (force reflection, slave PD tracking).

Each site first compensates its robot (controllers/twosite.py), then, with f' the law's
task-space force:
local part (master site)    reflects the slave's force, scaled, and injects a little damping:
    f_m' = beta f_e~ - b_m x_m',   sends x_m, x_m' to the remote part
remote part (slave site)    tracks the master's position, scaled, with a PD in task space:
    f_s' = K_p (x_m~ / alpha - x_s) + K_d (x_m'~ / alpha - x_s'),   sends its measured f_e
(~: as received over the channel, i.e. delayed.) In a steady state the master's balance gives
e_F = f_h + beta f_e = d_m / l_m (no disturbance observer: the disturbance shows), and the
slave's e_P = x_m - alpha x_s = alpha (d_s / l_s - f_e) / K_p (the PD's static deflection).
Energy: the channel's master port takes x_m' and gives the force beta f_e~, so the master puts
-beta f_e~ x_m' into it; its slave port gives the motion x_m'~ and takes beta f_e (channel
units), so the slave end puts beta f_e x_m'~ into it. Each end counts the work its held force
does on its port's position (controllers.twosite.WorkPort). Without delay the two cancel (a lossless
channel); with delay nothing keeps their sum (`port_energy` of both parts) from going negative.
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Scaling
from controllers.parts import MASTER_MODEL, SLAVE_MODEL, ParameterGroup, Port
from controllers.twosite import SCALING, WorkPort, site_torque
from plant.params import Checked, param
from plant.robot import RobotParams


@dataclass(frozen=True)
class ReflectionGains(Checked):
    b_m: float = param(20.0, "N.s/m", "damping injected at the master", "nonnegative")


@dataclass(frozen=True)
class TrackingGains(Checked):
    K_p: float = param(2000.0, "N/m", "slave position gain (task space)", "nonnegative")
    K_d: float = param(200.0, "N.s/m", "slave velocity gain (task space)", "nonnegative")


class Local(WorkPort):
    inputs = (Port("q_m", "rad", "master joint angle", "master.q"),
              Port("qd_m", "rad/s", "master joint velocity", "master.qd"),
              Port("f_h", "N", "operator force, measured at the master", "operator.f"),
              Port("f_e_rx", "N", "environment force as received from the remote part", "peer.f_e_tx"))
    outputs = (Port("tau_m", "N.m", "control torque for the master", "master.tau"),
               Port("x_m_tx", "m", "master position sent to the remote part"),
               Port("xd_m_tx", "m/s", "master velocity sent to the remote part"),
               Port("port_energy", "J", "energy put into the channel at the master's port so far"))
    parameters = (ParameterGroup(ReflectionGains), MASTER_MODEL, SCALING)

    def __init__(self, gains: ReflectionGains, master: RobotParams, scaling: Scaling):
        self.gains, self.master, self.scaling = gains, master, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(ReflectionGains), read(RobotParams, "master_"), read(Scaling))

    def _position(self, y):
        return self.master.l * y[0]

    def _outputs(self, energy, y, own):
        q_m, qd_m, f_h, f_e_rx = y
        p, l = self.master, self.master.l
        reflected = self.scaling.beta * f_e_rx
        tau_m = site_torque(p, q_m, qd_m, f_h, reflected - self.gains.b_m * l * qd_m)
        return (tau_m, l * q_m, l * qd_m, energy), -reflected, own


class Remote(WorkPort):
    inputs = (Port("q_s", "rad", "slave joint angle", "slave.q"),
              Port("qd_s", "rad/s", "slave joint velocity", "slave.qd"),
              Port("f_e", "N", "environment force on the slave", "environment.f"),
              Port("x_m_rx", "m", "master position as received from the local part", "peer.x_m_tx"),
              Port("xd_m_rx", "m/s", "master velocity as received from the local part", "peer.xd_m_tx"))
    outputs = (Port("tau_s", "N.m", "control torque for the slave", "slave.tau"),
               Port("f_e_tx", "N", "environment force sent to the local part"),
               Port("port_energy", "J", "energy put into the channel at the slave's port so far"))
    parameters = (ParameterGroup(TrackingGains), SLAVE_MODEL, SCALING)

    def __init__(self, gains: TrackingGains, slave: RobotParams, scaling: Scaling):
        self.gains, self.slave, self.scaling = gains, slave, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(TrackingGains), read(RobotParams, "slave_"), read(Scaling))

    def _position(self, y):
        return y[3]       # the master's position as received: the slave end's port moves with it

    def _outputs(self, energy, y, own):
        q_s, qd_s, f_e, x_m_rx, xd_m_rx = y
        p, g, alpha = self.slave, self.gains, self.scaling.alpha
        pd = g.K_p * (x_m_rx / alpha - p.l * q_s) + g.K_d * (xd_m_rx / alpha - p.l * qd_s)
        return (site_torque(p, q_s, qd_s, f_e, pd), f_e, energy), self.scaling.beta * f_e, own

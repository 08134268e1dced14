"""Wave-variable (scattering) teleoperation with position-drift correction (`wave`; Anderson &
Spong 1989, Niemeyer & Slotine 1991, 2004), in discrete time.

The channel carries waves instead of velocities and forces. With the wave impedance b > 0,
a port's velocity xdot and force F (in channel units: the master's) and its waves obey

    u = (b xdot + F) / sqrt(2 b),   v = (b xdot - F) / sqrt(2 b),   xdot F = (u^2 - v^2) / 2

Each site compensates its robot first (controllers/twosite.py); f' is the law's task-space
force on the robot, ~ means as received (delayed).
local (master site), every sample: measures x_m', receives v~, and
    F_m = b x_m' - sqrt(2 b) v~       the force of the channel against the master: f_m' = -F_m
    u   = sqrt(2 b) x_m' - v~         sent, with x_m (for the drift correction)
remote (slave site), every sample: receives u~ and x_m~; the channel's slave end commands the
velocity xdot_c = (sqrt(2 b) u~ - F_c) / b (channel units), the slave tracks it with a velocity
controller plus a slow drift correction towards the master's position,

    F_s = B_s (xdot_c / alpha + lambda (x_m~ / alpha - x_s) - x_s'),   F_c = beta F_s
    (solved together with xdot_c: both depend on F_c), f_s' = F_s,
    v = u~ - sqrt(2 / b) F_c          sent back.

Per sample the transform is exactly power-preserving (x_m' F_m = (u^2 - v~^2) / 2 at the master,
xdot_c F_c = (u~^2 - v^2) / 2 at the slave), and a channel that only delays samples stores
dT sum over the samples in flight of (u^2 + v^2) / 2 >= 0: it is passive for any constant
delay. A channel that holds its last sample (before the first arrives, when a packet is lost
or held up by jitter) would deliver a wave twice and put energy into the loop; so each part
sends its sample count with its wave, and a wave that did not come anew is taken as 0 (no
energy out of the channel, only in). Each part integrates the power it puts into the channel (`port_energy`, dT sum of
(u^2 - v^2) / 2 at the master, minus (u~^2 - v^2) / 2 at the slave); their sum is the energy
stored in the channel. The scalings make the slave end see the environment scaled by
alpha beta (still passive). The drift correction lambda (x_m~ / alpha - x_s) acts locally at
the slave; it is what removes the position drift that wave reflections leave, and is not part
of the channel's energy balance.

Defaults, for the paper's robots (task-space masses 20 kg and 40 kg): b = 100 N.s/m (the
damping an operator feels in free motion, half the operator's own b_h = 200); B_s = 400 N.s/m
(a slave velocity loop at 10-20 rad/s); lambda = 2 1/s (drift removed within a second, slow
next to the velocity loop).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.common import Scaling
from controllers.parts import MASTER_MODEL, SLAVE_MODEL, ParameterGroup, Port
from controllers.twosite import SCALING, EnergyPort, site_torque
from plant.params import Checked, param
from plant.robot import RobotParams


@dataclass(frozen=True)
class WaveImpedance(Checked):
    b: float = param(100.0, "N.s/m", "wave impedance b of the channel", "positive")


@dataclass(frozen=True)
class SlaveTracking(Checked):
    B_s: float = param(400.0, "N.s/m", "slave velocity controller gain", "positive")
    drift_gain: float = param(2.0, "1/s", "drift correction lambda: pull towards the master's position",
                              "nonnegative")


WAVE = ParameterGroup(WaveImpedance, shared=True)


def waves_at_master(b: float, xd: float, v_rx: float) -> tuple[float, float]:
    """(F_m, u): the channel's force on the master and the forward wave."""
    root = math.sqrt(2.0 * b)
    return b * xd - root * v_rx, root * xd - v_rx


def power(u: float, v: float) -> float:
    """(u^2 - v^2) / 2: the power a port with waves u (in) and v (out) puts into the channel."""
    return 0.5 * (u * u - v * v)


NO_STEADY_STATE = ("its sample counts (count_tx) grow without end: the loop has no equilibrium or periodic orbit "
                   "to linearise about")


class Local(EnergyPort):
    not_linearisable = NO_STEADY_STATE
    inputs = (Port("q_m", "rad", "master joint angle", "master.q"),
              Port("qd_m", "rad/s", "master joint velocity", "master.qd"),
              Port("f_h", "N", "operator force, measured at the master", "operator.f"),
              Port("v_rx", "sqrt(W)", "backward wave as received from the remote part", "peer.v_tx"),
              Port("count_rx", "1", "the remote part's sample count, as received", "peer.count_tx"))
    outputs = (Port("tau_m", "N.m", "control torque for the master", "master.tau"),
               Port("u_tx", "sqrt(W)", "forward wave sent to the remote part"),
               Port("count_tx", "1", "samples sent so far (tells the receiver a wave is new)"),
               Port("x_m_tx", "m", "master position sent to the remote part (drift correction)"),
               Port("port_energy", "J", "energy put into the channel at the master's port so far"))
    parameters = (WAVE, MASTER_MODEL, SCALING)

    def __init__(self, wave: WaveImpedance, master: RobotParams, scaling: Scaling):
        self.b, self.master, self.scaling = wave.b, master, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(WaveImpedance), read(RobotParams, "master_"), read(Scaling))

    initial_own = (0.0, 0.0)   # (samples sent, the last count received)

    def _outputs(self, energy, y, own):
        q_m, qd_m, f_h, v_rx, count_rx = y
        sent, last = own
        v_rx = v_rx if count_rx > last else 0.0          # a held wave is no wave
        p = self.master
        force, u = waves_at_master(self.b, p.l * qd_m, v_rx)
        outputs = (site_torque(p, q_m, qd_m, f_h, -force), u, sent + 1.0, p.l * q_m, energy)
        return outputs, power(u, v_rx), (sent + 1.0, max(last, count_rx))


class Remote(EnergyPort):
    not_linearisable = NO_STEADY_STATE
    inputs = (Port("q_s", "rad", "slave joint angle", "slave.q"),
              Port("qd_s", "rad/s", "slave joint velocity", "slave.qd"),
              Port("f_e", "N", "environment force, measured at the slave", "environment.f"),
              Port("u_rx", "sqrt(W)", "forward wave as received from the local part", "peer.u_tx"),
              Port("count_rx", "1", "the local part's sample count, as received", "peer.count_tx"),
              Port("x_m_rx", "m", "master position as received from the local part", "peer.x_m_tx"))
    outputs = (Port("tau_s", "N.m", "control torque for the slave", "slave.tau"),
               Port("v_tx", "sqrt(W)", "backward wave sent to the local part"),
               Port("count_tx", "1", "samples sent so far (tells the receiver a wave is new)"),
               Port("port_energy", "J", "energy put into the channel at the slave's port so far"))
    parameters = (WAVE, ParameterGroup(SlaveTracking), SLAVE_MODEL, SCALING)

    def __init__(self, wave: WaveImpedance, tracking: SlaveTracking, slave: RobotParams, scaling: Scaling):
        self.b, self.tracking, self.slave, self.scaling = wave.b, tracking, slave, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(WaveImpedance), read(SlaveTracking), read(RobotParams, "slave_"), read(Scaling))

    def slave_force(self, x_s: float, xd_s: float, u_rx: float, x_m_rx: float) -> float:
        """F_s with F_s = B_s ((sqrt(2b) u~ - beta F_s) / (b alpha) + lambda (x_m~/alpha - x_s) - x_s'),
        solved for F_s."""
        b, g, alpha, beta = self.b, self.tracking, self.scaling.alpha, self.scaling.beta
        reference = math.sqrt(2.0 * b) * u_rx / (b * alpha) + g.drift_gain * (x_m_rx / alpha - x_s) - xd_s
        return g.B_s * reference / (1.0 + g.B_s * beta / (b * alpha))

    initial_own = (0.0, 0.0)   # (samples sent, the last count received)

    def _outputs(self, energy, y, own):
        q_s, qd_s, f_e, u_rx, count_rx, x_m_rx = y
        sent, last = own
        u_rx = u_rx if count_rx > last else 0.0          # a held wave is no wave
        p = self.slave
        force = self.slave_force(p.l * q_s, p.l * qd_s, u_rx, x_m_rx)
        v = u_rx - math.sqrt(2.0 / self.b) * self.scaling.beta * force
        outputs = (site_torque(p, q_s, qd_s, f_e, force), v, sent + 1.0, energy)
        return outputs, -power(u_rx, v), (sent + 1.0, max(last, count_rx))

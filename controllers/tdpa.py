"""Position-force teleoperation with the time-domain passivity approach on the channel (`tdpa`;
Hannaford & Ryu 2002, Ryu, Kim, Hannaford 2004, Ryu & Preusche 2007, Artigas et al. 2010-2011).

Architecture: position-force (velocity forward, force back). It is the two-port TDPA was made
for: each port of the channel has one causality (the master port takes a velocity and gives a
force, impedance causality; the slave port takes a force and gives a velocity command,
admittance causality), so one observer and one passivity controller per port suffice, and it
is the same architecture as `pf-pd`, which shows what the passivity layer costs and buys.

Each site compensates its robot first (controllers/twosite.py); f' is the law's task-space
force on the robot, ~ means as received, dT is the part's sampling period, and energies are in
channel units (the master's: the slave end sees the environment scaled by alpha beta).
remote (slave site), sample n: receives x_m'~, x_m~ and the master's input energy E_in,M~;
    commanded velocity    v = x_m'~ / alpha + lambda (x_m~ / alpha - x_r)
    slave PD              F_s(v) = K_p (x_r + dT v - x_s) + K_d (v - x_s'),   f_s' = F_s
    port power out        P_S(v) = alpha beta F_s(v) v      (into the slave)
    passivity controller  (admittance type) if E_out,S + dT max(P_S(v), 0) > E_in,M~, the
                          velocity is cut to the v' between 0 and v that spends exactly what is
                          left, dT P_S(v') = E_in,M~ - E_out,S (v' = 0 if none: P_S(0) <= 0)
    observer              E_out,S += dT max(P_S, 0),  E_in,S += dT max(-P_S, 0),  x_r += dT v
    sends F_s and E_in,S
local (master site), sample n: receives F_s~ and E_in,S~;
    displayed force       F_m = beta F_s~ + b_c x_m' (against the master's motion),  f_m' = -F_m
    port power in         P_M = F_m x_m'
    passivity controller  (impedance type) if E_out,M + dT max(-P_M, 0) > E_in,S~, the force
                          is cut so that -dT P_M = E_in,S~ - E_out,M (F_m = -(that) / (dT x_m'))
    observer              E_in,M += dT max(P_M, 0),  E_out,M += dT max(-P_M, 0)
    sends x_m', x_m and E_in,M
both ends, reserve        E_out <- max(E_out, E_in~ - E_res): what came in beyond E_res and was
                          not spent counts as dissipated
So neither end ever lets more energy out than came in at the other end, whatever the delay, its
variation or packet loss: E_out,S(n) <= E_in,M(n - T_fwd), E_out,M(n) <= E_in,S(n - T_bwd), and
the energy in the channel, E_in,M - E_out,M + E_in,S - E_out,S (the parts' `port_energy`
outputs added), is never negative. The costs: position drift (the controller acts on velocity:
the drift correction lambda pulls the slave's reference x_r towards the master's position, and
the passivity controller still limits what that may spend) and force attenuation at large
delays. Defaults as for `pf-pd` (K_p = 2000 N/m, K_d = 200 N.s/m), lambda = 2 1/s.

The port damping b_c and the reserve E_res. Pushing into the environment, the slave's force
rises while the master's velocity travels and the slave's force comes back: the slave port
wants F_s(t) x_m'(t - T_fwd), the master port took in F_s(t - T_bwd) x_m'(t), and with the drift
correction's share the slave wants about 8 % more than arrived (Case II, 10 ms each way). With
b_c = 0 both ports run dry every half period, the passivity controllers switch on most samples
and the loop settles onto cycles of 3 or 6 forcing periods at 2-10 ms (measured with
`--set controller.b_c=0`). The damping b_c x_m'^2, felt by the operator and counted as energy the operator
puts in, covers that shortfall: at 10 ms, b_c = 2.5 N.s/m still ends in growing oscillation,
5 N.s/m converges, 10 N.s/m (the default: twice that) leaves the passivity controllers idle
once the motion repeats (at 10 ms and at 1 s; at 100 ms they still act on 78 % of the slave's
samples and the loop converges all the same), for 0.3 N (10 N.s/m at 0.03 m/s) against an
operator force of up to 10 N. What the damping adds would pile up in the ports without end, and a port could later
release it all at once; the reserve E_res = 0.05 J bounds that. It is about what the slave
port takes in per forcing period in Case II (0.048 J at 10 ms, the master port 0.080 J), and
the passivity controllers stay idle with it (measured: the channel holds at most 0.10 J at
10 ms, 0.23 J at 1 s with what is in flight; with 0.002 J the master's acts on 5.6 % of the
samples at 10 ms, and the loop converges all the same).

Port energies. The passivity observers are the law's own bookkeeping (dT F v per sample, the
reserve's dissipation counted in), reported as `observed_energy`; `port_energy` is the work the
port's held force actually does, as for the other two-site laws (docs/MODEL.md 4.0): at the
master F_m,k (x_m,k+1 - x_m,k), at the slave -alpha beta F_s,k (x_r,k+1 - x_r,k) = -dT P_S (the
reference moves exactly dT v per sample). The two differ by what the zero-order hold does within
a step and by what the reserve discards.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.common import Scaling
from controllers.parts import MASTER_MODEL, SLAVE_MODEL, ParameterGroup, Part, Port
from controllers.twosite import SCALING, site_torque
from plant.params import Checked, param
from plant.robot import RobotParams


@dataclass(frozen=True)
class SlavePD(Checked):
    K_p: float = param(2000.0, "N/m", "slave position gain (task space)", "nonnegative")
    K_d: float = param(200.0, "N.s/m", "slave velocity gain (task space)", "nonnegative")
    drift_gain: float = param(2.0, "1/s", "drift correction lambda: pull the slave's reference towards the "
                              "master's position", "nonnegative")


@dataclass(frozen=True)
class PortDamping(Checked):
    b_c: float = param(10.0, "N.s/m", "damping the master port adds to the displayed force: energy the operator "
                       "puts into the channel, the passivity controllers' margin", "nonnegative")


@dataclass(frozen=True)
class Reserve(Checked):
    reserve: float = param(0.05, "J", "most energy a port keeps unspent: what came in beyond it counts as "
                           "dissipated, so no run can store up energy to release at once", "positive")


RESERVE = ParameterGroup(Reserve, shared=True)


def spent(e_out: float, received: float, reserve: float) -> float:
    """A port's output energy after the surplus beyond the reserve is dissipated."""
    return max(e_out, received - reserve)


def limited_velocity(a: float, b: float, v: float, budget: float) -> float:
    """The velocity v' between 0 and v (nearest to v) with c v'^2 + a v' = budget, for the power
    P(v) = v (a + c v), c = b; 0 when no such v' exists (P(0) = 0 <= budget)."""
    if b == 0.0:
        roots = [budget / a] if a != 0.0 else []
    else:
        disc = a * a + 4.0 * b * budget
        roots = [] if disc < 0 else [(-a + sign * math.sqrt(disc)) / (2.0 * b) for sign in (1.0, -1.0)]
    inside = [r for r in roots if min(0.0, v) <= r <= max(0.0, v)]
    return max(inside, key=abs) if inside else 0.0


SWITCHING = ("its passivity controllers switch on the sign of the observed energy, which drifts in steady "
             "state: the one-step map has no fixed point and no derivative at the switch")


class Local(Part):
    not_linearisable = SWITCHING
    inputs = (Port("q_m", "rad", "master joint angle", "master.q"),
              Port("qd_m", "rad/s", "master joint velocity", "master.qd"),
              Port("f_h", "N", "operator force, measured at the master", "operator.f"),
              Port("F_s_rx", "N", "slave controller force as received from the remote part", "peer.F_s_tx"),
              Port("E_in_rx", "J", "energy the slave port has put into the channel, as received", "peer.E_in_tx"))
    outputs = (Port("tau_m", "N.m", "control torque for the master", "master.tau"),
               Port("xd_m_tx", "m/s", "master velocity sent to the remote part"),
               Port("x_m_tx", "m", "master position sent to the remote part (drift correction)"),
               Port("E_in_tx", "J", "energy the master port has put into the channel (sent)"),
               Port("port_energy", "J", "work of the displayed force F_m on the master's port: energy put into the "
                    "channel there"),
               Port("pc_force", "N", "force the passivity controller took away from the displayed force"),
               Port("observed_energy", "J", "E_in,M - E_out,M: the master port's net energy by its passivity observer"))
    parameters = (ParameterGroup(PortDamping), RESERVE, MASTER_MODEL, SCALING)

    def __init__(self, damping: PortDamping, reserve: Reserve, master: RobotParams, scaling: Scaling):
        self.damping, self.reserve, self.master, self.scaling = damping, reserve, master, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(PortDamping), read(Reserve), read(RobotParams, "master_"), read(Scaling))

    # state: (E_in,M, E_out,M, work, F_m held since, x_m then)
    def _sample(self, state, y, dt):
        q_m, qd_m, f_h, F_s_rx, E_in_rx = y
        p = self.master
        x, xd = p.l * q_m, p.l * qd_m
        e_in, e_out, work, held, before = state
        work += held * (x - before)
        force = wanted = self.scaling.beta * F_s_rx + self.damping.b_c * xd
        out = dt * max(-force * xd, 0.0)
        if dt > 0 and e_out + out > E_in_rx and xd != 0.0:
            allowed = max(E_in_rx - e_out, 0.0)
            force, out = -allowed / (dt * xd), allowed
        e_in += dt * max(force * xd, 0.0)
        e_out = spent(e_out + out, E_in_rx, self.reserve.reserve)
        outputs = (site_torque(p, q_m, qd_m, f_h, -force), xd, x, e_in, work, wanted - force, e_in - e_out)
        return (e_in, e_out, work, force, x), outputs

    def start(self, y):
        x = self.master.l * y[0]
        return self._sample((0.0, 0.0, 0.0, 0.0, x), y, 0.0)

    def step(self, state, y, dt):
        return self._sample(state, y, dt)


class Remote(Part):
    not_linearisable = SWITCHING
    inputs = (Port("q_s", "rad", "slave joint angle", "slave.q"),
              Port("qd_s", "rad/s", "slave joint velocity", "slave.qd"),
              Port("f_e", "N", "environment force, measured at the slave", "environment.f"),
              Port("xd_m_rx", "m/s", "master velocity as received from the local part", "peer.xd_m_tx"),
              Port("x_m_rx", "m", "master position as received from the local part", "peer.x_m_tx"),
              Port("E_in_rx", "J", "energy the master port has put into the channel, as received", "peer.E_in_tx"))
    outputs = (Port("tau_s", "N.m", "control torque for the slave", "slave.tau"),
               Port("F_s_tx", "N", "slave controller force sent to the local part"),
               Port("E_in_tx", "J", "energy the slave port has put into the channel (sent)"),
               Port("port_energy", "J", "work of the slave controller's force F_s on the reference x_r: energy put "
                    "into the channel at the slave's port"),
               Port("x_r", "m", "the slave's position reference"),
               Port("pc_velocity", "m/s", "velocity the passivity controller took away from the command"),
               Port("observed_energy", "J", "E_in,S - E_out,S: the slave port's net energy by its passivity observer"))
    parameters = (ParameterGroup(SlavePD), RESERVE, SLAVE_MODEL, SCALING)

    def __init__(self, gains: SlavePD, reserve: Reserve, slave: RobotParams, scaling: Scaling):
        self.gains, self.reserve, self.slave, self.scaling = gains, reserve, slave, scaling

    @classmethod
    def from_parameters(cls, read):
        return cls(read(SlavePD), read(Reserve), read(RobotParams, "slave_"), read(Scaling))

    # state: (E_in,S, E_out,S, x_r, work)
    def _sample(self, state, y, dt):
        q_s, qd_s, f_e, xd_m_rx, x_m_rx, E_in_rx = y
        p, g, alpha = self.slave, self.gains, self.scaling.alpha
        e_in, e_out, x_r, work = state
        x_s, xd_s = p.l * q_s, p.l * qd_s
        wanted = xd_m_rx / alpha + g.drift_gain * (x_m_rx / alpha - x_r)
        a = g.K_p * (x_r - x_s) - g.K_d * xd_s          # F_s(v) = a + c v
        c = g.K_p * dt + g.K_d
        ab = alpha * self.scaling.beta
        v = wanted
        if dt > 0 and e_out + dt * max(ab * (a + c * v) * v, 0.0) > E_in_rx:
            v = limited_velocity(ab * a, ab * c, v, max(E_in_rx - e_out, 0.0) / dt)
        force = a + c * v
        power = ab * force * v
        e_out = spent(e_out + dt * max(power, 0.0), E_in_rx, self.reserve.reserve)
        e_in += dt * max(-power, 0.0)
        work -= dt * power
        x_r += dt * v
        outputs = (site_torque(p, q_s, qd_s, f_e, force), force, e_in, work, x_r, wanted - v, e_in - e_out)
        return (e_in, e_out, x_r, work), outputs

    def start(self, y):
        x_s = self.slave.l * y[0]
        return self._sample((0.0, 0.0, x_s, 0.0), y, 0.0)

    def step(self, state, y, dt):
        return self._sample(state, y, dt)

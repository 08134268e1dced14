"""Four-channel teleoperation (Lawrence 1993) with the time-domain passivity approach on its
channel (`four-channel`).

Position and force go both ways: the master sends x_m', x_m and f_h, the slave x_s', x_s and
f_e. Each site compensates its robot (controllers/twosite.py), so that m_bar x'' = f' + f, and
applies

    f' = K (x_r - x) + B (v_r - x') + (1 + c) F + c f,       1 + c = mu m_bar(q) / M

with f its own measured force (master: f_h, slave: f_e), F the force it received, scaled, with
the port damping b_c (master: beta f_e~ - b_c x_m'; slave: f_h~ / beta - (alpha / beta) b_c x_s'),
and x_r a position reference that moves with the received velocity, scaled, plus the drift
correction lambda towards the received position (v_r = alpha x_s'~ + lambda (alpha x_s~ - x_r) at
the master, x_m'~ / alpha + lambda (x_m~ / alpha - x_r) at the slave); master: K_m, B_m, mu = 1;
slave: K_s, B_s, mu = beta / alpha. A force channel gain 1 + c with local force feedback c is
Lawrence's transparency condition C2 = 1 + C6, C3 = 1 + C5 (Hashtrudi-Zaad & Salcudean 2001);
c from the felt mass M makes both robots the same mass M in channel units, so that one force
drives both alike: with no delay e_P and e_F vanish in every steady state for any K, B and the
operator feels (beta / alpha) Z_e + M s + b_c. docs/MODEL.md 4.8 derives it and the gains.

The passivity layer treats the channel as one two-port (energies in channel units, the slave's
powers times alpha beta). A site's port gives the force F to its robot, whose velocity x' is
its conjugate, and the velocity v_r to its reference, whose conjugate is the force f it sends:
it lets out P = scale (F x' - f v_r). Its observer counts the work its held signals did over
each step, scale (F_k (x_k+1 - x_k) - f_k dT v_r,k) (the zero-order hold's energy, exact), into
E_in or E_out by its sign; the site sends E_in. Its passivity controller keeps E_out plus the
coming step's work within the far site's E_in as received plus a credit E_c: it predicts the
robot's displacement over the step from m_bar x'' = f' + f with f' held (the hold's own
F^2 dT^2 / (2 M) term, which dT F x' misses, is what a light felt mass makes large), cuts the
force F towards 0 first, then the velocity v_r (controllers.tdpa.limited_velocity solves each),
and the reserve E_res bounds what a port keeps unspent (controllers.tdpa.spent). So the energy
the channel holds, both sites' E_in - E_out (their `port_energy` added), never falls below
-2 E_c by more than one step's prediction misses (a disturbance the site's observer has not yet
caught), whatever the delay, its variation or packet loss: a passive channel that starts with
E_c at each port. With E_c = 0 the layer also cuts the exchange's own one-sample lag and most
of the law's transparency (docs/MODEL.md 4.8).
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Scaling
from controllers.parts import MASTER_MODEL, SLAVE_MODEL, ParameterGroup, Part, Port
from controllers.tdpa import RESERVE, SWITCHING, Reserve, limited_velocity, spent
from controllers.twosite import SCALING, site_torque
from plant.params import Checked, param
from plant.robot import RobotParams, task_mass


@dataclass(frozen=True)
class FourChannelGains(Checked):
    M: float = param(0.25, "kg", "mass both robots are made to feel like (the local force feedback c follows "
                     "from it); the operator feels it on top of the environment", "positive")
    K_m: float = param(50000.0, "N/m", "master's spring to its reference (task space)", "nonnegative")
    B_m: float = param(2000.0, "N.s/m", "master's damping relative to its reference", "nonnegative")
    K_s: float = param(100000.0, "N/m", "slave's spring to its reference (task space)", "nonnegative")
    B_s: float = param(4000.0, "N.s/m", "slave's damping relative to its reference", "nonnegative")
    b_c: float = param(10.0, "N.s/m", "damping each site adds to the force it received (channel units): "
                       "energy its robot puts into the channel, the passivity controllers' margin", "nonnegative")
    drift_gain: float = param(2.0, "1/s", "drift correction lambda: pull each reference towards the peer's "
                              "received position", "nonnegative")
    credit: float = param(0.05, "J", "energy each port may let out before any has arrived: the channel's "
                          "initial storage (it never holds less than -2 credit)", "nonnegative")


GAINS = ParameterGroup(FourChannelGains, shared=True)


def limited(force: float, v: float, a: float, b: float, c: float, budget: float) -> tuple[float, float]:
    """The force F and velocity v a port may give so that the work it lets out over the coming
    step, W = F (a + b F) + c v, stays within `budget`: the force cut towards 0 first, then the
    velocity (controllers.tdpa.limited_velocity solves each)."""
    by_force = force * (a + b * force)
    if by_force + c * v <= budget:
        return force, v
    budget = max(budget, 0.0)
    if by_force > 0.0:
        if budget - c * v >= 0.0:
            return limited_velocity(a, b, force, budget - c * v), v
        force, by_force = 0.0, 0.0
    return force, limited_velocity(c, 0.0, v, budget - by_force)


def _ports(site: str, peer: str, force: str, peer_force: str, source: str) -> tuple[tuple, tuple]:
    """A site's inputs and outputs (the two parts are mirror images)."""
    s, o = site[0], peer[0]
    inputs = (Port(f"q_{s}", "rad", f"{site} joint angle", f"{site}.q"),
              Port(f"qd_{s}", "rad/s", f"{site} joint velocity", f"{site}.qd"),
              Port(force, "N", f"{source} force, measured at the {site}", f"{source}.f"),
              Port(f"xd_{o}_rx", "m/s", f"{peer} velocity as received", f"peer.xd_{o}_tx"),
              Port(f"x_{o}_rx", "m", f"{peer} position as received (drift correction)", f"peer.x_{o}_tx"),
              Port(f"{peer_force}_rx", "N", f"{peer_force} as received", f"peer.{peer_force}_tx"),
              Port("E_in_rx", "J", f"energy the {peer}'s port has put into the channel, as received", "peer.E_in_tx"))
    outputs = (Port(f"tau_{s}", "N.m", f"control torque for the {site}", f"{site}.tau"),
               Port(f"xd_{s}_tx", "m/s", f"{site} velocity sent to the other part"),
               Port(f"x_{s}_tx", "m", f"{site} position sent to the other part"),
               Port(f"{force}_tx", "N", f"{source} force sent to the other part"),
               Port("E_in_tx", "J", f"energy the {site}'s port has put into the channel (sent)"),
               Port("port_energy", "J", f"work the {site}'s port did on the channel: energy put into it"),
               Port("pc_force", "N", "force the passivity controller took away from the received one"),
               Port("pc_velocity", "m/s", "velocity the passivity controller took away from the reference's"),
               Port("observed_energy", "J", "E_in - E_out of the port by its passivity observer"),
               Port("x_r", "m", f"the {site}'s position reference"))
    return inputs, outputs


def _scales(s: Scaling, at_master: bool) -> tuple[float, ...]:
    """The peer's positions and forces into a site's units; the site's velocities and powers into
    channel units; mu of 1 + c = mu m_bar / M."""
    if at_master:
        return s.alpha, s.beta, 1.0, 1.0, 1.0
    return 1.0 / s.alpha, 1.0 / s.beta, s.alpha, s.alpha * s.beta, s.beta / s.alpha


class _Site(Part):
    """One site's part; a subclass says which (`_prefix`, `_gain_names`, `_at_master`)."""
    not_linearisable = SWITCHING

    def __init__(self, gains: FourChannelGains, reserve: Reserve, robot: RobotParams, scaling: Scaling):
        self.gains, self.reserve, self.robot = gains, reserve.reserve, robot
        self.K, self.B = (getattr(gains, name) for name in self._gain_names)
        self.position_scale, self.force_scale, speed, self.power_scale, self.mass_scale = \
            _scales(scaling, self._at_master)
        self.damping = gains.b_c * speed ** 2 / self.power_scale     # power_scale b x'^2 = b_c (speed x')^2

    @classmethod
    def from_parameters(cls, read):
        return cls(read(FourChannelGains), read(Reserve), read(RobotParams, cls._prefix), read(Scaling))

    # state: (E_in, E_out, work, x_r, and since the last sample: the force F, x then, the force f sent, v_r)
    def _sample(self, state, y, dt):
        q, qd, f, xd_rx, x_rx, f_rx, E_in_rx = y
        p, g, scale = self.robot, self.gains, self.power_scale
        x, xd = p.l * q, p.l * qd
        e_in, e_out, work, x_r, held, before, f_sent, v_held = state
        x_r += dt * v_held
        let_out = scale * (held * (x - before) - f_sent * dt * v_held)    # over the last step
        work -= let_out
        if let_out > 0.0:
            e_out += let_out
        else:
            e_in -= let_out
        wanted = self.force_scale * f_rx - self.damping * xd
        v_wanted = self.position_scale * xd_rx + g.drift_gain * (self.position_scale * x_rx - x_r)
        mass = task_mass(p, q)
        gain = self.mass_scale * mass / g.M     # 1 + c
        # the coming step's displacement, the robot m_bar x'' = f' + f with f' held:
        # x' dT + (f' + f) dT^2 / (2 m_bar), f' = rest + gain F
        rest = self.K * (x_r - x) + self.B * (v_wanted - xd) + gain * f
        h = dt * dt / (2.0 * mass)
        free = xd * dt + rest * h
        received = E_in_rx + g.credit        # what the far port took in, and the credit
        force, v_r = wanted, v_wanted
        if dt == 0.0 and received - e_out <= 0.0:    # the start: nothing received, nothing let out
            force, v_r = 0.0, 0.0
        elif dt > 0:     # W = scale (F (free + gain F h) - f dT v_r)
            force, v_r = limited(wanted, v_wanted, scale * free, scale * gain * h, -scale * f * dt, received - e_out)
        e_out = spent(e_out, received, self.reserve)
        applied = self.K * (x_r - x) + self.B * (v_r - xd) + gain * force + (gain - 1.0) * f
        outputs = (site_torque(p, q, qd, f, applied), xd, x, f, e_in, work,
                   wanted - force, v_wanted - v_r, e_in - e_out, x_r)
        return (e_in, e_out, work, x_r, force, x, f, v_r), outputs

    def start(self, y):
        x = self.robot.l * y[0]
        return self._sample((0.0, 0.0, 0.0, x, 0.0, x, 0.0, 0.0), y, 0.0)

    def step(self, state, y, dt):
        return self._sample(state, y, dt)


class Local(_Site):
    inputs, outputs = _ports("master", "slave", "f_h", "f_e", "operator")
    parameters = (GAINS, RESERVE, MASTER_MODEL, SCALING)
    _prefix, _gain_names, _at_master = "master_", ("K_m", "B_m"), True


class Remote(_Site):
    inputs, outputs = _ports("slave", "master", "f_e", "f_h", "environment")
    parameters = (GAINS, RESERVE, SLAVE_MODEL, SCALING)
    _prefix, _gain_names, _at_master = "slave_", ("K_s", "B_s"), False

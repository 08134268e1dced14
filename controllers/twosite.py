"""What every two-site law's parts share: the site compensation and the scaling they agree on.

Each site first compensates its robot with what is known and measured there (docs/MODEL.md
4.0): c(q, q') q' + g(q) + 2 l f, with f the interaction force measured at that site (f_h at
the master, f_e at the slave). In (1) as printed the interaction force stands on the left-hand
side, so the operator and environment of (4) act on the robot as a negative spring-damper;
with the compensation each robot obeys m_bar x'' = f' + f - d / l: pushed by a passive operator
or environment, f' being the law's own task-space force. Passivity arguments about the channel
hold from there.

A site may also run a disturbance observer on its own robot (`with_site_observer`): the
paper's NDOB (32)-(33) for one robot, local, so the delay never touches it. With
m_bar x'' = f' + f + w (w = -d / l, f' the law's task-space force as applied),

    w^ = z + L m_bar x',   z' = -L z - L (L m_bar x' + f' + f)     so that  w^' = L (w - w^),

sampled like every law here (controllers.sampled: z advanced exactly with its forcing held),
and the site applies f' - w^ in place of the law's f'. The law's own signals (what it sends,
its port energies) do not change meaning: the observer only makes the robot behave like the
undisturbed m_bar x'' = f' + f the law was designed for.
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.common import Scaling
from controllers.parts import MASTER_MODEL, SLAVE_MODEL, ParameterGroup, Part, Port
from controllers.sampled import hold_advance
from plant.params import Checked, param
from plant.robot import RobotParams, passive_torque, task_mass

# the remote part's scalings follow the local part's (one value per system)
SCALING = ParameterGroup(Scaling, shared=True)


def site_torque(p: RobotParams, q: float, qd: float, f: float, force: float) -> float:
    """The joint torque that compensates the site's robot and applies the task-space force
    `force`: c(q, q') q' + g(q) + 2 l f + l force."""
    return passive_torque(p, q, qd, 2.0 * f) + p.l * force


class EnergyPort(Part):
    """A part that integrates the power it puts into the channel (its `port_energy` output):
    `_outputs(energy, y, own) -> (outputs, power, own)` gives the outputs with the energy so far,
    the power of this sample (held until the next one) and the part's own state (`initial_own`
    at the start). State: (energy so far, power held since, own). The parts of a law add up to
    the energy stored in its channel. For a port whose samples are held powers (the wave
    channel's (u^2 - v^2) / 2 per held wave sample) this sum is exact; a force-position port is
    a WorkPort."""

    initial_own = None
    state_names = ("port_energy", "held_power")      # the leading entries of the state

    def _outputs(self, energy: float, y: tuple, own):
        raise NotImplementedError

    def start(self, y):
        outputs, p, own = self._outputs(0.0, y, self.initial_own)
        return (0.0, p, own), outputs

    def step(self, state, y, dt):
        energy = state[0] + dt * state[1]
        outputs, p, own = self._outputs(energy, y, state[2])
        return (energy, p, own), outputs


class WorkPort(EnergyPort):
    """An energy port whose force F is held over each step on a position x: the energy is the
    work actually done under the zero-order hold, E_{k+1} = E_k + F_k (x_{k+1} - x_k), not
    dt F_k x'_k (docs/MODEL.md 4.0). `_position(y)` is the port's position from the inputs;
    `_outputs(energy, y, own) -> (outputs, force, own)`. State: (energy so far, force held
    since, position then, own)."""

    state_names = ("port_energy", "held_force", "port_position")

    def _position(self, y: tuple) -> float:
        raise NotImplementedError

    def start(self, y):
        outputs, force, own = self._outputs(0.0, y, self.initial_own)
        return (0.0, force, self._position(y), own), outputs

    def step(self, state, y, dt):
        position = self._position(y)
        energy = state[0] + state[1] * (position - state[2])
        outputs, force, own = self._outputs(energy, y, state[3])
        return (energy, force, position, own), outputs


def observed(L: float, mass: float, z: float, xd: float) -> float:
    """w^ = z + L m_bar x'."""
    return z + L * mass * xd


def observer_forcing(L: float, mass: float, xd: float, force: float, f: float) -> float:
    """r in z' = -L z + r: r = -L (L m_bar x' + f' + f)."""
    return -L * (L * mass * xd + force + f)


def advance_observer(L: float, z: float, forcing: float, dt: float) -> float:
    return hold_advance((L,), (z,), (forcing,), dt)[0]


@dataclass(frozen=True)
class SiteObserver(Checked):
    L: float = param(0.0, "rad/s", "gain (bandwidth) of the site's disturbance observer; 0: no observer",
                     "nonnegative")


SITE_OBSERVER = ParameterGroup(SiteObserver, shared=True)
_MEASURED_FORCE = {"master": "operator.f", "slave": "environment.f"}


def with_site_observer(part_cls: type) -> type:
    """`part_cls` (a site's part whose first output is its robot's torque) with the site's
    disturbance observer of the module docstring: parameter L (0: none, the part unchanged
    bitwise), output dist_hat_m or dist_hat_s = w^ (N). Its state is the part's followed by
    (z, forcing); the part's state must be a tuple."""
    model = next(g for g in part_cls.parameters if g in (MASTER_MODEL, SLAVE_MODEL))
    site = model.same_as
    wires = {port.wire: i for i, port in enumerate(part_cls.inputs)}
    i_q, i_qd, i_f = wires[f"{site}.q"], wires[f"{site}.qd"], wires[_MEASURED_FORCE[site]]

    class Observed(part_cls):
        outputs = part_cls.outputs + (
            Port(f"dist_hat_{site[0]}", "N", f"{site} disturbance observer's estimate w^ = -d / l (0 when L = 0)"),)
        parameters = part_cls.parameters + (SITE_OBSERVER,)

        @classmethod
        def from_parameters(cls, read):
            part = super().from_parameters(read)
            part.observer_gain, part.robot = read(SiteObserver).L, read(RobotParams, model.prefix)
            return part

        def _observe(self, state, z, outputs, y):
            L, p = self.observer_gain, self.robot
            q, qd = y[i_q], y[i_qd]
            mass, xd = task_mass(p, q), p.l * qd
            w_hat = observed(L, mass, z, xd)
            tau = outputs[0] - p.l * w_hat
            # f' as applied: tau = c(q, q') q' + g(q) + 2 l f + l f' (site_torque)
            applied = (tau - passive_torque(p, q, qd, 2.0 * y[i_f])) / p.l
            forcing = observer_forcing(L, mass, xd, applied, y[i_f])
            return (*state, (z, forcing)), (tau, *outputs[1:], w_hat)

        def start(self, y):
            state, outputs = super().start(y)
            if self.observer_gain == 0.0:
                return state, (*outputs, 0.0)
            p = self.robot
            z = -self.observer_gain * task_mass(p, y[i_q]) * p.l * y[i_qd]     # w^(0) = 0
            return self._observe(state, z, outputs, y)

        def step(self, state, y, dt):
            if self.observer_gain == 0.0:
                state, outputs = super().step(state, y, dt)
                return state, (*outputs, 0.0)
            z, forcing = state[-1]
            state, outputs = super().step(state[:-1], y, dt)
            return self._observe(state, advance_observer(self.observer_gain, z, forcing, dt), outputs, y)

    Observed.__name__, Observed.__qualname__, Observed.__doc__ = part_cls.__name__, part_cls.__qualname__, part_cls.__doc__
    Observed.__module__ = part_cls.__module__
    return Observed

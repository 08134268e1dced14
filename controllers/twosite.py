"""What every two-site law's parts share: the site compensation and the scaling they agree on.

Each site first compensates its robot with what is known and measured there (docs/MODEL.md
4.0): c(q, q') q' + g(q) + 2 l f, with f the interaction force measured at that site (f_h at
the master, f_e at the slave). In (1) as printed the interaction force stands on the left-hand
side, so the operator and environment of (4) act on the robot as a negative spring-damper;
with the compensation each robot obeys m_bar x'' = f' + f - d / l: pushed by a passive operator
or environment, f' being the law's own task-space force. Passivity arguments about the channel
hold from there.
"""
from __future__ import annotations

from controllers.common import Scaling
from controllers.parts import ParameterGroup, Part
from plant.robot import RobotParams, passive_torque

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

"""FMU adapter of plant.interaction: operator or environment spring-damper with exogenous force.

f = f_r(t) - b x' - k (x - x0) is computed at every communication point (end of initialization,
end of each do_step) from the inputs as they are then (direct feedthrough) and the FMU's time.
b, k and x0 are tunable: set between steps (a scenario event: a stiffer wall from t = 5 s), they
hold from the next step on.
"""
from __future__ import annotations

from fmisupport import Adapter
from plant.interaction import ImpedanceParams, interaction_force
from plant.profiles import ProfileSpec, make_profile


class ContactAdapter(Adapter):
    def __init__(self, slave, impedance: ImpedanceParams, force: ProfileSpec):
        super().__init__(slave)
        self.add_parameters(ImpedanceParams, "", impedance, tunable=True)
        self.add_parameters(ProfileSpec, "fr_", force, "exogenous force f_r(t): ", "N")
        self.add_input("x", "m", "end-effector position of the robot in contact")
        self.add_input("xd", "m/s", "end-effector velocity of the robot in contact")
        self.add_output("f", "N", "interaction force on the robot")
        self.add_output("f_r", "N", "exogenous force f_r(t)")
        self.add_output("f_r_dot", "N/s", "exact time derivative of f_r(t)")

    def initialize(self):
        self.impedance = self.read_record(ImpedanceParams)
        self.profile = make_profile(self.read_record(ProfileSpec, "fr_"), "fr_")
        self._publish(self.start_time)

    def _publish(self, t: float) -> None:
        s = self.slave
        s.f_r, s.f_r_dot = self.profile.value(t), self.profile.derivative(t)
        s.f = interaction_force(self.impedance, s.f_r, s.x, s.xd)

    def do_step(self, current_time, step_size):
        self.impedance = self.retuned(self.impedance)
        end = current_time + step_size
        self._publish(end)
        return self.discard_if_not_finite(end, f=self.slave.f)

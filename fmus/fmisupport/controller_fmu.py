"""FMU adapter of a sampled-data control law (controllers.sampled).

The controller samples its inputs at every communication point: when initialization ends and
at the end of each do_step. In do_step it first advances its observer states over the elapsed
step with the forcing held since the previous sample, then samples the inputs set now. Its
sampling period is therefore its communication step.
"""
from __future__ import annotations

from dataclasses import fields

from controllers import sampled
from controllers.common import COMMAND_UNITS, MEASUREMENT_UNITS, SCALAR_MODEL_FIELDS, Commands, Measurements, TeleopModel
from controllers.laws import LAWS
from fmisupport import Adapter
from plant.robot import RobotParams

MEASUREMENT_NAMES = tuple(f.name for f in fields(Measurements))
COMMAND_NAMES = tuple(f.name for f in fields(Commands))


class ControllerAdapter(Adapter):
    def __init__(self, slave, law: str):
        super().__init__(slave)
        self.law_cls, self.gains_cls = LAWS[law]
        self.add_parameters(self.gains_cls)
        model = TeleopModel()
        self.add_parameters(RobotParams, "master_", model.master, "controller's model of the master: ")
        self.add_parameters(RobotParams, "slave_", model.slave, "controller's model of the slave: ")
        for f in fields(TeleopModel):
            if f.name in SCALAR_MODEL_FIELDS:
                self.add_parameter(f.name, getattr(model, f.name), f.metadata["unit"], f.metadata["description"])
        for name in MEASUREMENT_NAMES:
            self.add_input(name, *MEASUREMENT_UNITS[name])
        units = {**COMMAND_UNITS, **dict(zip(("dist_hat_1", "dist_hat_2"), self.law_cls.estimates))}
        for name in COMMAND_NAMES:
            self.add_output(name, *units[name])

    def _measurements(self) -> Measurements:
        return Measurements(*(getattr(self.slave, name) for name in MEASUREMENT_NAMES))

    def _publish(self, commands: Commands) -> None:
        for name in COMMAND_NAMES:
            setattr(self.slave, name, getattr(commands, name))

    def initialize(self):
        model = self.read_record(TeleopModel, "", master=self.read_record(RobotParams, "master_"),
                                 slave=self.read_record(RobotParams, "slave_"))
        self.law = self.law_cls(model, self.read_record(self.gains_cls))
        self.state, commands = sampled.start(self.law, self._measurements())
        self._publish(commands)

    def do_step(self, current_time, step_size):
        state, commands = sampled.step(self.law, self.state, self._measurements(), step_size)
        if not self.discard_if_not_finite(current_time + step_size, tau_m=commands.tau_m, tau_s=commands.tau_s):
            return False
        self.state = state
        self._publish(commands)
        return True

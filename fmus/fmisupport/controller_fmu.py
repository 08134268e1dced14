"""FMU adapter of one part of a control law from the registry (controllers/registry.py).

The part's declared parameters, inputs and outputs become the FMU's variables (names, units,
types and descriptions from the declarations). The controller samples its inputs at every
communication point: when initialization ends and at the end of each do_step. In do_step it
first advances its states over the elapsed step, then samples the inputs set now (the part's
`step(state, y, dt)`); its sampling period is therefore its communication step.
"""
from __future__ import annotations

from math import isfinite
from operator import attrgetter

from controllers.registry import law
from fmisupport import Adapter


class PartAdapter(Adapter):
    def __init__(self, slave, law_name: str, role: str):
        super().__init__(slave)
        self.part_cls = law(law_name).parts[role]
        for group in self.part_cls.parameters:
            self.add_parameters(group.record, group.prefix, None, group.describe, skip=group.nested)
        for port in self.part_cls.inputs:
            self.add_port(port.name, port.unit, port.description, port.type, "input")
        for port in self.part_cls.outputs:
            self.add_port(port.name, port.unit, port.description, port.type, "output")
        self.input_names = tuple(p.name for p in self.part_cls.inputs)
        # one C-level call per step for all inputs (attrgetter of one name gives the bare value)
        read = attrgetter(*self.input_names) if self.input_names else (lambda slave: ())
        self._read_inputs = read if len(self.input_names) != 1 else (lambda slave: (read(slave),))
        self.output_names = tuple(p.name for p in self.part_cls.outputs)
        # positions of the outputs that must stay finite (Real outputs on a wire)
        self.finite = tuple(i for i, p in enumerate(self.part_cls.outputs) if p.type == "Real" and p.wire)

    def _inputs(self) -> tuple:
        return self._read_inputs(self.slave)

    def _publish(self, outputs: tuple) -> None:
        for name, value in zip(self.output_names, outputs):
            setattr(self.slave, name, value)

    def initialize(self):
        self.part = self.part_cls.from_parameters(self.read_record)
        self.state, outputs = self.part.start(self._inputs())
        self._publish(outputs)

    def exit_initialization(self):
        super().exit_initialization()
        for message in self.part.warnings():
            self.log(f"{self.slave.instance_name}: {message}", "warning")

    def do_step(self, current_time, step_size):
        state, outputs = self.part.step(self.state, self._inputs(), step_size)
        # the common case without a container per step; names only for the discard message
        if not all(isfinite(outputs[i]) for i in self.finite):
            values = {self.output_names[i]: outputs[i] for i in self.finite}
            self.discard_if_not_finite(current_time + step_size, **values)
            return False
        self.state = state
        self._publish(outputs)
        return True

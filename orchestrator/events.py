"""A system's timed events as manipulators of the master (orchestrator/master.py).

An event (orchestrator.system.Event; `[[events]]` in a system file, `--event` on the command
line) gives `instance.variable` a value from a communication point on, for a number of rounds
or for good. Before each step of its component that starts at or after that point:
  - an input a connection drives is overridden: the value replaces what the connection
    delivered, until the event ends (then the connection's value is back at the next step);
  - any other variable (a tunable parameter, an unconnected input) is set once through the FMU
    and, when the event ends, set back to the value it had just before.
A step that starts before the event's time and ends after it sees the change at its next step:
the master acts at communication points only.
"""
from __future__ import annotations

from orchestrator.fmu import FmuComponent, named_value, value_names
from orchestrator.system import Event
from orchestrator.unpack import named_values


class EventManipulator:
    def __init__(self, event: Event, comp: FmuComponent):
        self.event, self.comp, self.component = event, comp, comp.name
        self.end = None if event.rounds is None else event.start + event.rounds
        self.slot = comp.input_names.index(event.variable) if event.variable in comp.input_names else None
        self.value = event.value if self.slot is None else self._number(comp, event)   # set_value takes names
        self.saved = self.applied = self.restored = None

    @staticmethod
    def _number(comp: FmuComponent, event: Event) -> float:
        """The value as the inputs array holds it: a String as its index, a named value as its number."""
        variable, value = comp.variables[event.variable], event.value
        if variable.type == "String":
            return comp.strings.index(value)
        if isinstance(value, str):
            value = named_value(value, value_names(variable, named_values(comp.path)))
        return float(value)

    def _active(self, first: int) -> bool:
        return first >= self.event.start and (self.end is None or first < self.end)

    def before_step(self, first: int) -> None:
        if self.slot is not None:
            if self._active(first):
                self.comp.inputs[self.slot] = self.value
            return
        if not self.applied and self._active(first):
            self.saved = self.comp.get_value(self.event.variable)
            self.comp.set_value(self.event.variable, self.value)
            self.applied = True
        elif self.applied and not self.restored and self.end is not None and first >= self.end:
            self.comp.set_value(self.event.variable, self.saved)
            self.restored = True


def manipulators(events, components: list[FmuComponent]) -> list[EventManipulator]:
    by_name = {c.name: c for c in components}
    return [EventManipulator(e, by_name[e.instance]) for e in events]

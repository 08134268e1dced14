"""The FMI-version-neutral layer under `Adapter`: one variable declaration, two FMI versions.

The adapters declare each variable once, as a `Variable` (name, type, causality, variability,
initial, unit, description; the start value is the slave's attribute). A backend turns that
declaration into pythonfmu's FMI 2.0 variable or pythonfmu3's FMI 3.0 variable, writes the
unit definitions and knows the version's status values. `fmu_class` picks the backend from the
FMU class's base (Fmi2Slave: FMI 2.0, Fmi3Slave: FMI 3.0), so the FMU scripts differ only in
that base; fmus/build.py derives the FMI 3.0 scripts from the FMI 2.0 ones.

Types (the declarations use the FMI 2.0 names):

    declared   FMI 2.0    FMI 3.0
    Real       Real       Float64
    Integer    Integer    Int32     (same range as FMI 2.0's Integer, a C int)
    Boolean    Boolean    Boolean
    String     String     String

A choice among names (a profile kind, a loss model) is an Integer with `choices`, valued 1, 2,
... in their order: the names are in the variable's description and, for tools, in an annotation
of the model description (`choices_annotation`). Not a String: fmpy's SSP runner, OMSimulator
and CoFmuPy apply no String parameter. Not an Enumeration: ecos 0.7 skips Enumeration variables
of both FMI versions ("of unsupported type"), every importer sets an Integer.

Each backend imports its tool only when it is used: an FMI 2.0 FMU bundles pythonfmu, an
FMI 3.0 FMU bundles pythonfmu3, never both.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from xml.etree.ElementTree import Element, SubElement

KINDS = ("Real", "Integer", "Boolean", "String")
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
CHOICES_TOOL = "org.teleop-fmi.choices"   # the annotation's tool (FMI 2.0) or type (FMI 3.0)
EMPTY = '""'                               # how a listing shows the empty name


@dataclass(frozen=True)
class Variable:
    """One FMU variable as an adapter declares it (its start value is the slave's attribute)."""
    name: str
    kind: str                 # one of KINDS
    causality: str            # parameter | input | output
    variability: str          # fixed | continuous | discrete
    description: str = ""
    unit: str = ""            # Real only
    initial: str | None = None   # "exact" for outputs (with their start value)
    choices: "Choices | None" = None   # Integer only: the named values


@dataclass(frozen=True)
class Choices:
    """Named values of an Integer: 1, 2, ... in the order of `names`; `type_name` names the set."""
    type_name: str
    names: tuple[str, ...]

    def value(self, name: str) -> int:
        return self.names.index(name) + 1

    def name(self, value) -> str:
        """The item valued `value`; ValueError naming the allowed values otherwise."""
        if isinstance(value, int) and 1 <= value <= len(self.names):
            return self.names[value - 1]
        raise ValueError(f"expected one of {self.listing()}")

    def listing(self) -> str:
        return ", ".join(f"{i} ({name or EMPTY})" for i, name in enumerate(self.names, 1))


def choices_annotation(choices: dict[str, Choices], fmi3: bool) -> Element:
    """The named values of every Integer with choices, as FMI 2.0's <VendorAnnotations> or
    FMI 3.0's <Annotations>, in one element (FMI 2.0's <Tool> holds at most one):
        <NamedValues><Variable name="d_profile" type="ProfileKind"><Item name="constant" value="1"/> ..."""
    if fmi3:
        root = Element("Annotations")
        tool = SubElement(root, "Annotation", {"type": CHOICES_TOOL})
    else:
        root = Element("VendorAnnotations")
        tool = SubElement(root, "Tool", {"name": CHOICES_TOOL})
    holder = SubElement(tool, "NamedValues")
    for variable, c in choices.items():
        node = SubElement(holder, "Variable", {"name": variable, "type": c.type_name})
        for i, name in enumerate(c.names, 1):
            SubElement(node, "Item", {"name": name, "value": str(i)})
    return root


# -- units ----------------------------------------------------------------------------------------
# The SI base-unit exponents of the unit symbols our models use (FMI 3.0 <BaseUnit>): a unit such
# as "N.m.s/rad2" is a product of these symbols, each with an optional integer exponent.
SYMBOLS = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2}, "1": {},
}
BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FACTOR = re.compile(r"^([A-Za-z]+|1)(-?\d+)?$")


def base_unit(unit: str) -> dict[str, int] | None:
    """The SI base-unit exponents of `unit` ("N.m" -> kg 1, m 2, s -2), None if it uses a symbol
    not in SYMBOLS (the unit is then written without a BaseUnit)."""
    exponents: dict[str, int] = {}
    numerator, *denominators = unit.split("/")
    for sign, part in [(1, numerator)] + [(-1, d) for d in denominators]:
        for factor in part.split("."):
            match = _FACTOR.match(factor)
            if not match or match.group(1) not in SYMBOLS:
                return None
            power = sign * int(match.group(2) or 1)
            for base, exponent in SYMBOLS[match.group(1)].items():
                exponents[base] = exponents.get(base, 0) + exponent * power
    return {b: exponents[b] for b in BASE_ORDER if exponents.get(b)}


# -- backends -------------------------------------------------------------------------------------
class Fmi2Backend:
    """pythonfmu 0.7.0, FMI 2.0: what the project's FMUs always were (the XML is unchanged)."""
    version = "2.0"
    real_getter, real_setter = "get_real", "set_real"

    def __init__(self):
        import pythonfmu
        from pythonfmu.enums import Fmi2Status
        self.tool = pythonfmu
        self.status = Fmi2Status
        self.causality, self.variability = pythonfmu.Fmi2Causality, pythonfmu.Fmi2Variability
        self.initial = pythonfmu.Fmi2Initial
        self.classes = {"Real": _unit_real(pythonfmu.Real), "Integer": pythonfmu.Integer,
                        "Boolean": pythonfmu.Boolean, "String": pythonfmu.String}

    def make(self, var: Variable):
        attributes = dict(causality=self.causality[var.causality], variability=self.variability[var.variability],
                          description=var.description)
        if var.initial:
            attributes["initial"] = self.initial[var.initial]
        if var.kind == "Real":
            attributes["unit"] = var.unit
        return self.classes[var.kind](var.name, **attributes)

    def unit_definitions(self, units: list[str]) -> Element:
        definitions = Element("UnitDefinitions")
        for unit in units:
            SubElement(definitions, "Unit", {"name": unit})
        return definitions


class Fmi3Backend:
    """pythonfmu3 0.3.4, FMI 3.0 co-simulation."""
    version = "3.0"
    real_getter, real_setter = "get_float64", "set_float64"

    def __init__(self):
        import pythonfmu3
        self.tool = pythonfmu3
        self.status = pythonfmu3.Fmi3Status
        self.causality, self.variability = pythonfmu3.Fmi3Causality, pythonfmu3.Fmi3Variability
        self.initial = pythonfmu3.Fmi3Initial
        self.classes = {kind: getattr(pythonfmu3, FMI3_TYPES[kind]) for kind in KINDS}

    def make(self, var: Variable):
        attributes = dict(causality=self.causality[var.causality], variability=self.variability[var.variability],
                          description=var.description)
        if var.initial:
            attributes["initial"] = self.initial[var.initial]
        if var.kind == "Real" and var.unit:
            attributes["unit"] = var.unit
        return self.classes[var.kind](var.name, **attributes)

    def unit_definitions(self, units: list[str]) -> Element:
        definitions = Element("UnitDefinitions")
        for unit in units:
            node = SubElement(definitions, "Unit", {"name": unit})
            exponents = base_unit(unit)
            if exponents is not None:
                SubElement(node, "BaseUnit", {k: str(v) for k, v in exponents.items()})
        return definitions


def _unit_real(real_cls):
    class UnitReal(real_cls):
        """pythonfmu's Real with the FMI `unit` attribute."""

        def __init__(self, name: str, unit: str = "", **kwargs):
            super().__init__(name, **kwargs)
            self.unit = unit

        def to_xml(self) -> Element:
            node = super().to_xml()
            if self.unit:
                node.find("Real").set("unit", self.unit)
            return node

    return UnitReal


_BACKENDS: dict[str, object] = {}


def backend_for(slave_cls) -> Fmi2Backend | Fmi3Backend:
    """The backend of an FMU class, by its pythonfmu base class (Fmi2Slave or Fmi3Slave)."""
    names = {base.__name__ for base in slave_cls.__mro__}
    version = "3.0" if "Fmi3SlaveBase" in names else "2.0" if "Fmi2Slave" in names else None
    if version is None:
        raise TypeError(f"{slave_cls.__name__}: expected a subclass of pythonfmu's Fmi2Slave or pythonfmu3's Fmi3Slave")
    if version not in _BACKENDS:
        _BACKENDS[version] = Fmi3Backend() if version == "3.0" else Fmi2Backend()
    return _BACKENDS[version]

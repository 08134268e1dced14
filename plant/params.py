"""Parameter records with units, descriptions and range checks in one place.

Every model parameter is a field of a frozen dataclass; its metadata carries the SI unit, a
description and the allowed range. FMU wrappers register variables from these fields, so names,
units and checks exist once.
"""
from __future__ import annotations

import math
from dataclasses import field, fields

# allowed-range keyword -> (predicate, phrase for the error message)
RANGES = {
    "finite": (lambda v: math.isfinite(v), "a finite number"),
    "positive": (lambda v: math.isfinite(v) and v > 0, "a finite number > 0"),
    "nonnegative": (lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0"),
}


class ParameterError(ValueError):
    """A parameter value outside its allowed range; the message names parameter, value, range."""


def param(default, unit: str, description: str, allowed: str = "finite", same_as: str = ""):
    """A dataclass field for a real parameter; `same_as` = "instance.variable" names the start
    value in a teleoperation system it follows by default (e.g. a controller's model of the
    operator's damping follows "operator.b")."""
    metadata = {"unit": unit, "description": description, "allowed": allowed}
    if same_as:
        metadata["same_as"] = same_as
    return field(default=default, metadata=metadata)


class Checked:
    """Base of a parameter record (a dataclass of `param` fields): checked when made."""

    def __post_init__(self):
        check_ranges(self)


def check_ranges(record, prefix: str = "") -> None:
    """Raise ParameterError for the first field of `record` outside its allowed range."""
    for f in fields(record):
        allowed = f.metadata.get("allowed")
        if allowed is None:
            continue
        value = getattr(record, f.name)
        ok, phrase = RANGES[allowed]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not ok(value):
            raise ParameterError(f"{prefix}{f.name} = {value!r}: expected {phrase}")

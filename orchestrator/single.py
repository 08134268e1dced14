"""`simulate`: one FMU (FMI 2.0 or 3.0) on its own, inputs held constant or read from CSV files, any FMI type.

Inputs are applied as fmpy's simulate_fmu applies them, so both give the same results: before
initialization ends and before every doStep(t_k, h), with the value at t_k; a CSV input of a
continuous Real is interpolated linearly, any other (Integer, Boolean, Enumeration, discrete
Real) holds the value of its last row at or before t_k. String inputs take a constant value.
results.csv has time, the inputs and every output, one row per step, each in its own type.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from orchestrator.fmu import FmuComponent, describe, names_listing, named_value, kind_of
from orchestrator.scenario import literal
from orchestrator.system import InvalidSystem, nearest, whole_multiple

ACCEPTS = {"Real": "a number", "Integer": "a whole number", "Boolean": "true or false", "String": "a text"}


def accepts(variable) -> str:
    if variable.items:
        return f"one of {names_listing(variable.items)}"
    return ACCEPTS.get(variable.kind, variable.kind)


def typed_value(value, variable):
    """`value` as the variable's FMI type (one with named values by name or value), or None if
    it is not one."""
    type_name = variable.kind
    if variable.items:
        whole = int(value) if isinstance(value, float) and value.is_integer() else value
        return named_value(whole, dict(variable.items))
    if type_name == "Real":
        return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None
    if type_name == "Integer":
        if isinstance(value, bool):
            return None
        if isinstance(value, int) or (isinstance(value, float) and value.is_integer()):
            return int(value)
        return None
    if type_name == "Boolean":
        return value if isinstance(value, bool) else (bool(value) if value in (0, 1) else None)
    return value if isinstance(value, str) else None


def parse_inputs(items: list[str], variables: dict) -> dict:
    """NAME=VALUE or NAME=file.csv -> name: value or (times, values); every problem at once."""
    problems, signals = [], {}
    inputs = [n for n, x in variables.items() if x.causality == "input"]
    for item in items:
        name, eq, text = item.partition("=")
        v = variables.get(name)
        if not eq:
            problems.append(f"--input {item!r}: expected NAME=VALUE or NAME=file.csv")
        elif v is None or v.causality != "input":
            problems.append(f"--input {name!r}: not an input of this FMU{nearest(name, inputs, 'inputs')}")
        elif Path(text).is_file():
            if v.kind == "String":
                problems.append(f"--input {name}={text}: a String input takes a constant text, not a CSV file")
                continue
            data = np.loadtxt(text, delimiter=",", ndmin=2, comments="#",
                              skiprows=0 if _numeric_first_line(text) else 1)
            if data.shape[1] < 2 or np.any(np.diff(data[:, 0]) < 0):
                problems.append(f"--input {name}={text}: expected columns time, value with increasing times")
            else:
                signals[name] = (data[:, 0], data[:, 1])
        else:
            value = typed_value(literal(text), v)
            if value is None:
                problems.append(f"--input {name}={text!r}: expected {accepts(v)} ({v.type}) or an "
                                "existing CSV file")
            else:
                signals[name] = value
    if problems:
        raise InvalidSystem(problems)
    return signals


def _numeric_first_line(path: str) -> bool:
    with open(path) as handle:
        first = handle.readline().split(",")[0]
    try:
        float(first)
        return True
    except ValueError:
        return False


def _series(signal, variable, times: np.ndarray):
    """The value of an input at each communication point (fmpy's rule, see the docstring)."""
    if not isinstance(signal, tuple):
        return [signal] * len(times)
    t, v = signal
    if variable.kind == "Real" and variable.variability not in ("discrete", "tunable"):
        return np.interp(times, t, v).tolist()
    index = np.clip(np.searchsorted(t, times + 1e-12, side="right") - 1, 0, len(t) - 1)
    values = v[index]
    return [typed_value(float(x), variable) if variable.kind != "Real" else float(x) for x in values]


def simulate_one(path: Path, inputs: list[str], params: list[str], t_end: float, step: float, out: Path) -> Path:
    variables = describe(path)
    signals = parse_inputs(inputs, variables)
    start, problems = {}, []
    settable = [n for n, v in variables.items() if v.causality == "parameter"]
    for item in params:
        name, eq, text = item.partition("=")
        v = variables.get(name)
        if not eq or v is None or v.causality != "parameter":
            problems.append(f"--param {item!r}: expected NAME=VALUE with NAME a parameter of {path.name}"
                            f"{nearest(name, settable, 'parameters')}")
            continue
        value = typed_value(literal(text), v)
        if value is None:
            problems.append(f"--param {item!r}: expected {accepts(v)} ({v.type})")
        else:
            start[name] = value
    n = whole_multiple(t_end, step) if step > 0 else None
    if n is None or n < 1:
        problems.append(f"--t-end {t_end!r}: expected a positive whole number of steps of {step!r} s")
    if problems:
        raise InvalidSystem(problems)
    outputs = [name for name, v in variables.items() if v.causality == "output"]
    times = np.arange(n + 1) * step
    columns = {name: _series(s, variables[name], times) for name, s in signals.items()}
    comp = FmuComponent(path.stem, path, list(signals), outputs, start)
    numeric = {name: [comp.strings.index(x) if isinstance(x, str) else float(x) for x in values]
               for name, values in columns.items()}
    rows = np.empty((n + 1, len(outputs)))
    out.mkdir(parents=True, exist_ok=True)
    done = n
    try:
        comp.setup(0.0, t_end)
        comp.inputs[:] = [numeric[name][0] for name in signals]
        comp.exit_initialization()
        rows[0] = comp.outputs
        for k in range(n):
            comp.inputs[:] = [numeric[name][k] for name in signals]
            if not comp.exchange(k * step, step):
                done = k
                break
            rows[k + 1] = comp.outputs
    finally:
        comp.close()
    result = out / "results.csv"
    kinds = [kind_of(variables[name].type) for name in outputs]
    with open(result, "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(["time"] + list(signals) + outputs)
        for k in range(done + 1):
            writer.writerow([f"{times[k]:.17g}"] + [_cell(columns[name][k]) for name in signals]
                            + [_cell(comp.strings.text(v) if kind == "String" else v, kind)
                               for v, kind in zip(rows[k], kinds)])
    return result


def _cell(value, kind: str = "") -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or kind in ("Integer", "Boolean"):
        return str(int(value))
    return f"{value:.17g}"

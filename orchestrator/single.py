"""`teleop simulate`: one FMU on its own, inputs held constant or read from CSV files."""
from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from orchestrator.fmu import FmuComponent, describe
from orchestrator.scenario import InvalidSystem, whole_multiple


def _value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_inputs(items: list[str], variables: dict) -> dict:
    """NAME=VALUE or NAME=file.csv -> name: number or (times, values); every problem at once."""
    problems, signals = [], {}
    for item in items:
        name, eq, text = item.partition("=")
        v = variables.get(name)
        if not eq:
            problems.append(f"--input {item!r}: expected NAME=VALUE or NAME=file.csv")
        elif v is None or v.causality != "input":
            inputs = ", ".join(n for n, x in variables.items() if x.causality == "input")
            problems.append(f"--input {name!r}: not an input of this FMU (inputs: {inputs})")
        elif Path(text).is_file():
            data = np.loadtxt(text, delimiter=",", ndmin=2, comments="#",
                              skiprows=0 if text and _numeric_first_line(text) else 1)
            if data.shape[1] < 2 or np.any(np.diff(data[:, 0]) <= 0):
                problems.append(f"--input {name}={text}: expected columns time, value with increasing times")
            else:
                signals[name] = (data[:, 0], data[:, 1])
        else:
            value = _value(text)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                problems.append(f"--input {name}={text!r}: expected a number or an existing CSV file")
            else:
                signals[name] = float(value)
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


def simulate_one(path: Path, inputs: list[str], params: list[str], t_end: float, step: float, out: Path) -> Path:
    variables = describe(path)
    signals = parse_inputs(inputs, variables)
    start = {}
    for item in params:
        name, eq, text = item.partition("=")
        if not eq or name not in variables or variables[name].causality != "parameter":
            raise InvalidSystem([f"--param {item!r}: expected NAME=VALUE with NAME a parameter of {path.name}"])
        start[name] = _value(text)
    n = whole_multiple(t_end, step) if step > 0 else None
    if n is None or n < 1:
        raise InvalidSystem([f"--t-end {t_end!r}: expected a positive whole number of steps of {step!r} s"])
    outputs = [name for name, v in variables.items() if v.causality == "output"]
    comp = FmuComponent(path.stem, path, list(signals), outputs, start)
    times = np.arange(n + 1) * step
    values = {name: (np.full(n + 1, s) if isinstance(s, float) else np.interp(times, *s)) for name, s in signals.items()}
    rows = np.empty((n + 1, len(outputs)))
    out.mkdir(parents=True, exist_ok=True)
    try:
        comp.setup(0.0, t_end)
        comp.inputs[:] = [values[name][0] for name in signals]
        comp.exit_initialization()
        rows[0] = comp.outputs
        done = n
        for k in range(n):
            comp.inputs[:] = [values[name][k] for name in signals]
            comp.push_inputs()
            if not comp.do_step(k * step, step):
                done = k
                break
            comp.pull_outputs()
            rows[k + 1] = comp.outputs
    finally:
        comp.close()
    csv = out / "results.csv"
    header = ",".join(["time"] + list(signals) + outputs)
    table = np.column_stack([times] + [values[name] for name in signals] + [rows[:, i] for i in range(len(outputs))])
    np.savetxt(csv, table[:done + 1], delimiter=",", fmt="%.17g", header=header, comments="")
    return csv

"""System files in TOML: reading (with `extends`), merging and dotted overrides.

A system file describes components (instance name, FMU file, site, start values, step as a
multiple of the base step), connections "instance.output" -> "instance.input" with optional
delays, the coupling scheme and order, times, recorded variables, derived signals (linear
combinations of outputs), metrics and plots; orchestrator/checks.py says what each table may
hold. `extends = "other.toml"` merges this file over another one (tables merge key by key,
other values replace). Arrays of tables ([[connections]], [[plot]]) are appended to the
base's. This module reads files into plain data (it knows no table but `extends` and
`system.fmu_dir`, made absolute relative to the file that gives it), and writes a System back
as a file (`write_system`: every run leaves its resolved system.toml).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import asdict
from pathlib import Path
from typing import Any

from orchestrator.system import InvalidSystem, System, tidy


def merge(base: dict, over: dict) -> dict:
    """Tables merge key by key, arrays of tables ([[connections]], [[plot]]) are appended to
    the base's, any other value in `over` replaces the one in `base`."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and "same_as" not in value:
            out[key] = merge(out[key], value)
        elif _table_array(value) and _table_array(out.get(key)):
            out[key] = list(out[key]) + list(value)
        else:
            out[key] = value
    return out


def _table_array(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def load_file(path: Path, _seen: tuple = ()) -> dict:
    """Read a system file with its `extends` chain; fmu_dir becomes absolute."""
    path = Path(path).resolve()
    if path in _seen:
        raise InvalidSystem([f"{path}: 'extends' loops back to itself"])
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InvalidSystem([f"system file {path} does not exist"]) from None
    except IsADirectoryError:
        raise InvalidSystem([f"{path} is a folder: expected a system file (TOML) or an SSP folder with "
                             "SystemStructure.ssd"]) from None
    except tomllib.TOMLDecodeError as err:
        raise InvalidSystem([f"{path}: not valid TOML: {err}"]) from None
    fmu_dir = data.get("system", {}).get("fmu_dir")
    if isinstance(fmu_dir, str):
        data["system"]["fmu_dir"] = str((path.parent / fmu_dir).resolve())
    parent = data.pop("extends", None)
    if parent is not None:
        data = merge(load_file(path.parent / parent, _seen + (path,)), data)
    data.setdefault("system", {})["source"] = str(path)  # the file asked for, not its base
    return data


def set_dotted(data: dict, dotted: str, value: Any) -> dict:
    """A copy of `data` with data[a][b][c] = value for dotted = "a.b.c"."""
    head, _, rest = dotted.partition(".")
    out = dict(data)
    out[head] = set_dotted(out.get(head, {}) if isinstance(out.get(head), dict) else {}, rest, value) if rest else value
    return out


def literal(text: str):
    """A command-line value read as a TOML literal (1.5, true, "x", [1, 2]); a bare word is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def system_data(system: System) -> dict:
    """The data of a System as a system file holds it, so that writing and reading it again
    gives the same System: paths absolute, start values and coefficients resolved, delays
    written where the sites and the channel would not give them."""
    site = {c.name: c.site for c in system.components}
    model = next((c.channel for c in system.connections if c.channel is not None), None)
    channel = {"forward": system.channel["forward"], "backward": system.channel["backward"],
               "via": "connections"}
    if model is not None:
        channel.update({k: v for k, v in asdict(model).items() if k not in ("delay", "stream")})
    connections = []
    for c in system.connections:
        entry = {"from": f"{c.source}.{c.output}", "to": f"{c.target}.{c.input}"}
        direction = {("local", "remote"): "forward", ("remote", "local"): "backward"}.get((site[c.source],
                                                                                          site[c.target]))
        implied = system.channel[direction] if direction else 0.0
        if c.delay != implied or (direction and (c.channel is None) != (model is None)):
            entry["delay"] = c.delay
        connections.append(entry)
    data = {
        "system": {"description": system.description, "step": system.step, "start_time": system.start_time,
                   "stop_time": system.stop_time, "coupling": system.coupling, "order": list(system.order)},
        "channel": channel,
        "components": {c.name: {"fmu": str(c.fmu), "site": c.site, "steps": c.steps, "start": dict(c.start)}
                       for c in system.components},
        "connections": connections,
        "signals": system.signals,
        "record": {"variables": list(system.record), "every": system.record_every},
        "metrics": {"signals": list(system.metrics.signals), "bands": system.metrics.bands,
                    "final_window": system.metrics.final_window,
                    "windows": [list(w) for w in system.metrics.windows]},
        "plot": list(system.plots),
        "labels": system.labels,
        "summary": system.notes,
    }
    if system.horizon is not None:
        data["system"]["horizon"] = system.horizon
    if system.events:
        data["events"] = [{"time": tidy(system.start_time + e.start * system.step), "set": f"{e.instance}.{e.variable}",
                           "value": e.value, **({} if e.rounds is None else {"duration": tidy(e.rounds * system.step)})}
                          for e in system.events]
    divergence = {"limits": system.divergence_limits}
    if math.isfinite(system.divergence_limit):
        divergence["limit"] = system.divergence_limit
    data["divergence"] = divergence
    return data


def write_system(system: System, path: Path) -> Path:
    """The System as a TOML system file (`python -m orchestrator run` runs it as it is)."""
    import tomli_w
    header = f"# written by teleop-fmi from {system.source}: the whole system, resolved\n"
    Path(path).write_text(header + tomli_w.dumps(system_data(system)))
    return Path(path)

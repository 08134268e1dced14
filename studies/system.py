"""Teleoperation systems: a scenario file plus a control law from the registry, as a System.

A teleoperation scenario (scenarios/teleop.toml, extended by case1.toml and case2.toml) holds
the plant side (operator, master, slave, environment and their links), the derived signals,
metrics and plots, and two tables the orchestrator does not read:

  [teleop]   controller (a law of controllers/registry.py), placement (site of a central law)
  [case]     what the studies need to know of a case: period of the inputs, settle_after,
             breakpoints, study_stop_time, excitation_offset (read by `case_constants`)

`configure` adds the law's parts as components, wired by their declared ports: a central law
is the instance "controller"; a two-site law is "controller" (its local part, master site)
and "controller_remote" (its remote part, slave site), and their peer links cross the channel.
The parts' model parameters follow the plant's start values ({ same_as = "master.m0" }), the
remote part's shared parameters follow the local part's, and the parameters the signals read
(the scalings alpha, beta) are given explicitly with their declared defaults. Everything else
goes through the orchestrator's own configure, so every problem is reported at once.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from pathlib import Path

from controllers.registry import LAWS
from orchestrator.configure import apply_overrides, finish, load
from orchestrator.system import SITES, InvalidSystem, System, nearest, tidy, whole_multiple

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_FMU_DIR = SCENARIO_DIR.parent / "build" / "fmus"
PART_SITES = {"local": "local", "remote": "remote"}
TELEOP_TABLES = ("teleop", "case")


@dataclass(frozen=True)
class CaseConstants:
    number: int
    period: float
    settle_after: float
    breakpoints: tuple[float, ...]
    study_stop_time: float
    excitation_offset: float


def resolve_scenario_path(name: str) -> Path:
    """A path as given, or the name of a shipped scenario (with or without .toml)."""
    path = Path(name)
    if path.exists():
        return path
    shipped = SCENARIO_DIR / (name if name.endswith(".toml") else name + ".toml")
    return shipped if shipped.exists() else path


def case_constants(case: int) -> CaseConstants:
    """The [case] table of the shipped case file."""
    data, _, _ = load(resolve_scenario_path(f"case{case}"))
    c = data["case"]
    return CaseConstants(case, float(c["period"]), float(c["settle_after"]), tuple(map(float, c["breakpoints"])),
                         float(c["study_stop_time"]), float(c["excitation_offset"]))


def _default(f):
    if f.default is not MISSING:
        return f.default
    return f.default_factory()


def _part_defaults(part_cls) -> dict:
    """Every parameter of a part with its declared default."""
    out = {}
    for group in part_cls.parameters:
        for f in fields(group.record):
            if f.name not in group.nested:
                out[group.prefix + f.name] = _default(f)
    return out


def add_controller(data: dict, name: str, placement: str | None, problems: list[str]) -> dict:
    """`data` with the parts of law `name` as components, their connections and records."""
    entry = LAWS[name]
    data = dict(data)
    components = dict(data.get("components", {}))
    connections = list(data.get("connections", []))
    record = list(data.get("record", {}).get("variables", []))
    instance = {role: entry.instance(role) for role in entry.roles}
    if entry.two_site and placement not in (None, "local"):
        problems.append(f"placement = {placement!r}: {name} has a local and a remote part (placement applies to "
                        "central controllers)")
    elif placement is not None and placement not in SITES:
        problems.append(f"placement = {placement!r}: expected one of {', '.join(SITES)}")
    referenced = _signal_references(data)
    for role, part in entry.parts.items():
        inst = instance[role]
        peer = next((instance[r] for r in entry.parts if r != role), None)
        given = dict(components.get(inst, {}).get("start", {}))
        start = {}
        defaults = _part_defaults(part)
        for group in part.parameters:
            for param, ref in group.links().items():
                start[param] = {"same_as": ref}
            if group.shared and role == "remote":
                start.update({p: {"same_as": f"{instance['local']}.{p}"} for p in group.names()})
        start.update({p: v for p, v in defaults.items() if p in referenced.get(inst, ()) and p not in start})
        if role == "local":   # what the remote part takes from it must be given
            shared = [p for g in entry.parts["remote"].parameters if g.shared for p in g.names()]
            start.update({p: defaults[p] for p in shared if p in defaults and p not in start})
        followed = {p for g in part.parameters if g.shared and role == "remote" for p in g.names()}
        start.update({p: v for p, v in entry.preset if p in defaults and p not in followed})
        start.update(given)
        site = (placement or "local") if role == "central" else PART_SITES[role]
        components[inst] = {**components.get(inst, {}), "fmu": f"{entry.fmu_name(role)}.fmu",
                            "site": site if site in SITES else "local", "start": start}
        for port in part.inputs:
            source = port.wire.replace("peer.", f"{peer}.", 1) if port.wire.startswith("peer.") else port.wire
            if source:
                connections.append({"from": source, "to": f"{inst}.{port.name}"})
        for port in part.outputs:
            if port.wire and not port.wire.startswith("peer."):
                connections.append({"from": f"{inst}.{port.name}", "to": port.wire})
            if port.record:
                record.append(f"{inst}.{port.name}")
    data["components"] = components
    data["connections"] = connections
    data["record"] = {**data.get("record", {}), "variables": record}
    energy = [f"{instance[role]}.port_energy" for role, part in entry.parts.items()
              if any(port.name == "port_energy" for port in part.outputs)]
    if entry.two_site and len(energy) == 2:
        # the energy stored in the channel: what both ends have put into it (docs/MODEL.md section 4)
        data["signals"] = {**data.get("signals", {}), "channel_energy": {ref: 1.0 for ref in energy}}
        data["plot"] = list(data.get("plot", [])) + [{"title": "energy in the channel [J]",
                                                        "signals": ["channel_energy"]}]
    order = data.get("system", {}).get("order")
    if order is not None:
        data["system"] = {**data["system"], "order": list(order) + [i for i in instance.values() if i not in order]}
    return data


def _signal_references(data: dict) -> dict[str, set]:
    """instance -> parameters that the derived signals read ("controller.beta")."""
    out: dict[str, set] = {}
    for terms in data.get("signals", {}).values():
        for coef in terms.values():
            if isinstance(coef, str) and "." in coef:
                inst, _, var = coef.lstrip("-").partition(".")
                out.setdefault(inst, set()).add(var)
    return out


def teleop_data(path: Path, controller: str | None = None, placement: str | None = None):
    """(data, problems, is_ssp, the [teleop] table or None): the system data of a scenario with
    the law's parts added, ready for the orchestrator (the teleop tables taken out)."""
    data, problems, ssp = load(path)
    teleop = data.pop("teleop", None)
    data.pop("case", None)
    if teleop is not None:
        name = controller or teleop.get("controller", "ndob")
        if name not in LAWS:
            problems.append(f"controller = {name!r}: expected one of {', '.join(LAWS)}{nearest(name, LAWS, listing=False)}")
        else:
            data = add_controller(data, name, placement or teleop.get("placement"), problems)
            data["labels"] = {**data.get("labels", {}), "controller": name}
    return data, problems, ssp, teleop


def configure(scenario: str | None = None, case: int | None = None, controller: str | None = None,
              placement: str | None = None, controller_step: float | None = None, check: bool = True,
              **options) -> System:
    """The System of a teleoperation scenario (or of the shipped `case{N}.toml`, or of any system
    file or SSP system) with the teleoperation choices and the orchestrator's overrides
    (`options`: the keywords of orchestrator.configure.apply_overrides)."""
    if scenario is None:
        if case is None:
            raise InvalidSystem(["give a scenario file or --case N"])
        scenario = f"case{case}"
    path = resolve_scenario_path(str(scenario))
    data, problems, ssp, teleop = teleop_data(path, controller, placement)
    if teleop is None:
        given = {"--controller": controller, "--placement": placement, "--controller-step": controller_step}
        for flag, value in given.items():
            if value is not None:
                what = f"the SSP system {path}" if ssp else f"{path}, which has no [teleop] table"
                problems.append(f"{flag} {value!r}: applies to scenario files of a teleoperation system, not to "
                                f"{what}; change its components with --set INSTANCE.VARIABLE=VALUE")
    data = apply_overrides(data, problems, ssp=ssp, **options)
    if teleop is not None and "controller" not in data.get("components", {}):
        # no law could be added: what would follow from its absence is not worth reporting
        if placement is not None and placement not in SITES:
            problems.append(f"placement = {placement!r}: expected one of {', '.join(SITES)}")
        if controller_step is not None:
            _controller_step(data, controller_step, problems)
        raise InvalidSystem(problems)
    if teleop is not None and controller_step is not None:
        data = _controller_step(data, controller_step, problems)
    if teleop is not None:
        data = _delay_bounds(data)
    if teleop is not None:
        steps = data["components"]["controller"].get("steps", 1)
        base = data.get("system", {}).get("step", 1e-3)
        if isinstance(steps, int) and isinstance(base, (int, float)):
            data["summary"] = {**data.get("summary", {}), "controller_step": tidy(steps * base)}
    return finish(data, problems, check)


def _delay_bounds(data: dict) -> dict:
    """A part's `delay_fwd_max` / `delay_bwd_max` (the bounds of a variable delay its stability
    condition needs), when not given: the channel's delay + variation + jitter if its network
    model varies the delay (jitter, variation, loss), else 0 (constant delays)."""
    channel = data.get("channel", {})
    varying = any(channel.get(k) for k in ("jitter", "variation", "loss", "ge_p_gb", "packet_period"))
    components = dict(data["components"])
    for inst, comp in components.items():
        start = comp.get("start", {})
        for key, direction in (("delay_fwd_max", "forward"), ("delay_bwd_max", "backward")):
            if key in start or not _has_parameter(comp, key):
                continue
            bound = 0.0
            if varying:
                parts = [channel.get(direction, 0.0), channel.get("variation", 0.0), channel.get("jitter", 0.0)]
                bound = float(sum(v for v in parts if isinstance(v, (int, float)) and not isinstance(v, bool)))
            components[inst] = comp = {**comp, "start": {**comp.get("start", {}), key: bound}}
    return {**data, "components": components}


def _has_parameter(component: dict, name: str) -> bool:
    fmu = Path(str(component.get("fmu", ""))).stem
    return any(name in group.names() for entry in LAWS.values() for role, part in entry.parts.items()
               if entry.fmu_name(role) == fmu for group in part.parameters)


def _controller_step(data: dict, controller_step: float, problems: list[str]) -> dict:
    base = data.get("system", {}).get("step", 1e-3)
    n = whole_multiple(controller_step, base) if controller_step > 0 else None
    if n is None or n < 1:
        r = controller_step / base
        problems.append(f"controller_step = {controller_step!r}: expected a whole multiple of the step "
                        f"{base!r} s; nearest valid: {tidy(max(1, math.floor(r)) * base)!r} or "
                        f"{tidy(max(1, math.ceil(r)) * base)!r}")
        return data
    components = dict(data["components"])
    for inst in ("controller", "controller_remote"):
        if inst in components:
            components[inst] = {**components[inst], "steps": n}
    return {**data, "components": components}

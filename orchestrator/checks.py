"""Every check of a system, in one place: `build_system` (the structure of the data, before
any FMU is opened) and `variable_problems` (the System against its FMUs' model descriptions).
Both collect every problem and report them together, with the nearest valid names.

The tables of a system (TOML, or an SSP file read into the same data):

  [system]       step, start_time, stop_time, coupling ("gauss-seidel" | "jacobi"), order,
                 fmu_dir, description
  [channel]      forward, backward (one-way delays [s] of links local -> remote and back),
                 via ("connections" | "fmu"), fmu (the Channel FMU); the channel model's
                 settings (orchestrator/links.py)
  [components.NAME]  fmu, site ("local" | "remote"), steps (communication step in base
                 steps), start (start values; `{ same_as = "other.variable" }` takes the start
                 value given to another component)
  [[connections]]    from = "a.output", to = "b.input", delay [s] (default: by sites)
  [signals.NAME]     derived signals: "instance.variable" = coefficient; a coefficient is a
                 number or the start value of a parameter, "instance.parameter" or
                 "-instance.parameter" (so a scaling lives in one place: the component's)
  [record]       variables (outputs of any FMI type), every (write every n-th step)
  [metrics]      signals (derived signals to score), bands, final_window, windows
  [divergence]   limit, limits (per recorded variable)
  [[plot]]       title, signals
  [labels]       free keys (names of the run: case, controller, ...), copied into summary.json
                 and shown in the plot's title
  [summary]      free keys copied into summary.json (values that describe the run)
"""
from __future__ import annotations

import math
from pathlib import Path

from orchestrator.channels import channel_settings, insert_channels, packet_period_problems
from orchestrator.fmu import describe, names_listing, named_value, same_type
from orchestrator.unpack import model_description
from orchestrator.system import (COUPLINGS, DELAYS_VIA, SITES, Component, Connection, Event, InvalidSystem,
                                 MetricsSpec, System, nearest, number, split_ref, tidy, whole_multiple)

TABLES = ("system", "channel", "components", "connections", "signals", "record", "metrics", "divergence", "plot",
          "labels", "summary", "events")
KEYS = {
    "system": ("step", "start_time", "stop_time", "coupling", "order", "fmu_dir", "description", "source",
               "horizon"),
    "component": ("fmu", "site", "steps", "start"),
    "connection": ("from", "to", "delay"),
    "record": ("variables", "every"),
    "metrics": ("signals", "bands", "final_window", "windows"),
    "divergence": ("limit", "limits"),
    "plot": ("title", "signals"),
    "event": ("time", "set", "value", "duration"),
}
NUMERIC = ("Real", "Integer", "Boolean", "Enumeration")   # VariableInfo.kind: FMI 2.0's names for both versions
SUPPORTED = NUMERIC + ("String",)


def _unknown_keys(problems: list, where: str, table, allowed) -> None:
    if not isinstance(table, dict):
        problems.append(f"{where} = {table!r}: expected a table")
        return
    for key in table:
        if key not in allowed:
            problems.append(f"{where}.{key}: unknown key{nearest(key, allowed, 'keys')}")


def _resolve_start(problems: list, components: dict) -> dict[str, dict]:
    raw = {name: dict(spec.get("start", {})) for name, spec in components.items() if isinstance(spec, dict)}
    resolved: dict[str, dict] = {}
    for name, values in raw.items():
        resolved[name] = {}
        for var, value in values.items():
            seen = [f"{name}.{var}"]
            while isinstance(value, dict) and "same_as" in value:
                ref = split_ref(problems, f"components.{name}.start.{var}.same_as", value["same_as"])
                if ref is None:
                    value = None
                    break
                if f"{ref[0]}.{ref[1]}" in seen:
                    problems.append(f"components.{name}.start.{var}: same_as chain loops ({' -> '.join(seen)})")
                    value = None
                    break
                seen.append(f"{ref[0]}.{ref[1]}")
                if ref[1] not in raw.get(ref[0], {}):
                    problems.append(f"components.{name}.start.{var}: same_as = '{ref[0]}.{ref[1]}' names no start "
                                    "value given in the scenario")
                    value = None
                    break
                value = raw[ref[0]][ref[1]]
            if value is not None:
                resolved[name][var] = value
    return resolved


def _coefficient(problems: list, where: str, coef, starts: dict) -> float:
    """A signal coefficient: a number, or "[-]instance.parameter" (its start value)."""
    if isinstance(coef, str):
        sign, ref = (-1.0, coef[1:]) if coef.startswith("-") else (1.0, coef)
        parts = split_ref(problems, where, ref)
        if parts is None:
            return 0.0
        inst, var = parts
        if inst not in starts:
            problems.append(f"{where} = {coef!r}: unknown instance '{inst}'{nearest(inst, starts, 'instances')}")
            return 0.0
        if var not in starts[inst]:
            problems.append(f"{where} = {coef!r}: names no start value given in the system (give "
                            f"components.{inst}.start.{var})")
            return 0.0
        return sign * number(problems, f"{where} = {coef!r}", starts[inst][var], 0.0)
    return number(problems, where, coef, 0.0)


def _events(problems: list, raw, start_time: float, stop_time: float, step: float, instances: set) -> tuple:
    """[[events]]: time (a communication point before the stop time), set = "instance.variable",
    value, duration (optional, whole steps; none: for good). What the variable accepts is
    checked against the FMU (variable_problems)."""
    if not isinstance(raw, list):
        problems.append(f"events = {raw!r}: expected an array of tables ([[events]])")
        return ()
    events = []
    for i, item in enumerate(raw):
        where = f"events[{i}]"
        _unknown_keys(problems, where, item, KEYS["event"])
        if not isinstance(item, dict):
            continue
        ref = split_ref(problems, f"{where}.set", item.get("set"))
        time = number(problems, f"{where}.time", item.get("time"), start_time)
        rounds = None if step <= 0 else whole_multiple(time - start_time, step)
        if rounds is None or not start_time <= time < stop_time:
            problems.append(f"{where}.time = {time!r}: expected a communication point t0 + k h in "
                            f"[{start_time!r}, {stop_time!r}) (h = {step!r} s)")
        duration = item.get("duration")
        length = None
        if duration is not None:
            duration = number(problems, f"{where}.duration", duration, step, positive=True)
            length = None if step <= 0 else whole_multiple(duration, step)
            if duration > 0 and (length is None or length < 1):
                problems.append(f"{where}.duration = {duration!r}: expected a whole number of steps of {step!r} s")
        if "value" not in item:
            problems.append(f"{where}: no value")
        if ref is not None and ref[0] not in instances:
            problems.append(f"{where}.set = {item.get('set')!r}: unknown instance '{ref[0]}'"
                            f"{nearest(ref[0], instances, 'instances')}")
        elif ref is not None and rounds is not None and "value" in item:
            events.append(Event(ref[0], ref[1], item["value"], rounds, length, where))
    return tuple(events)


def build_system(data: dict, problems: list[str] | None = None, check=None) -> System:
    """The System described by `data`; raises InvalidSystem with every structural problem
    (and those passed in `problems`). `check(system) -> list[str]` adds further problems
    (variable_problems: against the FMUs), run on the parts that could be built, so that
    everything is reported at once. One step per table, in the order a run needs them."""
    b = _Builder(data, list(problems or []))
    b.times()
    b.channel()
    b.components()
    b.connections()
    b.order()
    b.channel_fmus()
    signals = b.signals()
    record, every = b.record()
    metrics = b.metrics(signals)
    limit, limits = b.divergence(record)
    b.plots(signals, record)
    events = _events(b.problems, data.get("events", []), b.start_time, b.stop_time, b.step, set(b.by_name))
    system = System(
        source=b.sysd.get("source", ""), description=b.sysd.get("description", ""),
        components=tuple(b.comps), connections=tuple(b.conns), coupling=b.coupling, order=tuple(b.ordered),
        start_time=b.start_time, stop_time=b.stop_time, step=b.step, channel=b.delays, record=record,
        record_every=every, signals=signals,
        metrics=metrics, divergence_limit=limit, divergence_limits=limits,
        plots=tuple(data.get("plot", [])), labels=dict(data.get("labels", {})),
        delays_via=b.via, channel_fmus=b.inserted, horizon=b.horizon, notes=dict(data.get("summary", {})),
        events=events,
    )
    problems = b.problems
    if check is not None:
        problems += check(system)
    if problems:
        raise InvalidSystem(problems)
    return system


class _Builder:
    """build_system's steps: each reads its table of `data`, appends what is wrong to
    `problems` and keeps what the later steps need."""

    def __init__(self, data: dict, problems: list[str]):
        self.data, self.problems = data, problems
        for key in data:
            if key not in TABLES:
                problems.append(f"unknown table [{key}]{nearest(key, TABLES, 'tables')}")
        self.sysd = data.get("system", {})
        _unknown_keys(problems, "system", self.sysd, KEYS["system"])
        self.fmu_dir = Path(self.sysd.get("fmu_dir", "."))
        self.inserted: tuple[str, ...] = ()

    def known(self, inst: str, where: str) -> bool:
        if inst in self.by_name:
            return True
        self.problems.append(f"{where}: unknown instance '{inst}'{nearest(inst, self.by_name, 'instances')}")
        return False

    def times(self) -> None:
        problems, sysd = self.problems, self.sysd
        step = number(problems, "system.step", sysd.get("step"), 1e-3, positive=True)
        start_time = number(problems, "system.start_time", sysd.get("start_time"), 0.0)
        stop_time = number(problems, "system.stop_time", sysd.get("stop_time"), 10.0)
        if stop_time <= start_time:
            problems.append(f"system.stop_time = {stop_time!r}: expected a time after start_time = {start_time!r}")
        elif step > 0 and whole_multiple(stop_time - start_time, step) is None:
            n = (stop_time - start_time) / step
            problems.append(f"system.stop_time = {stop_time!r}: the run must be a whole number of steps of "
                            f"{step!r} s; nearest valid: {tidy(start_time + math.floor(n) * step)!r} or "
                            f"{tidy(start_time + math.ceil(n) * step)!r}")
        horizon = sysd.get("horizon")
        if horizon is not None:
            horizon = number(problems, "system.horizon", horizon, stop_time)
            if step > 0 and whole_multiple(horizon - start_time, step) is None:
                problems.append(f"system.horizon = {horizon!r}: expected a whole number of steps of {step!r} s")
        coupling = sysd.get("coupling", "gauss-seidel")
        if coupling not in COUPLINGS:
            problems.append(f"system.coupling = {coupling!r}: expected one of {', '.join(COUPLINGS)}")
        self.step, self.start_time, self.stop_time, self.horizon, self.coupling = (step, start_time, stop_time,
                                                                                   horizon, coupling)

    def channel(self) -> None:
        problems = self.problems
        self.raw_channel = channel = self.data.get("channel", {})
        self.delays = {d: number(problems, f"channel.{d}", channel.get(d), 0.0, nonnegative=True)
                       for d in ("forward", "backward")}
        self.via = channel.get("via", "connections")
        if self.via not in DELAYS_VIA:
            problems.append(f"channel.via = {self.via!r}: expected one of {', '.join(DELAYS_VIA)}")
        self.settings = channel_settings(channel, self.via, problems)

    def components(self) -> None:
        problems = self.problems
        comps_raw = self.data.get("components", {})
        if not comps_raw:
            problems.append("components: the system has no components")
        self.starts = _resolve_start(problems, comps_raw)
        self.comps = []
        for name, spec in comps_raw.items():
            where = f"components.{name}"
            if not isinstance(spec, dict):
                problems.append(f"{where} = {spec!r}: expected a table with fmu, site, steps, start")
                continue
            _unknown_keys(problems, where, spec, KEYS["component"])
            fmu = spec.get("fmu")
            if not isinstance(fmu, str):
                problems.append(f"{where}.fmu = {fmu!r}: expected the path of an FMU file")
                fmu = ""
            path = (self.fmu_dir / fmu).resolve() if fmu else Path()
            if fmu and not path.is_file():
                problems.append(f"{where}.fmu: FMU file {path} does not exist (build the FMUs with `make fmus`)")
            site = spec.get("site", "local")
            if site not in SITES:
                problems.append(f"{where}.site = {site!r}: expected one of {', '.join(SITES)}")
            steps = spec.get("steps", 1)
            if isinstance(steps, float) and steps.is_integer():
                steps = int(steps)
            if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
                problems.append(f"{where}.steps = {steps!r}: the communication step must be a whole multiple "
                                "(>= 1) of the system step")
                steps = 1
            self.comps.append(Component(name, path, site, steps, self.starts.get(name, {})))
        self.by_name = {c.name: c for c in self.comps}
        # a system whose delays are Channel FMUs already (a loaded SSP) reports their delays
        for direction in ("forward", "backward"):
            carried = {self.by_name[n].start.get("delay") for n, d in self.raw_channel.get("instances", {}).items()
                       if d == direction and n in self.by_name}
            if len(carried) > 1:
                problems.append(f"the {direction} Channel FMUs carry different delays "
                                f"({', '.join(map(repr, carried))} s): expected one {direction} delay")
            elif carried and isinstance(next(iter(carried)), (int, float)):
                self.delays[direction] = float(next(iter(carried)))

    def connections(self) -> None:
        problems, by_name, step = self.problems, self.by_name, self.step
        self.conns = connections = []
        driven: dict[str, str] = {}
        for i, conn in enumerate(self.data.get("connections", [])):
            where = f"connections[{i}]"
            _unknown_keys(problems, where, conn, KEYS["connection"])
            src = split_ref(problems, f"{where}.from", conn.get("from"))
            dst = split_ref(problems, f"{where}.to", conn.get("to"))
            if src is None or dst is None:
                continue
            ok_src = self.known(src[0], f"{where}.from = '{conn.get('from')}'")
            ok_dst = self.known(dst[0], f"{where}.to = '{conn.get('to')}'")
            key = f"{dst[0]}.{dst[1]}"
            if key in driven:
                problems.append(f"input {key} is driven twice: by {driven[key]} and by {src[0]}.{src[1]}")
            driven[key] = f"{src[0]}.{src[1]}"
            direction = None
            if ok_src and ok_dst and by_name[src[0]].site != by_name[dst[0]].site:
                direction = "forward" if by_name[src[0]].site == "local" else "backward"
            if "delay" in conn:
                delay = number(problems, f"{where}.delay", conn["delay"], 0.0, nonnegative=True)
            else:
                delay = self.delays[direction] if direction else 0.0
            model = self.settings.get(direction) if direction and "delay" not in conn else None
            connections.append(Connection(src[0], src[1], dst[0], dst[1], delay, model))
        for c in connections:
            if c.source in by_name and step > 0:
                unit = by_name[c.source].steps * step
                if whole_multiple(c.delay, unit) is None:
                    n = c.delay / unit
                    problems.append(f"delay {c.delay!r} s on {c.label} is not a whole number of the sender's "
                                    f"steps ({unit!r} s); nearest valid: {tidy(math.floor(n) * unit)!r} or "
                                    f"{tidy(math.ceil(n) * unit)!r}")
        if step > 0:
            problems += packet_period_problems(connections, self.comps, step)

    def order(self) -> None:
        problems, order = self.problems, self.sysd.get("order")
        if order is None:
            order = derive_order([c.name for c in self.comps], self.conns)
        else:
            unknown = [o for o in order if o not in self.by_name]
            missing = [c.name for c in self.comps if c.name not in order]
            if unknown:
                problems.append(f"system.order names unknown instances: {', '.join(unknown)}")
            if missing:
                problems.append(f"system.order misses instances: {', '.join(missing)}")
            repeated = sorted({o for o in order if order.count(o) > 1})
            if repeated:
                problems.append(f"system.order names instances more than once: {', '.join(repeated)}")
        self.ordered = order

    def channel_fmus(self) -> None:
        """delays_via = "fmu": Channel FMUs in place of the delayed connections (a valid system only)."""
        if self.via == "fmu" and not self.problems:
            channel_fmu = (self.fmu_dir / self.raw_channel.get("fmu", "Channel.fmu")).resolve()
            self.comps, self.conns, self.ordered, self.inserted = insert_channels(
                self.comps, self.conns, list(self.ordered), self.coupling, channel_fmu, self.settings, self.problems,
                self.step)
            self.by_name = {c.name: c for c in self.comps}

    def signals(self) -> dict:
        signals = {}
        for name, terms in self.data.get("signals", {}).items():
            signals[name] = {}
            for ref, coef in terms.items():
                parts = split_ref(self.problems, f"signals.{name}", ref)
                if parts:
                    self.known(parts[0], f"signals.{name}: '{ref}'")
                signals[name][ref] = _coefficient(self.problems, f"signals.{name}.{ref}", coef, self.starts)
        return signals

    def record(self) -> tuple[tuple[str, ...], int]:
        problems, rec = self.problems, self.data.get("record", {})
        _unknown_keys(problems, "record", rec, KEYS["record"])
        record = tuple(rec.get("variables", []))
        every = rec.get("every", 1)
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            problems.append(f"record.every = {every!r}: expected a whole number >= 1 of steps")
            every = 1
        for ref in record:
            parts = split_ref(problems, "record.variables", ref)
            if parts:
                self.known(parts[0], f"record.variables: '{ref}'")
        return record, every

    def metrics(self, signals: dict) -> MetricsSpec:
        problems, mraw = self.problems, self.data.get("metrics", {})
        _unknown_keys(problems, "metrics", mraw, KEYS["metrics"])
        for name in mraw.get("signals", []):
            if name not in signals:
                problems.append(f"metrics.signals: '{name}' is not a signal defined in [signals]"
                                f"{nearest(name, signals, 'signals')}")
        windows = []
        for w in mraw.get("windows", []):
            if not (isinstance(w, list) and len(w) == 2 and all(isinstance(v, (int, float)) for v in w)
                    and w[1] > w[0]):
                problems.append(f"metrics.windows: {w!r} is not a window [t0, t1] with t1 > t0")
            else:
                windows.append((float(w[0]), float(w[1])))
        return MetricsSpec(tuple(mraw.get("signals", [])),
                           {k: number(problems, f"metrics.bands.{k}", v, 0.0, positive=True)
                            for k, v in mraw.get("bands", {}).items()},
                           number(problems, "metrics.final_window", mraw.get("final_window"), 0.5, positive=True),
                           tuple(windows))

    def divergence(self, record: tuple[str, ...]) -> tuple[float, dict[str, float]]:
        problems, div = self.problems, self.data.get("divergence", {})
        _unknown_keys(problems, "divergence", div, KEYS["divergence"])
        limit = number(problems, "divergence.limit", div.get("limit"), math.inf, positive=True) \
            if "limit" in div else math.inf
        limits = {k: number(problems, f"divergence.limits.{k}", v, math.inf, positive=True)
                  for k, v in div.get("limits", {}).items()}
        for k in limits:
            if k not in record:
                problems.append(f"divergence.limits.{k}: not a recorded variable"
                                f"{nearest(k, record, 'recorded variables')}")
        return limit, limits

    def plots(self, signals: dict, record: tuple[str, ...]) -> None:
        for i, plot in enumerate(self.data.get("plot", [])):
            _unknown_keys(self.problems, f"plot[{i}]", plot, KEYS["plot"])
            for name in plot.get("signals", []):
                if name not in signals and name not in record:
                    hint = nearest(name, list(signals) + list(record), "signals and recorded variables")
                    self.problems.append(f"plot '{plot.get('title', '')}': '{name}' is neither a signal nor a "
                                         f"recorded variable{hint}")


def derive_order(names: list[str], connections) -> list[str]:
    """Gauss-Seidel order from the connections: each component after the components it reads
    from where possible; a cycle is broken at the component that feeds the most links."""
    remaining = list(names)
    order: list[str] = []
    while remaining:
        ready = [n for n in remaining
                 if not any(c.target == n and c.source in remaining and c.source != n for c in connections)]
        if ready:
            pick = ready[0]
        else:
            pick = max(remaining, key=lambda n: sum(c.source == n and c.target in remaining for c in connections))
        order.append(pick)
        remaining.remove(pick)
    return order


# -- the System against its FMUs ----------------------------------------------------------------
TYPES = {"Real": (int, float), "Integer": (int,), "Boolean": (bool,), "String": (str,), "Enumeration": (int,)}


def check_variables(system: System) -> None:
    """Raise InvalidSystem with every variable-level problem of `system`."""
    problems = variable_problems(system)
    if problems:
        raise InvalidSystem(problems)


def input_warnings(system: System) -> list[str]:
    """Inputs left unconnected that keep the start value their FMU declares: valid (as in fmpy,
    libcosim and OMSimulator), but often a forgotten connection."""
    connected = {(c.target, c.input) for c in system.connections}
    out = []
    for comp in system.components:
        if not comp.fmu.is_file():
            continue
        for name, v in describe(comp.fmu).items():
            if v.causality == "input" and (comp.name, name) not in connected and name not in comp.start \
                    and v.start is not None:
                out.append(f"input {comp.name}.{name} is not connected: it keeps its declared start value {v.start}")
    return out


def feedthrough(path: Path) -> dict[str, set[str] | None]:
    """output -> the inputs it depends on at the same communication point, as the model
    description's ModelStructure declares them; None where it declares nothing (FMI: then the
    output may depend on every input)."""
    md = model_description(path)
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    out = {}
    for unknown in md.outputs:
        deps = unknown.dependencies
        out[unknown.variable.name] = None if deps is None else {d.name for d in deps} & inputs
    return out


def algebraic_loops(system: System) -> list[str]:
    """A warning per algebraic loop: connections that close a cycle through outputs that depend
    directly on the inputs before them (declared, or undeclared), with how the master breaks it.
    A co-simulation master without iteration always breaks such a loop with one step of delay:
    valid, but the result then depends on the step."""
    edges: dict[tuple, set[tuple]] = {}
    loop_free = {c for c in system.connections if c.delay > 0 or c.channel is not None}
    for comp in system.components:
        if not comp.fmu.is_file():
            continue
        for output, inputs in feedthrough(comp.fmu).items():
            for c in system.connections:
                if c.target == comp.name and (inputs is None or c.input in inputs):
                    edges.setdefault((comp.name, c.input), set()).add((comp.name, output))
    for c in system.connections:
        if c not in loop_free:
            edges.setdefault((c.source, c.output), set()).add((c.target, c.input))
    warnings = []
    position = {name: i for i, name in enumerate(system.order)}
    for group in strongly_connected(edges):
        inside = [c for c in system.connections if c not in loop_free and (c.source, c.output) in group
                  and (c.target, c.input) in group]
        if not inside:
            continue
        if system.coupling == "jacobi":
            broken = "jacobi: every connection carries the previous step's output"
        else:
            late = [c.label for c in inside if position[c.source] >= position[c.target]]
            broken = (f"gauss-seidel (order {' -> '.join(system.order)}): "
                      f"{', '.join(late)} carr{'ies' if len(late) == 1 else 'y'} the previous step's output")
        warnings.append(f"algebraic loop: {', '.join(c.label for c in inside)} (each output depends directly on "
                        f"the input before it, as its model description declares or leaves undeclared); broken "
                        f"with one step of delay, not iterated: {broken}")
    return warnings


def strongly_connected(edges: dict[tuple, set[tuple]]) -> list[set[tuple]]:
    """Tarjan's strongly connected components of more than one node."""
    index, low, stack, on_stack, groups = {}, {}, [], set(), []
    nodes = set(edges) | {n for targets in edges.values() for n in targets}

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in edges.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                group.add(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(group)

    for node in sorted(nodes):
        if node not in index:
            visit(node)
    return groups


def _value_problems(where: str, value, v) -> list[str]:
    """[] if `value` fits the variable `v` (a VariableInfo), else the problem."""
    if v.items:
        if named_value(value, dict(v.items)) is None:
            return [f"{where} = {value!r}: expected one of {names_listing(v.items)} (the name or the value)"]
    elif isinstance(value, bool) != (v.kind == "Boolean") or not isinstance(value, TYPES.get(v.kind, object)):
        return [f"{where} = {value!r}: expected a {v.type} value"]
    return []


def event_problems(system: System, described: dict[str, dict]) -> list[str]:
    """Each event's variable against its FMU: an input (held at the value), or a tunable
    parameter (FMI lets no other variable change during a run), and a value it takes."""
    problems = []
    for e in system.events:
        variables = described.get(e.instance)
        if variables is None:
            continue
        v = variables.get(e.variable)
        where = f"{e.where}.set = '{e.instance}.{e.variable}'"
        if v is None:
            problems.append(f"{where}: {e.instance} has no variable '{e.variable}'"
                            f"{nearest(e.variable, variables, 'variables')}")
        elif not (v.causality == "input" or (v.causality == "parameter" and v.variability == "tunable")):
            what = f"a {v.variability} parameter" if v.causality == "parameter" else _a(v.causality)
            problems.append(f"{where}: {what} cannot change during a run (an event sets an input or a tunable "
                            "parameter)")
        else:
            problems += _value_problems(f"{e.where}.value", e.value, v)
    return problems


def variable_problems(system: System) -> list[str]:
    """Checks against each FMU's model description: variables exist, causalities fit
    (outputs drive inputs), both ends of a connection have the same type (an FMI 3.0 Float64
    and an FMI 2.0 Real are the same type, so are Int32 and Integer: `orchestrator.fmu.same_type`),
    the variables are scalars of a type the master moves, every input is
    connected or given a start value, start values have the right type, recorded variables
    are outputs, derived signals and divergence limits use numeric outputs only. Parts that
    are broken already (missing FMU, unknown instance) are skipped: the structural checks
    report them."""
    problems: list[str] = []
    described: dict[str, dict] = {}
    for comp in system.components:
        if comp.fmu.is_file():
            try:
                described[comp.name] = describe(comp.fmu)
            except Exception as err:  # fmpy raises various types for unreadable archives
                problems.append(f"{comp.name}: cannot read {comp.fmu}: {err}")

    def var(instance: str, name: str, where: str):
        if instance not in described:
            return None
        v = described[instance].get(name)
        if v is None:
            problems.append(f"{where}: {instance} has no variable '{name}'"
                            f"{nearest(name, described[instance], 'variables')}")
        return v

    for c in system.connections:
        src, dst = var(c.source, c.output, c.label), var(c.target, c.input, c.label)
        if src is not None and src.causality != "output":
            problems.append(f"{c.label}: {c.source}.{c.output} is {_a(src.causality)}, not an output")
        if dst is not None and dst.causality != "input":
            kind = "output wired to output" if dst.causality == "output" else f"target is {_a(dst.causality)}"
            problems.append(f"{c.label}: {kind}: {c.target}.{c.input} is not an input")
        for end, v in ((f"{c.source}.{c.output}", src), (f"{c.target}.{c.input}", dst)):
            if v is not None and (v.kind not in SUPPORTED or v.shape):
                problems.append(f"{c.label}: {end} is {_unsupported(v)}")
        if src is not None and dst is not None and not same_type(src.type, dst.type):
            problems.append(f"{c.label}: type mismatch: {c.source}.{c.output} is {src.type}, {c.target}.{c.input} "
                            f"is {dst.type} (connect variables of the same type; across FMI versions Float64 "
                            "connects to Real and Int32 to Integer)")
    connected = {(c.target, c.input) for c in system.connections}
    for comp in system.components:
        for name, value in comp.start.items():
            v = var(comp.name, name, f"components.{comp.name}.start")
            if v is None:
                continue
            if v.causality not in ("parameter", "input"):
                problems.append(f"components.{comp.name}.start.{name}: {_a(v.causality)} cannot be given a start value")
            else:
                problems += _value_problems(f"components.{comp.name}.start.{name}", value, v)
        for name, v in described.get(comp.name, {}).items():
            if v.causality == "input" and (comp.name, name) not in connected and name not in comp.start \
                    and v.start is None:
                problems.append(f"input {comp.name}.{name} is not connected and declares no start value (connect "
                                "it or give it a start value)")
    numeric_only = {ref: f"signal {s}" for s, terms in system.signals.items() for ref in terms}
    numeric_only.update({ref: "divergence.limits" for ref in system.divergence_limits})
    for ref in recorded_variables(system):
        inst, _, name = ref.partition(".")
        v = var(inst, name, "record")
        if v is None:
            continue
        if v.causality != "output":
            problems.append(f"record: {ref} is {_a(v.causality)}; only outputs can be recorded")
        elif v.kind not in SUPPORTED or v.shape:
            problems.append(f"record: {ref} is {_unsupported(v)}")
        elif ref in numeric_only and v.kind not in NUMERIC:
            problems.append(f"{numeric_only[ref]}: {ref} is a {v.type}: only numeric outputs (Real, Integer, "
                            "Boolean) can be summed or bounded")
    return problems + event_problems(system, described)


def _unsupported(v) -> str:
    what = f"an array {v.type}{list(v.shape)}" if v.shape else _a(v.type)
    return f"{what}: the orchestrator moves scalars of the FMI 2.0 types and their FMI 3.0 counterparts only"


def _a(word: str) -> str:
    return ("an " if word[0] in "aeiou" else "a ") + word


def recorded_variables(system: System) -> list[str]:
    """The recorded variables plus every variable a derived signal uses."""
    out = list(system.record)
    for terms in system.signals.values():
        out += [ref for ref in terms if ref not in out]
    return out

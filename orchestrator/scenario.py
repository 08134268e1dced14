"""Systems as data: load a scenario (TOML), apply overrides, and check it, all problems at once.

A scenario file describes components (instance name, FMU file, site, start values, step as a
multiple of the base step), connections "instance.output" -> "instance.input" with optional
delays, the coupling scheme and order, times, recorded variables, derived signals (linear
combinations of outputs), metrics and plots. `extends = "other.toml"` merges this file over
another one (tables merge key by key, other values replace). Arrays of tables
([[connections]], [[plot]]) are appended to the base's. A start value
`{ same_as = "instance.variable" }` takes the start value given to another component.

Links between the sites "local" and "remote" get the one-way delays of [channel]
(forward: local -> remote, backward: remote -> local) unless they give their own `delay`.
`[channel] via` says what carries the delays: "connections" (the master's delay lines, the
default) or "fmu" (a Channel FMU, `[channel] fmu`, on every delayed link; orchestrator/channels.py
says why both give the same results); jitter, loss and seed need "fmu".

Besides TOML scenario files, `configure` reads SSP 1.0 systems (orchestrator/ssp.py) into the
same data, so both go through the same checks.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orchestrator.channels import check_settings, insert_channels

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
SITES = ("local", "remote")
COUPLINGS = ("jacobi", "gauss-seidel")
DELAYS_VIA = ("connections", "fmu")
STEP_TOLERANCE = 1e-9  # relative tolerance for "a whole multiple of the step"


class InvalidSystem(Exception):
    """An invalid system: `problems` lists every problem found, not just the first."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("invalid system:\n" + "\n".join(f"  - {p}" for p in self.problems))


@dataclass(frozen=True)
class Component:
    name: str
    fmu: Path
    site: str
    steps: int                         # communication step = steps * base step
    start: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    source: str
    output: str
    target: str
    input: str
    delay: float                       # seconds

    @property
    def label(self) -> str:
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


@dataclass(frozen=True)
class MetricsSpec:
    signals: tuple[str, ...] = ()
    bands: dict[str, float] = field(default_factory=dict)
    final_window: float = 0.5
    windows: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class System:
    source: str
    description: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    coupling: str
    order: tuple[str, ...]
    start_time: float
    stop_time: float
    step: float
    channel: dict[str, float]
    record: tuple[str, ...]
    record_every: int                  # results.csv keeps every n-th step (metrics use all)
    signals: dict[str, dict[str, float]]
    metrics: MetricsSpec
    divergence_limit: float
    divergence_limits: dict[str, float]
    plots: tuple[dict, ...]
    labels: dict[str, Any]
    delays_via: str = "connections"    # what carries the delays: the master's connections or Channel FMUs
    channel_fmus: tuple[str, ...] = ()  # the Channel instances inserted for delays_via = "fmu"

    def component(self, name: str) -> Component:
        return next(c for c in self.components if c.name == name)

    @property
    def n_steps(self) -> int:
        return round((self.stop_time - self.start_time) / self.step)


# -- loading ------------------------------------------------------------------------------------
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
    """Read a scenario file with its `extends` chain; fmu_dir becomes absolute."""
    path = Path(path).resolve()
    if path in _seen:
        raise InvalidSystem([f"{path}: 'extends' loops back to itself"])
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InvalidSystem([f"scenario file {path} does not exist"]) from None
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


def resolve_scenario_path(name: str) -> Path:
    """A path as given, or the name of a shipped scenario (with or without .toml)."""
    path = Path(name)
    if path.exists():
        return path
    shipped = SCENARIO_DIR / (name if name.endswith(".toml") else name + ".toml")
    return shipped if shipped.exists() else path


# -- building and structural checks -------------------------------------------------------------
def _number(problems: list, where: str, value, default=None, positive=False, nonnegative=False):
    if value is None:
        value = default
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append(f"{where} = {value!r}: expected a finite number")
        return default if default is not None else 0.0
    if positive and value <= 0:
        problems.append(f"{where} = {value!r}: expected a number > 0")
    if nonnegative and value < 0:
        problems.append(f"{where} = {value!r}: expected a number >= 0")
    return float(value)


def _split(problems: list, where: str, ref) -> tuple[str, str] | None:
    if not isinstance(ref, str) or ref.count(".") < 1:
        problems.append(f"{where} = {ref!r}: expected 'instance.variable'")
        return None
    instance, _, variable = ref.partition(".")
    return instance, variable


def whole_multiple(value: float, unit: float) -> int | None:
    """value / unit if it is a whole number (within STEP_TOLERANCE), else None."""
    ratio = value / unit
    n = round(ratio)
    return n if abs(ratio - n) <= STEP_TOLERANCE * max(1.0, abs(ratio)) else None


def _resolve_start(problems: list, components: dict) -> dict[str, dict]:
    raw = {name: dict(spec.get("start", {})) for name, spec in components.items()}
    resolved: dict[str, dict] = {}
    for name, values in raw.items():
        resolved[name] = {}
        for var, value in values.items():
            seen = [f"{name}.{var}"]
            while isinstance(value, dict) and "same_as" in value:
                ref = _split(problems, f"components.{name}.start.{var}.same_as", value["same_as"])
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


def build_system(data: dict, check=None, problems: list[str] | None = None) -> System:
    """The System described by `data`; raises InvalidSystem with every structural problem.

    `check(system) -> list[str]` adds further problems (e.g. variables against the FMUs), run
    on the parts that could be built, so that everything is reported at once."""
    problems = list(problems or [])
    sysd = data.get("system", {})
    fmu_dir = Path(sysd.get("fmu_dir", "."))
    step = _number(problems, "system.step", sysd.get("step"), 1e-3, positive=True)
    start_time = _number(problems, "system.start_time", sysd.get("start_time"), 0.0)
    stop_time = _number(problems, "system.stop_time", sysd.get("stop_time"), 10.0)
    if stop_time <= start_time:
        problems.append(f"system.stop_time = {stop_time!r}: expected a time after start_time = {start_time!r}")
    elif step > 0 and whole_multiple(stop_time - start_time, step) is None:
        n = (stop_time - start_time) / step
        problems.append(f"system.stop_time = {stop_time!r}: the run must be a whole number of steps of "
                        f"{step!r} s; nearest valid: {start_time + math.floor(n) * step!r} or "
                        f"{start_time + math.ceil(n) * step!r}")
    coupling = sysd.get("coupling", "gauss-seidel")
    if coupling not in COUPLINGS:
        problems.append(f"system.coupling = {coupling!r}: expected one of {', '.join(COUPLINGS)}")

    channel = data.get("channel", {})
    delays = {d: _number(problems, f"channel.{d}", channel.get(d), 0.0, nonnegative=True)
              for d in ("forward", "backward")}
    via = channel.get("via", "connections")
    if via not in DELAYS_VIA:
        problems.append(f"channel.via = {via!r}: expected one of {', '.join(DELAYS_VIA)}")
    channel_settings = check_settings(channel, via, problems, _number)

    comps_raw = data.get("components", {})
    if not comps_raw:
        problems.append("components: the system has no components")
    starts = _resolve_start(problems, comps_raw)
    components = []
    for name, spec in comps_raw.items():
        where = f"components.{name}"
        fmu = spec.get("fmu")
        if not isinstance(fmu, str):
            problems.append(f"{where}.fmu = {fmu!r}: expected the path of an FMU file")
            fmu = ""
        path = (fmu_dir / fmu).resolve() if fmu else Path()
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
        components.append(Component(name, path, site, steps, starts.get(name, {})))
    by_name = {c.name: c for c in components}
    # a system whose delays are Channel FMUs already (a loaded SSP) reports their delays
    for direction in ("forward", "backward"):
        carried = {by_name[n].start.get("delay") for n, d in channel.get("instances", {}).items()
                   if d == direction and n in by_name}
        if len(carried) > 1:
            problems.append(f"the {direction} Channel FMUs carry different delays ({', '.join(map(repr, carried))} s): "
                            f"expected one {direction} delay")
        elif carried and isinstance(next(iter(carried)), (int, float)):
            delays[direction] = float(next(iter(carried)))

    connections = []
    driven: dict[str, str] = {}
    for i, conn in enumerate(data.get("connections", [])):
        where = f"connections[{i}]"
        src = _split(problems, f"{where}.from", conn.get("from"))
        dst = _split(problems, f"{where}.to", conn.get("to"))
        if src is None or dst is None:
            continue
        for inst, role in ((src[0], "from"), (dst[0], "to")):
            if inst not in by_name:
                problems.append(f"{where}.{role} = '{conn.get(role)}': unknown instance '{inst}' "
                                f"(instances: {', '.join(by_name) or 'none'})")
        key = f"{dst[0]}.{dst[1]}"
        if key in driven:
            problems.append(f"input {key} is driven twice: by {driven[key]} and by {src[0]}.{src[1]}")
        driven[key] = f"{src[0]}.{src[1]}"
        if "delay" in conn:
            delay = _number(problems, f"{where}.delay", conn["delay"], 0.0, nonnegative=True)
        elif src[0] in by_name and dst[0] in by_name and by_name[src[0]].site != by_name[dst[0]].site:
            delay = delays["forward" if by_name[src[0]].site == "local" else "backward"]
        else:
            delay = 0.0
        connections.append(Connection(src[0], src[1], dst[0], dst[1], delay))

    for c in connections:
        if c.source in by_name and step > 0:
            unit = by_name[c.source].steps * step
            if whole_multiple(c.delay, unit) is None:
                n = c.delay / unit
                problems.append(f"delay {c.delay!r} s on {c.label} is not a whole number of the sender's "
                                f"steps ({unit!r} s); nearest valid: {math.floor(n) * unit!r} or "
                                f"{math.ceil(n) * unit!r}")

    order = sysd.get("order")
    if order is None:
        order = derive_order([c.name for c in components], connections)
    else:
        unknown = [o for o in order if o not in by_name]
        missing = [c.name for c in components if c.name not in order]
        if unknown:
            problems.append(f"system.order names unknown instances: {', '.join(unknown)}")
        if missing:
            problems.append(f"system.order misses instances: {', '.join(missing)}")
        repeated = sorted({o for o in order if order.count(o) > 1})
        if repeated:
            problems.append(f"system.order names instances more than once: {', '.join(repeated)}")

    inserted: tuple[str, ...] = ()
    if via == "fmu" and not problems:
        channel_fmu = (fmu_dir / channel.get("fmu", "Channel.fmu")).resolve()
        components, connections, order, inserted = insert_channels(
            components, connections, list(order), coupling, channel_fmu, channel_settings, problems)
        by_name = {c.name: c for c in components}

    signals = {}
    for name, terms in data.get("signals", {}).items():
        signals[name] = {}
        for ref, coef in terms.items():
            parts = _split(problems, f"signals.{name}", ref)
            if parts and parts[0] not in by_name:
                problems.append(f"signals.{name}: unknown instance '{parts[0]}' in '{ref}'")
            signals[name][ref] = _number(problems, f"signals.{name}.{ref}", coef, 0.0)

    record = tuple(data.get("record", {}).get("variables", []))
    every = data.get("record", {}).get("every", 1)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        problems.append(f"record.every = {every!r}: expected a whole number >= 1 of steps")
        every = 1
    for ref in record:
        parts = _split(problems, "record.variables", ref)
        if parts and parts[0] not in by_name:
            problems.append(f"record.variables: unknown instance '{parts[0]}' in '{ref}'")

    mraw = data.get("metrics", {})
    for name in mraw.get("signals", []):
        if name not in signals:
            problems.append(f"metrics.signals: '{name}' is not a signal defined in [signals]")
    windows = []
    for w in mraw.get("windows", []):
        if not (isinstance(w, list) and len(w) == 2 and all(isinstance(v, (int, float)) for v in w) and w[1] > w[0]):
            problems.append(f"metrics.windows: {w!r} is not a window [t0, t1] with t1 > t0")
        else:
            windows.append((float(w[0]), float(w[1])))
    metrics = MetricsSpec(tuple(mraw.get("signals", [])),
                          {k: _number(problems, f"metrics.bands.{k}", v, 0.0, positive=True)
                           for k, v in mraw.get("bands", {}).items()},
                          _number(problems, "metrics.final_window", mraw.get("final_window"), 0.5, positive=True),
                          tuple(windows))
    div = data.get("divergence", {})
    limit = _number(problems, "divergence.limit", div.get("limit"), math.inf, positive=True) \
        if "limit" in div else math.inf
    limits = {k: _number(problems, f"divergence.limits.{k}", v, math.inf, positive=True)
              for k, v in div.get("limits", {}).items()}
    for plot in data.get("plot", []):
        for name in plot.get("signals", []):
            if name not in signals and name not in record:
                problems.append(f"plot '{plot.get('title', '')}': '{name}' is neither a signal nor a recorded variable")
    system = System(
        source=sysd.get("source", ""), description=sysd.get("description", ""),
        components=tuple(components), connections=tuple(connections), coupling=coupling, order=tuple(order),
        start_time=start_time, stop_time=stop_time, step=step, channel=delays, record=record,
        record_every=every, signals=signals,
        metrics=metrics, divergence_limit=limit, divergence_limits=limits,
        plots=tuple(data.get("plot", [])), labels=dict(data.get("labels", {})),
        delays_via=via, channel_fmus=inserted,
    )
    if check is not None:
        problems += check(system)
    if problems:
        raise InvalidSystem(problems)
    return system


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


def configure(scenario: str | None = None, case: int | None = None, controller: str | None = None,
              placement: str | None = None, step: float | None = None, controller_step: float | None = None,
              delay: float | None = None, delay_fwd: float | None = None, delay_bwd: float | None = None,
              coupling: str | None = None, t_end: float | None = None, fmu_dir: str | None = None,
              sets: tuple[str, ...] = (), windows: tuple[str, ...] = (), record_every: int | None = None,
              check=None, channel_fmus: bool = False) -> System:
    """The System of a scenario file (or of the shipped `case{N}.toml`, or of an SSP system)
    with overrides applied.

    Each keyword maps to one flag of `teleop run`; `sets` are "instance.variable=value" start
    values, the value read as a TOML literal (a bare word is a string); `windows` are extra
    metric windows "T0:T1" (the interval (T0, T1]); `channel_fmus` carries the delays in
    Channel FMUs instead of the master's connections. `check` as in build_system; every
    problem is reported in one InvalidSystem.
    """
    if scenario is None:
        if case is None:
            raise InvalidSystem(["give a scenario file or --case N"])
        scenario = f"case{case}"
    path = resolve_scenario_path(scenario)
    problems: list[str] = []
    from orchestrator.ssp import is_ssp
    ssp = is_ssp(path)
    if ssp:
        from orchestrator.ssp import load_ssp
        data, problems = load_ssp(path)
        given = {"--case": case, "--controller": controller, "--placement": placement, "--delay": delay,
                 "--delay-fwd": delay_fwd, "--delay-bwd": delay_bwd, "--fmu-dir": fmu_dir,
                 "--channel-fmus": channel_fmus or None}
        for flag, value in given.items():
            if value is not None:
                problems.append(f"{flag} {value!r}: applies to scenario files, not to the SSP system {path} (its FMUs "
                                "are in the SSP and its delays in Channel FMUs: change them with "
                                "--set INSTANCE.VARIABLE=VALUE, e.g. --set channel_fwd.delay=0.002)")
        controller = placement = delay = delay_fwd = delay_bwd = None   # reported above, not applied
    else:
        data = load_file(path)
        if channel_fmus:
            data = set_dotted(data, "channel.via", "fmu")
    if fmu_dir is not None and not ssp:
        data = set_dotted(data, "system.fmu_dir", str(Path(fmu_dir).resolve()))
    for key, value in (("step", step), ("coupling", coupling), ("stop_time", t_end)):
        if value is not None:
            data = set_dotted(data, f"system.{key}", value)
    if ssp:
        from orchestrator.ssp import resolve_step_hints
        data = resolve_step_hints(data, problems)   # osp:StepSizeHint [s] -> steps of the (final) base step
    if delay is not None and (delay_fwd is not None or delay_bwd is not None):
        problems.append("give either --delay or --delay-fwd/--delay-bwd, not both")
    for key, value in (("forward", delay if delay is not None else delay_fwd),
                       ("backward", delay if delay is not None else delay_bwd)):
        if value is not None:
            data = set_dotted(data, f"channel.{key}", value)
    for choice, option in (("controller", controller),):
        options = data.get("choices", {}).get(choice, {})
        if option is None:
            current = Path(str(data.get("components", {}).get(choice, {}).get("fmu", ""))).name
            option = next((k for k, v in options.items() if Path(v).name == current), None)
        elif option not in options:
            problems.append(f"{choice} = {option!r}: expected one of {', '.join(options) or '(no choices)'}")
            continue
        if option is not None:
            data = set_dotted(data, f"components.{choice}.fmu", options[option])
            data = set_dotted(data, f"labels.{choice}", option)
    if placement is not None:
        if placement not in SITES:
            problems.append(f"placement = {placement!r}: expected one of {', '.join(SITES)}")
        else:
            data = set_dotted(data, "components.controller.site", placement)
    if controller_step is not None:
        base = data.get("system", {}).get("step", 1e-3)
        n = whole_multiple(controller_step, base) if controller_step > 0 else None
        if n is None or n < 1:
            r = controller_step / base
            problems.append(f"controller_step = {controller_step!r}: expected a whole multiple of the step "
                            f"{base!r} s; nearest valid: {max(1, math.floor(r)) * base!r} or "
                            f"{max(1, math.ceil(r)) * base!r}")
        else:
            data = set_dotted(data, "components.controller.steps", n)
    for item in sets:
        ref, eq, text = item.partition("=")
        inst, dot, var = ref.partition(".")
        if not (eq and dot and inst and var):
            problems.append(f"--set {item!r}: expected instance.variable=value")
            continue
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        data = set_dotted(data, f"components.{inst}.start.{var}", value)
    if record_every is not None:
        data = set_dotted(data, "record.every", record_every)
    extra = []
    for item in windows:
        try:
            a, b = (float(v) for v in item.split(":"))
            extra.append([a, b])
        except ValueError:
            problems.append(f"--window {item!r}: expected T0:T1 in seconds, e.g. 2:4.5")
    if extra:
        data = set_dotted(data, "metrics.windows", list(data.get("metrics", {}).get("windows", [])) + extra)
    if ssp:
        for key, what, flag in (("step", "step size (osp:FixedStepAlgorithm baseStepSize)", "--step"),
                                ("stop_time", "stop time (DefaultExperiment stopTime)", "--t-end")):
            if key not in data["system"]:
                problems.append(f"{path}: the SSP gives no {what}: give {flag}")
    return build_system(data, check, problems)

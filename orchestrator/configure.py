"""A System from a file (TOML system file or SSP) with the command line's overrides applied.

Every keyword of `configure` is one flag of `run` / `validate`; every problem, of the file, of
the overrides and of the variables against the FMUs, is reported in one InvalidSystem.
"""
from __future__ import annotations

from pathlib import Path

from orchestrator.checks import build_system, variable_problems
from orchestrator.scenario import literal, load_file, set_dotted
from orchestrator.ssp import is_ssp, load_ssp, resolve_step_hints
from orchestrator.system import InvalidSystem, System, nearest


def load(path: Path) -> tuple[dict, list[str], bool]:
    """(data, problems, is_ssp) of a system file or an SSP system."""
    path = Path(path)
    if is_ssp(path):
        data, problems = load_ssp(path)
        return data, problems, True
    return load_file(path), [], False


def parse_sets(items, data: dict, problems: list[str]) -> list[tuple[str, str, object]]:
    """"instance.variable=value" items as (instance, variable, value); the value is a TOML
    literal (a bare word is a string)."""
    out = []
    instances = data.get("components", {})
    for item in items:
        ref, eq, text = item.partition("=")
        inst, dot, var = ref.partition(".")
        if not (eq and dot and inst and var):
            problems.append(f"--set {item!r}: expected instance.variable=value")
        elif inst not in instances:
            problems.append(f"--set {item!r}: unknown instance '{inst}'{nearest(inst, instances, 'instances')}")
        else:
            out.append((inst, var, literal(text)))
    return out


def parse_events(items, problems: list[str]) -> list[dict]:
    """"TIME[+DURATION]:instance.variable=value" items as [[events]] tables (the value a TOML
    literal, a bare word a string); the tables are checked with the system's own."""
    out = []
    for item in items:
        when, colon, change = item.partition(":")
        time, plus, duration = when.partition("+")
        ref, eq, text = change.partition("=")
        try:
            event = {"time": float(time), "set": ref, "value": literal(text)}
            if plus:
                event["duration"] = float(duration)
        except ValueError:
            event = None
        if not (colon and eq and ref) or event is None:
            problems.append(f"--event {item!r}: expected TIME[+DURATION]:INSTANCE.VARIABLE=VALUE, e.g. "
                            "5:environment.k=40000 or 2+0.2:controller.f_e=0")
        else:
            out.append(event)
    return out


def apply_overrides(data: dict, problems: list[str], ssp: bool = False, step: float | None = None,
                    t_end: float | None = None, coupling: str | None = None, delay: float | None = None,
                    delay_fwd: float | None = None, delay_bwd: float | None = None, fmu_dir: str | None = None,
                    sets: tuple[str, ...] = (), windows: tuple[str, ...] = (), record_every: int | None = None,
                    channel_fmus: bool = False, channel: tuple[str, ...] = (), horizon: float | None = None,
                    events: tuple[str, ...] = ()) -> dict:
    """`data` with the overrides; problems are appended to `problems`."""
    source = data.get("system", {}).get("source", "")
    if ssp:
        given = {"--delay": delay, "--delay-fwd": delay_fwd, "--delay-bwd": delay_bwd, "--fmu-dir": fmu_dir,
                 "--channel-fmus": channel_fmus or None, "--channel": channel or None}
        for flag, value in given.items():
            if value is not None:
                problems.append(f"{flag} {value!r}: applies to scenario files, not to the SSP system {source} (its "
                                "FMUs are in the SSP and its delays in Channel FMUs: change them with "
                                "--set INSTANCE.VARIABLE=VALUE, e.g. --set channel_fwd.delay=0.002)")
        delay = delay_fwd = delay_bwd = fmu_dir = None
        channel, channel_fmus = (), False
    if channel_fmus:
        data = set_dotted(data, "channel.via", "fmu")
    if fmu_dir is not None:
        data = set_dotted(data, "system.fmu_dir", str(Path(fmu_dir).resolve()))
    for key, value in (("step", step), ("coupling", coupling), ("stop_time", t_end), ("horizon", horizon)):
        if value is not None:
            data = set_dotted(data, f"system.{key}", value)
    if ssp:
        data = resolve_step_hints(data, problems)   # osp:StepSizeHint [s] -> steps of the (final) base step
    if delay is not None and (delay_fwd is not None or delay_bwd is not None):
        problems.append("give either --delay or --delay-fwd/--delay-bwd, not both")
    for key, value in (("forward", delay if delay is not None else delay_fwd),
                       ("backward", delay if delay is not None else delay_bwd)):
        if value is not None:
            data = set_dotted(data, f"channel.{key}", value)
    for item in channel:
        key, eq, text = item.partition("=")
        if not (eq and key):
            problems.append(f"--channel {item!r}: expected KEY=VALUE, e.g. jitter=0.01")
        else:
            data = set_dotted(data, f"channel.{key}", literal(text))
    for inst, var, value in parse_sets(sets, data, problems):
        data = set_dotted(data, f"components.{inst}.start.{var}", value)
    added = parse_events(events, problems)
    if added:
        data = {**data, "events": list(data.get("events", [])) + added}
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
                problems.append(f"{source}: the SSP gives no {what}: give {flag}")
    return data


def finish(data: dict, problems: list[str], check: bool = True) -> System:
    """The System of `data`; structural problems and (unless check=False) the variables
    against the FMUs, all reported together."""
    return build_system(data, problems, variable_problems if check else None)


def configure(path, check: bool = True, **overrides) -> System:
    """The System of a system file or SSP system with the overrides of `apply_overrides`."""
    data, problems, ssp = load(Path(path))
    data = apply_overrides(data, problems, ssp=ssp, **overrides)
    return finish(data, problems, check)

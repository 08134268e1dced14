"""Delays carried by Channel FMUs instead of the master's connection delays.

With `[channel] via = "fmu"` (`teleop run --channel-fmus`, and always in an exported SSP) every
connection with a delay D > 0 is replaced by sender -> Channel FMU -> receiver: the Channel's
lane i carries the signal with its `delay` parameter set to D, and both new links have no
delay. Links of the same direction and delay share a Channel (up to its number of lanes) when
one place in the order suits them all.

Why the result is the same, exactly. With lag L = D / h, the master's connection delay gives
the receiver in round k the sender's output of row k + f - L, where f = 1 if (Gauss-Seidel)
the sender comes before the receiver in the order, else 0; rows before t0 hold the sender's
initial output (master.py). A Channel runs at the base step and is placed right after its
(last) sender, and before its receivers that come after their senders:
  gauss-seidel  it reads its sender fresh, so the input it is given for the step [t_k, t_k+h]
                is the sender's value at t_k+1; `input_at_step_end = true` stamps it so, and
                its output after that step is the input of L steps back. The receiver reads
                the Channel with the same f as it read the sender: row k + f - L.
  jacobi        every link adds one step, and there are two links instead of one; the Channel
                stamps its input with the step's start (`input_at_step_end = false`, FMI's own
                meaning), so its output at t_k+1 is the sender's value at t_k+1-L: the extra
                link is absorbed and the receiver reads row k - L.
Initialization runs in the order: the Channel comes after its sender, so it starts from the
sender's initial output, and a receiver sees the Channel initialized exactly when it would
have seen the sender initialized. Hence for D >= h (every delay here is a whole number >= 1 of
steps): Channel FMUs == connection delays, under both couplings, multi-rate included
(tests/test_channel.py). Jacobi importers (libcosim, ecos, fmpy.ssp) run an exported Channel
as our Jacobi master does.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

CHANNEL_SETTINGS = ("jitter", "loss", "seed")
DIRECTIONS = {("local", "remote"): "fwd", ("remote", "local"): "bwd"}


@dataclass
class _Group:
    name: str
    site: str
    delay: float
    links: list = field(default_factory=list)
    slot: int = -1                    # placed right after order[slot]
    before: int = math.inf            # must come before this position (receivers after their senders)


def channel_lanes(path: Path) -> list[str]:
    """The Channel FMU's input lanes u1..uN (its outputs are y1..yN)."""
    from orchestrator.fmu import describe
    variables = describe(path)
    lanes = sorted((int(m.group(1)), name) for name in variables
                   if (m := re.fullmatch(r"u(\d+)", name)) and variables[name].causality == "input")
    return [name for _, name in lanes if variables.get("y" + name[1:]) is not None]


def insert_channels(components: list, connections: list, order: list[str], coupling: str, channel_fmu: Path,
                    settings: dict, problems: list[str]):
    """(components, connections, order, channel names) with a Channel FMU on every delayed link;
    `components` and `connections` are orchestrator.scenario's records."""
    from orchestrator.scenario import Component, Connection
    delayed = [c for c in connections if c.delay > 0]
    if not delayed:
        return components, connections, order, ()
    if not channel_fmu.is_file():
        problems.append(f"channel.fmu: Channel FMU {channel_fmu} does not exist (build the FMUs with `make fmus`)")
        return components, connections, order, ()
    try:
        lanes = channel_lanes(channel_fmu)
    except Exception as err:  # fmpy raises various types for unreadable archives
        problems.append(f"channel.fmu: cannot read {channel_fmu}: {err}")
        return components, connections, order, ()
    if not lanes:
        problems.append(f"channel.fmu: {channel_fmu} has no lanes (inputs u1..uN with outputs y1..yN): "
                        "expected the Channel FMU")
        return components, connections, order, ()
    position = {name: i for i, name in enumerate(order)}
    site = {c.name: c.site for c in components}
    taken = {c.name for c in components}
    groups: list[_Group] = []
    keyed: dict[tuple, list[_Group]] = {}
    for link in sorted(delayed, key=lambda c: (position[c.source], position[c.target], c.label)):
        p_s, p_r = position[link.source], position[link.target]
        key = (site[link.source], site[link.target], link.delay)
        bound = p_r if p_s < p_r else math.inf
        fits = [g for g in keyed.get(key, []) if len(g.links) < len(lanes) and max(g.slot, p_s) < min(g.before, bound)]
        group = fits[0] if fits else None
        if group is None:
            base = "channel_" + DIRECTIONS.get(key[:2], "link")
            name, n = base, 1
            while name in taken:
                n += 1
                name = f"{base}_{n}"
            taken.add(name)
            group = _Group(name, site[link.target], link.delay)
            groups.append(group)
            keyed.setdefault(key, []).append(group)
        group.links.append(link)
        group.slot, group.before = max(group.slot, p_s), min(group.before, bound)

    replaced = {id(link) for g in groups for link in g.links}
    new_connections = [c for c in connections if id(c) not in replaced]
    new_components = list(components)
    for g in groups:
        start = {"delay": g.delay, "input_at_step_end": coupling == "gauss-seidel",
                 **{k: settings[k] for k in CHANNEL_SETTINGS}}
        for lane, link in zip(lanes, g.links):
            out = "y" + lane[1:]
            new_connections.append(Connection(link.source, link.output, g.name, lane, 0.0))
            new_connections.append(Connection(g.name, out, link.target, link.input, 0.0))
        start.update({lane: 0.0 for lane in lanes[len(g.links):]})   # spare lanes carry nothing
        new_components.append(Component(g.name, channel_fmu, g.site, 1, start))
    new_order = []
    for i, name in enumerate(order):
        new_order.append(name)
        new_order += [g.name for g in groups if g.slot == i]
    return new_components, new_connections, new_order, tuple(g.name for g in groups)


def check_settings(channel: dict, via: str, problems: list[str], number) -> dict:
    """jitter [s] >= 0, loss in [0, 1), seed a whole number; only meaningful with Channel FMUs."""
    settings = {"jitter": number(problems, "channel.jitter", channel.get("jitter"), 0.0, nonnegative=True),
                "loss": number(problems, "channel.loss", channel.get("loss"), 0.0, nonnegative=True)}
    if not settings["loss"] < 1.0:
        problems.append(f"channel.loss = {settings['loss']!r}: expected a probability in [0, 1)")
    seed = channel.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        problems.append(f"channel.seed = {seed!r}: expected a whole number")
        seed = 0
    settings["seed"] = seed
    if via != "fmu" and (settings["jitter"] > 0 or settings["loss"] > 0):
        problems.append(f"channel.jitter = {settings['jitter']!r}, channel.loss = {settings['loss']!r}: jitter and "
                        "packet loss need Channel FMUs (channel.via = \"fmu\", `--channel-fmus`)")
    return settings

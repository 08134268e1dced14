"""Exogenous signal profiles s(t) with their exact time derivatives s'(t).

Used for the operator's and the environment's exogenous forces f_rh(t), f_re(t) and for the
disturbance torques d_m(t), d_s(t). A profile is described by a flat `ProfileSpec` (so that an
FMU can expose it as plain parameters) and turned into a callable `Profile` by `make_profile`,
which validates every field the chosen kind uses.

Kinds (T = time, all angles in rad):
    constant        s = offset
    step            s = offset (t < t1),  offset + amplitude (t >= t1)
    sine            s = offset + amplitude sin(omega t + phase)
    raised_cosine   s = offset + amplitude (1 - cos(omega t))        Case II: f_rh = 50 - 50 cos(pi t)
    piecewise_sine  s = offset + {0 (t <= t1); amplitude sin(omega t) (t1 < t <= t2);
                                  amplitude (t > t2)}                 Case II disturbances
    chirp           s = offset + amplitude sin(phi(t)), linear sweep from omega to omega_end over
                    [0, duration] (phi' = omega + (omega_end - omega) t / duration), then holds
                    the final frequency
    multisine       s = offset + amplitude / sqrt(count) * sum_k sin(w_k t + p_k), count (at
                    most MAX_COMPONENTS) log-spaced frequencies w_k from omega to omega_end
                    (snapped to harmonics of 2 pi / base_period when base_period > 0, for
                    leakage-free DFTs; at most MAX_HARMONIC), phases
                    p_k = -pi k (k + 1) / count (Schroeder's formula; it minimises the crest
                    factor only on a harmonic grid, not on these log-spaced frequencies)
    table           piecewise-linear interpolation of (time, value) rows read from a CSV file
                    (a regular file of at most MAX_TABLE_BYTES);
                    s' is the slope of the current segment; constant outside the table
"""
from __future__ import annotations

import csv
import math
import os
import stat
from dataclasses import dataclass, field, fields
from typing import Callable

# bounds on the work a parameter can ask for: every value of a multisine sums `count` sines,
# and a table is read whole at initialisation
MAX_COMPONENTS = 1000
MAX_TABLE_BYTES = 16 * 2 ** 20
MAX_HARMONIC = 10 ** 12   # harmonic numbers stay exact integers in a float

PROFILE_KINDS = (
    "constant", "step", "sine", "raised_cosine", "piecewise_sine", "chirp", "multisine", "table",
)


def _meta(unit: str, description: str) -> dict:
    return {"unit": unit, "description": description}


@dataclass(frozen=True)
class ProfileSpec:
    """Flat description of a profile; field names become FMU parameter names after a prefix."""

    # in an FMU an Integer: the kinds valued 1, 2, ... in the order of PROFILE_KINDS
    profile: str = field(default="constant", metadata={**_meta("", "profile kind"),
                                                       "choices": ("ProfileKind", PROFILE_KINDS)})
    # "signal": the unit of the profiled signal (N for a force, N.m for a torque), set by the user
    offset: float = field(default=0.0, metadata=_meta("signal", "constant offset, added to every profile kind"))
    amplitude: float = field(default=0.0, metadata=_meta("signal", "amplitude (step height for step)"))
    omega: float = field(default=0.0, metadata=_meta("rad/s", "angular frequency (start frequency for chirp/multisine)"))
    omega_end: float = field(default=0.0, metadata=_meta("rad/s", "final angular frequency of chirp/multisine"))
    phase: float = field(default=0.0, metadata=_meta("rad", "phase of sine"))
    t1: float = field(default=0.0, metadata=_meta("s", "switch time of step / start of piecewise_sine's sine"))
    t2: float = field(default=0.0, metadata=_meta("s", "end of piecewise_sine's sine (then constant amplitude)"))
    duration: float = field(default=1.0, metadata=_meta("s", "sweep duration of chirp"))
    count: int = field(default=1, metadata=_meta("", "number of multisine components"))
    base_period: float = field(default=0.0, metadata=_meta(
        "s", "multisine: if > 0, frequencies snap to distinct harmonics of 2 pi / base_period (leakage-free DFT)"))
    table: str = field(default="", metadata=_meta("", "CSV file (columns time, value) for the table profile"))


SPEC_FIELDS = tuple(f.name for f in fields(ProfileSpec))


class ProfileError(ValueError):
    """A profile field with a value the chosen kind cannot use."""


@dataclass(frozen=True)
class Profile:
    """s(t) and its exact derivative s'(t)."""

    kind: str
    value: Callable[[float], float]
    derivative: Callable[[float], float]


def _require(ok: bool, name: str, value, allowed: str) -> None:
    if not ok:
        raise ProfileError(f"{name} = {value!r}: expected {allowed}")


def _finite(spec: ProfileSpec, *names: str) -> None:
    for name in names:
        value = getattr(spec, name)
        _require(isinstance(value, (int, float)) and math.isfinite(value), name, value, "a finite number")


def make_profile(spec: ProfileSpec, prefix: str = "") -> Profile:
    """Build the profile described by `spec`; errors name the field as `prefix + field`."""
    try:
        return _build(spec)
    except ProfileError as err:
        raise ProfileError(prefix + str(err)) from None


def _build(spec: ProfileSpec) -> Profile:
    kind = spec.profile
    _require(kind in PROFILE_KINDS, "profile", kind, "one of " + ", ".join(PROFILE_KINDS))
    _finite(spec, "offset", "amplitude", "omega", "omega_end", "phase", "t1", "t2", "duration")
    c, a, w = spec.offset, spec.amplitude, spec.omega

    if kind == "constant":
        return Profile(kind, lambda t: c, lambda t: 0.0)
    if kind == "step":
        return Profile(kind, lambda t: c + (a if t >= spec.t1 else 0.0), lambda t: 0.0)
    if kind == "sine":
        p = spec.phase
        return Profile(kind, lambda t: c + a * math.sin(w * t + p), lambda t: a * w * math.cos(w * t + p))
    if kind == "raised_cosine":
        return Profile(kind, lambda t: c + a * (1.0 - math.cos(w * t)), lambda t: a * w * math.sin(w * t))
    if kind == "piecewise_sine":
        _require(spec.t2 >= spec.t1, "t2", spec.t2, f"t2 >= t1 = {spec.t1}")
        t1, t2 = spec.t1, spec.t2

        def value(t: float) -> float:
            if t <= t1:
                return c
            return c + (a * math.sin(w * t) if t <= t2 else a)

        def derivative(t: float) -> float:
            return a * w * math.cos(w * t) if t1 < t <= t2 else 0.0

        return Profile(kind, value, derivative)
    if kind == "chirp":
        _require(spec.duration > 0, "duration", spec.duration, "a positive sweep duration")
        return _chirp(c, a, w, spec.omega_end, spec.duration)
    if kind == "multisine":
        _require(isinstance(spec.count, int) and 1 <= spec.count <= MAX_COMPONENTS, "count", spec.count,
                 f"an integer from 1 to {MAX_COMPONENTS}")
        _require(w > 0 and spec.omega_end >= w, "omega", w, "0 < omega <= omega_end")
        _require(math.isfinite(spec.base_period) and spec.base_period >= 0, "base_period", spec.base_period,
                 "a period >= 0 s (0: no snapping)")
        _require(spec.base_period * spec.omega_end / (2 * math.pi) <= MAX_HARMONIC, "omega_end", spec.omega_end,
                 f"at most harmonic {MAX_HARMONIC} of 2 pi / base_period")
        return _multisine(c, a, multisine_frequencies(w, spec.omega_end, spec.count, spec.base_period))
    return _table(spec.table, c)


def _chirp(c: float, a: float, w0: float, w1: float, duration: float) -> Profile:
    rate = (w1 - w0) / duration

    def phase_and_freq(t: float) -> tuple[float, float]:
        if t <= duration:
            return w0 * t + 0.5 * rate * t * t, w0 + rate * t
        return w0 * duration + 0.5 * rate * duration ** 2 + w1 * (t - duration), w1

    def value(t: float) -> float:
        return c + a * math.sin(phase_and_freq(t)[0])

    def derivative(t: float) -> float:
        phi, freq = phase_and_freq(t)
        return a * freq * math.cos(phi)

    return Profile("chirp", value, derivative)


def multisine_frequencies(w0: float, w1: float, count: int, base_period: float = 0.0) -> list[float]:
    """The angular frequencies of a multisine: log-spaced from w0 to w1; with base_period > 0
    each is moved to the nearest harmonic of 2 pi / base_period, keeping them distinct."""
    freqs = [w0] if count == 1 else [w0 * (w1 / w0) ** (k / (count - 1)) for k in range(count)]
    if base_period > 0:
        w_base = 2 * math.pi / base_period
        harmonics: list[int] = []
        for f in freqs:
            h = max(1, round(f / w_base))
            while harmonics and h <= harmonics[-1]:
                h += 1
            harmonics.append(h)
        freqs = [h * w_base for h in harmonics]
    return freqs


def _multisine(c: float, a: float, freqs: list[float]) -> Profile:
    count = len(freqs)
    phases = [-math.pi * k * (k + 1) / count for k in range(count)]  # Schroeder's formula (see docstring)
    gain = a / math.sqrt(count)
    terms = list(zip(freqs, phases))

    def value(t: float) -> float:
        return c + gain * sum(math.sin(wk * t + pk) for wk, pk in terms)

    def derivative(t: float) -> float:
        return gain * sum(wk * math.cos(wk * t + pk) for wk, pk in terms)

    return Profile("multisine", value, derivative)


def read_table(path: str) -> tuple[list[float], list[float]]:
    """Rows (time, value) of a CSV file; a first row that is not numeric is a header."""
    _require(bool(path), "table", path, "the path of a CSV file with columns time, value")
    try:
        info = os.stat(path)
        # a device or a pipe (/dev/zero, a FIFO) would be read without end or block the open
        _require(stat.S_ISREG(info.st_mode), "table", path, "a regular file (not a device, pipe or folder)")
        _require(info.st_size <= MAX_TABLE_BYTES, "table", path,
                 f"a file of at most {MAX_TABLE_BYTES // 2 ** 20} MiB (it has {info.st_size} bytes)")
        with open(path, newline="") as handle:
            rows = [row for row in csv.reader(handle) if row and not row[0].lstrip().startswith("#")]
    except OSError as err:
        raise ProfileError(f"table = {path!r}: cannot read the file ({err.strerror})") from None
    times, values = [], []
    for number, row in enumerate(rows, start=1):
        try:
            t, v = float(row[0]), float(row[1])
        except (ValueError, IndexError):
            if number == 1:
                continue  # header
            raise ProfileError(f"table = {path!r}: row {number} is not 'time, value': {row!r}") from None
        times.append(t)
        values.append(v)
    _require(len(times) >= 1, "table", path, "a CSV file with at least one (time, value) row")
    _require(all(b > a for a, b in zip(times, times[1:])), "table", path, "strictly increasing times")
    _require(all(math.isfinite(v) for v in times + values), "table", path, "finite times and values")
    return times, values


def _table(path: str, c: float) -> Profile:
    import bisect

    times, values = read_table(path)

    def segment(t: float) -> int:
        return min(max(bisect.bisect_right(times, t) - 1, 0), len(times) - 2)

    if len(times) == 1:
        return Profile("table", lambda t: c + values[0], lambda t: 0.0)

    def slope(i: int) -> float:
        return (values[i + 1] - values[i]) / (times[i + 1] - times[i])

    def value(t: float) -> float:
        if t <= times[0]:
            return c + values[0]
        if t >= times[-1]:
            return c + values[-1]
        i = segment(t)
        return c + values[i] + slope(i) * (t - times[i])

    def derivative(t: float) -> float:
        if t < times[0] or t >= times[-1]:
            return 0.0
        return slope(segment(t))

    return Profile("table", value, derivative)

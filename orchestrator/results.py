"""Observers of a run: streaming CSV recording, derived signals, metrics and divergence.

Rows are buffered in fixed-size blocks; each full block is written to results.csv (every
`every`-th row) and folded into the metrics (every row), so memory does not grow with the run
length.

Metrics of a signal s over a window (t0, t1]; a window that starts at the start time also
includes that first sample (so the whole run does):
  rms            sqrt(mean s^2) over the communication points in the window
  max_abs        max |s|
  final_abs      mean |s| over the last `final_window` seconds of the window
  settle_time    the time after which |s| stays within its band (None if it never does:
                 |s| is outside the band at the window's end), measured from the window start
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BLOCK = 1024  # rows per block: also the granularity at which divergence stops a run


@dataclass
class _Stats:
    t0: float
    t1: float
    include_start: bool
    band: float | None
    final_from: float
    n: int = 0
    sum_sq: float = 0.0
    max_abs: float = 0.0
    final_sum: float = 0.0
    final_n: int = 0
    last_outside: float | None = None
    last_time: float | None = None
    last_inside: bool = True

    def add(self, t: np.ndarray, s: np.ndarray) -> None:
        sel = (t > self.t0) & (t <= self.t1 + 1e-12)
        if self.include_start:
            sel |= np.isclose(t, self.t0, rtol=0, atol=1e-12)
        if not sel.any():
            return
        t, s = t[sel], np.abs(s[sel])
        self.n += len(s)
        with np.errstate(over="ignore"):  # a runaway signal squares to inf: the RMS is then inf
            self.sum_sq += float(np.sum(s * s))
        self.max_abs = max(self.max_abs, float(np.max(s)))
        fin = t >= self.final_from - 1e-12
        self.final_sum += float(np.sum(s[fin]))
        self.final_n += int(fin.sum())
        if self.band is not None:
            outside = ~(s <= self.band)
            if outside.any():
                self.last_outside = float(t[outside][-1])
            self.last_inside = not outside[-1]
        self.last_time = float(t[-1])

    def result(self) -> dict:
        out = {
            "rms": math.sqrt(self.sum_sq / self.n) if self.n else None,
            "max_abs": self.max_abs if self.n else None,
            "final_abs": self.final_sum / self.final_n if self.final_n else None,
        }
        if self.band is not None:
            if not self.n or not self.last_inside:
                settle = None
            elif self.last_outside is None:
                settle = 0.0
            else:
                settle = self.last_outside - self.t0
            out["settle_time"] = settle
            out["band"] = self.band
        return out


class Recorder:
    """Observer: records chosen columns, computes signals and metrics, watches for divergence."""

    def __init__(self, columns: list[str], record: list[str], signals: dict[str, dict[str, float]],
                 metrics, start_time: float, stop_time: float, step: float,
                 limit: float = math.inf, limits: dict[str, float] | None = None, csv_path: Path | None = None,
                 every: int = 1):
        index = {name: i for i, name in enumerate(columns)}
        self.record = list(record)
        self.record_idx = np.array([index[n] for n in self.record], dtype=np.intp)
        self.signal_names = list(signals)
        # signals as one matrix over the recorded columns
        self.coef = np.zeros((len(self.record), len(self.signal_names)))
        for j, name in enumerate(self.signal_names):
            for ref, c in signals[name].items():
                self.coef[self.record.index(ref), j] = c
        self.limits = np.array([(limits or {}).get(n, limit) for n in self.record])
        self.step, self.start_time = step, start_time
        self.block = np.empty((BLOCK, 1 + len(self.record)))
        self.fill = 0
        self.rows = 0
        self.diverged_at: float | None = None
        self.diverged_signal: str | None = None
        self.stats: dict[str, dict[str, _Stats]] = {}
        windows = [("run", start_time, stop_time, True)] + [
            (f"{a:g}-{b:g}", a, b, math.isclose(a, start_time)) for a, b in metrics.windows]
        for name in metrics.signals:
            band = metrics.bands.get(name)
            self.stats[name] = {w: _Stats(a, b, inc, band, b - metrics.final_window) for w, a, b, inc in windows}
        self.every = every  # write every `every`-th row to the CSV; metrics see every row
        self.csv = None
        if csv_path is not None:
            self.csv = open(csv_path, "w")
            self.csv.write(",".join(["time"] + self.record + self.signal_names) + "\n")

    # called by the master after every round (and once with the initial outputs)
    def __call__(self, k: int, time: float, row: np.ndarray) -> bool:
        block = self.block[self.fill]
        block[0] = time
        block[1:] = row[self.record_idx]
        self.fill += 1
        if self.fill == BLOCK:
            return self.flush()
        return False

    def flush(self) -> bool:
        """Write and fold the buffered rows; True if the run diverged in them."""
        if self.fill == 0:
            return self.diverged_at is not None
        data = self.block[:self.fill]
        t, values = data[:, 0], data[:, 1:]
        bad = ~(np.abs(values) <= self.limits)  # NaN counts as bad
        stop_at = self.fill
        if self.diverged_at is None and bad.any():
            first_row = int(np.argmax(bad.any(axis=1)))
            self.diverged_at = float(t[first_row])
            self.diverged_signal = self.record[int(np.argmax(bad[first_row]))]
            stop_at = first_row + 1
        data = data[:stop_at]
        t, values = data[:, 0], data[:, 1:]
        signals = values @ self.coef if self.signal_names else np.zeros((len(t), 0))
        if self.csv is not None:
            keep = (np.arange(self.rows, self.rows + len(t)) % self.every) == 0
            np.savetxt(self.csv, np.hstack([data, signals])[keep], delimiter=",", fmt="%.17g")
        for j, name in enumerate(self.signal_names):
            for stats in self.stats.get(name, {}).values():
                stats.add(t, signals[:, j])
        self.rows += len(t)
        self.fill = 0
        return self.diverged_at is not None

    def close(self) -> None:
        self.flush()
        if self.csv is not None:
            self.csv.close()
            self.csv = None

    def metrics(self) -> dict:
        return {name: {w: s.result() for w, s in windows.items()} for name, windows in self.stats.items()}


def read_results(path: Path) -> dict[str, np.ndarray]:
    """results.csv as columns by name."""
    with open(path) as handle:
        header = handle.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}

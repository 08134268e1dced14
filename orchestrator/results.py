"""Observers of a run: streaming CSV recording, derived signals, metrics and divergence.

Rows are buffered in fixed-size blocks; each full block is written to results.csv (every
`every`-th row) and folded into the metrics (every row), so memory does not grow with the run
length. Columns keep their FMI type in the file: Reals with 17 significant digits, Integers
and Booleans (0/1) as whole numbers, Strings as text (CSV-quoted where needed).

Metrics of a signal s over a window (t0, t1]; a window that starts at the start time also
includes that first sample (so the whole run does):
  rms            sqrt(mean s^2) over the communication points in the window
  max_abs        max |s|
  final_abs      mean |s| over the last `final_window` seconds of the window
  settle_time    the time after which |s| stays within its band (None if it never does:
                 |s| is outside the band at the window's end), measured from the window start
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BLOCK = 1024  # rows per block: also the granularity at which divergence stops a run


@dataclass
class _Stats:
    """One signal over one window (t0, t1]. The window "run" is open-ended (t1 = inf): a run
    continued past its stop time scores all of it, and its final |e| is over the last
    final_window seconds before max(stop time, the time reached)."""
    t0: float
    t1: float
    include_start: bool
    band: float | None
    end: float                         # the final window ends here (or later, for an open window)
    final_window: float
    n: int = 0
    sum_sq: float = 0.0
    max_abs: float = 0.0
    tail_t: np.ndarray = None
    tail_s: np.ndarray = None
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
        if self.tail_t is not None:
            t_all, s_all = np.concatenate([self.tail_t, t]), np.concatenate([self.tail_s, s])
        else:
            t_all, s_all = t, s
        keep = t_all >= t_all[-1] - self.final_window - 1e-12   # what a final window can still need
        self.tail_t, self.tail_s = t_all[keep], s_all[keep]
        if self.band is not None:
            outside = ~(s <= self.band)
            if outside.any():
                self.last_outside = float(t[outside][-1])
            self.last_inside = not outside[-1]
        self.last_time = float(t[-1])

    def _final(self) -> float | None:
        if self.tail_t is None:
            return None
        end = max(self.end, self.last_time) if math.isinf(self.t1) else self.end
        sel = self.tail_t >= end - self.final_window - 1e-12
        return float(np.mean(self.tail_s[sel])) if sel.any() else None

    def result(self) -> dict:
        out = {
            "rms": math.sqrt(self.sum_sq / self.n) if self.n else None,
            "max_abs": self.max_abs if self.n else None,
            "final_abs": self._final(),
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
                 every: int = 1, kinds: dict[str, str] | None = None, strings=None, keep: tuple[str, ...] = ()):
        index = {name: i for i, name in enumerate(columns)}
        self.record = list(record)
        kinds = kinds or {}
        self.kinds = [kinds.get(n, "Real") for n in self.record]
        self.strings = strings   # StringTable for String columns (orchestrator.fmu)
        self.record_idx = np.array([index[n] for n in self.record], dtype=np.intp)
        self.signal_names = list(signals)
        # signals as one matrix over the recorded columns
        self.coef = np.zeros((len(self.record), len(self.signal_names)))
        for j, name in enumerate(self.signal_names):
            for ref, c in signals[name].items():
                self.coef[self.record.index(ref), j] = c
        # the global limit bounds Reals only (a counter or a text index may be large)
        self.limits = np.array([(limits or {}).get(n, limit if kind == "Real" else math.inf)
                                for n, kind in zip(self.record, self.kinds)])
        self.fmt = ["%.17g"] + ["%.17g" if kind == "Real" else "%d" for kind in self.kinds] + \
            ["%.17g"] * len(signals)
        self.text_columns = [1 + i for i, kind in enumerate(self.kinds) if kind == "String"]
        # columns kept in memory for whoever watches the run (e.g. a stability verdict)
        everything = ["time"] + self.record + self.signal_names
        unknown = [k for k in keep if k not in everything]
        if unknown:
            raise ValueError(f"keep: {', '.join(unknown)} are neither recorded variables nor signals")
        self.keep = {k: everything.index(k) for k in keep}
        self._kept: list[np.ndarray] = []
        self.step, self.start_time = step, start_time
        self.block = np.empty((BLOCK, 1 + len(self.record)))
        self.fill = 0
        self.rows = 0
        self.diverged_at: float | None = None
        self.diverged_signal: str | None = None
        self.stats: dict[str, dict[str, _Stats]] = {}
        windows = [("run", start_time, math.inf, stop_time, True)] + [
            (f"{a:g}-{b:g}", a, b, b, math.isclose(a, start_time)) for a, b in metrics.windows]
        for name in metrics.signals:
            band = metrics.bands.get(name)
            self.stats[name] = {w: _Stats(a, b, inc, band, end, metrics.final_window)
                                for w, a, b, end, inc in windows}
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
            self._write(np.hstack([data, signals])[keep])
        for j, name in enumerate(self.signal_names):
            for stats in self.stats.get(name, {}).values():
                stats.add(t, signals[:, j])
        if self.keep:
            self._kept.append(np.hstack([data, signals])[:, list(self.keep.values())])
        self.rows += len(t)
        self.fill = 0
        return self.diverged_at is not None

    def _write(self, rows: np.ndarray) -> None:
        if not self.text_columns:
            # the block in one formatting operation: np.savetxt's text, without its loop per row
            line = ",".join(self.fmt) + "\n"
            self.csv.write((line * len(rows)) % tuple(rows.ravel().tolist()))
            return
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        for row in rows:
            writer.writerow([self.strings.text(v) if j in self.text_columns else fmt % v
                             for j, (fmt, v) in enumerate(zip(self.fmt, row))])
        self.csv.write(buffer.getvalue())

    def close(self) -> None:
        self.flush()
        if self.csv is not None:
            self.csv.close()
            self.csv = None

    def kept(self) -> dict[str, np.ndarray]:
        """The kept columns of every row folded so far."""
        table = np.vstack(self._kept) if self._kept else np.zeros((0, len(self.keep)))
        return {name: table[:, i] for i, name in enumerate(self.keep)}

    def metrics(self) -> dict:
        return {name: {w: s.result() for w, s in windows.items()} for name, windows in self.stats.items()}


def read_results(path: Path) -> dict[str, np.ndarray]:
    """results.csv as columns by name: numbers as float arrays, text columns as str arrays."""
    with open(path, newline="") as handle:
        header = next(csv.reader(handle))
        try:
            data = np.loadtxt(handle, delimiter=",", ndmin=2)
            return {name: data[:, i] for i, name in enumerate(header)}
        except ValueError:   # a text column
            handle.seek(0)
            rows = list(csv.reader(handle))[1:]
    columns = {}
    for i, name in enumerate(header):
        cells = [r[i] for r in rows]
        try:
            columns[name] = np.array([float(c) for c in cells])
        except ValueError:
            columns[name] = np.array(cells, dtype=str)
    return columns

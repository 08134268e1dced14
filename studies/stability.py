"""A stability verdict for one run that is right, not just "no NaN".

The loop is driven by exogenous inputs that are constant or periodic with period P once the
disturbances have settled (Case I: constant; Case II: f_rh = 50 - 50 cos(pi t), P = 2 s, and
constant disturbances after 4.5 s). A stable loop then settles to a steady state with the
same period: e(t) - e(t - P) -> 0. An unstable one either blows up, or - because the plants
are nonlinear - ends in a bounded limit cycle at its own frequency, or keeps an oscillation
that no longer decays. So, for each error e in {e_P, e_F}, with its signal scale (max |x_m|,
max |f_h|) and over the last `window` periods of the run:

  diverged     the run blew up: non-finite, beyond the scenario's limits, or a plant discarded
               its step                                                        -> unstable
  periodic     rho = RMS(e(t) - e(t - P)) <= TOLERANCE * scale: the error repeats with the
               forcing (or is constant): what remains is a steady state
  growing      the RMS of e over the last period > GROWTH x over the period before
               (and above the noise floor FLOOR * scale)                       -> unstable
A run is stable when it did not diverge, neither error grows, and both are periodic. The test
assumes the transient has died out before the last three periods: a run much shorter than the
sweep's default stop time (8 s Case I, 12 s Case II) can take a slowly settling controller for
an oscillating one.
Thresholds: TOLERANCE = 1 % (a limit cycle smaller than 1 % of the motion or force it
disturbs is not told apart from a slowly decaying transient), GROWTH = 1.5, FLOOR = 1e-4.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TOLERANCE = 0.01
GROWTH = 1.5
FLOOR = 1e-4
WINDOW_PERIODS = 2


@dataclass(frozen=True)
class Stability:
    stable: bool
    reason: str               # "settled", "diverged", "oscillating e_P", "growing e_F", ...
    rho: dict                 # signal -> rho / scale
    growth: dict              # signal -> RMS(last period) / RMS(period before)


def classify(t: np.ndarray, errors: dict[str, np.ndarray], scales: dict[str, float], diverged: bool,
             period: float) -> Stability:
    if diverged:
        return Stability(False, "diverged", {}, {})
    t = np.asarray(t)
    dt = float(np.median(np.diff(t)))
    n = int(round(period / dt))
    if len(t) < (WINDOW_PERIODS + 1) * n + 1:
        raise ValueError(f"run too short for the stability test: {t[-1] - t[0]:.3g} s, need "
                         f"{(WINDOW_PERIODS + 1) * period:g} s (period {period:g} s)")
    rho, growth, reasons = {}, {}, []
    last = t >= t[-1] - WINDOW_PERIODS * period + 1e-12
    for name, e in errors.items():
        e = np.asarray(e)
        scale = scales[name]
        shifted = e[n:] - e[:-n]
        r = float(np.sqrt(np.mean(shifted[last[n:]] ** 2))) / scale
        a = float(np.sqrt(np.mean(e[-n:] ** 2)))
        b = float(np.sqrt(np.mean(e[-2 * n:-n] ** 2)))
        g = a / b if b > 0 else (math.inf if a > 0 else 1.0)
        rho[name], growth[name] = r, g
        if g > GROWTH and a > FLOOR * scale:
            reasons.append(f"growing {name}")
        elif r > TOLERANCE:
            reasons.append(f"oscillating {name}")
    return Stability(not reasons, ", ".join(reasons) or "settled", rho, growth)

"""Stability verdict of one run: does the non-periodic part of the error die out?

Once its disturbances have settled (after `settle_after`: 0 in Case I, 4.5 s in Case II) the loop
is driven by inputs that are constant or periodic with period P (Case I: constant, so any P
works, the study uses 1 s; Case II: f_rh = 50 - 50 cos(pi t), P = 2 s). A stable loop converges
to a periodic steady state, so for each error e in {e_P, e_F} the non-periodic part

    R(t) = e(t) - e(t - P)

dies out. An unstable loop blows up, or R grows, or - the plants are nonlinear - R holds as a
bounded limit cycle. The verdict rests on how R changes from one period to the next, not on how
small it is at the end of a fixed run: over 12 s a lightly damped stable loop (Case II, OCC,
12 ms sampling: R falls by 5 % per period) looks like a slowly growing one (13 ms: R rises by
6 % per period).

**Contraction factor.** From settle_after + P on, the series is cut into whole periods (windows
aligned on settle_after, so a longer series keeps its windows) and m_k = max |R| over window k.
ln m_k is fitted by least squares against k over the last half of the windows, at least
MIN_WINDOWS = 6 (FIT_FRACTION = 0.5: the early windows carry faster modes that have died out
since; 4 windows give the same verdicts on the runs of tests/test_stability.py, 6 leave three
degrees of freedom for the end slope below, at 4 s more per Case II run). The slope b gives the
factor per period f = exp(b); its standard error s gives factor_sigma = f s and the interval
f exp(-/+ z s), z the two-sided 99 % Student quantile (CONFIDENCE) on the fit's degrees of
freedom. Least squares rather than a robust (median) fit: the m_k are deterministic
and smooth - there are no outliers to resist - and the same fit gives the standard error and,
with a quadratic term c, the slope at the last window, b + c (w - 1), with its standard error.
The residual scatter is floored at SIGMA_MIN = 1e-4 (relative), about the resolution of a
sampled maximum, so that noise-free data do not claim infinite precision.

**Per signal**, relative to its scale (max |x_m| for e_P, max |f_h| for e_F):

- *round-off* - the last window's max |R| < ROUNDOFF = 1e-9 of the scale: stable, from a single
  window (R repeats to 1e-9 over a whole period). Round-off floors measured in 60 s runs are
  <= 5e-14 of the scale; 1e-9 leaves four decades and is physically nothing (10 pm of 1 cm).
- *decaying* - the upper bound of f is below 1 - HOLD, and the decay holds up to the end of the
  span (the end slope is below ln(1 - HOLD) at one-sided 90 %, CURVATURE_CONFIDENCE - weaker
  than the decision's 99 %, as failing it only postpones the verdict): stable.
  The end-slope test keeps R that settles onto a limit cycle from passing for a decay: in
  Case I, OCC, 5 ms delay, e_F's R falls by 5 % per period at t = 7 s (upper bound 0.985), then
  ever less, onto a cycle of 1.8 times the scale.
- *growing* - the lower bound of f is above 1: unstable.
- *holding* - the whole interval of f lies within 1 +- HOLD: R neither decays nor grows, a
  sustained oscillation (unstable) unless it is an explained floor (below). HOLD = 0.5 % per
  period is the resolution of the criterion: a decay slower than that (less than 26 % over the
  60 periods of a 120 s Case II run) is not told apart from a limit cycle still settling onto
  its orbit, and counts as sustained.
- otherwise *undecided* (too few windows, a decay that slows down, an interval across a bound).

**Quasi-periodic floor.** When a sampling period h (the controller's, or the base step) does not
divide P, the steady state is not P-periodic: the hold ripple at the sampling frequency 1/h
(modulated by the forcing) meets the forcing at another phase every period, and R keeps a floor
(Case II OCC 9 ms: 7.1e-5 of the scale in e_F, 1.0e-5 in e_P, for ever; its spectrum is
1/h +- 0.5 Hz). The steady state is then exactly periodic over the grid period P_g, the smallest
multiple of P that is a whole multiple of every sampling period (9 ms, P = 2 s: P_g = 18 s;
12 ms: 6 s; 13 ms: 26 s; looked for up to MAX_GRID_MULTIPLE = 64 periods, beyond that a holding R
stays undecided). So when R is not decisive, the same test runs on R_g(t) = e(t) - e(t - P_g)
(same period windows), and the floor's shape is checked:

- R_g growing -> unstable; R_g holding -> unstable (a limit cycle at its own frequency repeats
  with neither P nor P_g);
- R_g decaying or at round-off: what remains of R is P_g-periodic - the floor of a stable loop,
  or a limit cycle locked to the sampling (period k h, k >= 2, dividing P_g). They differ in
  shape: the floor is the hold ripple, periodic with h up to the slow modulation by the forcing,
  so its ripple ratio q = max |R(t) - R(t - h)| / max |R| over the last window is about
  2 pi f h for forcing content up to f (0.5 Hz here: q = 0.028 at 9 ms), while a cycle locked
  at period k h has q = 2 sin(pi / k) (2 for k = 2). q <= RIPPLE_RATIO = 0.25: a floor, stable;
  a holding R with a larger q: a locked limit cycle, unstable. 0.25 admits forcing content up
  to 2 Hz at h = 20 ms and catches locked cycles up to k = 25. Measured: floors q = 0.022
  (OCC 7 ms), 0.028 (OCC 9 ms), 0.035 (NDOB 11 ms); locked cycles (Case II MSSMC 15 ms,
  Case I NDOB 15 ms and OCC 17 ms, period 2 h) q = 1.5-2.0 in e_P.

So the floor is told from a limit cycle by what it is: periodic over P_g (a limit cycle at its
own frequency is not) and made of the sampling ripple (a cycle locked to the grid is not). In
Case II OCC 9 ms, R stops falling at about t = 50 s while R_g keeps falling by the transient's
factor 0.64 per period, down to 4e-11 of the scale at 120 s.

Limitations: a locked cycle of more than 25 sampling periods would pass for a floor; with
several sampling periods that do not divide P, q is taken for the largest. An oscillation whose
period divides P (e.g. at twice a sampling period that divides P) repeats with P and is
invisible to R.

**Subharmonic.** A sustained oscillation with a period of k P (k >= 2) gives R whose maxima per
period repeat every k windows: the fit per period has a large scatter and stays "uncertain" for
ever (measured: tdpa without its port damping, b_c = 0, in Case II settles onto cycles of 3 P at
2 ms delay and 6 P at 10 ms; without this test they were "undecided" at 120 s). So when the sampling grid divides P and R is not
decisive, for k = 2 .. SUBHARMONIC_MAX = 8: if R_k(t) = e(t) - e(t - k P) is at round-off or
decaying (the error repeats with k P), R's maxima over windows of k P are assessed as above (per
k P, the factor then reported per P as its k-th root): holding -> unstable ("subharmonic"),
growing -> unstable, decaying -> stable; the smallest such k is used. 8 keeps the six windows of k P within the 120 s cap of a Case II run.

**Run.** Unstable when the caller says the run blew up (`diverged`: non-finite, beyond the
scenario's limits, or a plant discarded its step), an error is non-finite, or either signal is
unstable; stable when both are stable; undecided otherwise. The margin is the worst (largest) of
the two signals' factors per period (R_g's when the verdict rests on it; nan for a signal at
round-off, which has no decay left to fit), or as a decay rate ln(f)/P [1/s] (`rate`). For a
heatmap take the first decided verdict of a growing run: its factor is the fitted decay (or
growth); a much longer series may have nothing left to fit but round-off.

**Use.** `judge(t, errors, scales, period, diverged, settle_after, sampling_period, final)`
returns a Verdict: `decided`, `verdict` ("stable" | "unstable" | "undecided"), `reason`,
`factor`, `factor_sigma`, `factor_low`/`factor_high`, `rate`, `signals` (per signal: the same and
state, amplitude and floor relative to the scale, ripple ratio, lag) and `needed_s` (end of the last
window the evidence used). A run over a random channel (jitter, loss, a varying delay) is judged
by `judge_random`: its residual cannot die out, so it must stay bounded and its deterministic
constant-delay twin must be stable. It is one pass over the series, so the caller can continue the same
co-simulation and ask again with the longer series until `decided`, up to a cap (CAP_S = 120 s
suggested); a run still undecided at the cap is reported as "undecided" (`final=True` only says
so in the reason: never a guess). `min_length(period, settle_after)` is the shortest series that
can give a fitted verdict (round-off needs only settle_after + 2 P); `earliest(...)` replays
judge on growing prefixes of a recorded series, as that caller would, and returns the first
decided verdict.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

MIN_WINDOWS = 6
FIT_FRACTION = 0.5
CONFIDENCE = 0.99
CURVATURE_CONFIDENCE = 0.90
SIGMA_MIN = 1e-4
ROUNDOFF = 1e-9
HOLD = 0.005
RIPPLE_RATIO = 0.25
MAX_GRID_MULTIPLE = 64
SUBHARMONIC_MAX = 8
# part of every cached point's key (studies/sweep.py): raise it whenever a change here can change
# a verdict, so that points judged by the earlier test are run and judged again
VERDICT_VERSION = 2
CAP_S = 120.0

STABLE, UNSTABLE, UNDECIDED = "stable", "unstable", "undecided"


# -- results ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SignalVerdict:
    name: str
    verdict: str                 # stable | unstable | undecided
    state: str                   # decaying growing holding locked round-off grid-floor slowing uncertain short
    reason: str
    factor: float                # contraction factor of max |R| per period P (nan: nothing to fit)
    factor_sigma: float          # its standard error (f * s)
    factor_low: float            # CONFIDENCE interval
    factor_high: float
    amplitude: float             # max |R| over the last whole window / scale (R with lag P)
    floor: float | None          # level of an explained floor / scale (the holding R), None if none
    lag: float                   # the lag the verdict rests on: P, or P_g for a grid floor
    windows: int                 # windows in the fit
    needed_s: float              # end of the last window used
    ripple: float | None = None  # ripple ratio q of R's floor when the sampling grid does not divide P


@dataclass(frozen=True)
class Verdict:
    verdict: str
    reason: str
    factor: float
    factor_sigma: float
    factor_low: float
    factor_high: float
    period: float
    grid_period: float | None
    needed_s: float
    t_end: float
    signals: dict = field(default_factory=dict)

    @property
    def decided(self) -> bool:
        return self.verdict != UNDECIDED

    @property
    def stable(self) -> bool | None:
        return None if self.verdict == UNDECIDED else self.verdict == STABLE

    @property
    def amplitude(self) -> float:
        """The largest max |R| / scale over the last window among the signals (nan if none)."""
        return max((s.amplitude for s in self.signals.values() if math.isfinite(s.amplitude)), default=math.nan)

    @property
    def rate(self) -> float:
        """Decay rate ln(factor) / P [1/s]: negative decays, positive grows."""
        return math.log(self.factor) / self.period if self.factor > 0 else (-math.inf if self.factor == 0 else math.nan)


# -- helpers ---------------------------------------------------------------------------------------
def min_length(period: float, settle_after: float = 0.0) -> float:
    """The shortest series (end time) that can give a fitted verdict (decaying, growing,
    holding); a series already at round-off is decided from settle_after + 2 P."""
    return settle_after + (1 + MIN_WINDOWS) * period


def grid_period(period: float, sampling_period=None, max_multiple: int | None = None) -> float | None:
    """Smallest multiple of `period` that is a whole multiple of every sampling period
    (a float or an iterable; None: they all divide the period); None if beyond max_multiple
    (default MAX_GRID_MULTIPLE)."""
    if sampling_period is None:
        return period
    periods = [sampling_period] if np.isscalar(sampling_period) else list(sampling_period)
    for m in range(1, (max_multiple or MAX_GRID_MULTIPLE) + 1):
        span = m * period
        if all(abs(span / h - round(span / h)) < 1e-6 for h in periods if h):
            return span
    return None


def _ms(x: float) -> str:
    return f"{x * 1e3:g} ms" if x < 1 else f"{x:g} s"


@functools.lru_cache(maxsize=None)
def _quantile(p: float, dof: int) -> float:
    from scipy.stats import t as student
    return float(student.ppf(p, dof))


def window_maxima(t, e, lag: float, period: float, settle_after: float) -> tuple[np.ndarray, float, float]:
    """max |e(t) - e(t - lag)| over whole windows of one period from settle_after + lag;
    returns (maxima, start of the first window, row spacing)."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    dt = (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else 1.0
    n_lag, n_win = int(round(lag / dt)), int(round(period / dt))
    start = settle_after + lag
    i0 = max(int(math.ceil((start - t[0]) / dt - 1e-6)), n_lag)
    count = max(0, (len(t) - 1 - i0) // n_win)   # window j: rows i0 + j n_win + 1 .. i0 + (j+1) n_win
    if count == 0:
        return np.empty(0), t[0] + i0 * dt, dt
    idx = slice(i0 + 1, i0 + 1 + count * n_win)
    r = np.abs(e[idx] - e[i0 + 1 - n_lag:i0 + 1 - n_lag + count * n_win])
    return r.reshape(count, n_win).max(axis=1), t[0] + i0 * dt, dt


@dataclass(frozen=True)
class _Fit:
    state: str       # round-off | decaying | growing | holding | slowing | uncertain | short
    factor: float = math.nan
    sigma: float = math.nan
    low: float = math.nan
    high: float = math.nan
    amplitude: float = math.nan
    windows: int = 0
    end: float = math.nan     # end of the last window


def assess(maxima: np.ndarray, scale: float, first_start: float, period: float) -> _Fit:
    """Classify a series of per-window maxima of |R| (see the module docstring)."""
    rel = np.asarray(maxima, dtype=float) / scale
    n = len(rel)
    end = first_start + n * period
    if n == 0:
        return _Fit("short", end=end)
    amplitude = float(rel[-1])
    if amplitude < ROUNDOFF:
        return _Fit("round-off", amplitude=amplitude, windows=n, end=end)
    above = int(np.argmax(rel[::-1] < ROUNDOFF)) if (rel < ROUNDOFF).any() else n   # trailing windows above
    w = min(max(MIN_WINDOWS, math.ceil(FIT_FRACTION * n)), above)
    if w < MIN_WINDOWS:
        return _Fit("short", amplitude=amplitude, windows=w, end=end)
    y = np.log(rel[-w:])
    x = np.arange(w) - (w - 1) / 2
    sxx = float(x @ x)
    b = float(x @ y) / sxx
    resid = y - y.mean() - b * x
    z = x * x - (x * x).mean()
    szz = float(z @ z)
    c = float(z @ resid) / szz
    ssr1 = float(resid @ resid)
    ssr2 = max(ssr1 - c * c * szz, 0.0)
    s_b = max(math.sqrt(ssr1 / (w - 2)), SIGMA_MIN) / math.sqrt(sxx)
    sigma2 = max(math.sqrt(ssr2 / (w - 3)), SIGMA_MIN)
    s_c, s_b2 = sigma2 / math.sqrt(szz), sigma2 / math.sqrt(sxx)
    z_q = _quantile(0.5 + CONFIDENCE / 2, w - 2)
    # does the decay hold up to the end of the span? the quadratic fit's slope at the last window
    end_slope = b + c * (w - 1)
    end_high = end_slope + _quantile(CURVATURE_CONFIDENCE, w - 3) * math.hypot(s_b2, (w - 1) * s_c)
    f = math.exp(b)
    low, high = math.exp(b - z_q * s_b), math.exp(b + z_q * s_b)
    slowing = end_high >= math.log(1 - HOLD)
    if low > 1:
        state = "growing"
    elif high < 1 - HOLD and not slowing:
        state = "decaying"
    elif low >= 1 - HOLD and high <= 1 + HOLD:
        state = "holding"
    else:
        state = "slowing" if high < 1 - HOLD else "uncertain"
    return _Fit(state, f, f * s_b, low, high, amplitude, w, end)


def _per_period(fit: _Fit, k: int) -> _Fit:
    """A fit over windows of k periods, its factor and bounds per period (the k-th root)."""
    if not math.isfinite(fit.factor):
        return fit
    root = fit.factor ** (1.0 / k)
    return replace(fit, factor=root, sigma=root * fit.sigma / fit.factor / k, low=fit.low ** (1.0 / k),
                   high=fit.high ** (1.0 / k))


def _ripple_period(period: float, sampling_period) -> float | None:
    """The largest sampling period that does not divide P."""
    hs = [sampling_period] if np.isscalar(sampling_period) else list(sampling_period or ())
    off = [h for h in hs if h and abs(period / h - round(period / h)) > 1e-6]
    return max(off) if off else None


def _ripple(t, e, period: float, h: float, t1: float, t2: float) -> float:
    """max |R(t) - R(t - h)| / max |R(t)| for t1 < t <= t2, R(t) = e(t) - e(t - P)."""
    dt = (t[-1] - t[0]) / (len(t) - 1)
    n_p, n_h = int(round(period / dt)), int(round(h / dt))
    i1, i2 = max(int(round((t1 - t[0]) / dt)) + 1, n_h + n_p), int(round((t2 - t[0]) / dt)) + 1
    r = e[i1 - n_h:i2] - e[i1 - n_h - n_p:i2 - n_p]
    top = float(np.max(np.abs(r[n_h:])))
    return float(np.max(np.abs(r[n_h:] - r[:-n_h]))) / top if top > 0 else 0.0


def _signal(name, t, e, scale, period, settle_after, p_grid, sampling_period) -> SignalVerdict:
    a_max, a_start, _ = window_maxima(t, e, period, period, settle_after)
    a = assess(a_max, scale, a_start, period)

    def make(verdict, state, reason, fit, lag, floor=None, ripple=None):
        return SignalVerdict(name, verdict, state, reason, fit.factor, fit.sigma, fit.low, fit.high,
                             a.amplitude, floor, lag, fit.windows, fit.end, ripple)

    per = f"factor {a.factor:.3g} +- {a.sigma:.1g} per {_ms(period)}"
    if a.state == "round-off":
        return make(STABLE, "round-off", f"floor {name} (round-off, {a.amplitude:.1g} of the scale)", a, period,
                    floor=a.amplitude)
    if a.state == "decaying":
        return make(STABLE, "decaying", f"decaying {name} ({per})", a, period)
    if a.state == "growing":
        return make(UNSTABLE, "growing", f"growing {name} ({per})", a, period)
    if p_grid == period:
        if a.state == "holding":
            return make(UNSTABLE, "holding", f"sustained oscillation {name} ({a.amplitude:.2g} of the scale, {per})",
                        a, period)
        for k in range(2, SUBHARMONIC_MAX + 1):
            # does the error repeat with k P? Then judge R's maxima over windows of k P
            k_max, k_start, _ = window_maxima(t, e, k * period, period, settle_after)
            r_k = assess(k_max, scale, k_start, period)
            if r_k.state not in ("round-off", "decaying"):
                continue
            b_max, b_start, _ = window_maxima(t, e, period, k * period, settle_after)
            b = _per_period(assess(b_max, scale, b_start, k * period), k)
            sub = (f"R repeats over {k} periods ({_ms(k * period)}: {r_k.state}); over windows of {_ms(k * period)} "
                   f"factor {b.factor:.3g} +- {b.sigma:.1g} per {_ms(period)}")
            if b.state == "holding":
                return make(UNSTABLE, "subharmonic", f"sustained oscillation {name} with {k} times the forcing "
                            f"period ({a.amplitude:.2g} of the scale; {sub})", b, period)
            if b.state == "growing":
                return make(UNSTABLE, "growing", f"growing {name} ({sub})", b, period)
            if b.state == "decaying":
                return make(STABLE, "decaying", f"decaying {name} ({sub})", b, period)
            break
        return make(UNDECIDED, a.state, _undecided_text(name, a, period), a, period)
    # the sampling grid does not divide P: is what remains of R periodic over the grid period,
    # and no larger than a shifting grid can make it?
    if p_grid is None:
        return make(UNDECIDED, a.state, _undecided_text(name, a, period)
                    + f"; no grid period within {MAX_GRID_MULTIPLE} periods", a, period)
    h = _ripple_period(period, sampling_period)
    grid = f"sampling {_ms(h)} does not divide {_ms(period)}"
    g_max, g_start, _ = window_maxima(t, e, p_grid, period, settle_after)
    g = assess(g_max, scale, g_start, period)
    gper = f"factor {g.factor:.3g} +- {g.sigma:.1g} per {_ms(period)}"
    if g.state == "growing":
        return make(UNSTABLE, "growing", f"growing {name} (over the grid period {_ms(p_grid)}: {gper})", g, p_grid)
    if g.state == "holding":
        return make(UNSTABLE, "holding", f"sustained oscillation {name} ({a.amplitude:.2g} of the scale, holds "
                    f"over the grid period {_ms(p_grid)} too: {gper})", g, p_grid)
    if g.state in ("round-off", "decaying"):
        how = "at round-off" if g.state == "round-off" else gper
        t2 = a_start + len(a_max) * period
        q = _ripple(t, e, period, h, t2 - period, t2)
        if q <= RIPPLE_RATIO:
            if a.state == "holding":
                return make(STABLE, "grid-floor", f"floor {name} ({grid}: {a.amplitude:.2g} of the scale, ripple "
                            f"ratio {q:.2g}; over the grid period {_ms(p_grid)} {how})", g, p_grid,
                            floor=a.amplitude, ripple=q)
            return make(STABLE, "decaying", f"decaying {name} over the grid period {_ms(p_grid)} ({how}; {grid})",
                        g, p_grid, ripple=q)
        if a.state == "holding":
            return make(UNSTABLE, "locked", f"sustained oscillation {name} locked to the sampling ({a.amplitude:.2g} "
                        f"of the scale, repeats over the grid period {_ms(p_grid)}, ripple ratio {q:.2g})",
                        a, period, ripple=q)
        return make(UNDECIDED, a.state, _undecided_text(name, a, period)
                    + f"; over the grid period {_ms(p_grid)} {how}, ripple ratio {q:.2g}", a, period, ripple=q)
    text = _undecided_text(name, a, period)
    if g.state == "short":
        text += f"; the grid period {_ms(p_grid)} needs t >= {min_length(period, settle_after + p_grid - period):g} s"
    else:
        text += f"; over the grid period {_ms(p_grid)}: {g.state}, {gper}"
    return make(UNDECIDED, a.state, text, a, period)


def _undecided_text(name: str, fit: _Fit, period: float) -> str:
    if fit.state == "short":
        return f"undecided {name} ({fit.windows} window(s), {MIN_WINDOWS} needed)"
    return (f"undecided {name} ({fit.state}, factor {fit.factor:.3g} in [{fit.low:.3g}, {fit.high:.3g}] "
            f"per {_ms(period)})")


# -- the verdict -----------------------------------------------------------------------------------
def judge(t, errors: dict, scales: dict, period: float, diverged: bool = False, settle_after: float = 0.0,
          sampling_period=None, final: bool = False) -> Verdict:
    """Stability verdict of a run from its error series (see the module docstring).

    t: uniform sample times; errors: name -> series (e_P, e_F); scales: name -> signal scale;
    period: P of the exogenous inputs; diverged: the run blew up; settle_after: time after which
    the inputs are periodic; sampling_period: the controller's sampling period and/or the base
    step (float or iterable; None: they divide P); final: the series will not grow any more
    (an undecided verdict then says so; it is never turned into a guess).
    """
    t = np.asarray(t, dtype=float)
    t_end = float(t[-1]) if len(t) else 0.0
    p_grid = grid_period(period, sampling_period)
    if len(t) > 2:
        dt = (t[-1] - t[0]) / (len(t) - 1)
        if abs(t[1] - t[0] - dt) > 1e-6 * dt or abs(t[-1] - t[-2] - dt) > 1e-6 * dt:
            raise ValueError("judge needs uniformly spaced samples (one row per recorded step)")
    nan = math.nan
    if diverged:
        return Verdict(UNSTABLE, "diverged", nan, nan, nan, nan, period, p_grid, t_end, t_end, {})
    bad = [name for name, e in errors.items() if not np.all(np.isfinite(e))]
    if bad:
        return Verdict(UNSTABLE, f"diverged (non-finite {', '.join(bad)})", nan, nan, nan, nan, period, p_grid,
                       t_end, t_end, {})
    bad = [name for name in errors if not (math.isfinite(scales[name]) and scales[name] > 0)]
    if bad:
        raise ValueError(f"the scale of {', '.join(bad)} must be positive and finite: {[scales[n] for n in bad]}")
    signals = {name: _signal(name, t, np.asarray(e, dtype=float), float(scales[name]), period, settle_after, p_grid,
                             sampling_period)
               for name, e in errors.items()}
    verdicts = [s.verdict for s in signals.values()]
    if UNSTABLE in verdicts:
        verdict = UNSTABLE
        chosen = [s for s in signals.values() if s.verdict == UNSTABLE]
    elif all(v == STABLE for v in verdicts):
        verdict = STABLE
        chosen = list(signals.values())
    else:
        verdict = UNDECIDED
        chosen = [s for s in signals.values() if s.verdict == UNDECIDED]
    reason = ", ".join(s.reason for s in chosen)
    if verdict == UNDECIDED and final:
        reason = f"undecided at the end of the run ({t_end:g} s): {reason}"
    fitted = [s for s in signals.values() if math.isfinite(s.factor)]
    worst = max(fitted, key=lambda s: s.factor) if fitted else None
    needed = max((s.needed_s for s in chosen if math.isfinite(s.needed_s)), default=t_end)
    if verdict == UNSTABLE:   # one unstable signal is evidence enough: the earliest
        needed = min(s.needed_s for s in chosen if math.isfinite(s.needed_s))
    if verdict == UNDECIDED:
        needed = t_end
    return Verdict(verdict, reason,
                   worst.factor if worst else nan, worst.factor_sigma if worst else nan,
                   worst.factor_low if worst else nan, worst.factor_high if worst else nan,
                   period, p_grid, needed, t_end, signals)


def earliest(t, errors: dict, scales: dict, period: float, diverged: bool = False, settle_after: float = 0.0,
             sampling_period=None, every: float | None = None) -> Verdict:
    """Replay judge on prefixes of a recorded series ending every `every` seconds (default: P)
    from the first whole window on, as a caller that continues the run would; the first decided
    verdict, or the verdict of the whole series (final) if none decides."""
    t = np.asarray(t, dtype=float)
    step = every or period
    if not diverged:
        end = settle_after + 2 * period
        while end <= t[-1] + 1e-9:
            n = int(np.searchsorted(t, end + 1e-9))
            v = judge(t[:n], {k: np.asarray(e)[:n] for k, e in errors.items()}, scales, period, False, settle_after,
                      sampling_period)
            if v.decided:
                return v
            end += step
    return judge(t, errors, scales, period, diverged, settle_after, sampling_period, final=True)


# -- random channels ---------------------------------------------------------------------------
ENVELOPE_GROWTH = 1.5


def judge_random(t, errors: dict, scales: dict, period: float, twin: Verdict, diverged: bool = False,
                 settle_after: float = 0.0) -> Verdict:
    """Verdict of a run whose channel is random (jitter, loss, varying delay).

    The randomness keeps R from dying out, so the periodic-steady-state test above cannot
    apply; instead the run is stable when (a) its deterministic twin - the same point with the
    channel's largest delay as a constant delay and no loss - is stable by `judge` (no limit
    cycle, no growth of the loop itself), and (b) the random run did not diverge and the
    envelope of its residual does not grow: the mean of max |R| per period over the last third
    of the run is at most ENVELOPE_GROWTH = 1.5 times that over the middle third (a stationary
    random residual stays well inside this; a growing one, 6 % per period, exceeds it within
    20 periods). Unstable when the twin is unstable, the run diverged or the envelope grows;
    undecided when the twin is undecided or the run is too short (fewer than 6 periods after
    settle_after). `factor` is then the envelope ratio per period ((last / middle) ** (1 / n)
    over the n periods between their centres), `signals` the twin's."""
    t = np.asarray(t, dtype=float)
    t_end = float(t[-1]) if len(t) else 0.0
    nan = math.nan
    if diverged or not all(np.all(np.isfinite(e)) for e in errors.values()):
        return Verdict(UNSTABLE, "diverged (random channel)", nan, nan, nan, nan, period, None, t_end, t_end, {})
    ratios = {}
    for name, e in errors.items():
        maxima, _, _ = window_maxima(t, e, period, period, settle_after)
        n = len(maxima) // 3
        if n < 2:
            return Verdict(UNDECIDED, f"random channel: too short ({len(maxima)} periods after {settle_after:g} s)",
                           nan, nan, nan, nan, period, None, t_end, t_end, twin.signals)
        middle, last = float(np.mean(maxima[n:2 * n])), float(np.mean(maxima[-n:]))
        ratios[name] = (last / middle if middle > 0 else (1.0 if last == 0 else math.inf), n)
    worst = max(ratios, key=lambda k: ratios[k][0])
    growth, n = ratios[worst]
    factor = growth ** (1.0 / max(n, 1))
    envelope = ", ".join(f"{k} envelope x{r:.3g}" for k, (r, _) in ratios.items())
    if growth > ENVELOPE_GROWTH:
        verdict, reason = UNSTABLE, f"random channel: growing residual ({envelope} from the middle to the last third)"
    elif twin.verdict == UNSTABLE:
        verdict, reason = UNSTABLE, f"random channel: the constant-delay twin is unstable ({twin.reason})"
    elif twin.verdict == UNDECIDED:
        verdict, reason = UNDECIDED, f"random channel: the constant-delay twin is undecided ({twin.reason})"
    else:
        verdict, reason = STABLE, f"random channel: bounded residual ({envelope}), constant-delay twin stable"
    return Verdict(verdict, reason, factor, nan, nan, nan, period, None, t_end, t_end, twin.signals)

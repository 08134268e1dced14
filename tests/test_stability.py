"""The stability verdict (studies/stability.py) on signals whose verdict is known.

Synthetic signals, one per verdict, and real co-simulations whose verdict was measured over long
horizons. R = e(t) - e(t - P), m_k = max |R| over period window k, relative to the signal's scale
(max |x_m| for e_P, max |f_h| for e_F); P = 1 s in Case I, 2 s in Case II (windows from 4.5 + 2 s).
Measurements (runs of this tree, 1 ms base step; `teleop run ... --out /tmp/x`, then
studies.stability on /tmp/x/results.csv; the factor is the least-squares fit of ln m_k over the
last half of the windows, +- its standard error):

- `teleop run --case 2 --controller occ --controller-step 9e-3 --t-end 120`: e_F m_k = 5.8e-2,
  3.7e-2, 2.4e-2, 1.5e-2, ... (factor 0.64 per 2 s) down to a floor of 7.1e-5 (e_P: 1.0e-5) from
  about t = 50 s on (3 mN, as in the issue), its spectrum 1/(9 ms) +- 0.5 Hz: the hold ripple.
  9 ms does not divide 2 s; over the grid period 18 s the steady state is periodic:
  R_g = e(t) - e(t - 18) keeps falling by 0.64 per period to 3.7e-11 (e_F) and 1.3e-12 (e_P) at
  120 s. Ripple ratio max |R(t) - R(t - 9 ms)| / max |R| of the floor: 0.029 (e_F), 0.028 (e_P).
  Judged on growing prefixes: stable at 18.5 s (factor 0.645 +- 0.001); a 60 s series rests on
  R_g; from 80-90 s both signals are floors.
- `... --controller ndob --controller-step 11e-3 --t-end 90`: R holds at 5.1e-5 (e_F) and 1.6e-5
  (e_P) from the second window on, R_g (22 s) at round-off, ripple ratio 0.035: a floor, stable
  at 30.5 s. (NDOB cancels e_F's smooth part, so e_F varies over 11 ms by less than its floor: a
  bound on the floor from that variation, tried first, called this a limit cycle.)
- `... --controller-step 12e-3 --t-end 120`: e_F m_k = 0.144, 0.137, 0.129, ... 6.9e-3 at
  118.5 s; factor 0.947 +- 0.0001 (e_P 0.948 +- 0.0002) over the whole run; stable at 18.5 s
  (0.946 +- 0.0007); a 12 s series has 2 windows (undecided). The old verdict called it unstable.
- `... --controller-step 13e-3 --t-end 60`: e_F m_k = 0.144, 0.152, 0.162, ... 0.587 at 58.5 s:
  factor 1.058 +- 0.0003, not diverged by 60 s: the slowly growing point. Found by scanning the
  OCC sampling period in Case II upwards from the 8 ms boundary of docs/STUDY.md with 60 s runs
  (12 ms: 0.947, 13 ms: 1.058, 14 ms: 1.18, 16 ms: blows up at 35 s). Unstable at 18.5 s.
- `teleop run --case 1 --controller occ --delay 5e-3 --t-end 60`: e_F m_k = 2.34, 2.31, 2.02,
  1.92, 1.86, 1.83, 1.81, ... settles onto 1.78 by t = 12 s and holds (e_P: 0.583) to 60 s:
  factor 1.0000 +- 2e-6, a bounded limit cycle at 20 Hz. Unstable at 13 s (factor 0.997,
  interval within 1 +- 0.5 %).
- `teleop run --case 2 --controller mssmc --controller-step 15e-3 --t-end 60`: m_k = 4.2 (e_P),
  2.6 (e_F) from the first window on, R_g over 6 s at round-off: a limit cycle at 33 Hz (period
  2 x 15 ms) locked to the sampling; ripple ratio 2.0 / 1.8. Unstable at 18.5 s. (Case I NDOB
  15 ms and OCC 17 ms lock the same way: q = 2.0 / 0.84 and 2.0 / 1.5.)
- `teleop run --case 2 --controller tdpa --delay 2e-3 --t-end 120 --set controller.b_c=0` (tdpa
  without its port damping): m_k repeat every 3 windows
  (e_F: 0.021 of the scale); R_3 over 6 s at round-off: a cycle of 3 forcing periods. Unstable at
  60.5 s (undecided at 120 s before the subharmonic test).
- zero delay, 60 s: R at round-off (<= 5e-14 of the scale) in every run; before that e_F falls by
  0.59-0.60 per 1 s in Case I (NDOB from 4e-9 of the scale on, e_P at round-off from 3 s on),
  0.11-0.14 per 2 s in Case II OCC and DC, while Case II NDOB and MSSMC reach round-off within
  one window. Stable at 7-8 s (Case I), 10.5-18.5 s (Case II).
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from studies import stability
from studies.stability import (CURVATURE_CONFIDENCE, HOLD, MIN_WINDOWS, RIPPLE_RATIO, ROUNDOFF, STABLE, UNDECIDED,
                               UNSTABLE, earliest, grid_period, judge, min_length, window_maxima)

PERIOD = {1: 1.0, 2: 2.0}        # period of the exogenous inputs once the disturbances settle
SETTLE = {1: 0.0, 2: 4.5}        # Case II: the disturbances switch at 2 and 4.5 s


# -- the one place that produces a run's series (adapt it when the orchestrator API changes) ---
def simulate(case: int, controller: str, controller_step: float | None = None, delay: float = 0.0,
             t_end: float = 12.0, sets: tuple[str, ...] = ()) -> dict:
    """One co-simulation: time, e_P, e_F, the scales max |x_m| and max |f_h|, and whether it
    diverged."""
    from orchestrator.results import read_results
    from orchestrator.run import run_system
    from studies.system import configure
    system = configure(case=case, controller=controller, controller_step=controller_step, delay=delay, t_end=t_end,
                       sets=sets)
    with tempfile.TemporaryDirectory(prefix="teleop-stability-") as folder:
        result = run_system(system, Path(folder), progress=False, plot=False)
        data = read_results(Path(folder) / "results.csv")
    return {"t": data["time"], "e_P": data["e_P"], "e_F": data["e_F"], "x_m": data["master.x"],
            "f_h": data["operator.f"], "diverged": bool(result.summary["diverged"])}


# -- real runs, shared between tests ------------------------------------------------------------
RUNS = {   # name: (case, controller, controller step, one-way delay both ways, t_end[, settings])
    "c2_occ_9ms": (2, "occ", 9e-3, 0.0, 90.0),
    "c2_occ_12ms": (2, "occ", 12e-3, 0.0, 40.0),
    "c2_occ_13ms": (2, "occ", 13e-3, 0.0, 30.0),
    "c1_occ_delay_5ms": (1, "occ", None, 5e-3, 30.0),
    "c2_ndob_11ms": (2, "ndob", 11e-3, 0.0, 34.0),
    "c2_mssmc_15ms": (2, "mssmc", 15e-3, 0.0, 24.0),
    "c1_ndob_delay_20ms": (1, "ndob", None, 20e-3, 8.0),
    "c2_tdpa_undamped_delay_2ms": (2, "tdpa", None, 2e-3, 64.0, ("controller.b_c=0",)),
    **{f"c{case}_{k}_0": (case, k, None, 0.0, {1: 12.0, 2: 24.0}[case])
       for case in (1, 2) for k in ("ndob", "occ", "dc", "mssmc")},
}


@pytest.fixture(scope="module")
def runs(once):
    """Each run of RUNS once per test session, whichever worker needs it first."""
    def get(name):
        return once(f"test_stability {name} {RUNS[name]!r}", lambda: simulate(*RUNS[name]))
    return get


def verdict_of(name, run, until=None, final=False, sampling=True, replay=False):
    """judge (or, replay=True, earliest) on the run cut at `until`, scales from the cut series."""
    case, _, h, *_ = RUNS[name]
    n = len(run["t"]) if until is None else int(np.searchsorted(run["t"], until + 1e-9))
    errors = {"e_P": run["e_P"][:n], "e_F": run["e_F"][:n]}
    scales = {"e_P": float(np.max(np.abs(run["x_m"][:n]))), "e_F": float(np.max(np.abs(run["f_h"][:n])))}
    sampling_period = h if sampling else None
    if replay:
        return earliest(run["t"][:n], errors, scales, PERIOD[case], run["diverged"], SETTLE[case], sampling_period)
    return judge(run["t"][:n], errors, scales, PERIOD[case], run["diverged"], SETTLE[case], sampling_period,
                 final=final)


def within(value, verdict_or_signal):
    return verdict_or_signal.factor_low <= value <= verdict_or_signal.factor_high


# -- synthetic signals ----------------------------------------------------------------------------
DT = 1e-3
P = 2.0


def times(t_end):
    return np.arange(0.0, t_end + DT / 2, DT)


def steady(t):
    """A periodic steady state with period P (and a constant part)."""
    return 0.05 + 0.3 * np.sin(np.pi * t) + 0.1 * np.cos(2 * np.pi * t)


def one(t, e, period=P, **kw):
    return judge(t, {"e": e}, {"e": 1.0}, period, **kw)


def test_a_decaying_transient_on_a_periodic_steady_state_is_stable_and_its_factor_recovered():
    t = times(40.0)
    for f in (0.6, 0.9, 0.95):
        v = one(t, steady(t) + 0.2 * f ** (t / P) * np.sin(37 * t))
        assert v.verdict == STABLE and v.decided and v.stable, v.reason
        assert v.signals["e"].state == "decaying" and v.reason.startswith("decaying e (factor")
        assert within(f, v), (f, v.factor, v.factor_low, v.factor_high)
        assert abs(v.factor - f) <= 3 * v.factor_sigma
        assert v.rate == pytest.approx(math.log(v.factor) / P)


def test_a_decaying_transient_alone_is_stable():
    # the old file's first case: a transient that dies out with no forcing at all
    t = times(8.0)
    v = one(t, 0.5 * np.exp(-2 * t) * np.sin(15 * t), period=1.0)
    assert v.verdict == STABLE


def test_a_constant_offset_and_a_steady_periodic_response_are_stable_at_round_off():
    t = times(8.0)
    for e, period in ((np.full_like(t, 0.3), 1.0), (0.2 * np.sin(np.pi * t), 2.0), (steady(t), 2.0)):
        v = one(t, e, period=period)
        assert v.verdict == STABLE and v.signals["e"].state == "round-off", v.reason
        assert v.signals["e"].amplitude < ROUNDOFF and math.isnan(v.factor)


def test_a_slowly_growing_oscillation_is_unstable():
    t = times(40.0)
    v = one(t, steady(t) + 1e-3 * 1.03 ** (t / P) * np.sin(37 * t))
    assert v.verdict == UNSTABLE and v.reason.startswith("growing e"), v.reason
    assert v.factor_low > 1 and within(1.03, v)
    # the old file's fast growth too
    t = times(8.0)
    v = one(t, 1e-3 * np.exp(0.8 * t) * np.sin(20 * t), period=1.0)
    assert v.verdict == UNSTABLE and v.reason.startswith("growing e") and v.factor > 1.5


def test_a_sustained_oscillation_at_its_own_frequency_is_unstable():
    t = times(40.0)
    v = one(t, steady(t) + 0.05 * np.sin(37 * t))
    s = v.signals["e"]
    assert v.verdict == UNSTABLE and s.state == "holding" and v.reason.startswith("sustained oscillation e")
    assert 1 - HOLD <= s.factor_low and s.factor_high <= 1 + HOLD
    # the old file's case: 8 s with P = 1 s is enough for it
    t = times(8.0)
    v = one(t, 0.05 * np.sin(37 * t), period=1.0)
    assert v.verdict == UNSTABLE and v.reason.startswith("sustained oscillation e") and v.needed_s == 8.0


@pytest.mark.parametrize("k", [3, 6])
def test_a_sustained_oscillation_at_a_multiple_of_the_forcing_period_is_unstable(k):
    """A subharmonic (period k P): R's maxima per period repeat with k periods, so their fit per
    period never tightens (measured: tdpa in Case II at 2 and 10 ms, k = 3 and 6); R over k P
    vanishes, and R's maxima over windows of k P hold."""
    t = times(120.0)
    e = steady(t) + 0.02 * np.sin(2 * np.pi * t / (k * P)) + 0.01 * np.sin(2 * np.pi * 2 * t / (k * P))
    v = earliest(t, {"e": e}, {"e": 1.0}, P)
    s = v.signals["e"]
    assert v.verdict == UNSTABLE and s.state == "subharmonic", v.reason
    assert f"with {k} times the forcing period" in v.reason and f"R repeats over {k} periods" in v.reason
    assert 1 - HOLD <= s.factor_low and s.factor_high <= 1 + HOLD


def test_a_decaying_oscillation_at_a_multiple_of_the_forcing_period_is_stable():
    t = times(120.0)
    e = steady(t) + 0.02 * 0.93 ** (t / P) * np.sin(2 * np.pi * t / (3 * P))
    v = one(t, e)
    assert v.verdict == STABLE, v.reason
    assert v.factor < 1 - HOLD


def test_the_resolution_is_round_off_not_a_tolerance():
    # the old criterion let any oscillation below 1 % of the scale pass; now only round-off does
    t = times(40.0)
    assert one(t, steady(t) + 0.1 * ROUNDOFF * np.sin(37 * t)).verdict == STABLE
    assert one(t, steady(t) + 1e-6 * np.sin(37 * t)).verdict == UNSTABLE


def test_an_oscillation_settling_onto_a_limit_cycle_is_not_taken_for_a_decay():
    # R falls by 40 % of its excess per period at first, onto a cycle of constant amplitude: the
    # end-slope test keeps it from passing for a decay; without it the replay says "stable"
    t = times(40.0)
    e = steady(t) + (0.05 + 0.05 * 0.6 ** (t / P)) * np.sin(37 * t)
    v = earliest(t, {"e": e}, {"e": 1.0}, P)
    assert v.verdict == UNSTABLE and v.reason.startswith("sustained oscillation e"), v.reason
    try:
        stability.CURVATURE_CONFIDENCE = 1e-12      # end slope never significant: the check is off
        assert earliest(t, {"e": e}, {"e": 1.0}, P).verdict == STABLE
    finally:
        stability.CURVATURE_CONFIDENCE = CURVATURE_CONFIDENCE


def held_through_a_plant(t, h, u, wn=30.0, zeta=0.3):
    """u sampled every h and held, through a second-order low-pass plant (e_P and e_F are
    plant outputs); and the held signal itself."""
    from scipy import signal
    held = u(np.floor(t / h + 1e-9) * h)
    _, y, _ = signal.lsim(signal.lti([wn ** 2], [1, 2 * zeta * wn, wn ** 2]), held, t)
    return y, held


@pytest.mark.parametrize("h,p_grid", [(9e-3, 18.0), (12e-3, 6.0)])
def test_the_quasi_periodic_floor_of_a_grid_that_does_not_divide_the_period_is_stable(h, p_grid):
    t = times(80.0)
    y, held = held_through_a_plant(t, h, steady)
    transient = 0.2 * 0.5 ** (t / P) * np.sin(37 * t)
    for e in (y + transient, held + transient):
        floor = one(t, e, sampling_period=h)
        s = floor.signals["e"]
        assert floor.verdict == STABLE and s.state == "grid-floor", floor.reason
        assert floor.grid_period == pytest.approx(p_grid) and s.lag == pytest.approx(p_grid)
        assert s.floor > 1e3 * ROUNDOFF and s.ripple <= RIPPLE_RATIO, s
        assert floor.reason.startswith(f"floor e (sampling {h * 1e3:g} ms does not divide 2 s")
        # the same series with the grid not declared: the floor is a sustained oscillation
        assert one(t, e).verdict == UNSTABLE
    e = y + transient
    # a limit cycle locked to the sampling (period 4 h: repeats over the grid period) is not a floor
    locked = one(t, e + 0.01 * np.sin(2 * np.pi * t / (4 * h)), sampling_period=h)
    assert locked.verdict == UNSTABLE and locked.signals["e"].state == "locked", locked.reason
    assert locked.signals["e"].ripple > RIPPLE_RATIO
    # nor is a slow one at its own frequency, whose ripple ratio is small: it holds over P_g too
    slow = one(t, e + 1e-3 * np.sin(2 * np.pi * 2.3 * t), sampling_period=h)
    assert slow.verdict == UNSTABLE and "holds over the grid period" in slow.reason, slow.reason


def test_grid_periods():
    assert grid_period(2.0, 9e-3) == pytest.approx(18.0)
    assert grid_period(2.0, 12e-3) == pytest.approx(6.0)
    assert grid_period(2.0, 13e-3) == pytest.approx(26.0)
    assert grid_period(1.0, 17e-3) == pytest.approx(17.0)
    assert grid_period(2.0, (1e-3, 10e-3)) == pytest.approx(2.0)
    assert grid_period(2.0, None) == 2.0
    assert grid_period(2.0, 0.0123) is None        # beyond MAX_GRID_MULTIPLE periods


def test_divergence_is_unstable_whatever_the_signal():
    t = times(8.0)
    v = one(t, np.zeros_like(t), diverged=True)
    assert v.verdict == UNSTABLE and v.reason == "diverged" and v.decided
    e = np.exp(t)
    e[-100:] = np.inf
    assert one(t, e).reason.startswith("diverged (non-finite e")


def test_a_series_too_short_is_undecided_never_a_guess():
    t = times(min_length(P) - 2 * P)
    e = steady(t) + 0.05 * np.sin(37 * t)            # a limit cycle, but too few windows to say so
    v = one(t, e)
    assert v.verdict == UNDECIDED and not v.decided and v.stable is None
    assert f"{MIN_WINDOWS} needed" in v.reason
    v = one(t, e, final=True)
    assert v.verdict == UNDECIDED and v.reason.startswith("undecided at the end of the run")
    t = times(min_length(P))
    assert one(t, steady(t) + 0.05 * np.sin(37 * t)).decided


def test_an_ambiguous_series_stays_undecided_at_the_end():
    # R's size jumps at random (x e^N(0,1)) from one period to the next: no trend can be told
    t = times(60.0)
    rng = np.random.default_rng(7)
    size = 0.01 * np.exp(rng.normal(0.0, 1.0, size=int(60 / P) + 1))
    e = steady(t) + size[(t // P).astype(int)] * np.sin(37 * t)
    v = one(t, e, final=True)
    assert v.verdict == UNDECIDED and v.reason.startswith("undecided at the end of the run"), v.reason
    s = v.signals["e"]
    assert s.factor_low < 1 - HOLD and s.factor_high > 1 + HOLD


def test_the_judge_is_cheap_and_its_windows_stay_put_as_the_series_grows():
    t = times(120.0)
    e = steady(t) + 0.2 * 0.97 ** (t / P) * np.sin(37 * t)
    short, _, _ = window_maxima(t[:30001], e[:30001], P, P, 4.5)
    full, _, _ = window_maxima(t, e, P, P, 4.5)
    np.testing.assert_array_equal(short, full[:len(short)])
    judge(t, {"a": e, "b": e}, {"a": 1.0, "b": 1.0}, P, settle_after=4.5)      # warm up (scipy import)
    started = time.perf_counter()
    for _ in range(5):
        judge(t, {"a": e, "b": e}, {"a": 1.0, "b": 1.0}, P, settle_after=4.5, sampling_period=9e-3)
    assert (time.perf_counter() - started) / 5 < 0.1
    # earliest replays what a caller continuing the run sees: decided at needed_s, and judge on
    # that prefix says the same
    v = earliest(t, {"e": e}, {"e": 1.0}, P, settle_after=4.5)
    n = int(round(v.needed_s / DT)) + 1
    assert v.decided and judge(t[:n], {"e": e[:n]}, {"e": 1.0}, P, settle_after=4.5).verdict == v.verdict
    m = n - int(round(P / DT))
    assert not judge(t[:m], {"e": e[:m]}, {"e": 1.0}, P, settle_after=4.5).decided


# -- real runs ------------------------------------------------------------------------------------
def test_case2_occ_9ms_decays_then_holds_a_floor_the_sampling_grid_explains(runs):
    run = runs("c2_occ_9ms")
    assert not run["diverged"]
    assert verdict_of("c2_occ_9ms", run, until=12.0).verdict == UNDECIDED
    first = verdict_of("c2_occ_9ms", run, replay=True)
    assert first.verdict == STABLE and first.needed_s <= 20.5, first.reason
    assert all(s.state == "decaying" for s in first.signals.values())
    assert 0.6 < first.factor < 0.7                 # 0.64 per period over 120 s
    full = verdict_of("c2_occ_9ms", run)             # 90 s: R holds, R_g falls
    assert full.verdict == STABLE and full.grid_period == pytest.approx(18.0), full.reason
    for name, s in full.signals.items():
        assert s.state == "grid-floor" and s.lag == pytest.approx(18.0), s
        assert 3e-6 < s.floor < 3e-4 and s.ripple < RIPPLE_RATIO / 4, s     # 1.0e-5 / 7.1e-5; q = 0.028 / 0.029
    assert "floor e_F (sampling 9 ms does not divide 2 s" in full.reason
    # not explained, the floor would be a sustained oscillation
    bare = verdict_of("c2_occ_9ms", run, sampling=False)
    assert bare.verdict == UNSTABLE and "sustained oscillation" in bare.reason


def test_case2_ndob_11ms_holds_a_floor_from_the_start(runs):
    run = runs("c2_ndob_11ms")
    first = verdict_of("c2_ndob_11ms", run, replay=True)
    assert first.verdict == STABLE and first.needed_s <= 32.5, first.reason      # 30.5 s
    for s in first.signals.values():
        assert s.state == "grid-floor" and s.ripple < RIPPLE_RATIO / 4, s          # q = 0.035
    # before the grid period is covered, the floor cannot be told from a limit cycle
    assert verdict_of("c2_ndob_11ms", run, until=24.0).verdict == UNDECIDED


def test_case2_occ_12ms_decays_slowly_and_needs_more_than_12_s(runs):
    run = runs("c2_occ_12ms")
    short = verdict_of("c2_occ_12ms", run, until=12.0, final=True)
    assert short.verdict == UNDECIDED, short.reason
    first = verdict_of("c2_occ_12ms", run, replay=True)
    assert first.verdict == STABLE and 12.0 < first.needed_s <= 24.5, first.reason
    assert within(0.947, first)                     # the 120 s fit
    full = verdict_of("c2_occ_12ms", run)
    assert full.verdict == STABLE and all(s.state == "decaying" for s in full.signals.values()), full.reason
    assert full.factor == pytest.approx(0.947, abs=0.005) and full.rate == pytest.approx(math.log(0.947) / 2, rel=0.1)


def test_case2_occ_13ms_grows_slowly(runs):
    run = runs("c2_occ_13ms")
    assert not run["diverged"]
    assert verdict_of("c2_occ_13ms", run, until=12.0).verdict == UNDECIDED
    first = verdict_of("c2_occ_13ms", run, replay=True)
    assert first.verdict == UNSTABLE and first.needed_s <= 20.5, first.reason
    assert all(s.state == "growing" for s in first.signals.values())
    assert 1.03 < first.factor < 1.09 and first.factor_low > 1      # 1.058 over 60 s


def test_case1_occ_5ms_delay_is_a_bounded_limit_cycle(runs):
    run = runs("c1_occ_delay_5ms")
    assert not run["diverged"] and np.isfinite(run["e_P"]).all()
    first = verdict_of("c1_occ_delay_5ms", run, replay=True)
    assert first.verdict == UNSTABLE and first.needed_s <= 16.0, first.reason
    assert "sustained oscillation" in first.reason
    full = verdict_of("c1_occ_delay_5ms", run)
    assert full.verdict == UNSTABLE
    for s in full.signals.values():
        assert s.state == "holding" and s.amplitude > 0.1 and abs(s.factor - 1) < 1e-3, s   # 0.58 / 1.78


def test_case2_mssmc_15ms_is_a_limit_cycle_locked_to_the_sampling(runs):
    run = runs("c2_mssmc_15ms")
    v = verdict_of("c2_mssmc_15ms", run)
    assert v.verdict == UNSTABLE and not run["diverged"], v.reason
    for s in v.signals.values():
        assert s.state == "locked" and s.ripple > 4 * RIPPLE_RATIO, s      # q = 2.0 / 1.8


def test_case2_tdpa_2ms_delay_is_a_cycle_of_three_forcing_periods(runs):
    """Measured (`teleop run --case 2 --controller tdpa --delay 2e-3 --t-end 120`): R's maxima per
    period repeat every 3 windows for ever (the fit per period stays uncertain: "undecided" at
    120 s without the subharmonic test); R over 6 s is at round-off from about 40 s; unstable at
    60.5 s."""
    run = runs("c2_tdpa_undamped_delay_2ms")
    first = verdict_of("c2_tdpa_undamped_delay_2ms", run, replay=True)
    assert first.verdict == UNSTABLE and not run["diverged"], first.reason
    assert "with 3 times the forcing period" in first.reason and first.needed_s <= 64.0
    for s in first.signals.values():
        assert s.state == "subharmonic" and s.amplitude > 1e-3 and abs(s.factor - 1) < HOLD, s


def test_a_run_that_blows_up_is_unstable(runs):
    run = runs("c1_ndob_delay_20ms")
    v = verdict_of("c1_ndob_delay_20ms", run)
    assert run["diverged"] and v.verdict == UNSTABLE and v.reason == "diverged"


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("controller", ["ndob", "occ", "dc", "mssmc"])
def test_zero_delay_runs_are_stable(runs, case, controller):
    name = f"c{case}_{controller}_0"
    run = runs(name)
    first = verdict_of(name, run, replay=True)
    assert first.verdict == STABLE and first.needed_s <= {1: 10.0, 2: 20.5}[case], first.reason
    assert verdict_of(name, run).verdict == STABLE

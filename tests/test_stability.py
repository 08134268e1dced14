"""The stability verdict on signals whose verdict is known: synthetic ones, and real runs
(zero delay: stable; large delay: blow-up; OCC in Case I at 5 ms: a bounded limit cycle)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from studies.stability import GROWTH, TOLERANCE, classify
from studies.sweep import Point, evaluate

T = np.arange(0, 8.0 + 1e-9, 1e-3)
SCALES = {"e": 1.0}


def verdict(e, period=1.0, diverged=False):
    return classify(T, {"e": e}, SCALES, diverged, period)


def test_a_decaying_transient_is_stable():
    v = verdict(0.5 * np.exp(-2 * T) * np.sin(15 * T))
    assert v.stable and v.reason == "settled"


def test_a_constant_offset_is_stable():
    assert verdict(np.full_like(T, 0.3)).stable


def test_a_steady_response_at_the_forcing_period_is_stable():
    assert verdict(0.2 * np.sin(np.pi * T), period=2.0).stable


def test_a_sustained_oscillation_at_its_own_frequency_is_unstable():
    v = verdict(0.05 * np.sin(37 * T))
    assert not v.stable and v.reason == "oscillating e" and v.rho["e"] > TOLERANCE


def test_a_growing_oscillation_is_unstable():
    v = verdict(1e-3 * np.exp(0.8 * T) * np.sin(20 * T))
    assert not v.stable and v.reason == "growing e" and v.growth["e"] > GROWTH


def test_an_oscillation_below_the_tolerance_is_not_told_apart():
    # the documented resolution of the criterion: 1 % of the signal scale
    assert verdict(0.2 * TOLERANCE * np.sin(37 * T)).stable
    assert not verdict(5 * TOLERANCE * np.sin(37 * T)).stable


def test_divergence_is_unstable_whatever_the_signal():
    v = verdict(np.zeros_like(T), diverged=True)
    assert not v.stable and v.reason == "diverged"


def test_a_run_too_short_for_the_test_is_refused():
    with pytest.raises(ValueError, match="too short"):
        classify(T[:2000], {"e": np.zeros(2000)}, SCALES, False, 1.0)


@pytest.mark.parametrize("point,stable,reason", [
    (Point(1, "ndob"), True, "settled"),
    (Point(2, "mssmc"), True, "settled"),
    (Point(1, "ndob", delay_fwd=0.02, delay_bwd=0.02), False, "diverged"),
    (Point(1, "occ", delay_fwd=0.005, delay_bwd=0.005), False, "oscillating"),
])
def test_real_runs_with_known_verdicts(point, stable, reason):
    row = evaluate(point)
    assert row["status"] != "failed", row["error"]
    assert row["stable"] is stable and row["reason"].startswith(reason), row
    if reason == "oscillating":
        # a bounded limit cycle: the run did not blow up, but it keeps oscillating
        assert row["diverged"] is False and math.isfinite(row["max_abs_eP"]) and row["rho_eP"] > 10 * TOLERANCE

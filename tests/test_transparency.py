"""The transparency measures against closed forms: the felt-impedance fit, the lag bound of
e_P, and the identification of a delayed ideal position-force loop (Z_t = Z_e exp(-2 j w T)).

Each check runs the project's own code (studies.transparency, studies.sweep) on signals whose
answer is known in closed form; none of them computes the answer with the code it checks.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from plant.profiles import ProfileSpec, make_profile, multisine_frequencies
from studies.sweep import EXCITATION, delay_aware_errors
from studies.transparency import JND, felt_impedance, identify, perceptual_error

BAND = np.array(multisine_frequencies(EXCITATION["omega"], EXCITATION["omega_end"], EXCITATION["count"],
                                      EXCITATION["base_period"]))


def test_the_fit_recovers_a_mass_damper_spring_exactly():
    m, b, k = 3.5, 42.0, 1800.0
    fit = felt_impedance(BAND, m * 1j * BAND + b + k / (1j * BAND))
    assert (fit["m"], fit["B"], fit["K"]) == pytest.approx((m, b, k), rel=1e-9)
    assert fit["residual"] < 1e-12 and max(fit["sigma_m"], fit["sigma_B"], fit["sigma_K"]) < 1e-6


def test_a_delayed_spring_is_felt_as_a_spring_with_negative_damping_and_a_mass():
    """K / (jw) exp(-2 j w T) = K / (jw) - 2 K T - 2 K T^2 (jw) + O((wT)^3) (TRANSPARENCY of
    docs/MODEL.md): felt B = -2 K T (active), felt m = 2 K T^2, felt K = K, for w T << 1."""
    k, t = 4000.0, 1e-3
    fit = felt_impedance(BAND, k / (1j * BAND) * np.exp(-2j * BAND * t))
    assert fit["K"] == pytest.approx(k, rel=1e-3)
    assert fit["B"] == pytest.approx(-2 * k * t, rel=2e-2)
    assert fit["m"] == pytest.approx(2 * k * t ** 2, rel=0.1)   # the next term, (2wT)^3 / 6, is what is left
    assert fit["residual"] < 1e-2


def test_perceptual_error_is_the_largest_relative_difference_over_the_band():
    z = 100.0 / (1j * BAND)
    shifted = z * (1 + 0.1 * np.sin(BAND))
    assert perceptual_error(shifted, z) == pytest.approx(np.max(np.abs(0.1 * np.sin(BAND))))
    assert perceptual_error(z, z) < 1e-15
    assert JND == 0.15          # the documented default (docs/MODEL.md, the Weber fraction for stiffness)


@pytest.mark.parametrize("delay", [0.01, 0.1, 1.0])
def test_the_lag_bound_of_a_raised_cosine_is_sqrt2_x1_sin_pi_t_over_2(delay):
    """x_m = X1 (1 - cos(pi t)) (Case II's motion): a slave that follows x_m(t - T) exactly has
    RMS e_P = sqrt(2) X1 sin(pi T / 2) over whole periods."""
    h, x1 = 1e-3, 2.5e-3
    t = np.arange(-2000, 12001) * h          # the motion has a past: the window (0, 12] s sees no start
    x_m = x1 * (1 - np.cos(np.pi * t))
    shift = round(delay / h)
    x_s = np.concatenate([np.full(shift, x_m[0]), x_m[:len(t) - shift]])     # follows exactly T late
    data = {"time": t, "master.x": x_m, "slave.x": x_s, "operator.f": np.zeros_like(t),
            "environment.f": np.zeros_like(t)}
    out = delay_aware_errors(data, 12.0, delay, 0.0, h, 1.0, 1.0)
    closed = math.sqrt(2) * x1 * math.sin(math.pi * delay / 2)
    assert out["lag_bound"] == pytest.approx(closed, rel=2e-3)
    assert out["eP_over_lag"] == pytest.approx(1.0, abs=1e-9)       # it follows exactly T late
    assert out["rms_eP_T"] < 1e-15


def test_a_delayed_position_force_loop_with_ideal_local_loops_shows_ze_exp_minus_2jwt():
    """Ideal local loops: x_s(t) = x_m(t - T), the operator feels f_h(t) = -f_e(t - T), and the
    environment is f_e = -(k_e x_s + b_e x_s'). With the operator's spring-damper and the
    multisine r(t), f_h = r - b_h x_m' - k_h x_m; stepped at h (explicit Euler on x_m). The
    identification from the series must give Z_t = Z_e exp(-2 j w T), Z_e = b_e + k_e / (jw).
    Tolerance 1 %: explicit Euler's X / V differs from 1 / (jw) by about w h / 2 = 0.3 % at
    60 rad/s, the estimate itself is leakage- and noise-free."""
    h, delay = 1e-4, 0.01
    k_h, b_h, k_e, b_e = 1000.0, 200.0, 2000.0, 50.0
    start = {"fr_profile": "multisine", "fr_offset": 0.0, "fr_amplitude": EXCITATION["amplitude"],
             "fr_omega": EXCITATION["omega"], "fr_omega_end": EXCITATION["omega_end"],
             "fr_count": EXCITATION["count"], "fr_base_period": EXCITATION["base_period"]}
    r = make_profile(ProfileSpec(**{k[3:]: v for k, v in start.items()})).value
    n, lag = round(30.0 / h), 2 * round(delay / h)
    t = np.arange(n + 1) * h
    force = [r(tk) for tk in t.tolist()]
    x, v, f_h = [0.0] * (n + 1), [0.0] * (n + 1), [0.0] * (n + 1)
    for k in range(n + 1):
        past_x, past_v = (x[k - lag], v[k - lag]) if k >= lag else (0.0, 0.0)
        # f_h = -f_e(t - T) = k_e x_m(t - 2T) + b_e x_m'(t - 2T), and f_h = r - b_h v - k_h x
        v[k] = (force[k] - k_h * x[k] - k_e * past_x - b_e * past_v) / b_h
        f_h[k] = force[k] - b_h * v[k] - k_h * x[k]
        if k < n:
            x[k + 1] = x[k] + h * v[k]
    x, v, f_h = np.array(x), np.array(v), np.array(f_h)
    shift = lag // 2
    x_s = np.concatenate([np.zeros(shift), x[:n + 1 - shift]])
    v_s = np.concatenate([np.zeros(shift), v[:n + 1 - shift]])
    data = {"time": t, "master.xd": v, "master.x": x, "slave.x": x_s, "operator.f": f_h,
            "environment.f": -(k_e * x_s + b_e * v_s)}
    ident = identify(data, start, b_e, k_e, 1.0, 1.0)
    w = ident["omega"]
    expected = (b_e + k_e / (1j * w)) * np.exp(-2j * w * delay)
    assert np.allclose(w, BAND)
    assert np.max(np.abs(ident["z_t"] / expected - 1)) < 0.01
    # and what it does to the felt impedance: the ideal's spring, plus a negative damping
    assert ident["felt_K_ratio"] == pytest.approx(1.0, abs=0.02)
    assert ident["felt_B"] < 0.5 * b_e

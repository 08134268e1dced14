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
from studies.transparency import (JND, excitation_spec, felt_impedance, hybrid_matrix, identify, llewellyn,
                                  perceptual_error, transmitted)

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


MULTISINE = {"fr_profile": "multisine", "fr_offset": 0.0, "fr_amplitude": EXCITATION["amplitude"],
             "fr_omega": EXCITATION["omega"], "fr_omega_end": EXCITATION["omega_end"],
             "fr_count": EXCITATION["count"], "fr_base_period": EXCITATION["base_period"]}
LOOP = {"h": 1e-4, "delay": 0.01, "k_h": 1000.0, "b_h": 200.0, "k_e": 2000.0, "b_e": 50.0}


def ideal_position_force_loop(excite: str) -> dict:
    """Ideal local loops behind a constant delay T both ways: x_s(t) = x_m(t - T), the operator
    feels f_h(t) = -f_e(t - T); operator f_h = r_h - b_h x_m' - k_h x_m (a massless master),
    environment f_e = r_e - b_e x_s' - k_e x_s; the multisine drives r_h or r_e (`excite`).
    Stepped at h with explicit Euler on x_m; the run's signals under the project's names."""
    h, delay, k_h, b_h, k_e, b_e = (LOOP[k] for k in ("h", "delay", "k_h", "b_h", "k_e", "b_e"))
    r = make_profile(ProfileSpec(**{k[3:]: v for k, v in MULTISINE.items()})).value
    n, shift = round(30.0 / h), round(delay / h)
    t = np.arange(n + 1) * h
    force = [r(tk) for tk in t.tolist()]
    r_h, r_e = (force, [0.0] * (n + 1)) if excite == "operator" else ([0.0] * (n + 1), force)
    x, v, f_h, f_e = ([0.0] * (n + 1) for _ in range(4))
    for k in range(n + 1):
        x_s, v_s = (x[k - shift], v[k - shift]) if k >= shift else (0.0, 0.0)
        f_e[k] = r_e[k] - b_e * v_s - k_e * x_s
        f_h[k] = -f_e[k - shift] if k >= shift else 0.0
        v[k] = (r_h[k] - k_h * x[k] - f_h[k]) / b_h
        if k < n:
            x[k + 1] = x[k] + h * v[k]
    x, v = np.array(x), np.array(v)
    late = np.concatenate([np.zeros(shift), np.arange(n + 1 - shift)]).astype(int)
    held = np.arange(n + 1) >= shift
    return {"time": t, "master.xd": v, "master.x": x, "slave.x": np.where(held, x[late], 0.0),
            "slave.xd": np.where(held, v[late], 0.0), "operator.f": np.array(f_h), "environment.f": np.array(f_e)}


@pytest.fixture(scope="module")
def ideal_runs():
    return {side: ideal_position_force_loop(side) for side in ("operator", "environment")}


def test_a_delayed_position_force_loop_with_ideal_local_loops_shows_ze_exp_minus_2jwt(ideal_runs):
    """The identification from the series must give Z_t = Z_e exp(-2 j w T), Z_e = b_e + k_e / (jw).
    Tolerance 1 %: explicit Euler's X / V differs from 1 / (jw) by about w h / 2 = 0.3 % at
    60 rad/s, the estimate itself is leakage- and noise-free."""
    b_e, k_e, delay = LOOP["b_e"], LOOP["k_e"], LOOP["delay"]
    ident = identify(ideal_runs["operator"], MULTISINE, b_e, k_e, 1.0, 1.0)
    w = ident["omega"]
    expected = (b_e + k_e / (1j * w)) * np.exp(-2j * w * delay)
    assert np.allclose(w, BAND)
    assert np.max(np.abs(ident["z_t"] / expected - 1)) < 0.01
    # and what it does to the felt impedance: the ideal's spring, plus a negative damping
    assert ident["felt_K_ratio"] == pytest.approx(1.0, abs=0.02)
    assert ident["felt_B"] < 0.5 * b_e


def test_the_hybrid_matrix_of_ideal_local_loops_behind_a_delay_is_a_pure_delay(ideal_runs):
    """H = [[0, exp(-jwT)], [-exp(-jwT), 0]] (F_h(t) = F_e(t - T), V_s(t) = V_h(t - T)), from one run
    excited at the operator and one at the environment. The relations hold sample by sample
    and the runs are periodic over the window, so only round-off separates H from its closed
    form: tolerance 1e-9 of |h12|."""
    spec = excitation_spec(MULTISINE)
    h = hybrid_matrix((ideal_runs["operator"], spec), (ideal_runs["environment"], spec))
    delay = np.exp(-1j * h["omega"] * LOOP["delay"])
    assert np.max(np.abs(h["h12"] - delay)) < 1e-9 and np.max(np.abs(h["h21"] + delay)) < 1e-9
    assert np.max(np.abs(h["h11"])) < 1e-9 and np.max(np.abs(h["h22"])) < 1e-9
    assert h["coherence"] > 0.999
    # Z_t from H for the loop's own environment is the delayed environment again
    z_e = LOOP["b_e"] + LOOP["k_e"] / (1j * h["omega"])
    assert np.max(np.abs(transmitted(h, z_e) / (z_e * delay ** 2) - 1)) < 1e-9
    # h12 h21 = -exp(-2jwT): eta = -cos(arg) = cos(2wT) < 1 away from w = 0: not absolutely stable
    verdict = llewellyn(h)
    assert np.allclose(verdict["eta"], np.cos(2 * h["omega"] * LOOP["delay"]), atol=1e-9)
    assert not verdict["frequency_conditions"] and verdict["poles"] == "not checked"


WAVE_LINE = {"h": 1e-4, "delay": 0.01, "b": 100.0, "k": 20000.0}


def wave_line_run() -> dict:
    """A massless master held by the operator (f_h = r_h - b_h x_m' - k_h x_m) on a lossless wave
    channel of impedance b and delay T (u~(t) = u(t - T), v~(t) = v(t - T)) whose far end is a
    spring k: the master end is the wave law's own transform (controllers.wave.waves_at_master),
    the far end the same transform with F_c = k x_c, x_c' = (sqrt(2b) u~ - F_c) / b,
    v = u~ - sqrt(2/b) F_c; explicit Euler at h. The run's signals under the project's names."""
    from controllers.wave import waves_at_master
    h, delay, b, k = (WAVE_LINE[n] for n in ("h", "delay", "b", "k"))
    k_h, b_h = LOOP["k_h"], LOOP["b_h"]
    r = make_profile(ProfileSpec(**{n[3:]: v for n, v in MULTISINE.items()})).value
    n, shift, root = round(30.0 / h), round(delay / h), math.sqrt(2 * b)
    t = np.arange(n + 1) * h
    x, f_h, u, v, x_c = ([0.0] * (n + 1) for _ in range(5))
    for i in range(n + 1):
        v_rx = v[i - shift] if i >= shift else 0.0
        # the master is massless: the operator's force is the channel's, f_h = F_m(x_m', v~)
        xd = (r(t[i]) - k_h * x[i] + root * v_rx) / (b + b_h)
        f_h[i], u[i] = waves_at_master(b, xd, v_rx)
        u_rx = u[i - shift] if i >= shift else 0.0
        f_c = k * x_c[i]
        v[i] = u_rx - math.sqrt(2 / b) * f_c
        if i < n:
            x[i + 1] = x[i] + h * xd
            x_c[i + 1] = x_c[i] + h * (root * u_rx - f_c) / b
    x_c = np.array(x_c)
    return {"time": t, "master.x": np.array(x), "slave.x": x_c, "operator.f": np.array(f_h),
            "environment.f": -k * x_c}


def test_a_lossless_wave_line_ending_in_a_spring_shows_the_transmission_line_impedance():
    """Z_in = b (1 + G e^(-2jwT)) / (1 - G e^(-2jwT)), G = (Z_L - b) / (Z_L + b), Z_L = k / (jw):
    what the operator feels through a lossless line of impedance b and delay T. The parameters put
    no pole and no zero of Z_in in the band (atan(w b / k) + w T < pi / 2 up to 60 rad/s), so the
    relative error is well posed; tolerance 1 % as for the delayed position-force loop (explicit Euler's
    spring is k h / (z - 1) against k / (jw), 0.3 % at 60 rad/s). The line is lossless: Re Z_in = 0
    within the same 1 % of |Z_in|."""
    b, k, delay = WAVE_LINE["b"], WAVE_LINE["k"], WAVE_LINE["delay"]
    ident = identify(wave_line_run(), MULTISINE, 0.0, k, 1.0, 1.0)
    w = ident["omega"]
    z_l = k / (1j * w)
    gamma = (z_l - b) / (z_l + b) * np.exp(-2j * w * delay)
    expected = b * (1 + gamma) / (1 - gamma)
    assert np.max(np.abs(ident["z_t"] / expected - 1)) < 0.01
    assert np.max(np.abs(ident["z_t"].real) / np.abs(ident["z_t"])) < 0.01
    # without the delay it would be the spring itself; with it the line adds what differs
    assert np.max(np.abs(expected / z_l - 1)) > 0.1

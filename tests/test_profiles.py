"""Unit tests of plant.profiles: every kind's value against its formula, its derivative against a
central finite difference of the value (away from kinks), and the validation errors.

Expected values are the formulas of the module docstring / docs/MODEL.md section 5 evaluated by hand
(e.g. sin(2.5 pi) = 1), integrals computed independently (scipy quad for the chirp phase) or
mathematical identities (Parseval for the multisine's mean square).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from plant.profiles import (MAX_COMPONENTS, MAX_TABLE_BYTES, PROFILE_KINDS, ProfileError, ProfileSpec,
                            make_profile, multisine_frequencies)

FD_H = 1e-6


def central_difference(f, t, h=FD_H):
    return (f(t + h) - f(t - h)) / (2 * h)


def assert_derivative_matches_fd(profile, times, third_derivative_bound, amplitude, omega_max, h=FD_H):
    """|s'(t) - central FD| <= truncation + rounding.

    truncation: h^2 / 6 sup|s'''|;  rounding: each value carries <= 4 eps (|s| + A (2 + w_max |t|))
    (the sine argument w t is rounded to eps |w t|, scaled by the amplitude A), and the difference
    of two such values is divided by 2 h.
    """
    eps = np.finfo(float).eps
    for t in times:
        fd = central_difference(profile.value, t, h)
        value_rounding = 4 * eps * (abs(profile.value(t)) + amplitude * (2 + omega_max * (abs(t) + h)))
        tol = third_derivative_bound * h ** 2 / 6 + value_rounding / h
        assert abs(profile.derivative(t) - fd) <= tol, (profile.kind, t, profile.derivative(t), fd, tol)


def test_all_kinds_are_listed():
    assert set(PROFILE_KINDS) == {"constant", "step", "sine", "raised_cosine", "piecewise_sine",
                                  "chirp", "multisine", "table"}


def test_constant():
    p = make_profile(ProfileSpec("constant", offset=0.5))
    for t in (-1.0, 0.0, 0.3, 10.0, 1e6):
        assert p.value(t) == 0.5
        assert p.derivative(t) == 0.0
    assert p.kind == "constant"


def test_step():
    p = make_profile(ProfileSpec("step", offset=1.0, amplitude=-3.0, t1=2.0))
    assert p.value(0.0) == 1.0
    assert p.value(1.999999) == 1.0
    assert p.value(2.0) == -2.0  # s = offset + amplitude for t >= t1
    assert p.value(7.0) == -2.0
    for t in (0.5, 1.9, 2.1, 5.0):
        assert p.derivative(t) == 0.0
        assert central_difference(p.value, t) == 0.0


def test_sine():
    c, a, w, ph = 0.2, 1.5, 2.0, 0.3
    p = make_profile(ProfileSpec("sine", offset=c, amplitude=a, omega=w, phase=ph))
    # hand-evaluated points: w t + ph = pi/2 -> c + a;  w t + ph = pi -> c;  = 3 pi/2 -> c - a
    for arg, expected in ((math.pi / 2, c + a), (math.pi, c), (3 * math.pi / 2, c - a), (ph, c + a * math.sin(ph))):
        t = (arg - ph) / w
        assert p.value(t) == pytest.approx(expected, rel=1e-14, abs=1e-14)
    # derivative: a w cos(w t + ph), zero at the peak, -a w at the zero crossing pi
    assert p.derivative((math.pi / 2 - ph) / w) == pytest.approx(0.0, abs=1e-14)
    assert p.derivative((math.pi - ph) / w) == pytest.approx(-a * w, rel=1e-14)
    assert_derivative_matches_fd(p, np.linspace(0.0, 7.0, 15), a * w ** 3, a, w)


def test_raised_cosine_case_II_operator_force():
    # Case II: f_rh = 50 - 50 cos(pi t) = 0 + 50 (1 - cos(pi t))
    p = make_profile(ProfileSpec("raised_cosine", offset=0.0, amplitude=50.0, omega=math.pi))
    assert p.value(0.0) == 0.0
    assert p.value(0.5) == pytest.approx(50.0, rel=1e-14)
    assert p.value(1.0) == pytest.approx(100.0, rel=1e-15)
    assert p.value(2.0) == pytest.approx(0.0, abs=1e-12)
    assert p.value(1 / 3) == pytest.approx(25.0, rel=1e-13)  # cos(pi/3) = 1/2
    # derivative 50 pi sin(pi t): 0 at t = 0, 50 pi at t = 0.5
    assert p.derivative(0.0) == 0.0
    assert p.derivative(0.5) == pytest.approx(50 * math.pi, rel=1e-15)
    assert_derivative_matches_fd(p, np.linspace(0.05, 6.0, 13), 50 * math.pi ** 3, 50.0, math.pi)


CASE_II_DIST = ProfileSpec("piecewise_sine", offset=0.0, amplitude=2.0, omega=math.pi, t1=2.0, t2=4.5)


def test_piecewise_sine_case_II_values():
    p = make_profile(CASE_II_DIST)
    for t in (0.0, 1.0, 2.0):                       # 0 for t <= 2
        assert p.value(t) == 0.0
    assert p.value(2.5) == pytest.approx(2.0, rel=1e-15)      # 2 sin(2.5 pi) = 2
    assert p.value(3.0) == pytest.approx(0.0, abs=1e-14)      # 2 sin(3 pi) = 0
    assert p.value(3.5) == pytest.approx(-2.0, rel=1e-15)     # 2 sin(3.5 pi) = -2
    assert p.value(13 / 6) == pytest.approx(1.0, rel=1e-13)   # 2 sin(pi/6 + 2 pi) = 1
    assert p.value(4.5) == pytest.approx(2.0, rel=1e-15)      # 2 sin(4.5 pi) = 2
    for t in (4.50001, 5.0, 10.0):                 # 2 for t > 4.5
        assert p.value(t) == 2.0


def test_piecewise_sine_case_II_continuity_and_kinks():
    p = make_profile(CASE_II_DIST)
    h = 1e-7
    # continuous at t1 = 2 and t2 = 4.5 (sin(2 pi) = 0, sin(4.5 pi) = 1): jumps O(slope * h) only
    assert abs(p.value(2.0 + h) - p.value(2.0)) <= 2 * math.pi * h * (1 + 1e-6)
    assert abs(p.value(4.5 + h) - p.value(4.5)) <= 1e-12
    assert abs(p.value(4.5) - p.value(4.5 - h)) <= 1e-12   # slope 0 there: O(h^2)
    # slope jumps at t = 2: 0 on the left, 2 pi cos(2 pi) = 2 pi on the right
    left = (p.value(2.0) - p.value(2.0 - h)) / h
    right = (p.value(2.0 + h) - p.value(2.0)) / h
    assert left == 0.0
    assert right == pytest.approx(2 * math.pi, rel=1e-6)
    assert p.derivative(2.0 - 1e-9) == 0.0
    assert p.derivative(2.0 + 1e-9) == pytest.approx(2 * math.pi, rel=1e-12)
    # no slope jump at 4.5: 2 pi cos(4.5 pi) = 0 = the slope of the constant after it
    assert p.derivative(4.5) == pytest.approx(0.0, abs=1e-14)
    assert p.derivative(4.6) == 0.0
    # derivative = central FD away from the kink at 2
    times = [0.5, 1.5, 2.1, 2.5, 3.0, 3.3, 4.0, 4.4, 5.0, 8.0]
    assert_derivative_matches_fd(p, times, 2 * math.pi ** 3, 2.0, math.pi)


def test_piecewise_sine_with_offset():
    p = make_profile(ProfileSpec("piecewise_sine", offset=1.0, amplitude=5.0, omega=math.pi, t1=2.0, t2=4.5))
    assert p.value(1.0) == 1.0
    assert p.value(2.5) == pytest.approx(6.0, rel=1e-15)
    assert p.value(9.0) == 6.0


def test_chirp_value_and_derivative():
    c, a, w0, w1, D = 0.1, 2.0, 1.0, 9.0, 4.0
    p = make_profile(ProfileSpec("chirp", offset=c, amplitude=a, omega=w0, omega_end=w1, duration=D))

    def freq(t):  # phi'(t) from the docstring: linear sweep, then hold omega_end
        return w0 + (w1 - w0) * t / D if t <= D else w1

    for t in (0.0, 0.7, 2.0, 3.9, 4.0, 4.3, 7.5):
        phi = quad(freq, 0.0, t, points=[D] if t > D else None, epsabs=1e-13, epsrel=1e-13)[0]
        assert p.value(t) == pytest.approx(c + a * math.sin(phi), rel=1e-12, abs=1e-12)
        assert p.derivative(t) == pytest.approx(a * freq(t) * math.cos(phi), rel=1e-12, abs=1e-12)
    assert p.value(0.0) == c
    # s'' <= a (w1^2 + rate), s''' <= a (w1^3 + 3 w1 rate) -> bound with a w1^3 * 2
    times = [0.3, 1.1, 2.6, 3.5, 3.99, 4.01, 5.0, 6.2]
    assert_derivative_matches_fd(p, times, 2 * a * w1 ** 3, a, w1)
    # the instantaneous frequency is continuous at D: so is the derivative
    assert p.derivative(D - 1e-9) == pytest.approx(p.derivative(D + 1e-9), rel=1e-6)


def test_multisine_frequencies_are_log_spaced():
    w = multisine_frequencies(0.5, 40.0, 9)
    assert len(w) == 9
    assert w[0] == 0.5
    assert w[-1] == pytest.approx(40.0, rel=1e-14)
    ratios = np.diff(np.log(w))
    assert ratios == pytest.approx(np.full(8, math.log(80.0) / 8), rel=1e-12)
    assert multisine_frequencies(2.0, 7.0, 1) == [2.0]


def _grid_avg_cos_bound(w, n, dt):
    """|(1/n) sum_{i<n} cos(w i dt + p)| <= 1 / (n |sin(w dt / 2)|) (geometric sum), any phase p."""
    return 1.0 / (n * abs(math.sin(w * dt / 2)))


def _mean_square_bound(freqs, gain, n, dt):
    """|grid mean of (sum_k gain sin(w_k t + p_k))^2 - N gain^2 / 2| upper bound, any phases.

    sin(a) sin(b) = (cos(a - b) - cos(a + b)) / 2: the self terms leave gain^2 / 2 plus a
    cos(2 w t) term, the cross terms only cosines of w_j -+ w_k.
    """
    bound = 0.0
    for j, wj in enumerate(freqs):
        bound += gain ** 2 / 2 * _grid_avg_cos_bound(2 * wj, n, dt)
        for k, wk in enumerate(freqs):
            if j != k:
                bound += gain ** 2 / 2 * (_grid_avg_cos_bound(wj - wk, n, dt) + _grid_avg_cos_bound(wj + wk, n, dt))
    return bound


def test_multisine_value_mean_square_and_crest_factor():
    c, a, w0, w1, N = 0.3, 2.0, 1.0, 10.0, 8
    p = make_profile(ProfileSpec("multisine", offset=c, amplitude=a, omega=w0, omega_end=w1, count=N))
    freqs = multisine_frequencies(w0, w1, N)
    n, dt = 100_000, 0.01
    v = np.array([p.value(i * dt) for i in range(n)]) - c
    gain = a / math.sqrt(N)
    # the documented formula: Schroeder phases p_k = -pi k (k + 1) / N, k = 0..N-1
    for t in (0.0, 0.37, 2.0, 13.1):
        expected = c + gain * sum(math.sin(wk * t - math.pi * k * (k + 1) / N) for k, wk in enumerate(freqs))
        assert p.value(t) == pytest.approx(expected, rel=1e-13, abs=1e-13)
    mean_bound = sum(gain * _grid_avg_cos_bound(wk, n, dt) for wk in freqs)
    ms_bound = _mean_square_bound(freqs, gain, n, dt)
    # mean = offset, mean square = a^2 / 2 (Parseval, distinct frequencies), so rms = a / sqrt(2)
    assert abs(v.mean()) <= mean_bound
    assert abs(np.mean(v ** 2) - a ** 2 / 2) <= ms_bound
    assert ms_bound < 0.02 * a ** 2 / 2  # the check is not vacuous
    # the peak can never exceed the in-phase sum a sqrt(N); crest factor below the in-phase sqrt(2N)
    peak, rms = np.abs(v).max(), math.sqrt(np.mean(v ** 2))
    assert peak <= a * math.sqrt(N) * (1 + 1e-12)
    assert peak / rms < math.sqrt(2 * N)
    # derivative: FD; |s'''| <= gain * sum w_k^3
    assert_derivative_matches_fd(p, [0.0, 0.4, 1.3, 2.7, 5.5, 11.0], gain * sum(wk ** 3 for wk in freqs),
                                 gain * N, w1)


def _write_table(tmp_path, text, name="table.csv"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_table_linear_interpolation(tmp_path):
    path = _write_table(tmp_path, "time,value\n0.0,1.0\n1.0,3.0\n3.0,-1.0\n# comment row\n4.0,-1.0\n")
    p = make_profile(ProfileSpec("table", table=path))
    expected = {-2.0: 1.0, 0.0: 1.0, 0.25: 1.5, 0.5: 2.0, 1.0: 3.0, 2.0: 1.0, 2.5: 0.0,
                3.0: -1.0, 3.5: -1.0, 4.0: -1.0, 9.0: -1.0}
    for t, s in expected.items():
        assert p.value(t) == pytest.approx(s, rel=1e-15, abs=1e-15), t
    # slope of the segment; zero outside the table
    slopes = {-1.0: 0.0, 0.3: 2.0, 0.99: 2.0, 1.5: -2.0, 2.9: -2.0, 3.5: 0.0, 5.0: 0.0}
    for t, ds in slopes.items():
        assert p.derivative(t) == pytest.approx(ds, rel=1e-15, abs=1e-15), t
    # central FD away from the knots 0, 1, 3
    for t in (-1.0, 0.3, 0.7, 1.5, 2.2, 3.5, 4.5, 6.0):
        assert central_difference(p.value, t) == pytest.approx(p.derivative(t), rel=1e-8, abs=1e-8)


def test_table_offset_and_single_row(tmp_path):
    path = _write_table(tmp_path, "0,2\n2,6\n")  # no header
    p = make_profile(ProfileSpec("table", table=path, offset=10.0))
    assert p.value(1.0) == pytest.approx(14.0, rel=1e-15)
    assert p.value(-5.0) == 12.0 and p.value(5.0) == 16.0
    single = make_profile(ProfileSpec("table", table=_write_table(tmp_path, "t,v\n1.5,7\n", "one.csv")))
    assert single.value(-3.0) == 7.0 and single.value(8.0) == 7.0 and single.derivative(1.5) == 0.0


# --------------------------------------------------------------------------------------------
# validation errors
# --------------------------------------------------------------------------------------------

def test_unknown_kind():
    with pytest.raises(ProfileError) as err:
        make_profile(ProfileSpec("sawtooth"))
    msg = str(err.value)
    assert msg.startswith("profile = 'sawtooth'")
    for kind in PROFILE_KINDS:
        assert kind in msg


@pytest.mark.parametrize("name", ["offset", "amplitude", "omega", "omega_end", "phase", "t1", "t2", "duration"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_non_finite_fields_rejected(name, bad):
    with pytest.raises(ProfileError) as err:
        make_profile(ProfileSpec("sine", **{name: bad}))
    assert str(err.value).startswith(f"{name} = {bad!r}: expected a finite number")


def test_piecewise_sine_rejects_t2_before_t1():
    with pytest.raises(ProfileError) as err:
        make_profile(ProfileSpec("piecewise_sine", amplitude=2.0, omega=math.pi, t1=4.5, t2=2.0))
    msg = str(err.value)
    assert msg.startswith("t2 = 2.0") and "t1 = 4.5" in msg


def test_chirp_and_multisine_field_checks():
    with pytest.raises(ProfileError, match=r"^duration = 0\.0"):
        make_profile(ProfileSpec("chirp", omega=1.0, omega_end=2.0, duration=0.0))
    with pytest.raises(ProfileError, match=r"^count = 0"):
        make_profile(ProfileSpec("multisine", omega=1.0, omega_end=2.0, count=0))
    with pytest.raises(ProfileError, match=r"^omega = 0\.0"):
        make_profile(ProfileSpec("multisine", omega=0.0, omega_end=2.0, count=3))
    with pytest.raises(ProfileError, match=r"^omega = 3\.0"):
        make_profile(ProfileSpec("multisine", omega=3.0, omega_end=2.0, count=3))


def test_table_missing_file(tmp_path):
    missing = str(tmp_path / "nope.csv")
    with pytest.raises(ProfileError) as err:
        make_profile(ProfileSpec("table", table=missing))
    msg = str(err.value)
    assert msg.startswith(f"table = {missing!r}") and "cannot read" in msg
    with pytest.raises(ProfileError, match=r"^table = ''"):
        make_profile(ProfileSpec("table", table=""))


@pytest.mark.parametrize("rows", ["0,1\n1,2\n1,3\n", "0,1\n2,2\n1,3\n"])
def test_table_rejects_non_increasing_times(tmp_path, rows):
    path = _write_table(tmp_path, "time,value\n" + rows)
    with pytest.raises(ProfileError) as err:
        make_profile(ProfileSpec("table", table=path))
    assert str(err.value).startswith(f"table = {path!r}") and "strictly increasing" in str(err.value)


def test_table_rejects_bad_row(tmp_path):
    path = _write_table(tmp_path, "time,value\n0,1\nx,2\n")
    with pytest.raises(ProfileError, match="row 3"):
        make_profile(ProfileSpec("table", table=path))


def test_error_messages_carry_the_prefix(tmp_path):
    cases = [
        (ProfileSpec("sawtooth"), "f_rh_profile = "),
        (ProfileSpec("sine", offset=float("nan")), "f_rh_offset = "),
        (ProfileSpec("piecewise_sine", t1=3.0, t2=1.0), "f_rh_t2 = "),
        (ProfileSpec("table", table=str(tmp_path / "missing.csv")), "f_rh_table = "),
    ]
    for spec, start in cases:
        with pytest.raises(ProfileError) as err:
            make_profile(spec, prefix="f_rh_")
        assert str(err.value).startswith(start), str(err.value)
    path = _write_table(tmp_path, "0,1\n0,2\n")
    with pytest.raises(ProfileError) as err:
        make_profile(ProfileSpec("table", table=path), prefix="d_m_")
    assert str(err.value).startswith("d_m_table = ")


def test_work_is_bounded_whatever_the_fields(tmp_path):
    """A host may set any value: no profile makes a call cost unbounded time or memory."""
    with pytest.raises(ProfileError, match=rf"^count = {MAX_COMPONENTS + 1}: expected an integer from 1 to "):
        make_profile(ProfileSpec("multisine", omega=1.0, omega_end=2.0, count=MAX_COMPONENTS + 1))
    with pytest.raises(ProfileError, match=r"^omega_end = 1e\+20: expected at most harmonic"):
        make_profile(ProfileSpec("multisine", omega=1.0, omega_end=1e20, count=3, base_period=1.0))
    with pytest.raises(ProfileError, match=r"^table = '/dev/zero': expected a regular file"):
        make_profile(ProfileSpec("table", table="/dev/zero"))
    big = tmp_path / "big.csv"
    with open(big, "wb") as handle:                   # sparse: the size is what is checked
        handle.truncate(MAX_TABLE_BYTES + 1)
    with pytest.raises(ProfileError, match=rf"^table = '{big}': expected a file of at most 16 MiB"):
        make_profile(ProfileSpec("table", table=str(big)))
    largest = make_profile(ProfileSpec("multisine", amplitude=1.0, omega=1.0, omega_end=2.0, count=MAX_COMPONENTS))
    assert math.isfinite(largest.value(0.5)) and largest.value(0.5) != 0

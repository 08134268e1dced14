"""reference/linear.py and studies/linear_boundaries.py: the linearised loop.

1. Known answers. pf-pd on plants without Coriolis and gravity terms varying with the state
   (c_q = c_qd = 0; g1 = m1 = 0 already) is a linear loop: its one-step map is affine, and its
   matrix is written out below from the equations (the RK4 of q'' = const is exact, the law and
   the contacts are linear), with the delay lines as shift registers. The method's multipliers
   must be that matrix's eigenvalues: around the equilibrium (Case I) per step, and around the
   periodic orbit (Case II, multiple shooting over 2 s) as its 2000th power.
2. The Jacobian against finite differences of the loop itself (NDOB, nonlinear, controller every
   3 steps, delays of 3 and 4 steps): the product of the rounds' core Jacobians against central
   differences of the whole state through loop.run; the array evaluation against floats.
3. Against the simulation verdict (studies.stability.judge): the simulation's contraction factor
   per period and rho estimate the same dominant multiplier. The series come from co-simulations
   of the FMUs for two points, from the pure loop for the others (tests/test_loop.py: the loop is
   the co-simulation, bitwise on the positions and forces). Measured (judge's factor on the
   series below vs rho): Case II OCC 9 ms 0.6448 vs 0.6442, 12 ms 0.9464 vs 0.9461, 13 ms 1.0587
   vs 1.0579 (judged at 18.5 s); Case I OCC, DC, MSSMC at the base step over 20 s: equal to 5
   digits (0.56741, 0.56741, 0.59862; pf-pd 0.61929 too); Case I OCC 16 ms 0.50588 both. The
   tolerance, 0.005 per period, is the resolution of the simulation's fit over few windows (its
   factor moves by 0.003 between 18.5 s and 60 s for 9 ms: 0.6448 -> 0.6421, and Case I OCC's by
   0.025 between 8 s and 20 s, from the faster modes still in the early windows), not a fit to
   these numbers.
"""
from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import EXIT_USAGE
from reference import models
from reference.linear import GridTooLong, Tangent, analyse
from reference.loop import Loop, UnsupportedSystem
from studies import cli, stability
from studies.linear_boundaries import _interior, _search, linear_boundaries, linear_point
from studies.system import case_constants, configure

LINEAR_PLANTS = ("master.c_q=0.0", "master.c_qd=0.0", "slave.c_q=0.0", "slave.c_qd=0.0")


# -- 1. known answers -------------------------------------------------------------------------------
def pfpd_matrix(system, lag_fwd: int, lag_bwd: int) -> np.ndarray:
    """The one-step matrix of the linear pf-pd loop (Gauss-Seidel: master, slave, operator,
    environment, local part, remote part; every component at the base step h), written out:

      state at the start of round k: q_m, q_m', q_s, q_s', f_h, f_e, tau_m, tau_s (row k),
        x_m_tx and x_m'_tx of rows k .. k + 1 - lag_fwd (the remote part reads row k + 1 - lag_fwd),
        f_e_tx of rows k .. k - lag_bwd (the local part, before the remote one, reads row k - lag_bwd)
      plant      a = (tau - l f) / m0 (+ constants), q+ = q + h q' + h^2 a / 2, q'+ = q' + h a
      contact    f+ = -b l q'+ - k l q+ (+ constants)
      local      tau_m+ = 2 l f_h+ + l (beta f_e_rx - b_m l q_m'+) (+ g0); sends l q_m+, l q_m'+
      remote     tau_s+ = 2 l f_e+ + l (K_p (x_m_rx / alpha - l q_s+) + K_d (x_m'_rx / alpha - l q_s'+))
                 (+ g0); sends f_e+
    """
    tm = models.teleop(system)
    h = system.step
    local, remote = tm.parts["local"], tm.parts["remote"]
    names = ["q_m", "qd_m", "q_s", "qd_s", "f_h", "f_e", "tau_m", "tau_s"]
    names += [f"x{j}" for j in range(lag_fwd)] + [f"xd{j}" for j in range(lag_fwd)]
    names += [f"e{j}" for j in range(lag_bwd + 1)]
    at = {n: i for i, n in enumerate(names)}
    N = len(names)

    def e(name):
        v = np.zeros(N)
        v[at[name]] = 1.0
        return v

    def plant(robot, q, qd, tau, f):
        l, m0 = robot.params.l, robot.params.m0
        a = (e(tau) - l * e(f)) / m0
        return e(q) + h * e(qd) + h * h / 2 * a, e(qd) + h * a

    m, s = tm.master.params, tm.slave.params
    q_m, qd_m = plant(tm.master, "q_m", "qd_m", "tau_m", "f_h")
    q_s, qd_s = plant(tm.slave, "q_s", "qd_s", "tau_s", "f_e")
    f_h = -tm.operator.params.b * m.l * qd_m - tm.operator.params.k * m.l * q_m
    f_e = -tm.environment.params.b * s.l * qd_s - tm.environment.params.k * s.l * q_s
    beta, alpha = local.scaling.beta, remote.scaling.alpha
    tau_m = 2 * m.l * f_h + m.l * (beta * e(f"e{lag_bwd}") - local.gains.b_m * m.l * qd_m)
    x_tx, xd_tx = m.l * q_m, m.l * qd_m
    x_rx = x_tx if lag_fwd == 0 else e(f"x{lag_fwd - 1}")
    xd_rx = xd_tx if lag_fwd == 0 else e(f"xd{lag_fwd - 1}")
    g = remote.gains
    tau_s = 2 * s.l * f_e + s.l * (g.K_p * (x_rx / alpha - s.l * q_s) + g.K_d * (xd_rx / alpha - s.l * qd_s))
    A = np.zeros((N, N))
    for name, row in zip(names[:8], (q_m, qd_m, q_s, qd_s, f_h, f_e, tau_m, tau_s)):
        A[at[name]] = row
    for j in range(lag_fwd):
        A[at[f"x{j}"]] = x_tx if j == 0 else e(f"x{j - 1}")
        A[at[f"xd{j}"]] = xd_tx if j == 0 else e(f"xd{j - 1}")
    for j in range(lag_bwd + 1):
        A[at[f"e{j}"]] = f_e if j == 0 else e(f"e{j - 1}")
    return A


def significant(z, floor=1e-3):
    """|z| > floor, sorted: the zero multipliers of shift registers are defective (Jordan blocks)
    and computed only to eps^(1/m)."""
    z = np.asarray(z)
    return np.sort_complex(np.round(z[np.abs(z) > floor], 12))


def test_the_linear_loop_equilibrium_has_the_matrix_eigenvalues():
    system = configure(case=1, controller="pf-pd", delay_fwd=0.003, delay_bwd=0.002, sets=LINEAR_PLANTS)
    A = pfpd_matrix(system, 3, 2)
    z_hand = np.linalg.eigvals(A)
    a = analyse(system, 1.0, 0.0)
    assert a.kind == "equilibrium" and a.grid_rounds == 1 and a.converged
    # the energy ports' running energy, held force and port position are the only entries beyond
    # the matrix's (they never act on the loop: readouts, left out of the spectrum)
    names = Loop(system).names
    assert sorted(a.readouts) == ["controller.[0]:port_energy", "controller.[1]:held_force",
                                  "controller.[2]:port_position", "controller_remote.[0]:port_energy",
                                  "controller_remote.[1]:held_force", "controller_remote.[2]:port_position"]
    assert a.state_size - len(a.readouts) == len(A)
    loop_part = [i for i, n in enumerate(names) if n not in a.readouts]
    z = np.linalg.eigvals(a.monodromy[np.ix_(loop_part, loop_part)]) * math.exp(a.log_scale)
    hand, mine = significant(z_hand), significant(z)
    assert len(hand) == len(mine) >= 6
    assert np.max(np.abs(hand - mine)) <= 1e-8
    rho_step = float(np.max(np.abs(z_hand)))
    assert a.rho_step == pytest.approx(rho_step, rel=1e-10)
    assert a.rho == pytest.approx(rho_step ** 1000, rel=1e-6)       # per P = 1 s
    assert 0.1 < a.rho < 1.0                                        # a decay to be measured, not 0


def test_the_linear_loop_orbit_has_the_matrix_power():
    """Case II: periodic forcing, an affine loop: the monodromy over P is A^2000 wherever the orbit is."""
    system = configure(case=2, controller="pf-pd", delay_fwd=0.002, delay_bwd=0.003, sets=LINEAR_PLANTS)
    A = pfpd_matrix(system, 2, 3)
    a = analyse(system, 2.0, 4.5)
    assert a.kind == "periodic orbit" and a.grid_rounds == 2000 and a.segments == 4 and a.converged
    assert a.residual <= 1e-6
    rho_step = float(np.max(np.abs(np.linalg.eigvals(A))))
    assert a.rho == pytest.approx(rho_step ** 2000, rel=1e-6)
    assert a.rho_step == pytest.approx(rho_step, rel=1e-9)
    # the dominant multiplier's frequency: arg(z) over the period, against A's dominant eigenvalue
    lam = max(np.linalg.eigvals(A), key=abs)
    expected = (np.angle(lam) * 2000 / (2 * math.pi) % 1.0) / 2.0      # modulo 1 / P (0.5 Hz)
    got = a.multipliers[0].frequency_hz % 0.5
    assert min(abs(got - expected), 0.5 - abs(got - expected)) <= 1e-6


# -- 2. the Jacobian against finite differences of the loop ------------------------------------------
@pytest.fixture(scope="module")
def nonlinear():
    system = configure(case=2, controller="ndob", controller_step=0.003, delay_fwd=0.003, delay_bwd=0.004)
    loop = Loop(system)
    start = loop.run(0, loop.initial(), 4700)          # after the disturbances settle: a moving state
    scales = np.maximum(np.abs(start.x), 1e-3)
    return loop, start, scales


def test_the_product_of_round_jacobians_is_the_derivative_of_the_run(nonlinear):
    loop, start, scales = nonlinear
    rounds = 60
    M = Tangent(loop, scales).sweep(start.k, start.x, rounds).monodromy
    F = np.empty_like(M)
    for j in range(loop.size):
        d = 1e-6 * scales[j]
        xp, xm = start.x.copy(), start.x.copy()
        xp[j] += d
        xm[j] -= d
        F[:, j] = (loop.run(start.k, xp, rounds).x - loop.run(start.k, xm, rounds).x) / (2 * d)
    # row by row, relative to the row's largest entry; measured 4e-9 (60 rounds) to 2e-7 (300 rounds,
    # pf-pd): the whole-state differences carry the rounding and truncation of 60 nonlinear rounds
    top = np.max(np.abs(M), axis=1, keepdims=True)
    moving = top[:, 0] > 0           # rows of an exogenous signal's delay line (f_re') are 0
    assert np.array_equal(F[~moving], M[~moving])
    error = np.max(np.abs(F - M)[moving] / top[moving])
    assert error <= 1e-6
    assert np.max(np.abs(M - np.eye(loop.size))) > 0.1    # not a trivial product


def test_the_array_evaluation_is_the_float_one(nonlinear):
    loop, start, scales = nonlinear
    vector = Tangent(loop, scales, method="vectorised").sweep(start.k, start.x, 40)
    scalar = Tangent(loop, scales, method="scalar").sweep(start.k, start.x, 40)
    assert vector.method == "vectorised" and scalar.method == "scalar"
    assert vector.check <= 1e-12                         # unperturbed arrays reproduce the float run
    assert np.max(np.abs(vector.monodromy - scalar.monodromy)) <= 1e-8 * np.max(np.abs(scalar.monodromy))


def test_held_constants_of_a_part_are_set_apart():
    """MSSMC holds x~_X(0), x~_X'(0), x~_F'(0) in its state: multipliers exactly 1 that are not
    dynamics. They form the autonomous block; rho is the loop's (the simulation: 0.59862 per 1 s)."""
    a = analyse(configure(case=1, controller="mssmc"), 1.0, 0.0)
    assert {"controller.xc[0]:x_X0", "controller.xc[1]:xd_X0", "controller.xc[2]:xd_F0"} <= set(a.autonomous)
    assert not any(name.startswith(("controller.xc[3]", "controller.xc[4]")) for name in a.autonomous)
    assert a.autonomous_rho == pytest.approx(1.0, abs=1e-9)
    assert a.stable and a.rho == pytest.approx(0.59862, abs=1e-5)


def test_a_case_i_fixed_point_is_an_equilibrium():
    system = configure(case=1, controller="occ", controller_step=0.003, t_end=40.0)
    loop = Loop(system)
    a = analyse(system, 1.0, 0.0, loop=loop)
    assert a.kind == "equilibrium" and a.grid_rounds == 3 and a.converged
    assert a.equilibrium_deviation <= 1e-10
    # where a long simulation ends up (velocities at 0, to 1e-9; the rest relative)
    end = loop.run(0, loop.initial(), 40000)
    big = np.abs(end.x) > 1e-6
    assert big.sum() >= 6
    assert np.max(np.abs(end.x - a.x)[big] / np.abs(end.x[big])) <= 1e-6
    assert np.max(np.abs(end.x - a.x)[~big]) <= 1e-9


def test_only_the_round_trip_counts():
    """A central controller at the local site: every loop through the slave crosses the channel
    both ways, so the multipliers depend on the sum of the delays only (the delay lines of both
    directions, 1 and 4 columns wide, must be right for this to hold)."""
    rho = [analyse(configure(case=1, controller="occ", delay_fwd=f, delay_bwd=b), 1.0, 0.0).rho
           for f, b in ((0.004, 0.004), (0.008, 0.0), (0.0, 0.008), (0.003, 0.005))]
    # rho per 1 s is the step's multiplier to the 1000th power: the differences' noise of ~1e-10
    # per step (measured 1.4e-7 here) shows 1000 times
    assert max(rho) - min(rho) <= 1e-6 * rho[0]
    # round trips of 9 and 10 steps: the last stable one and the first unstable one
    nine = analyse(configure(case=1, controller="occ", delay_fwd=0.005, delay_bwd=0.004), 1.0, 0.0).rho
    ten = analyse(configure(case=1, controller="occ", delay_fwd=0.006, delay_bwd=0.004), 1.0, 0.0).rho
    assert nine < 1.0 < ten


def test_a_loop_that_runs_beyond_the_models_is_diverged_not_an_error():
    """Case II NDOB at 50 ms each way (the top of the study's delay bracket): the state overflows
    within a shooting segment and sin(inf) fails in the models' perturbed rounds."""
    p = linear_point(2, "ndob", 1e-3, delay_fwd=0.05, delay_bwd=0.05)
    assert p.kind == "diverged" and not p.stable and p.rho == math.inf, p.reason


def test_a_grid_period_beyond_the_limit_is_refused():
    system = configure(case=2, controller="occ", step=1e-4, controller_step=0.0127)
    with pytest.raises(GridTooLong, match="127 forcing periods"):
        analyse(system, 2.0, 4.5)


@pytest.mark.parametrize("law, reason", [("wave", "sample counts"), ("tdpa", "switch on the sign")])
def test_a_law_without_a_steady_state_to_linearise_is_refused(law, reason):
    with pytest.raises(UnsupportedSystem, match=f"does not apply: .*{reason}"):
        analyse(configure(case=1, controller=law, delay_fwd=0.01, delay_bwd=0.01), 1.0, 0.0)


def test_the_linear_boundaries_refuse_such_a_law_before_any_run(tmp_path, capsys):
    code = cli.main(["boundaries", "--method", "both", "--case", "1", "--controller", "wave",
                     "--out", str(tmp_path)])
    assert code == EXIT_USAGE
    err = capsys.readouterr().err
    assert "controller = 'wave'" in err and "--method simulation" in err
    assert not (tmp_path / "boundaries.csv").exists() and not (tmp_path / "points.csv").exists()


# -- 3. against the simulation verdict ---------------------------------------------------------------
FACTOR_TOLERANCE = 0.005


def verdict(case: int, data: dict, sampling_period=None):
    c = case_constants(case)
    scales = {"e_P": float(np.max(np.abs(data["master.x"]))), "e_F": float(np.max(np.abs(data["operator.f"])))}
    return stability.judge(data["time"], {"e_P": data["e_P"], "e_F": data["e_F"]}, scales, c.period,
                           bool(data["diverged"]), c.settle_after, sampling_period, final=True)


def cosimulate(system) -> dict:
    from orchestrator.results import read_results
    from orchestrator.run import run_system
    with tempfile.TemporaryDirectory(prefix="teleop-linear-") as folder:
        result = run_system(system, Path(folder), progress=False, plot=False)
        data = read_results(Path(folder) / "results.csv")
    data["diverged"] = bool(result.summary["diverged"])
    return data


def linear(system, case):
    c = case_constants(case)
    return analyse(system, c.period, c.settle_after)


@pytest.mark.parametrize("sampling", [0.009, 0.012])
def test_the_slow_decays_of_case_ii_occ_are_the_dominant_multiplier(sampling):
    """Judged at 18.5 s as a growing run would be (tests/test_stability.py: stable at 18.5 s)."""
    system = configure(case=2, controller="occ", controller_step=sampling, t_end=18.5)
    a = linear(system, 2)                                  # before the FMUs of other tests load
    v = verdict(2, Loop(system).simulate(), sampling)
    assert v.verdict == "stable" and a.stable
    assert abs(a.rho - v.factor) <= FACTOR_TOLERANCE, (a.rho, v.factor)


def test_the_slow_growth_of_case_ii_occ_at_13_ms_is_the_dominant_multiplier():
    system = configure(case=2, controller="occ", controller_step=0.013, t_end=18.5)
    a = linear(system, 2)
    v = verdict(2, cosimulate(system), 0.013)
    assert v.verdict == "unstable" and not a.stable
    assert abs(a.rho - v.factor) <= FACTOR_TOLERANCE, (a.rho, v.factor)
    assert 1.0 < a.rho < 1.1                                # slow: 5.8 % per period


def test_the_case_i_limit_cycle_at_5_ms_delay_is_an_unstable_equilibrium():
    """The co-simulation holds a bounded limit cycle (judge: sustained oscillation); around the
    equilibrium the linearisation grows, at the cycle's frequency (20.1 Hz in the simulation: its
    amplitude is not small, the nonlinear cycle is 0.8 % slower than the linear mode)."""
    system = configure(case=1, controller="occ", delay=0.005, t_end=13.0)
    a = linear(system, 1)
    data = cosimulate(system)
    v = verdict(1, data)
    assert v.verdict == "unstable" and not data["diverged"]
    assert a.rho > 1.0 and not a.stable
    e = data["e_F"][8000:] - np.mean(data["e_F"][8000:])
    spectrum = np.abs(np.fft.rfft(e))
    cycle = np.fft.rfftfreq(len(e), system.step)[np.argmax(spectrum)]
    assert abs(abs(a.multipliers[0].frequency_hz) - cycle) <= 0.5, (a.multipliers[0].frequency_hz, cycle)


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("law", ["ndob", "occ", "dc", "mssmc"])
def test_the_paper_laws_without_delay_are_stable_both_ways(case, law):
    """Case I over 20 s: e_F's decay is fitted over windows 10-19, after the faster modes (at 8 s
    the fit still has them: OCC 0.5919 against 0.5674); Case II reaches round-off (no factor)."""
    t_end = {1: 20.0, 2: 18.5}[case]
    system = configure(case=case, controller=law, t_end=t_end)
    a = linear(system, case)
    v = verdict(case, Loop(system).simulate())
    assert v.verdict == "stable" and a.stable and a.converged
    if math.isfinite(v.factor):       # a signal left to fit (not at round-off)
        assert abs(a.rho - v.factor) <= FACTOR_TOLERANCE, (a.rho, v.factor)


def test_pd_damping_at_100_ms_is_the_dominant_multiplier():
    """pd-damping (its Boolean output damping_condition carried as its number) with 100 ms each
    way: the delay lines hold 2 x 100 samples of its positions; fitted over 20 s as above."""
    system = configure(case=1, controller="pd-damping", delay=0.1, t_end=20.0)
    a = linear(system, 1)
    v = verdict(1, Loop(system).simulate())
    assert v.verdict == "stable" and a.stable and a.converged
    assert abs(a.rho - v.factor) <= FACTOR_TOLERANCE, (a.rho, v.factor)


def test_jacobi_coupling_too():
    """Jacobi adds a step on every link (and the loop its pending outputs): same agreement
    (measured 0.56744 both, against 0.56741 under Gauss-Seidel)."""
    system = configure(case=1, controller="occ", coupling="jacobi", t_end=20.0)
    a = linear(system, 1)
    v = verdict(1, Loop(system).simulate())
    assert v.verdict == "stable" and a.stable
    assert abs(a.rho - v.factor) <= FACTOR_TOLERANCE, (a.rho, v.factor)


def test_the_case_i_occ_sampling_boundary_both_ways():
    """16 ms: decays by 0.50588 per s in both; 17 ms: locked onto a cycle at 1 / (2 x 17 ms) in the
    simulation (its R holds), a multiplier at 29.4 Hz grows in the linearisation."""
    stable = configure(case=1, controller="occ", controller_step=0.016, t_end=12.0)
    unstable = configure(case=1, controller="occ", controller_step=0.017, t_end=12.0)
    a16, a17 = linear(stable, 1), linear(unstable, 1)
    v16 = verdict(1, Loop(stable).simulate(), 0.016)
    assert v16.verdict == "stable" and a16.stable
    assert abs(a16.rho - v16.factor) <= FACTOR_TOLERANCE, (a16.rho, v16.factor)
    assert not a17.stable and abs(a17.multipliers[0].frequency_hz) == pytest.approx(1 / 0.034, rel=1e-3)
    data = Loop(unstable).simulate()
    signal = stability._signal("e_F", data["time"], data["e_F"], float(np.max(np.abs(data["operator.f"]))), 1.0,
                               0.0, stability.grid_period(1.0, 0.017), 0.017)
    assert signal.state in ("holding", "locked", "growing"), signal.reason   # not a decay


# -- 4. boundaries ---------------------------------------------------------------------------------
def test_the_search_finds_the_crossing():
    calls = []

    def evaluate(ns):
        calls.append(list(ns))
        return [type("P", (), {"stable": n <= 37})() for n in ns]

    for width in (1, 2, 3):
        calls.clear()
        lo, hi, seen = _search(evaluate, list(range(101)), width)
        assert (lo, hi) == (37, 38)
        assert all(len(c) <= max(2, width) for c in calls)
    # on a lattice with holes (values left out): the sides are lattice values
    lo, hi, seen = _search(evaluate, [n for n in range(101) if n % 4], 2)
    assert (lo, hi) == (37, 38)
    lo, hi, seen = _search(evaluate, [n for n in range(101) if n not in (37, 38)], 2)
    assert (lo, hi) == (36, 39) and 37 not in seen
    assert _interior(10, 20, 2) == [13, 17]
    # cost-aware: the cheapest within a quarter of the spacing
    assert _interior(0, 60, 2, cost=lambda n: 1 if n % 5 == 0 else 9) == [20, 40]
    assert _interior(0, 61, 2, cost=lambda n: 1 if n % 5 == 0 else 9) == [20, 40]


def test_the_case_i_occ_delay_boundary():
    b = linear_boundaries(1, "occ", "delay", step=1e-3, top=0.02, workers=2)
    assert (b.largest_stable, b.smallest_unstable) == (0.004, 0.005)
    assert b.rho_stable < 1.0 < b.rho_unstable
    assert b.evaluations == len(b.points) and b.evaluations <= 8

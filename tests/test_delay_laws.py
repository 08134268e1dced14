"""The delay-robust two-site laws (wave, tdpa, pd-damping) on their own and in closed loop.

Expected values come from the laws' module docstrings (controllers/wave.py, tdpa.py,
pd_damping.py) written out here: the wave transform's power identity, the TDPA observers'
bookkeeping and the passivity controllers' budget, the PD+d damping condition, and the steady
states the equations predict with the paper's Case I disturbances.
"""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from controllers.common import Scaling
from controllers.pd_damping import CouplingGains, DelayBounds, damping_margin
from controllers.pd_damping import Local as PDLocal
from controllers.tdpa import Local as TDPALocal
from controllers.tdpa import Remote as TDPARemote
from controllers.tdpa import PortDamping, Reserve, SlavePD, limited_velocity
from controllers.wave import Local as WaveLocal
from controllers.wave import Remote as WaveRemote
from controllers.wave import SlaveTracking, WaveImpedance, waves_at_master
from orchestrator.results import read_results
from orchestrator.run import run_system
from plant.robot import RobotParams
from studies.sweep import Point, evaluate
from studies.system import configure

ROBOT = RobotParams(m0=5.0, m1=0.0, c_q=-8.0, c_qd=-20.0, g0=1.0, g1=0.0, l=0.5)
SCALING = Scaling(alpha=1.3, beta=0.4)     # non-unit scalings: every factor shows
DT = 1e-3


# -- wave variables --------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_the_wave_transform_conserves_power_at_both_ends(seed):
    rng = random.Random(seed)
    b = rng.uniform(10, 300)
    xd, v = rng.uniform(-2, 2), rng.uniform(-5, 5)
    force, u = waves_at_master(b, xd, v)
    assert xd * force == pytest.approx((u * u - v * v) / 2, rel=1e-12, abs=1e-12)
    remote = WaveRemote(WaveImpedance(b), SlaveTracking(), ROBOT, SCALING)
    y = (rng.uniform(-0.2, 0.2), rng.uniform(-1, 1), rng.uniform(-10, 10), rng.uniform(-5, 5), 1.0,
         rng.uniform(-0.1, 0.1))
    _, (tau_s, v_out, _, _) = remote.start(y)
    q_s, qd_s, f_e, u_rx, _, x_m_rx = y
    # the slave end: F_c = beta F_s, xdot_c = (sqrt(2b) u - F_c) / b; F_s solves its own equation
    f_s = remote.slave_force(ROBOT.l * q_s, ROBOT.l * qd_s, u_rx, x_m_rx)
    f_c = SCALING.beta * f_s
    xdot_c = (math.sqrt(2 * b) * u_rx - f_c) / b
    assert xdot_c * f_c == pytest.approx((u_rx ** 2 - v_out ** 2) / 2, rel=1e-12, abs=1e-12)
    g = SlaveTracking()
    assert f_s == pytest.approx(g.B_s * (xdot_c / SCALING.alpha + g.drift_gain * (x_m_rx / SCALING.alpha
                                                                                - ROBOT.l * q_s) - ROBOT.l * qd_s),
                                rel=1e-12)
    assert tau_s == pytest.approx((ROBOT.c_q * q_s + ROBOT.c_qd * qd_s) * qd_s + ROBOT.g0 + 2 * ROBOT.l * f_e
                                  + ROBOT.l * f_s, rel=1e-12)


def test_a_delay_line_of_waves_stores_what_is_in_flight():
    """Drive both wave ends through a pure delay line with random robot motions: the parts'
    port energies are dT sum of (u^2 - v~^2) / 2 and -(u~^2 - v^2) / 2 over the samples so far,
    and since u~, v~ are delayed copies of u, v their sum is dT sum of (u^2 + v^2) / 2 over the
    samples in flight: never negative."""
    rng = np.random.default_rng(3)
    lag = 7
    counts_u, counts_v = [], []
    local = WaveLocal(WaveImpedance(80.0), ROBOT, SCALING)
    remote = WaveRemote(WaveImpedance(80.0), SlaveTracking(), ROBOT, SCALING)
    ls, lo = local.start((0.0, 0.0, 0.0, 0.0, 0.0))
    rs, ro = remote.start((0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    u, v, u_rx, v_rx = [lo[1]], [ro[1]], [0.0], [0.0]     # per published sample
    for n in range(1, 400):
        # the line holds the first sample until the first arrival: its count says it is not new
        fresh = n - 1 - lag >= 0
        v_in, v_count = (v[n - 1 - lag], n - lag) if fresh else (v[0], 1.0)
        u_in, u_count = (u[n - 1 - lag], n - lag) if fresh else (u[0], 1.0)
        ls, lo = local.step(ls, (rng.normal(0, 0.1), rng.normal(0, 1.0), rng.normal(0, 5.0), v_in, v_count), DT)
        rs, ro = remote.step(rs, (rng.normal(0, 0.1), rng.normal(0, 1.0), rng.normal(0, 5.0), u_in, u_count,
                                  rng.normal(0, 0.05)), DT)
        book_m = DT * sum(0.5 * (a * a - b * b) for a, b in zip(u, v_rx))
        book_s = -DT * sum(0.5 * (a * a - b * b) for a, b in zip(u_rx, v))
        assert lo[4] == pytest.approx(book_m, rel=1e-12, abs=1e-15)
        assert ro[3] == pytest.approx(book_s, rel=1e-12, abs=1e-15)
        assert lo[4] + ro[3] >= -1e-12
        u.append(lo[1])
        v.append(ro[1])
        # what each end took: the wave if it came anew (its count advanced), else 0
        u_rx.append(u_in if u_count > max([0.0] + counts_u) else 0.0)
        v_rx.append(v_in if v_count > max([0.0] + counts_v) else 0.0)
        counts_u.append(u_count)
        counts_v.append(v_count)
    assert lo[4] + ro[3] > 1e-3            # the check is not about an empty channel


# -- TDPA ------------------------------------------------------------------------------------------
def test_limited_velocity_spends_exactly_the_budget():
    for a, c, v, budget in ((2.0, 3.0, 1.5, 0.7), (-1.0, 4.0, -2.0, 0.3), (0.5, 0.0, 3.0, 0.2), (5.0, 1.0, 0.4, 0.0)):
        w = limited_velocity(a, c, v, budget)
        assert min(0.0, v) <= w <= max(0.0, v)
        power = w * (a + c * w)
        assert power == pytest.approx(budget, abs=1e-12) or (w == 0.0 and budget >= 0.0)


RESERVE = Reserve(reserve=0.02)


def _tdpa_pair(seed: int, lag: int, n: int, gains=SlavePD()):
    """Both TDPA parts through pure lag-sample delay lines with random robot motions."""
    rng = np.random.default_rng(seed)
    local, remote = TDPALocal(PortDamping(), RESERVE, ROBOT, SCALING), TDPARemote(gains, RESERVE, ROBOT, SCALING)
    ls, lo = local.start((0.0, 0.0, 0.0, 0.0, 0.0))
    rs, ro = remote.start((0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    fwd, bwd = [lo] * lag, [ro] * lag
    history = []
    for _ in range(n):
        fwd.append(lo)
        bwd.append(ro)
        lo_rx, ro_rx = fwd.pop(0), bwd.pop(0)
        y_m = (rng.normal(0, 0.05), rng.normal(0, 0.5), rng.normal(0, 5.0), ro_rx[1], ro_rx[2])
        y_s = (rng.normal(0, 0.05), rng.normal(0, 0.5), rng.normal(0, 5.0), lo_rx[1], lo_rx[2], lo_rx[3])
        ls, lo = local.step(ls, y_m, DT)
        rs, ro = remote.step(rs, y_s, DT)
        history.append((ls, rs, lo_rx[3], ro_rx[2], lo, ro))
    return history


@pytest.mark.parametrize("lag", [1, 20, 300])
def test_tdpa_never_lets_more_energy_out_than_came_in(lag):
    for ls, rs, e_in_m_rx, e_in_s_rx, lo, ro in _tdpa_pair(1, lag, 1500):
        (e_in_m, e_out_m, *_), (e_in_s, e_out_s, *_) = ls, rs
        assert e_out_s <= e_in_m_rx * (1 + 1e-12) + 1e-15       # the slave spends only what arrived
        assert e_out_m <= e_in_s_rx * (1 + 1e-12) + 1e-15
        assert lo[6] + ro[6] >= -1e-12                           # the channel's energy, as observed
        assert (lo[6], ro[6]) == (e_in_m - e_out_m, e_in_s - e_out_s)
        # and neither keeps more unspent than its reserve
        assert e_in_m_rx - e_out_s <= RESERVE.reserve * (1 + 1e-12) and e_in_s_rx - e_out_m <= RESERVE.reserve * (1 + 1e-12)


def test_the_reserve_binds_in_these_random_motions():
    """The reserve test above is not empty: the random motions put in more than it holds."""
    budgets = [e_in_m_rx - rs[1] for _, rs, e_in_m_rx, *_ in _tdpa_pair(1, 20, 1500)]
    assert max(budgets) == pytest.approx(RESERVE.reserve, rel=1e-9)


def test_tdpa_observers_add_up_the_port_power():
    """Without any delay nor budget shortage the observers are the plain sums of the powers."""
    damping = PortDamping(b_c=7.0)
    local = TDPALocal(damping, Reserve(reserve=1e9), ROBOT, SCALING)
    state, out = local.start((0.0, 0.0, 0.0, 0.0, 0.0))
    total_in = 0.0
    for n in range(50):   # the slave's energy budget is large: the master's PC never acts
        qd = 0.1 * math.sin(n / 5)
        state, out = local.step(state, (0.0, qd, 0.0, 3.0, 1e9), DT)
        p = (SCALING.beta * 3.0 + damping.b_c * ROBOT.l * qd) * ROBOT.l * qd     # F_m = beta F_s~ + b_c x_m'
        total_in += DT * max(p, 0.0)
        assert out[5] == 0.0                                 # no force taken away
    assert state[0] == pytest.approx(total_in, rel=1e-12)


def test_tdpa_port_energies_are_the_work_the_held_forces_do():
    """port_energy: F_m,k (x_m,k+1 - x_m,k) at the master (the displacement over the step, not
    dT F x'), -alpha beta F_s,k dT v_k at the slave (its reference moves exactly that); the
    observers' sums (observed_energy) differ from the first by the hold."""
    damping, big = PortDamping(b_c=7.0), Reserve(reserve=1e9)
    local, remote = TDPALocal(damping, big, ROBOT, SCALING), TDPARemote(SlavePD(), big, ROBOT, SCALING)
    q, work_m = 0.0, 0.0
    ls, lo = local.start((q, 0.0, 0.0, 3.0, 1e9))
    rs, ro = remote.start((0.0, 0.0, 0.0, 0.0, 0.0, 1e9))
    work_s = 0.0
    for n in range(1, 60):
        qd = 0.3 * math.sin(n / 4)
        q_next = q + DT * (qd + 0.1 * math.cos(n))      # not dT x': the position moves otherwise
        held = SCALING.beta * 3.0 + damping.b_c * lo[1]      # F_m of the last sample (lo[1] = x_m')
        work_m += held * ROBOT.l * (q_next - q)
        q = q_next
        ls, lo = local.step(ls, (q, qd, 0.0, 3.0, 1e9), DT)
        x_r_before = rs[2]
        rs, ro = remote.step(rs, (0.0, 0.0, 0.0, qd * ROBOT.l, 0.0, 1e9), DT)
        work_s -= SCALING.alpha * SCALING.beta * ro[1] * (rs[2] - x_r_before)
        assert lo[4] == pytest.approx(work_m, rel=1e-12, abs=1e-15)
        assert ro[3] == pytest.approx(work_s, rel=1e-12, abs=1e-15)
    assert ro[3] == pytest.approx(ro[6], rel=1e-9)        # the slave's observer is the work (no reserve binds)
    assert abs(lo[4] - lo[6]) > 1e-3 * abs(lo[4])        # the master's is not


# -- PD plus damping ---------------------------------------------------------------------------------
def test_the_damping_condition():
    g = CouplingGains(K_m=400.0, K_s=2000.0, B_m=100.0, B_s=200.0)
    assert damping_margin(g, DelayBounds()) == math.inf
    bounds = DelayBounds(0.11, 0.11)
    assert damping_margin(g, bounds) == pytest.approx(4 * 100 * 200 / ((0.11 ** 2 * 2) * 400 * 2000))
    local = PDLocal(g, bounds, ROBOT, SCALING)
    assert local.warnings() == [] and local.start((0.0, 0.0, 0.0, 0.0))[1][2] is True
    weak = PDLocal(CouplingGains(B_m=1.0, B_s=1.0), bounds, ROBOT, SCALING)
    assert "does not hold" in weak.warnings()[0] and weak.start((0.0, 0.0, 0.0, 0.0))[1][2] is False


def test_the_damping_condition_is_checked_at_initialization(tmp_path):
    system = configure(case=1, controller="pd-damping", delay=0.1, channel=("jitter=0.2",), t_end=0.05,
                       sets=("controller.B_m=1.0",))
    assert system.component("controller").start["delay_fwd_max"] == pytest.approx(0.3)
    result = run_system(system, tmp_path / "weak", progress=False, plot=False)
    assert any("damping condition" in w and "does not hold" in w for w in result.summary["warnings"])
    data = read_results(tmp_path / "weak" / "results.csv")
    assert set(data["controller.damping_condition"]) == {0.0}
    fine = run_system(configure(case=1, controller="pd-damping", delay=0.1, t_end=0.05), tmp_path / "fine",
                      progress=False, plot=False)
    assert fine.summary["warnings"] == []
    assert configure(case=1, controller="pd-damping", delay=0.1).component("controller").start["delay_fwd_max"] == 0.0


# -- in closed loop ------------------------------------------------------------------------------------
@pytest.mark.parametrize("controller", ["wave", "tdpa"])
@pytest.mark.parametrize("delay,channel", [(0.01, ()), (0.1, ("jitter=0.01", "loss_model=\"gilbert-elliott\"",
                                                               "ge_p_gb=0.01", "ge_p_bg=0.19", "seed=4"))])
def test_the_passivity_based_channels_never_hold_negative_energy(tmp_path, controller, delay, channel):
    """The energy each law's passivity argument is about: the wave channel's (its port energies
    are its wave powers), tdpa's as its observers count it (observed_energy). tdpa's held-force
    work (its port_energy, channel_energy) is not bound by the argument: the test below."""
    system = configure(case=2, controller=controller, delay=delay, channel=channel, t_end=6.0)
    result = run_system(system, tmp_path / "run", progress=False, plot=False)
    assert result.status == "completed", result.summary
    data = read_results(tmp_path / "run" / "results.csv")
    energy = data["channel_energy"] if controller == "wave" else \
        data["controller.observed_energy"] + data["controller_remote.observed_energy"]
    assert energy.min() >= -1e-9 * max(1.0, energy.max())
    assert energy.max() > 1e-3          # energy did go through the channel


def test_tdpa_s_held_force_work_can_fall_below_what_its_observers_count(tmp_path):
    """Measured: Case II at 100 ms with jitter and loss, the work the held forces do on tdpa's
    ports (channel_energy) falls to -1.2e-4 J within 6 s while the observed energy stays >= 0:
    the master's observer counts dT F_m x_m' where the hold does F_m (x_m,k+1 - x_m,k)."""
    system = configure(case=2, controller="tdpa", delay=0.1, t_end=6.0,
                       channel=("jitter=0.01", "loss_model=\"gilbert-elliott\"", "ge_p_gb=0.01", "ge_p_bg=0.19", "seed=4"))
    run_system(system, tmp_path / "run", progress=False, plot=False)
    data = read_results(tmp_path / "run" / "results.csv")
    observed = data["controller.observed_energy"] + data["controller_remote.observed_energy"]
    assert observed.min() >= 0.0
    assert data["channel_energy"].min() < -1e-5
    slave = data["controller_remote.port_energy"] - data["controller_remote.observed_energy"]
    assert slave.min() >= -1e-12       # at the slave the work is the observer's sum (the reserve only adds to it)


def test_tdpa_with_its_port_damping_settles_in_case_ii_at_10_ms():
    """The delay where tdpa without port damping keeps a cycle of 6 forcing periods (b_c = 0,
    tests/test_stability.py has that run at 2 ms): with the default damping the sweep's verdict
    is stable and the channel never holds more than the two reserves and what is in flight."""
    row = evaluate(Point(2, "tdpa", delay_fwd=0.01, delay_bwd=0.01))
    assert row["verdict"] == "stable" and row["status"] == "completed", row
    assert row["energy_min"] >= 0.0 and not row["energy_generated"]


@pytest.mark.parametrize("controller", ["wave", "tdpa"])
def test_their_steady_state_is_what_their_equations_say(tmp_path, controller):
    """Case I, constant inputs: e_F -> (beta d_s + d_m) / l (no disturbance observer)."""
    system = configure(case=1, controller=controller, delay=0.05, t_end=20.0)
    run_system(system, tmp_path / "run", progress=False, plot=False)
    data = read_results(tmp_path / "run" / "results.csv")
    m, s = system.component("master").start, system.component("slave").start
    beta = system.component("controller").start["beta"]
    assert data["e_F"][-1] == pytest.approx((beta * s["d_offset"] + m["d_offset"]) / m["l"], rel=1e-4)


def test_without_delay_the_port_energies_are_what_the_channel_stores(tmp_path):
    """pd-damping: the springs' energy K_m (x_m - alpha x_s)^2 / 2 (up to its initial value and
    the rectangle rule); pf-pd: a lossless channel, nothing stored."""
    for controller in ("pd-damping", "pf-pd"):
        system = configure(case=2, controller=controller, t_end=3.0)
        run_system(system, tmp_path / controller, progress=False, plot=False)
        data = read_results(tmp_path / controller / "results.csv")
        energy = data["channel_energy"]
        if controller == "pf-pd":
            through = np.sum(np.abs(np.diff(data["controller.port_energy"])))
            assert np.max(np.abs(energy)) < 1e-2 * through       # what goes in at one end comes out at the other
        else:
            k_m = system.component("controller").start.get("K_m", 400.0)
            springs = k_m * data["e_P"] ** 2 / 2
            assert np.max(np.abs(energy - (springs - springs[0]))) < 0.02 * np.max(springs)

"""Model-mediated teleoperation (controllers/mmt.py, docs/MODEL.md 4.5): the estimate converges
from a wrong start, a model update never kicks the operator faster than the bound, and what the
operator feels at a second of delay is the environment."""
from __future__ import annotations

import numpy as np

from controllers.common import Scaling
from orchestrator.results import read_results
from orchestrator.run import run_system
from studies.sweep import Point, run_sweep
from studies.system import configure
from studies.transparency import JND


def test_from_half_the_environment_the_estimate_converges_and_the_rendered_force_moves_within_its_bound(tmp_path):
    # a tight bound on the rendered force's rate (20 N/s, the default 500) so that it acts
    system = configure(case=2, controller="mmt", delay=0.1, t_end=8.0,
                       sets=("controller_remote.k_0=10000", "controller_remote.b_0=250", "controller.df_rate=20"))
    result = run_system(system, tmp_path, progress=False, plot=False)
    assert result.status == "completed"
    d = read_results(tmp_path / "results.csv")
    t = d["time"]
    late = t >= 4.0
    # the remote's estimate, then (a delay later) the master's model: the true k_e, b_e, x0 = 0
    for name, true in (("k_hat_tx", 20000.0), ("b_hat_tx", 500.0)):
        assert np.max(np.abs(d[f"controller_remote.{name}"][late] / true - 1)) < 2e-3, name
    for name, true in (("k_r", 20000.0), ("b_r", 500.0)):
        assert np.max(np.abs(d[f"controller.{name}"][late] / true - 1)) < 2e-3, name
    assert np.max(np.abs(d["controller.c_r"][late])) < 0.5            # N: against f_e of about 200 N
    # the rendered force's change by the model's own change, per sample: at most df_rate dT
    alpha, beta, dt = Scaling().alpha, Scaling().beta, system.step   # the cases' scalings
    dk, db, dc = (np.diff(d[f"controller.{n}"]) for n in ("k_r", "b_r", "c_r"))
    jump = np.abs(beta * ((dk * d["master.x"][1:] + db * d["master.xd"][1:]) / alpha + dc))
    bound = 20.0 * dt
    assert np.max(jump) <= bound * (1 + 1e-9)
    assert np.max(jump) > 0.99 * bound                  # the bound did act: the wrong start is a real update


def test_at_a_second_of_delay_the_operator_feels_the_environment(tmp_path):
    row = next(r for r in run_sweep([Point(2, "mmt", delay_fwd=1.0, delay_bwd=1.0, excite=True)], tmp_path,
                                    workers=1, progress=False) if r["excite"] == "True")
    assert row["stable"] == "True"
    assert abs(float(row["felt_K_ratio"]) - 1) < 0.05 and abs(float(row["felt_B_ratio"]) - 1) < 0.05
    assert abs(float(row["felt_m"])) < 0.05                          # kg; the master alone is 20 kg
    assert float(row["perceptual_error"]) < JND


def test_when_the_environment_stiffens_during_the_run_the_estimate_follows_and_the_loop_stays_stable(tmp_path):
    """The model's weak case: environment.k doubles at 6 s (a scenario event, Case II, 100 ms).
    The real contact force jumps at once (the slave presses into a stiffer wall where the model
    says the old one is); the estimate needs its forgetting memory to follow, the master's model
    a delay later; the rendered force moves within its rate bound throughout."""
    system = configure(case=2, controller="mmt", delay=0.1, t_end=12.0, events=("6:environment.k=40000",))
    result = run_system(system, tmp_path, progress=False, plot=False)
    assert result.status == "completed"
    d = read_results(tmp_path / "results.csv")
    t, k_hat, k_r = d["time"], d["controller_remote.k_hat_tx"], d["controller.k_r"]
    at = int(np.searchsorted(t, 6.0))
    assert np.max(np.abs(k_hat[:at + 1] / 20000.0 - 1)) < 1e-3           # the old wall, known
    f_e = d["environment.f"]
    assert abs(f_e[at + 1] - f_e[at]) > 10 * abs(f_e[at] - f_e[at - 1])  # the jump of the real force
    late = t >= 11.5
    assert np.max(np.abs(k_hat[late] / 40000.0 - 1)) < 1e-2
    assert np.max(np.abs(k_r[late] / 40000.0 - 1)) < 1e-2
    within = np.abs(k_hat / 40000.0 - 1) <= 0.1
    took = t[np.nonzero(~within)[0][-1] + 1] - 6.0        # from the step to staying within 10 %
    print(f"mmt, environment.k 20000 -> 40000 N/m at 6 s: k^ within 10 % after {took:.2f} s; "
          f"|f_e| {np.max(np.abs(f_e[:at])):.0f} -> {np.max(np.abs(f_e[at:])):.0f} N")
    assert 0.5 < took < 4.0
    alpha, beta, dt = Scaling().alpha, Scaling().beta, system.step
    dk, db, dc = (np.diff(d[f"controller.{n}"]) for n in ("k_r", "b_r", "c_r"))
    jump = np.abs(beta * ((dk * d["master.x"][1:] + db * d["master.xd"][1:]) / alpha + dc))
    assert np.max(jump) <= 500.0 * dt * (1 + 1e-9)       # the default df_rate, 500 N/s

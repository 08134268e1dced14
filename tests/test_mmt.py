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

"""The whole system as a co-simulation of the FMUs, against the pure references.

- same discretisation: FMUs under the orchestrator (Gauss-Seidel, no delay) against the
  monolithic pure-Python loop (reference.monolithic), to 1e-9;
- the continuous-time reference: the co-simulation converges to it at first order as the step
  shrinks, for both couplings (the plants hold tau and the contact forces over a step, and the
  controller is sampled: both are O(h));
- at step 1e-4 s the RMS errors are within 2 % of the reference (the orchestrator issue's bar).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import every_step
from orchestrator.results import read_results
from orchestrator.run import run_system
from studies.system import configure
from reference import continuous, models, monolithic
from studies.paper import main_jobs

CONTROLLERS = ("ndob", "occ", "dc", "mssmc")
BREAKS = (2.0, 4.5)  # Case II disturbance switches


def cosim(tmp_path, **kw):
    system = configure(**kw)
    out = tmp_path / "_".join(f"{k}{v}" for k, v in kw.items())
    result = run_system(system, out, progress=False, plot=False)
    return system, result, read_results(out / "results.csv")


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_fmus_agree_with_the_pure_loop_at_the_same_discretisation(tmp_path, case, controller):
    system, result, data = cosim(tmp_path, case=case, controller=controller, t_end=4.0)
    assert result.status == "completed"
    pure = monolithic.simulate(models.teleop(system), system.step, system.n_steps)
    columns = {"master.x": 1, "slave.x": 2, "operator.f": 3, "environment.f": 4,
               "controller.tau_m": 5, "controller.tau_s": 6, "e_P": 7, "e_F": 8}
    assert np.array_equal(data["time"], pure[:, 0]) or np.allclose(data["time"], pure[:, 0], rtol=0, atol=1e-12)
    for name, col in columns.items():
        scale = np.max(np.abs(pure[:, col]))
        assert scale > 0
        assert np.max(np.abs(data[name] - pure[:, col])) <= 1e-9 * scale, name


def test_multirate_controller_agrees_with_the_pure_loop(tmp_path):
    system, result, data = cosim(tmp_path, case=2, controller="ndob", controller_step=5e-3, t_end=3.0)
    pure = monolithic.simulate(models.teleop(system), system.step, system.n_steps, controller_steps=5)
    for name, col in {"e_P": 7, "e_F": 8, "controller.tau_m": 5}.items():
        assert np.max(np.abs(data[name] - pure[:, col])) <= 1e-9 * np.max(np.abs(pure[:, col])), name
    # and the controller really held its output for 5 steps
    tau = data["controller.tau_m"]
    assert np.all(tau[1:5] == tau[1]) and tau[5] != tau[4]


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
def test_cosimulation_converges_to_the_continuous_reference_at_first_order(tmp_path, coupling):
    # the order is an asymptotic property: start where Jacobi's extra delays are already small
    t_end, grid_step = 1.0, 4e-3
    errors = []
    for h in (1e-3, 5e-4, 2.5e-4, 1.25e-4):
        system, result, data = cosim(tmp_path, case=1, controller="ndob", step=h, coupling=coupling, t_end=t_end)
        grid = np.arange(round(t_end / grid_step) + 1) * grid_step
        idx = np.searchsorted(data["time"], grid - 1e-12)
        ref = continuous.simulate(models.teleop(system), grid, BREAKS)
        errors.append(max(np.max(np.abs(data["e_P"][idx] - ref[:, 7])) / np.max(np.abs(ref[:, 7])),
                          np.max(np.abs(data["e_F"][idx] - ref[:, 8])) / np.max(np.abs(ref[:, 8]))))
    orders = [math.log2(a / b) for a, b in zip(errors, errors[1:])]
    assert errors[-1] < errors[0] / 6
    assert all(0.85 <= p <= 1.2 for p in orders), (errors, orders)


def test_jacobi_is_less_accurate_than_gauss_seidel_at_the_same_step(tmp_path):
    errs = {}
    for coupling in ("gauss-seidel", "jacobi"):
        system, _, data = cosim(tmp_path, case=1, controller="ndob", step=1e-3, coupling=coupling, t_end=1.0)
        ref = continuous.simulate(models.teleop(system), data["time"], BREAKS)
        errs[coupling] = np.max(np.abs(data["e_P"] - ref[:, 7]))
    # Jacobi delays every link by one step (plant -> contact -> controller -> plant)
    assert errs["jacobi"] > 1.5 * errs["gauss-seidel"]


@pytest.mark.slow
@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_step_1e4_reproduces_the_continuous_reference_within_2_percent(paper_runs, case, controller):
    # the paper reproduction's run (tests/test_paper.py), at every step; computed once per session
    job = every_step(next(j for j in main_jobs(1e-4) if (j.case, j.controller) == (case, controller)))
    reply = paper_runs([job])[job.key]
    assert reply["status"] == "completed", reply.get("error")
    data, ref = reply["series"], reply["reference"]
    assert len(data["time"]) == reply["summary"]["n_steps"] + 1
    for signal in ("e_P", "e_F"):
        assert abs(rms(data[signal]) / rms(ref[signal]) - 1) <= 0.02, signal
    assert reply["summary"]["rms_eP"] == pytest.approx(rms(data["e_P"]), rel=1e-12)

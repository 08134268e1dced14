"""Each FMU on its own: validation, metadata, bad input, and agreement with the pure model.

The FMUs run through fmpy.simulate_fmu in a clean subprocess (conftest.run_fmu). fmpy applies
the inputs at t_k before doStep(t_k, h) and before exitInitializationMode at t0; the pure
model below is driven with the same input sequence.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from conftest import FMU_NAMES, PROFILE, fmu_path
from controllers import sampled
from controllers.common import Measurements, TeleopModel
from controllers.registry import law as registry_law
from plant.interaction import ImpedanceParams, interaction_force
from plant.profiles import ProfileSpec, make_profile
from plant.robot import RobotParams, advance

STEP, STOP = 1e-3, 2.0
TIMES = np.arange(round(STOP / STEP) + 1) * STEP


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmu_passes_fmpy_validate(name):
    assert validate_fmu(str(fmu_path(name))) == []


# a Channel lane carries whatever signal it is wired to (rad, N, N/s, ...) unchanged: no unit of its own
UNITLESS = {"Channel": {f"{p}{i}" for p in "uy" for i in range(1, 5)}}


@pytest.mark.parametrize("name", FMU_NAMES)
def test_every_variable_has_a_description_and_reals_a_unit(name):
    md = read_model_description(str(fmu_path(name)))
    missing_desc = [v.name for v in md.modelVariables if not v.description]
    missing_unit = [v.name for v in md.modelVariables if v.type == "Real" and not v.unit
                    and v.name not in UNITLESS.get(name, ())]
    assert UNITLESS.get(name, set()) <= {v.name for v in md.modelVariables}
    assert missing_desc == [] and missing_unit == []
    parameters = [v for v in md.modelVariables if v.causality == "parameter"]
    assert parameters and all(v.variability in ("fixed", "tunable") for v in parameters)


def test_plant_fmu_matches_pure_model(run_fmu):
    # Case II slave with a nonlinear inertia and gravity on top, so every term is exercised
    start = {"m0": 10.0, "m1": 2.0, "c_q": -20.0, "c_qd": -40.0, "g0": 4.0, "g1": 1.5, "l": 0.5,
             "q0": 0.05, "qd0": -0.1, "d_profile": PROFILE["piecewise_sine"], "d_offset": 0.0, "d_amplitude": 5.0,
             "d_omega": math.pi, "d_t1": 0.5, "d_t2": 1.5, "h_int": 1e-4}
    tau = 3.0 + 2.0 * np.sin(3.0 * TIMES)
    f_ext = 0.5 * np.cos(2.0 * TIMES)
    res = run_fmu("SlavePlant", STOP, STEP, start, {"tau": tau.tolist(), "f_ext": f_ext.tolist()})
    assert res["error"] is None, res
    p = RobotParams(**{k: start[k] for k in ("m0", "m1", "c_q", "c_qd", "g0", "g1", "l")})
    dist = make_profile(ProfileSpec(profile="piecewise_sine", amplitude=5.0, omega=math.pi, t1=0.5, t2=1.5)).value
    q, qd = [start["q0"]], [start["qd0"]]
    for k in range(len(TIMES) - 1):
        a, b = advance(p, dist, TIMES[k], q[-1], qd[-1], tau[k], f_ext[k], STEP, 1e-4)
        q.append(a)
        qd.append(b)
    assert np.allclose(res["time"], TIMES, rtol=0, atol=1e-12)
    assert rel_err(res["q"], q) <= 1e-9 and rel_err(res["qd"], qd) <= 1e-9
    assert rel_err(res["x"], 0.5 * np.array(q)) <= 1e-9
    assert rel_err(res["d"], [dist(t) for t in TIMES]) <= 1e-9
    assert max(abs(v) for v in qd) > 0.1  # the input really moved the robot


@pytest.mark.parametrize("name,defaults", [("Operator", (200.0, 100.0, 0.0)), ("Environment", (200.0, 100.0, 0.01))])
def test_contact_fmu_matches_pure_model(run_fmu, name, defaults):
    start = {"b": 500.0, "k": 20000.0, "x0": 0.002, "fr_profile": PROFILE["raised_cosine"], "fr_offset": 0.0,
             "fr_amplitude": 50.0, "fr_omega": math.pi}
    x = 0.01 * np.sin(5.0 * TIMES)
    xd = 0.05 * np.cos(5.0 * TIMES)
    res = run_fmu(name, STOP, STEP, start, {"x": x.tolist(), "xd": xd.tolist()})
    assert res["error"] is None, res
    p = ImpedanceParams(500.0, 20000.0, 0.002)
    prof = make_profile(ProfileSpec(profile="raised_cosine", amplitude=50.0, omega=math.pi))
    # outputs at t_k come from the inputs set before the step that ended at t_k (t_0: the initial ones)
    held = np.r_[0, np.arange(len(TIMES) - 1)]
    expected = [interaction_force(p, prof.value(t), x[i], xd[i]) for t, i in zip(TIMES, held)]
    assert rel_err(res["f"], expected) <= 1e-9
    assert rel_err(res["f_r_dot"], [prof.derivative(t) for t in TIMES]) <= 1e-9
    # and the defaults are Case I (Table I)
    md = {v.name: v.start for v in read_model_description(str(fmu_path(name))).modelVariables}
    assert (float(md["b"]), float(md["k"]), float(md["x0"])) == defaults


@pytest.mark.parametrize("law", ["ndob", "occ", "dc", "mssmc"])
def test_controller_fmu_matches_pure_law(run_fmu, law):
    model = TeleopModel(master=RobotParams(m0=5.0, m1=0.5, g1=0.3), slave=RobotParams(m0=10.0, c_q=-20.0, c_qd=-40.0, g0=4.0),
                        b_h=200.0, k_h=5000.0, b_e=500.0, k_e=20000.0)
    start = {"master_m1": 0.5, "master_g1": 0.3, "slave_m0": 10.0, "slave_c_q": -20.0, "slave_c_qd": -40.0,
             "slave_g0": 4.0, "k_h": 5000.0, "b_e": 500.0, "k_e": 20000.0}
    signals = {"q_m": 0.02 * np.sin(2 * TIMES), "qd_m": 0.04 * np.cos(2 * TIMES), "q_s": 0.01 + 0.015 * np.sin(2 * TIMES),
               "qd_s": 0.03 * np.cos(2 * TIMES), "f_h": 1.0 + np.sin(TIMES), "f_e": -2.0 * np.cos(3 * TIMES),
               "f_rh_dot": np.cos(TIMES), "f_re_dot": 6.0 * np.sin(3 * TIMES)}
    name = {"ndob": "ControllerNDOB", "occ": "ControllerOCC", "dc": "ControllerDC", "mssmc": "ControllerMSSMC"}[law]
    res = run_fmu(name, STOP, STEP, start, {k: v.tolist() for k, v in signals.items()})
    assert res["error"] is None, res
    pure = registry_law(law).make(model)

    def y(i):
        return Measurements(*(signals[k][i] for k in ("q_m", "qd_m", "q_s", "qd_s", "f_h", "f_e", "f_rh_dot", "f_re_dot")))

    state, cmd = sampled.start(pure, y(0))
    expected = [cmd]
    for k in range(len(TIMES) - 1):
        state, cmd = sampled.step(pure, state, y(k), STEP)  # the FMU samples the inputs set for step k
        expected.append(cmd)
    for out in ("tau_m", "tau_s", "e_P", "e_F", "dist_hat_1", "dist_hat_2"):
        assert rel_err(res[out], [getattr(c, out) for c in expected]) <= 1e-9, out
    assert np.ptp(res["dist_hat_1"]) > 0 and np.ptp(res["tau_m"]) > 0


@pytest.mark.parametrize("name,start,expected", [
    ("MasterPlant", {"m0": -1.0}, "m0 = -1.0: expected a finite number > 0"),
    ("SlavePlant", {"l": 0.0}, "l = 0.0: expected a finite number > 0"),
    ("MasterPlant", {"d_profile": 9}, "d_profile = 9: expected one of 1 (constant), 2 (step)"),
    ("Channel", {"loss_model": 0}, "loss_model = 0: expected one of 1 (bernoulli), 2 (gilbert-elliott)"),
    ("Operator", {"b": -5.0}, "b = -5.0: expected a finite number >= 0"),
    ("Environment", {"fr_profile": PROFILE["table"], "fr_table": "/nonexistent.csv"}, "fr_table = '/nonexistent.csv': cannot read"),
    ("ControllerNDOB", {"l1": 0.0}, "l1 = 0.0: expected a finite number > 0"),
    ("ControllerOCC", {"master_m0": -5.0}, "m0 = -5.0: expected a finite number > 0"),
    ("ControllerMSSMC", {"b_h": 0.0}, "b_h = 0.0: expected a finite number > 0"),
])
def test_bad_parameter_fails_initialization_naming_it(run_fmu, name, start, expected):
    res = run_fmu(name, 0.01, 1e-3, start)
    assert res["error"] is not None and "fmi2ExitInitializationMode" in res["error"]
    assert any(expected in line for line in res["log"]), res["log"]


@pytest.mark.parametrize("name,start", [("MasterPlant", {"g0": float("nan")}), ("Channel", {"delay": float("inf")}),
                                        ("ControllerPDDampingLocal", {"alpha": float("inf")})])
def test_a_non_finite_value_is_refused_when_it_is_set_naming_the_variable(run_fmu, name, start):
    """No Real of these models has a meaning for NaN or infinity: fmi2SetReal refuses it
    (fmus/native/loader.c) before the model sees it."""
    res = run_fmu(name, 0.01, 1e-3, start)
    (variable, value), = start.items()
    assert res["error"] is not None and "fmi2SetReal" in res["error"]
    assert any(f"fmi2SetReal: {variable} = {value}" in line and "expected a finite number" in line
               for line in res["log"]), res["log"]


def test_non_finite_state_discards_the_step_with_a_log_message(run_fmu):
    res = run_fmu("MasterPlant", 0.01, 1e-3, {"tau": 1e308, "h_int": 1e-3}, {"tau": [1e308] * 11})
    assert res["error"] is None                       # fmpy ends the run early on discard
    assert len(res["time"]) < 11                      # ... with the results so far
    assert all(np.isfinite(res["q"]))
    assert any("non-finite" in line and "discarded" in line for line in res["log"]), res["log"]


def test_fmu_runs_its_bundled_code_not_the_projects(run_fmu):
    res = run_fmu("ControllerNDOB", 0.01, 1e-3)
    assert res["error"] is None
    assert res["modules"] and all("/resources/" in f for f in res["modules"]), res["modules"]


def test_same_fmu_instantiated_many_times_in_one_process(tmp_path):
    """Regression: pythonfmu 0.7.0 failed the second instance of an FMU in a process."""
    import subprocess
    import sys
    script = (
        "import fmpy\n"
        f"path = {str(fmu_path('MasterPlant'))!r}\n"
        "for i in range(3):\n"
        "    r = fmpy.simulate_fmu(path, stop_time=0.01, output_interval=1e-3, start_values={'tau': 1.0})\n"
        "    print(r['q'][-1])\n")
    proc = subprocess.run([sys.executable, "-I", "-c", script], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    values = [float(v) for v in proc.stdout.split()]
    assert len(values) == 3 and values[0] == values[1] == values[2] and values[0] != 0.0

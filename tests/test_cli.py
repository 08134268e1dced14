"""`teleop` as a user runs it: outputs, messages and exit codes (0 ok, 1 failed/diverged,
2 usage, 3 invalid system). Each call is a separate process, as on the command line."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from studies.cli import SUMMARY_KEYS


def teleop(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "studies", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=600)


def test_run_writes_results_summary_and_plot(tmp_path):
    out = tmp_path / "run"
    proc = teleop("run", "--case", 1, "--controller", "mssmc", "--t-end", 0.5, "--out", out)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert set(SUMMARY_KEYS) <= set(summary)
    assert (summary["case"], summary["controller"], summary["step"], summary["n_steps"]) == (1, "mssmc", 1e-3, 500)
    assert summary["diverged"] is False and summary["rms_eP"] > 0
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and {"master.x", "slave.x", "e_P", "e_F"} <= set(header)
    assert len((out / "results.csv").read_text().splitlines()) == 502
    assert (out / "plot.png").stat().st_size > 10_000
    assert json.loads(proc.stdout.splitlines()[0])["controller"] == "mssmc"


def test_run_a_scenario_file_with_overrides(tmp_path):
    out = tmp_path / "file"
    proc = teleop("run", ROOT / "scenarios" / "case2.toml", "--controller", "dc", "--step", 2e-3,
                  "--controller-step", 4e-3, "--delay-fwd", 4e-3, "--t-end", 0.2, "--coupling", "jacobi",
                  "--out", out, "--no-plot")
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert (s["case"], s["controller"], s["step"], s["controller_step"], s["delay_fwd"], s["delay_bwd"],
            s["coupling"], s["n_steps"]) == (2, "dc", 2e-3, 4e-3, 4e-3, 0.0, "jacobi", 100)
    assert not (out / "plot.png").exists()


def test_unstable_delay_is_reported_as_diverged_not_as_a_crash(tmp_path):
    out = tmp_path / "unstable"
    proc = teleop("run", "--case", 2, "--controller", "ndob", "--delay", 0.02, "--t-end", 2, "--out", out)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr and "diverged" in proc.stderr or "discarded" in proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["diverged"] is True and 0 < s["diverged_at"] < 2
    rows = (out / "results.csv").read_text().splitlines()
    assert 2 < len(rows) < 2002  # the partial results are kept


@pytest.mark.parametrize("args,needle", [
    (["--step", 0], "system.step = 0.0: expected a number > 0"),
    (["--delay", 0.0015], "nearest valid: 0.001 or 0.002"),
    (["--delay", -0.001], "channel.forward = -0.001: expected a number >= 0"),
    (["--controller-step", 0.0015], "controller_step = 0.0015: expected a whole multiple of the step 0.001 s; nearest valid: 0.001 or 0.002"),
    (["--delay", 0.001, "--delay-fwd", 0.002], "either --delay or --delay-fwd/--delay-bwd"),
    (["--t-end", -1], "system.stop_time = -1.0: expected a time after start_time = 0.0"),
    (["--t-end", 0.0105], "a whole number of steps"),
    (["--fmu-dir", "/nonexistent"], "does not exist (build the FMUs with `make fmus`)"),
    (["--set", "master.nosuch=1"], "master has no variable 'nosuch'"),
    (["--set", "master.x=1"], "an output cannot be given a start value"),
    # a start value the model refuses at initialisation: no run starts, no empty results.csv
    (["--set", "master.m0=-1"], "master refused to start (exitInitializationMode): invalid parameter: m0 = -1.0: "
                                "expected a finite number > 0"),
    (["--controller", "wave", "--set", "controller.b=0"], "controller refused to start (exitInitializationMode): "
                                                          "invalid parameter: b = 0.0: expected a finite number > 0"),
    (["--controller", "tdpa", "--set", "controller.reserve=-1"], "invalid parameter: reserve = -1.0"),
    (["--set", "master.d_profile=bogus"], "components.master.start.d_profile = 'bogus': expected one of 'constant' "
                                          "(1), 'step' (2), 'sine' (3)"),
    (["--set", "master.d_profile=9"], "components.master.start.d_profile = 9: expected one of 'constant' (1)"),
])
def test_invalid_systems_exit_3_with_a_message(args, needle, tmp_path):
    proc = teleop("run", "--case", 1, *args, "--out", tmp_path / "x")
    assert proc.returncode == 3, proc.stderr
    assert needle in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x" / "results.csv").exists()


def test_every_problem_of_a_scenario_is_reported_at_once(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(f'''extends = "{ROOT / 'scenarios' / 'case1.toml'}"
[system]
step = 1e-3
stop_time = 1.0
[components.ghost]
fmu = "Nope.fmu"
[[connections]]
from = "phantom.x"
to = "operator.x"
[[connections]]
from = "controller.tau_m"
to = "slave.q"
''')
    proc = teleop("validate", bad)
    assert proc.returncode == 3
    for needle in ("unknown instance 'phantom'", "Nope.fmu does not exist", "input operator.x is driven twice",
                   "output wired to output: slave.q is not an input"):
        assert needle in proc.stderr, (needle, proc.stderr)


@pytest.mark.parametrize("args", [["run", "--case", 3], ["run", "--controller", "pid"], ["fly"], ["run", "--step", "abc"]])
def test_usage_errors_exit_2(args):
    proc = teleop(*args)
    assert proc.returncode == 2 and "usage:" in proc.stderr


FAILING = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class FailsLater(Fmi2Slave):
    """a ramp whose doStep raises from t = 0.05 s on"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time >= 0.05 - 1e-12:
            raise RuntimeError(f"no model beyond t = {current_time:g} s")
        self.y = current_time + step_size
        return True
'''


def test_fmu_failure_names_instance_function_time_status_and_log(tmp_path, built_fmu):
    """A component that fails after the start: exit 1, the call named with its time, status and
    the FMU's log, and the partial results kept."""
    fmu = built_fmu("pythonfmu", FAILING.lstrip())
    system = tmp_path / "failing.toml"
    system.write_text(f'''[system]
fmu_dir = "{fmu.parent}"
step = 0.01
stop_time = 0.2
[components.ramp]
fmu = "FailsLater.fmu"
[record]
variables = ["ramp.y"]
''')
    proc = subprocess.run([sys.executable, "-m", "orchestrator", "run", system, "--out", tmp_path / "f", "--no-plot"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 1
    for needle in ("ramp: fmi2DoStep failed at t = 0.05 s with status fatal", "no model beyond t = 0.05 s",
                   "partial results in"):
        assert needle in proc.stderr, proc.stderr
    assert json.loads((tmp_path / "f" / "summary.json").read_text())["status"] == "failed"
    assert len((tmp_path / "f" / "results.csv").read_text().splitlines()) == 1 + 6     # t = 0 ... 0.05


def test_validate_list_info(tmp_path):
    ok = teleop("validate", "--case", 2, "--controller", "occ")
    assert ok.returncode == 0 and "valid" in ok.stdout
    listed = teleop("list")
    assert listed.returncode == 0 and "case1" in listed.stdout and "ControllerNDOB.fmu" in listed.stdout
    info = teleop("info", "MasterPlant")
    assert info.returncode == 0
    assert any(line.split()[:2] == ["tau", "input"] for line in info.stdout.splitlines())


def test_simulate_one_fmu_with_constant_and_csv_inputs(tmp_path):
    csv = tmp_path / "tau.csv"
    csv.write_text("time,tau\n0,0\n1,2\n")
    out = tmp_path / "sim"
    proc = teleop("simulate", "MasterPlant", "--input", f"tau={csv}", "--input", "f_ext=0.5",
                  "--param", "c_q=0", "--param", "c_qd=0", "--param", "g0=0", "--param", "d_offset=0",
                  "--t-end", 1.0, "--step", 0.01, "--out", out)
    assert proc.returncode == 0, proc.stderr
    lines = (out / "results.csv").read_text().splitlines()
    header = lines[0].split(",")
    last = dict(zip(header, map(float, lines[-1].split(","))))
    assert len(lines) == 102 and last["time"] == pytest.approx(1.0)
    assert last["tau"] == pytest.approx(2.0)
    # q'' = (tau - l f_ext) / m0 with tau ramping 0 -> 2: the angle is close to the integral
    exact = (2.0 / 6 - 0.5 * 0.5 / 2) / 5.0
    assert last["q"] == pytest.approx(exact, rel=0.05)
    bad = teleop("simulate", "MasterPlant", "--input", "bogus=1")
    assert bad.returncode == 3 and "not an input of this FMU" in bad.stderr


def test_user_windows_add_metrics(tmp_path):
    out = tmp_path / "w"
    proc = teleop("run", "--case", 1, "--t-end", 1, "--window", "0:0.5", "--window", "0.5:1", "--out", out, "--no-plot")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "summary.json").read_text())["metrics"]["e_P"]
    assert set(metrics) == {"run", "0-0.5", "0.5-1"}
    assert metrics["run"]["max_abs"] == max(metrics["0-0.5"]["max_abs"], metrics["0.5-1"]["max_abs"])
    bad = teleop("run", "--case", 1, "--window", "1-2")
    assert bad.returncode == 3 and "expected T0:T1" in bad.stderr


# -- defects found by bad input, each with its regression test -----------------------------------
def strict_json(path):
    """RFC 8259 JSON: NaN and Infinity are refused."""
    def refuse(constant):
        raise ValueError(f"{path}: {constant} is not JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def test_a_delay_longer_than_the_run_needs_no_memory_for_it(tmp_path):
    """--delay 1e5 with --t-end 0.01 used to allocate 12 GiB of delay lines that could never
    deliver within the run; now the lines are as deep as the run, under a 1.5 GiB limit."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (1536 << 20, 1536 << 20))

    results = {}
    for delay in ("1e5", "0.011"):     # neither can deliver within 0.01 s: the same run
        out = tmp_path / f"delay_{delay}"
        proc = subprocess.run([sys.executable, "-m", "studies", "run", "--case", "2", "--controller", "ndob",
                               "--delay", delay, "--t-end", "0.01", "--out", str(out), "--no-plot"],
                              capture_output=True, text=True, cwd=ROOT, timeout=300, preexec_fn=limit)
        assert proc.returncode == 0, proc.stderr
        results[delay] = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    assert results["1e5"].shape[0] == 11
    np.testing.assert_array_equal(results["1e5"], results["0.011"])
    assert strict_json(tmp_path / "delay_1e5" / "summary.json")["delay_fwd"] == 1e5


def test_run_without_a_system_is_a_usage_error():
    proc = teleop("run")
    assert proc.returncode == 2, proc.stderr
    assert "usage:" in proc.stderr and "--case" in proc.stderr


def test_unknown_names_get_the_nearest_valid_ones(tmp_path):
    proc = teleop("validate", "--case", 1, "--set", "master.m00=6", "--set", "nosuch.k=1", "--set", "mastr.m0=1")
    assert proc.returncode == 3
    assert "master has no variable 'm00' (did you mean 'm0'" in proc.stderr, proc.stderr
    assert "--set 'nosuch.k=1': unknown instance 'nosuch'" in proc.stderr
    assert "--set 'mastr.m0=1': unknown instance 'mastr' (did you mean 'master'?)" in proc.stderr
    assert "expected the path of an FMU file" not in proc.stderr


def test_no_plot_does_not_announce_a_plot(tmp_path):
    out = tmp_path / "np"
    proc = teleop("run", "--case", 1, "--t-end", 0.2, "--out", out, "--no-plot")
    assert proc.returncode == 0, proc.stderr
    assert "results.csv, summary.json, system.toml)" in proc.stderr and "plot.png" not in proc.stderr
    assert not (out / "plot.png").exists()
    with_plot = teleop("run", "--case", 1, "--t-end", 0.2, "--out", tmp_path / "p")
    assert "plot.png" in with_plot.stderr and (tmp_path / "p" / "plot.png").exists()


def test_times_are_printed_as_typed():
    from studies.boundaries import with_multiple
    from studies.sweep import Point
    point = with_multiple(Point(2, "occ"), "delay", 9)
    assert (repr(point.delay_fwd), repr(point.delay_bwd)) == ("0.009", "0.009")
    assert repr(with_multiple(Point(2, "occ"), "sampling", 3).controller_step) == "0.003"


def test_every_json_a_run_writes_is_strict_json(tmp_path):
    """A diverging run has infinite RMS values: they are written as null, not as Infinity."""
    out = tmp_path / "div"
    proc = teleop("run", "--case", 2, "--controller", "ndob", "--delay", 0.02, "--t-end", 2, "--out", out)
    assert proc.returncode == 1
    summary = strict_json(out / "summary.json")
    assert summary["diverged"] is True
    sweep = tmp_path / "sweep"
    proc = teleop("sweep", "--case", 1, "--controller", "ndob", "--delay", "0,0.02", "--t-end", 3, "--out", sweep,
                  "--no-progress", "--workers", 1)
    assert proc.returncode == 0, proc.stderr
    points = strict_json(sweep / "points.json")
    assert len(points) == 2


def test_the_metrics_follow_the_controllers_beta(tmp_path):
    """beta lives with the controller's parameters: the law and the e_F metric change together."""
    runs = {}
    for beta in (0.2, 0.5):
        out = tmp_path / f"beta{beta}"
        proc = teleop("run", "--case", 2, "--controller", "ndob", "--set", f"controller.beta={beta}",
                      "--t-end", 0.5, "--out", out, "--no-plot")
        assert proc.returncode == 0, proc.stderr
        data = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
        header = (out / "results.csv").read_text().splitlines()[0].split(",")
        col = {name: data[:, i] for i, name in enumerate(header)}
        # the derived signal is f_h + beta f_e with the beta the controller ran with
        np.testing.assert_allclose(col["e_F"], col["operator.f"] + beta * col["environment.f"], rtol=0, atol=1e-9)
        runs[beta] = col
    assert np.max(np.abs(runs[0.2]["controller.tau_s"] - runs[0.5]["controller.tau_s"])) > 1.0   # the law changed


@pytest.mark.parametrize("args,code,needle", [
    (["--delay", "-0.1"], 3, "case 1 ndob step 0.001 delay -0.1/-0.1: channel.forward = -0.1: expected a number >= 0"),
    (["--delay", "nan"], 3, "channel.forward = nan: expected a finite number"),
    (["--step", "0"], 3, "system.step = 0.0: expected a number > 0"),
    (["--coupling", "bogus"], 3, "system.coupling = 'bogus': expected one of jacobi, gauss-seidel"),
    (["--t-end", "-1"], 3, "system.stop_time = -1.0: expected a time after start_time = 0.0"),
    (["--delay", "0,0.0015"], 3, "delay 0.0015 s on slave.q -> controller.q_s is not a whole number"),
    (["--workers", "0"], 2, "argument --workers: '0': expected a number of worker processes >= 1"),
    (["--workers", "-1"], 2, "argument --workers: '-1': expected a number of worker processes >= 1"),
])
def test_a_sweep_refuses_values_that_can_never_run_before_any_run(tmp_path, args, code, needle):
    """One message per bad point, before any co-simulation, and nothing cached for a value that
    can never run."""
    out = tmp_path / "sweep"
    proc = teleop("sweep", "--case", 1, "--controller", "ndob", *args, "--out", out, "--no-progress")
    assert proc.returncode == code, proc.stderr
    assert needle in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (out / "points.csv").exists()


def test_an_empty_grid_is_a_usage_error(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text("case = [1]\ncontroller = ['ndob']\ndelay = []\n")
    proc = teleop("sweep", grid, "--out", tmp_path / "sweep", "--no-progress")
    assert proc.returncode == 2 and "the grid has no point" in proc.stderr, proc.stderr


@pytest.mark.parametrize("args,needle", [
    (["--step", "0"], "argument --step: '0': expected a time > 0 in s"),
    (["--step", "nan"], "argument --step: 'nan': expected a time > 0 in s"),
    (["--step=-1e-3"], "argument --step: '-1e-3': expected a time > 0 in s"),
    (["--top", "0"], "argument --top: '0': expected a time > 0 in s"),
    (["--controller", "bogus"], "argument --controller: 'bogus': expected one of ndob, occ"),
    (["--case", "3"], "argument --case: '3': expected 1, 2 or 1,2"),
])
def test_boundaries_refuses_bad_values_with_one_line(tmp_path, args, needle):
    proc = teleop("boundaries", *args, "--out", tmp_path / "b")
    assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("command", [["info"], ["simulate", "--t-end", "1"]])
def test_a_file_that_is_not_an_fmu_is_an_invalid_system(tmp_path, command):
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    proc = subprocess.run([sys.executable, "-m", "orchestrator", command[0], junk, *command[1:]],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert proc.returncode == 3 and "is not an FMU: expected a zip archive" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_grid_larger_than_max_points_is_refused_with_its_size(tmp_path):
    delays = ",".join(f"{i}e-3" for i in range(11))
    proc = teleop("sweep", "--case", "1,2", "--controller", "ndob", "--delay", delays, "--max-points", 20,
                  "--out", tmp_path / "big", "--no-progress")
    assert proc.returncode == 2 and "the grid has 22 points, more than --max-points 20" in proc.stderr, proc.stderr
    assert not (tmp_path / "big").exists()

"""Scenario events: timed changes of tunable parameters and inputs, run by the master's
manipulators (orchestrator/events.py), from a system file or `--event`."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from conftest import ROOT
from orchestrator.results import read_results
from orchestrator.run import run_system
from plant.profiles import ProfileSpec, make_profile
from studies.system import configure

TELEOP = ROOT / ".venv" / "bin" / "teleop"
ENV = configure(case=2).component("environment").start


def run(tmp_path, name, events=(), fmu_dir=ROOT / "build" / "fmus"):
    out = tmp_path / name
    system = configure(case=2, controller="ndob", t_end=2.0, fmu_dir=str(fmu_dir), events=tuple(events))
    assert run_system(system, out, progress=False, plot=False).status == "completed"
    return read_results(out / "results.csv"), out


def recovered_exogenous_force(res, k):
    """f_r = f + b x' + k (x - x0): the environment's law solved for its exogenous force, with the
    stiffness `k` (an array over time) the law is expected to have used."""
    return res["environment.f"] + ENV["b"] * res["slave.xd"] + k * (res["slave.x"] - ENV["x0"])


@pytest.mark.parametrize("fmu_dir", [ROOT / "build" / "fmus", ROOT / "build" / "fmus3"])
def test_a_stiffness_step_holds_from_the_next_step_on_and_for_its_duration(tmp_path, fmu_dir):
    """environment.k doubles at t = 1 s for 0.5 s: the force at 1.001 s is the first with the new
    k, the one at 1.501 s the first with the old one again; before 1 s the run is the run
    without the event, bit for bit."""
    plain, _ = run(tmp_path, "plain", fmu_dir=fmu_dir)
    stepped, out = run(tmp_path, "stepped", [f"1+0.5:environment.k={2 * ENV['k']}"], fmu_dir=fmu_dir)
    t = stepped["time"]
    k = np.where((t > 1.0 + 1e-9) & (t < 1.5 + 1e-9), 2 * ENV["k"], ENV["k"])
    spec = ProfileSpec(**{name[3:]: value for name, value in ENV.items() if name.startswith("fr_")})
    truth = np.array([make_profile(spec).value(x) for x in t])
    scale = np.max(np.abs(stepped["environment.f"]))
    assert np.max(np.abs(recovered_exogenous_force(stepped, k) - truth)) <= 1e-12 * scale
    wrong = np.where(t > 1.0 + 1e-9, 2 * ENV["k"], ENV["k"])        # as if the step lasted
    assert np.max(np.abs(recovered_exogenous_force(stepped, wrong) - truth)) > 1e-3 * scale
    before = t <= 1.0 + 1e-9
    assert np.array_equal(stepped["environment.f"][before], plain["environment.f"][before])
    assert not np.array_equal(stepped["environment.f"][~before], plain["environment.f"][~before])
    # the run's system.toml holds the event: running it again gives the same results
    again = configure(str(out / "system.toml"))
    assert run_system(again, tmp_path / "again", progress=False, plot=False).status == "completed"
    assert np.array_equal(read_results(tmp_path / "again" / "results.csv")["environment.f"], stepped["environment.f"])


def test_an_input_held_for_a_window_cuts_its_connection_there_only(tmp_path):
    """The controller's f_e held at 0 from 1 s for 0.2 s (a cut force channel): the run equals the
    plain one up to 1 s, differs after; a cut of the slave's velocity for the same window gives
    another run (the override acts on the named input only)."""
    plain, _ = run(tmp_path, "plain")
    cut, _ = run(tmp_path, "cut", ["1+0.2:controller.f_e=0"])
    other, _ = run(tmp_path, "other", ["1+0.2:controller.qd_s=0"])
    t = cut["time"]
    before = t <= 1.0 + 1e-9
    for res in (cut, other):
        assert np.array_equal(res["controller.tau_s"][before], plain["controller.tau_s"][before])
        assert np.max(np.abs(res["controller.tau_s"][~before] - plain["controller.tau_s"][~before])) > 1e-3
    assert not np.array_equal(cut["controller.tau_s"], other["controller.tau_s"])


def test_events_from_a_system_file_are_checked_with_the_rest(tmp_path):
    system = tmp_path / "events.toml"
    system.write_text(f'''extends = "{ROOT / 'scenarios' / 'case2.toml'}"
[[events]]
time = 1.0
set = "master.m0"
value = 5.0
[[events]]
time = 0.0005
set = "environment.k"
value = 1.0
[[events]]
set = "environment.k"
time = 1.0
value = "soft"
[[events]]
time = 1.0
set = "environment.k"
value = 1.0
duration = 0.0015
''')
    proc = subprocess.run([str(TELEOP), "validate", str(system)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr
    for needle in ("events[0].set = 'master.m0': a fixed parameter cannot change during a run",
                   "events[1].time = 0.0005: expected a communication point t0 + k h",
                   "events[2].value = 'soft': expected a Real value",
                   "events[3].duration = 0.0015: expected a whole number of steps of 0.001 s"):
        assert needle in proc.stderr, proc.stderr

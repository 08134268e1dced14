"""The position-force PD law, added through the registry alone: its two FMUs are built and valid,
its parts are wired through the channel, its steady state is what its equations say, and it
runs in a sweep with delays."""
from __future__ import annotations

import pytest
from fmpy.validation import validate_fmu

from conftest import FMU_NAMES, fmu_path
from controllers.common import Scaling
from controllers.pfpd import Local, Remote, ReflectionGains, TrackingGains
from orchestrator.results import read_results
from orchestrator.run import run_system
from plant.robot import RobotParams
from studies.sweep import grid, run_sweep
from studies.system import configure


@pytest.mark.parametrize("name", ["ControllerPFPDLocal", "ControllerPFPDRemote"])
def test_its_fmus_are_built_and_valid(name):
    assert name in FMU_NAMES
    assert validate_fmu(str(fmu_path(name))) == []


def test_its_parts_talk_only_through_the_channel():
    system = configure(case=1, controller="pf-pd", delay_fwd=0.004, delay_bwd=0.002)
    sites = {c.name: c.site for c in system.components}
    assert (sites["controller"], sites["controller_remote"]) == ("local", "remote")
    delays = {c.label: c.delay for c in system.connections}
    assert delays["controller.x_m_tx -> controller_remote.x_m_rx"] == 0.004
    assert delays["controller.xd_m_tx -> controller_remote.xd_m_rx"] == 0.004
    assert delays["controller_remote.f_e_tx -> controller.f_e_rx"] == 0.002
    assert delays["controller.tau_m -> master.tau"] == 0.0 and delays["controller_remote.tau_s -> slave.tau"] == 0.0
    # each part reads only its own site's plant
    for c in system.connections:
        if c.target.startswith("controller") and not c.source.startswith("controller"):
            assert sites[c.source] == sites[c.target], c.label
    remote = system.component("controller_remote").start
    assert remote["slave_m0"] == 5.0 and remote["beta"] == system.component("controller").start["beta"]


def test_its_steady_state_is_what_its_equations_say(tmp_path):
    """e_F -> d_m / l_m (no disturbance observer); e_P -> alpha (d_s / l_s - f_e) / K_p, the slave
    PD's static deflection (controllers/pfpd.py)."""
    system = configure(case=1, controller="pf-pd", delay=0.005, t_end=15.0)
    result = run_system(system, tmp_path / "run", progress=False, plot=False)
    assert result.status == "completed", result.summary
    data = read_results(tmp_path / "run" / "results.csv")
    master, slave = system.component("master").start, system.component("slave").start
    alpha = system.component("controller").start["alpha"]
    deflection = alpha * (slave["d_offset"] / slave["l"] - data["environment.f"][-1]) / TrackingGains().K_p
    assert data["e_F"][-1] == pytest.approx(master["d_offset"] / master["l"], rel=1e-6)
    assert data["e_P"][-1] == pytest.approx(deflection, rel=1e-4)
    assert abs(deflection) > 1e-5   # a real deflection (8e-5 m here): not a comparison of zeros


def test_it_runs_in_a_sweep_with_delays(tmp_path):
    points = grid(case=(1,), controller=("pf-pd",), delay=(0.0, 0.01, 0.05), t_end=8.0)
    rows = {float(r["delay_fwd"]): r for r in run_sweep(points, tmp_path, workers=2, progress=False)}
    assert sorted(rows) == [0.0, 0.01, 0.05]
    assert all(r["status"] in ("completed", "diverged", "discarded") and r["controller"] == "pf-pd"
               for r in rows.values())
    assert rows[0.0]["stable"] == "True"
    assert float(rows[0.0]["rms_eF"]) > 0 and float(rows[0.05]["rms_eF"]) > float(rows[0.0]["rms_eF"])


def test_the_parts_are_the_equations_of_the_module():
    """tau_m, tau_s written out from the module docstring (c(q, q') = c_q q + c_qd q', g = g0)."""
    p = RobotParams()
    local = Local(ReflectionGains(b_m=20.0), p, Scaling(beta=0.5))
    _, (tau_m, x_m, xd_m, _) = local.start((0.1, 0.2, 7.0, 3.0))
    expected = (p.c_q * 0.1 + p.c_qd * 0.2) * 0.2 + p.g0 + 2 * p.l * 7.0 + p.l * (0.5 * 3.0 - 20.0 * p.l * 0.2)
    assert tau_m == pytest.approx(expected, rel=1e-12) and (x_m, xd_m) == (p.l * 0.1, p.l * 0.2)
    remote = Remote(TrackingGains(K_p=100.0, K_d=10.0), p, Scaling(alpha=2.0))
    _, (tau_s, f_e, _) = remote.start((0.05, -0.1, 4.0, 0.02, 0.3))
    pd = 100.0 * (0.02 / 2.0 - p.l * 0.05) + 10.0 * (0.3 / 2.0 - p.l * -0.1)
    assert tau_s == pytest.approx((p.c_q * 0.05 + p.c_qd * -0.1) * -0.1 + p.g0 + 2 * p.l * 4.0 + p.l * pd, rel=1e-12)
    assert f_e == 4.0

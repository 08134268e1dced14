"""The disturbance observer a two-site law may run at each site (controllers/twosite.py), and
the registry's `-dob` variants that switch it on (the base law's FMUs with L set)."""
from __future__ import annotations

import random

import pytest

from controllers import tdpa
from controllers.registry import LAWS, OBSERVED
from orchestrator.results import read_results
from orchestrator.run import run_system
from plant.robot import RobotParams, advance
from studies.system import configure

SLAVE = RobotParams(m0=10.0, m1=0.0, c_q=-20.0, c_qd=-40.0, g0=4.0, g1=0.0, l=0.5)
DT = 1e-3


def _read(values):
    """A part's `read` from {field name: value} over every record's defaults."""
    def read(cls, prefix="", **nested):
        from dataclasses import fields
        given = {f.name: values[prefix + f.name] for f in fields(cls) if prefix + f.name in values}
        return cls(**{**given, **nested})
    return read


def test_without_gain_the_part_is_the_law_bitwise():
    observed = LAWS["tdpa"].parts["remote"]
    part = observed.from_parameters(_read({}))        # L = 0: the default
    plain = tdpa.Remote.from_parameters(_read({}))
    rng = random.Random(3)
    ys = [tuple(rng.uniform(-1, 1) for _ in tdpa.Remote.inputs) for _ in range(50)]
    s1, out1 = part.start(ys[0])
    s2, out2 = plain.start(ys[0])
    for y in ys[1:]:
        assert out1 == (*out2, 0.0) and s1 == s2
        s1, out1 = part.step(s1, y, DT)
        s2, out2 = plain.step(s2, y, DT)
    assert [p.name for p in observed.outputs] == [p.name for p in tdpa.Remote.outputs] + ["dist_hat_s"]


def _hold_still(L: float, d: float, seconds: float):
    """The slave site alone, free (f_e = 0), the master's position held at 0, a constant
    disturbance torque d: the pd-damping remote part against the plant of (1)."""
    part = LAWS["pd-damping"].parts["remote"].from_parameters(_read(
        {"L": L, **{f"slave_{k}": getattr(SLAVE, k) for k in ("m0", "c_q", "c_qd", "g0", "l")}}))
    q, qd = 0.0, 0.0
    state, out = part.start((q, qd, 0.0, 0.0))
    for _ in range(round(seconds / DT)):
        q, qd = advance(SLAVE, lambda t: d, 0.0, q, qd, out[0], 0.0, DT, DT)
        state, out = part.step(state, (q, qd, 0.0, 0.0), DT)
    return SLAVE.l * q, out


def test_the_observer_estimates_a_constant_disturbance_and_the_site_rejects_it():
    # N m: w = -d / l = -4 N in task space; 10 s: the slowest mode (the spring-damper at the slave,
    # 40 kg, 2000 N/m, 200 N s/m) decays at 2.5 1/s
    d = 2.0
    x_plain, _ = _hold_still(0.0, d, 10.0)
    # without the observer the spring K_s = 2000 N/m holds the disturbance: x_s = -(d / l) / K_s
    assert x_plain == pytest.approx(-(d / SLAVE.l) / 2000.0, rel=1e-3)
    x, out = _hold_still(100.0, d, 10.0)
    assert out[-1] == pytest.approx(-d / SLAVE.l, rel=1e-9)       # w^ = w
    assert abs(x) < 1e-9 * abs(x_plain)


def test_a_variant_is_its_law_s_fmus_with_the_gain_set_and_the_remote_part_follows():
    for name in OBSERVED:
        entry, base = LAWS[name], LAWS[name.removesuffix("-dob")]
        system = configure(case=2, controller=name)
        assert [system.component(i).fmu.name for i in ("controller", "controller_remote")] == \
            [f"{base.fmu_name(r)}.fmu" for r in base.roles]
        assert system.component("controller").start["L"] == 100.0 == dict(entry.preset)["L"]
        assert system.component("controller_remote").start["L"] == 100.0
    given = configure(case=2, controller="wave-dob", sets=("controller.L=50",))
    assert given.component("controller_remote").start["L"] == 50.0
    assert configure(case=2, controller="wave").component("controller").start.get("L", 0.0) == 0.0


@pytest.mark.parametrize("controller", ["wave", "tdpa"])
def test_with_observers_case_i_s_constant_disturbances_leave_no_force_error(tmp_path, controller):
    """Without observers e_F -> (beta d_s + d_m) / l (tests/test_delay_laws.py); with them the
    disturbances are estimated and rejected at each site: e_F -> 0, whatever the delay."""
    system = configure(case=1, controller=f"{controller}-dob", delay=0.05, t_end=20.0)
    result = run_system(system, tmp_path / "run", progress=False, plot=False)
    assert result.status == "completed", result.summary
    data = read_results(tmp_path / "run" / "results.csv")
    m, s = system.component("master").start, system.component("slave").start
    beta = system.component("controller").start["beta"]
    without = (beta * s["d_offset"] + m["d_offset"]) / m["l"]
    assert abs(data["e_F"][-1]) < 1e-4 * abs(without)
    assert abs(data["controller.dist_hat_m"][-1] + m["d_offset"] / m["l"]) < 1e-6
    assert abs(data["controller_remote.dist_hat_s"][-1] + s["d_offset"] / s["l"]) < 1e-6


def test_the_contact_design_holds_the_stiffest_wall_as_derived():
    """pd-damping-contact's slave alone against Case II's wall (k_e = 20000 N/m, no b_e), the
    master's position held at 5 mm: x_s settles at K_s / (K_s + k_e) of it (felt stiffness
    within the JND), without overshoot (B_s critical for K_s + k_e)."""
    from controllers.design import K_E_MAX
    preset = dict(LAWS["pd-damping-contact"].preset)
    part = LAWS["pd-damping"].parts["remote"].from_parameters(_read(
        {**preset, **{f"slave_{k}": getattr(SLAVE, k) for k in ("m0", "c_q", "c_qd", "g0", "l")}}))
    x_m, q, qd, xs = 0.005, 0.0, 0.0, []
    state, out = part.start((q, qd, 0.0, x_m))
    for _ in range(2000):
        q, qd = advance(SLAVE, lambda t: 0.0, 0.0, q, qd, out[0], -K_E_MAX * SLAVE.l * q, DT, DT)
        xs.append(SLAVE.l * q)
        state, out = part.step(state, (q, qd, -K_E_MAX * SLAVE.l * q, x_m), DT)
    settled = preset["K_s"] / (preset["K_s"] + K_E_MAX) * x_m
    assert xs[-1] == pytest.approx(settled, rel=1e-6)
    assert settled / x_m >= 1 - 0.15
    assert max(xs) <= settled * (1 + 1e-3)

"""reference/loop.py: the pure discrete-time loop against the co-simulation of the FMUs, and its
state as a vector with a one-step map.

The loop must reproduce orchestrator.run.run_system of the same System to ~1e-9 relative on
e_P, e_F, x_m, x_s, f_h, f_e: for the paper's four laws and the two-site ones (pf-pd, wave, tdpa,
pd-damping, whose Boolean output the loop carries as its number), without and with delays
(both directions, several steps, so that the delay lines are real shift registers), with a
controller step of several base steps, the central law at the remote site, and Jacobi coupling.
Measured: bitwise equal on x_m, x_s, f_h, f_e; e_P, e_F within 4e-14 of their scale (the derived
signals are summed in another order). 1e-9 is the bar of tests/test_cosim.py for "the same
discretisation".

The loop is built and run before the FMUs in each test: an in-process FMU brings its own copies
of plant/ and controllers/ (tests/conftest.py).
"""
from __future__ import annotations

import numpy as np
import pytest

from controllers.registry import LAWS
from orchestrator.results import read_results
from orchestrator.run import run_system
from reference.loop import Loop, UnsupportedSystem, compile_structure, flatten, unflatten
from studies.system import configure

SIGNALS = ("e_P", "e_F", "master.x", "slave.x", "operator.f", "environment.f")
TOLERANCE = 1e-9


def compare(tmp_path, **options) -> dict:
    """max |loop - FMUs| / max |FMUs| per signal, after checking both ran the whole time."""
    system = configure(**options)
    pure = Loop(system).simulate()
    out = tmp_path / "run"
    result = run_system(system, out, progress=False, plot=False)
    data = read_results(out / "results.csv")
    assert result.status == "completed" and not pure["diverged"], (result.status, options)
    assert len(pure["time"]) == len(data["time"]) == system.n_steps + 1
    assert np.array_equal(pure["time"], data["time"]) or np.allclose(pure["time"], data["time"], rtol=0, atol=1e-12)
    errors = {}
    for name in SIGNALS:
        scale = float(np.max(np.abs(data[name])))
        assert scale > 0, name
        errors[name] = float(np.max(np.abs(pure[name] - data[name]))) / scale
    return errors


@pytest.mark.parametrize("law", LAWS)
def test_the_loop_is_the_cosimulation_without_delays(tmp_path, law):
    errors = compare(tmp_path, case=2, controller=law, t_end=3.0)
    assert max(errors.values()) <= TOLERANCE, errors


@pytest.mark.parametrize("law", LAWS)
def test_the_loop_is_the_cosimulation_with_delays_and_a_slower_controller(tmp_path, law):
    # 4 ms forward (tau_s, or x_m and x_m'), 2 ms backward (q_s, q_s', f_e, f_re', or f_e), the
    # controller every 2 steps (delays are whole multiples of the sender's step; NDOB diverges
    # with 6 ms backward)
    errors = compare(tmp_path, case=2, controller=law, t_end=3.0, controller_step=0.002, delay_fwd=0.004,
                     delay_bwd=0.002)
    assert max(errors.values()) <= TOLERANCE, errors


def test_the_loop_is_the_cosimulation_with_the_controller_at_the_remote_site(tmp_path):
    errors = compare(tmp_path, case=2, controller="ndob", placement="remote", t_end=3.0, controller_step=0.003,
                     delay=0.003)
    assert max(errors.values()) <= TOLERANCE, errors


@pytest.mark.parametrize("law", ["dc", "pf-pd"])
def test_the_loop_is_the_cosimulation_under_jacobi(tmp_path, law):
    # Jacobi: every link one step more, and outputs pending for the controller's 3 steps
    errors = compare(tmp_path, case=1, controller=law, t_end=3.0, coupling="jacobi", controller_step=0.003,
                     delay=0.003)
    assert max(errors.values()) <= TOLERANCE, errors


def test_a_diverging_loop_ends_where_the_cosimulation_does(tmp_path):
    """Case I OCC at 6 ms delay blows up within 0.4 s: a plant FMU discards its step; the loop
    stops at the same round, with the same values up to there."""
    system = configure(case=1, controller="occ", delay=0.006, t_end=3.0)
    pure = Loop(system).simulate()
    result = run_system(system, tmp_path / "run", progress=False, plot=False)
    data = read_results(tmp_path / "run" / "results.csv")
    assert result.status == "discarded" and pure["diverged"]
    assert len(pure["time"]) == len(data["time"]) < system.n_steps / 2
    for name in SIGNALS:
        assert np.max(np.abs(pure[name] - data[name])) <= TOLERANCE * np.max(np.abs(data[name])), name


# -- the state and the one-step map -------------------------------------------------------------
@pytest.fixture(scope="module")
def delayed_loop():
    """NDOB at 3 ms, delays of 3 steps forward, 4 backward: several phases, delay lines."""
    return Loop(configure(case=2, controller="ndob", controller_step=0.003, delay_fwd=0.003, delay_bwd=0.004))


def test_a_run_continues_from_its_state(delayed_loop):
    """run(0, x0, a + b) == run(a, run(0, x0, a).x, b): the state vector holds everything the loop
    needs (a state whose delay lines hold different values in every row, from round 1234 on)."""
    loop = delayed_loop
    whole = loop.run(0, loop.initial(), 1234 + 321)
    first = loop.run(0, loop.initial(), 1234)
    second = loop.run(first.k, first.x, 321)
    assert second.k == whole.k == 1234 + 321
    assert np.array_equal(second.x, whole.x)
    # and round by round (Phi_k), across the phases of the 3-step controller
    x = first.x
    for k in range(first.k, first.k + 7):
        x = loop.step(k, x)
    assert np.array_equal(x, loop.run(first.k, first.x, 7).x)


def test_the_state_names_its_entries(delayed_loop):
    loop = delayed_loop
    assert loop.size == len(loop.names) == len(set(loop.names))
    # the controller reads q_s over the backward channel: 4 steps; it comes after the slave
    # (fresh: row k + 1 - 4), so rows k .. k - 3 are state
    assert "slave.q@-3" in loop.names and "slave.q@-4" not in loop.names
    # the slave reads tau_s from the controller (later in the order) 3 steps late: rows k .. k - 3
    assert "controller.tau_s@-3" in loop.names and "controller.tau_s@-4" not in loop.names
    x = loop.run(0, loop.initial(), 500).x
    assert x[loop.slot("slave.q", 3)] != x[loop.slot("slave.q", 0)]
    with pytest.raises(KeyError):
        loop.slot("slave.q", 4)


def test_networks_and_channel_fmus_are_refused():
    with pytest.raises(UnsupportedSystem, match="network model"):
        Loop(configure(case=1, controller="occ", delay=0.002, channel=("jitter=0.001",)))
    with pytest.raises(UnsupportedSystem, match="Channel FMUs"):
        Loop(configure(case=1, controller="occ", delay=0.002, channel_fmus=True))


def test_part_states_flatten_and_back():
    from controllers.sampled import ControllerState
    state = ControllerState((1.5, -2.0), (0.25, 3.0))
    leaves, structure = flatten(state)
    assert leaves == [1.5, -2.0, 0.25, 3.0]
    assert unflatten(structure, leaves) == state
    flat, check, build = compile_structure(structure)
    assert flat(state) == leaves and build(leaves) == state and check(state)
    assert not check(ControllerState((1.5,), (0.25, 3.0)))      # a changed shape is caught
    leaves, structure = flatten(None)
    assert leaves == [] and unflatten(structure, []) is None

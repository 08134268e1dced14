"""Systems as data (orchestrator/scenario.py) and the variable-level checks of orchestrator/run.py.

The shipped scenarios are read through `configure`, the way `teleop run` reads them; expected
values come from scenarios/teleop.toml, case1.toml and case2.toml and from the rules in the
module docstrings (channel delays by site, extends merge, every problem at once).
"""
from __future__ import annotations

import copy
from pathlib import Path

import pytest

from controllers.registry import LAWS
from orchestrator.checks import build_system, check_variables, derive_order, input_warnings, variable_problems
from orchestrator.links import build_links
from orchestrator.scenario import load_file, merge
from orchestrator.system import Connection, InvalidSystem
from studies.system import DEFAULT_FMU_DIR, configure, resolve_scenario_path, teleop_data

FMU_DIR = DEFAULT_FMU_DIR
CONTROLLERS = ("ndob", "occ", "dc", "mssmc")


def problem_with(problems: list[str], *parts: str) -> str:
    """The one problem that contains every part."""
    hits = [p for p in problems if all(part in p for part in parts)]
    assert len(hits) == 1, f"expected one problem with {parts}, got {hits} in {problems}"
    return hits[0]


def invalid(fn, *args, **kw) -> list[str]:
    with pytest.raises(InvalidSystem) as err:
        fn(*args, **kw)
    return err.value.problems


def case_data(case: int = 1) -> dict:
    """The system data of a case with the default controller (studies.system adds its parts)."""
    data, problems, _, _ = teleop_data(resolve_scenario_path(f"case{case}"))
    assert problems == []
    return data


# -- start values: same_as ----------------------------------------------------------------------
def _same_as_entries(controller: str = "ndob") -> dict[str, str]:
    """controller start variable -> "instance.variable", as the part declares it (controllers/parts.py)."""
    part = LAWS[controller].parts["central"]
    return {k: v for group in part.parameters for k, v in group.links().items()}


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("controller", ["ndob", "mssmc"])
def test_same_as_takes_the_start_value_of_the_referenced_component(case, controller):
    system = configure(case=case, controller=controller)
    ctrl = system.component("controller").start
    entries = _same_as_entries(controller)
    assert len(entries) == 18
    for var, ref in entries.items():
        inst, _, name = ref.partition(".")
        assert ctrl[var] == system.component(inst).start[name], var
    # the values written in the case files (Table I / Table II)
    expected = {1: dict(master_m0=5.0, slave_m0=5.0, master_g0=1.0, b_h=200.0, k_h=100.0, b_e=200.0, k_e=100.0),
                2: dict(master_m0=5.0, slave_m0=10.0, master_g0=2.0, slave_g0=4.0, slave_c_qd=-40.0,
                        b_h=200.0, k_h=5000.0, b_e=500.0, k_e=20000.0)}[case]
    for var, value in expected.items():
        assert ctrl[var] == value, var
    assert ctrl["alpha"] == 1.0 and ctrl["beta"] == 0.2      # plain values stay as written


def test_set_overrides_flow_through_same_as():
    system = configure(case=1, sets=("master.m0=7.5", "operator.b=300"))
    ctrl = system.component("controller").start
    assert system.component("master").start["m0"] == 7.5
    assert ctrl["master_m0"] == 7.5 and ctrl["b_h"] == 300
    assert ctrl["slave_m0"] == 5.0          # untouched


def test_set_on_the_controller_overrides_only_the_controller_model():
    system = configure(case=1, sets=("controller.master_m0=4.0", "master.d_profile=sine"))
    assert system.component("controller").start["master_m0"] == 4.0
    assert system.component("master").start["m0"] == 5.0
    assert system.component("master").start["d_profile"] == "sine"   # a bare word is a string


def test_bad_set_items_are_reported():
    problems = invalid(configure, case=1, sets=("master.m0", "m0=1.0"))
    problem_with(problems, "'master.m0'", "instance.variable=value")
    problem_with(problems, "'m0=1.0'", "instance.variable=value")
    assert len(problems) == 2


# -- extends ------------------------------------------------------------------------------------
def test_case_files_extend_teleop_table_by_table():
    system = configure(case=1)
    master = system.component("master")
    assert master.fmu == (FMU_DIR / "MasterPlant.fmu").resolve()       # from teleop.toml
    assert master.site == "local"                                      # from teleop.toml
    assert master.start["m0"] == 5.0 and master.start["d_profile"] == "constant"   # from case1.toml
    assert system.component("slave").site == "remote" and system.component("slave").start["q0"] == 0.02
    assert system.stop_time == 10.0 and system.step == 1e-3 and system.coupling == "gauss-seidel"
    assert system.labels == {"case": 1, "controller": "ndob"}
    assert len(system.connections) == 16


def test_case2_metrics_table_merges_with_teleop():
    system = configure(case=2)
    # case2 gives [metrics] windows only; signals, bands and final_window come from teleop.toml
    assert system.metrics.windows == ((0.0, 2.0), (2.0, 4.5), (4.5, 10.0))
    assert system.metrics.signals == ("e_P", "e_F")
    assert system.metrics.bands == {"e_P": 1e-4, "e_F": 1e-2}
    assert system.metrics.final_window == 0.5
    assert system.labels["case"] == 2


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


BASE = """
[system]
fmu_dir = "fmus"
step = 0.5
stop_time = 2.0
description = "base"
[components.a]
fmu = "A.fmu"
site = "local"
[components.a.start]
p = 1.0
q = 2.0
r = { same_as = "b.s" }
[components.b]
fmu = "B.fmu"
[components.b.start]
s = 3.0
[[connections]]
from = "a.y"
to = "b.u"
[[connections]]
from = "b.y"
to = "a.u"
[record]
variables = ["a.y", "a.z"]
"""

CHILD = """
extends = "../base/base.toml"
[system]
stop_time = 4.0
[components.a.start]
q = 5.0
r = 7.0
p2 = 8.0
[components.b.start]
s = { same_as = "a.p" }
[[connections]]
from = "a.z"
to = "b.v"
[record]
variables = ["b.y"]
"""


def test_extends_merge_rules(tmp_path):
    _write(tmp_path / "base" / "fmus" / "A.fmu", "")
    _write(tmp_path / "base" / "fmus" / "B.fmu", "")
    _write(tmp_path / "base" / "base.toml", BASE)
    child = _write(tmp_path / "child" / "child.toml", CHILD)
    data = load_file(child)
    assert "extends" not in data
    # tables merge key by key
    assert data["system"]["stop_time"] == 4.0 and data["system"]["step"] == 0.5
    assert data["system"]["description"] == "base"
    assert data["components"]["a"]["fmu"] == "A.fmu" and data["components"]["a"]["site"] == "local"
    # a value replaces a same_as table, a same_as table replaces a value (same_as is a value, not a table)
    assert data["components"]["a"]["start"] == {"p": 1.0, "q": 5.0, "r": 7.0, "p2": 8.0}
    assert data["components"]["b"]["start"] == {"s": {"same_as": "a.p"}}
    # arrays of tables ([[connections]]) are appended to the base's, other values (arrays too) replace
    assert data["connections"] == [{"from": "a.y", "to": "b.u"}, {"from": "b.y", "to": "a.u"},
                                   {"from": "a.z", "to": "b.v"}]
    assert data["record"]["variables"] == ["b.y"]
    # fmu_dir is relative to the file that gives it
    assert data["system"]["fmu_dir"] == str((tmp_path / "base" / "fmus").resolve())

    system = build_system(data)
    assert system.component("b").start == {"s": 1.0}
    assert system.component("a").fmu == (tmp_path / "base" / "fmus" / "A.fmu").resolve()
    assert system.n_steps == 8
    assert [c.label for c in system.connections] == ["a.y -> b.u", "b.y -> a.u", "a.z -> b.v"]


def test_fmu_dir_of_the_child_is_relative_to_the_child(tmp_path):
    _write(tmp_path / "base" / "base.toml", BASE)
    child = _write(tmp_path / "child" / "child.toml", CHILD.replace("[system]", '[system]\nfmu_dir = "mine"'))
    assert load_file(child)["system"]["fmu_dir"] == str((tmp_path / "child" / "mine").resolve())


def test_merge_rules_and_arguments_untouched():
    base = {"t": {"a": 1, "u": {"b": 2}}, "l": [1], "tables": [{"x": 1}], "s": {"same_as": "i.v"}}
    over = {"t": {"u": {"c": 3}}, "l": [2], "tables": [{"x": 2}], "s": {"same_as": "j.w"}}
    before, over_before = copy.deepcopy(base), copy.deepcopy(over)
    assert merge(base, over) == {"t": {"a": 1, "u": {"b": 2, "c": 3}}, "l": [2], "tables": [{"x": 1}, {"x": 2}],
                                 "s": {"same_as": "j.w"}}
    assert base == before and over == over_before


def test_extends_loop_is_reported(tmp_path):
    _write(tmp_path / "a.toml", 'extends = "b.toml"\n')
    _write(tmp_path / "b.toml", 'extends = "a.toml"\n')
    problems = invalid(load_file, tmp_path / "a.toml")
    problem_with(problems, "loops back")


def test_source_names_the_scenario_file_asked_for():
    assert Path(configure(case=1).source).name == "case1.toml"
    assert Path(configure(case=2).source).name == "case2.toml"


# -- derived order ------------------------------------------------------------------------------
def _fresh_links(order, connections) -> set[str]:
    """Links a Gauss-Seidel round reads fresh (sender earlier in the order): the ones without delay."""
    pos = {n: i for i, n in enumerate(order)}
    return {c.label for c in connections if pos[c.source] < pos[c.target]}


def test_derived_order_on_the_shipped_connections():
    data = case_data(1)
    shipped = build_system(data)
    del data["system"]["order"]
    derived = build_system(data).order
    assert shipped.order == ("master", "slave", "operator", "environment", "controller")
    assert sorted(derived) == sorted(shipped.order)
    # every component reads another one, so the first pick breaks a cycle at the component that
    # feeds the most links: master and slave feed 4 each (operator and environment 3, controller 2)
    assert derived[0] in ("master", "slave")
    pos = {n: i for i, n in enumerate(derived)}
    # after that each one follows what it reads from where possible
    assert pos["operator"] > pos["master"]
    assert pos["environment"] > pos["slave"]
    assert derived[-1] == "controller"        # reads all four, feeds only the plants
    # so Gauss-Seidel reads exactly the same links fresh as with the shipped order: same system
    assert _fresh_links(derived, shipped.connections) == _fresh_links(shipped.order, shipped.connections)


def _conns(*pairs):
    return [Connection(a.split(".")[0], a.split(".")[1], b.split(".")[0], b.split(".")[1], 0.0) for a, b in pairs]


def test_derive_order_puts_a_chain_in_topological_order():
    assert derive_order(["c", "b", "a"], _conns(("a.y", "b.u"), ("b.y", "c.u"))) == ["a", "b", "c"]


def test_derive_order_ignores_self_links():
    assert derive_order(["b", "a"], _conns(("a.y", "a.u"), ("a.y", "b.u"))) == ["a", "b"]


def test_derive_order_breaks_a_cycle_at_the_component_feeding_the_most_links():
    # x <-> y cycle; y feeds 3 links (all into x), x feeds 2 (y and z); z reads x
    conns = _conns(("x.o", "y.i"), ("y.o", "x.i"), ("y.o2", "x.i2"), ("y.o3", "x.i3"), ("x.o", "z.i"))
    assert derive_order(["x", "y", "z"], conns) == ["y", "x", "z"]


# -- structural problems, all at once -----------------------------------------------------------
def test_every_structural_problem_is_reported_together():
    data = {
        "system": {"fmu_dir": str(FMU_DIR), "step": 0.25, "start_time": 0.0, "stop_time": 1.1,
                   "coupling": "newton", "order": ["a", "b", "c", "zed"]},
        "components": {
            "a": {"fmu": "Operator.fmu", "site": "local"},
            "b": {"fmu": "MasterPlant.fmu", "site": "local", "steps": 2},      # step 0.5 s
            "c": {"fmu": "Missing.fmu", "site": "moon"},
            "d": {"fmu": "Environment.fmu", "steps": 1.5},
        },
        "connections": [
            {"from": "a.f", "to": "b.f_ext"},
            {"from": "b.x", "to": "a.x", "delay": 0.75},      # 1.5 steps of b
            {"from": "ghost.y", "to": "a.xd"},
            {"from": "d.f", "to": "b.f_ext"},                   # b.f_ext again
            {"from": "a.f", "to": "d.x", "delay": -0.25},
        ],
    }
    problems = invalid(build_system, data)
    problem_with(problems, "system.stop_time = 1.1", "whole number of steps", "nearest valid: 1.0 or 1.25")
    problem_with(problems, "system.coupling", "'newton'")
    problem_with(problems, "components.c.fmu", "Missing.fmu", "does not exist")
    problem_with(problems, "components.c.site", "'moon'")
    problem_with(problems, "components.d.steps = 1.5", "whole multiple")
    problem_with(problems, "connections[2].from", "unknown instance 'ghost'")
    problem_with(problems, "b.f_ext", "driven twice", "a.f", "d.f")
    problem_with(problems, "connections[4].delay = -0.25", ">= 0")
    problem_with(problems, "0.75", "b.x -> a.x", "sender's steps (0.5 s)", "nearest valid: 0.5 or 1.0")
    problem_with(problems, "system.order", "unknown", "zed")
    problem_with(problems, "system.order", "misses", "d")
    assert len(problems) == 11


def test_stop_before_start_is_reported_with_the_other_problems():
    data = {
        "system": {"fmu_dir": str(FMU_DIR), "step": 0.25, "start_time": 1.0, "stop_time": 0.5},
        "channel": {"forward": -0.1},
        "components": {
            "a": {"fmu": "Operator.fmu", "start": {"p": {"same_as": "b.q"}, "n": {"same_as": "b.nothing"}}},
            "b": {"fmu": "Environment.fmu", "start": {"q": {"same_as": "a.p"}}},
        },
    }
    problems = invalid(build_system, data)
    problem_with(problems, "system.stop_time = 0.5", "after start_time = 1.0")
    problem_with(problems, "channel.forward = -0.1", ">= 0")
    problem_with(problems, "components.a.start.p", "loops")
    problem_with(problems, "components.b.start.q", "loops")
    problem_with(problems, "components.a.start.n", "b.nothing")
    assert len(problems) == 5


def test_a_connection_delay_overrides_the_channel():
    data = {
        "system": {"fmu_dir": str(FMU_DIR), "step": 0.25, "stop_time": 1.0},
        "channel": {"forward": 0.5, "backward": 0.25},
        "components": {"a": {"fmu": "Operator.fmu", "site": "local"},
                       "b": {"fmu": "Environment.fmu", "site": "remote"}},
        "connections": [{"from": "a.f", "to": "b.x", "delay": 0.0}, {"from": "a.f_r", "to": "b.xd"},
                        {"from": "b.f", "to": "a.x"}],
    }
    delays = {c.label: c.delay for c in build_system(data).connections}
    assert delays == {"a.f -> b.x": 0.0, "a.f_r -> b.xd": 0.5, "b.f -> a.x": 0.25}


# -- site channel delays ------------------------------------------------------------------------
def _expected_delay(system, c, fwd, bwd):
    src, dst = system.component(c.source).site, system.component(c.target).site
    return fwd if (src, dst) == ("local", "remote") else bwd if (src, dst) == ("remote", "local") else 0.0


def test_delay_fwd_on_local_to_remote_links_and_delay_bwd_on_remote_to_local():
    system = configure(case=1, delay_fwd=0.005, delay_bwd=0.003)
    delays = {c.label: c.delay for c in system.connections}
    assert delays["slave.q -> controller.q_s"] == 0.003          # remote -> local: backward
    assert delays["environment.f -> controller.f_e"] == 0.003
    assert delays["controller.tau_s -> slave.tau"] == 0.005      # local -> remote: forward
    assert delays["controller.tau_m -> master.tau"] == 0.0       # same site
    assert delays["master.q -> controller.q_m"] == 0.0
    assert delays["slave.x -> environment.x"] == 0.0
    for c in system.connections:
        assert c.delay == _expected_delay(system, c, 0.005, 0.003), c.label
    assert sum(c.delay == 0.005 for c in system.connections) == 1
    assert sum(c.delay == 0.003 for c in system.connections) == 4
    assert system.channel == {"forward": 0.005, "backward": 0.003}
    lags = {f"{l.source}.{l.output} -> {l.target}.{l.input}": l.lag for l in build_links(system)[0]}
    assert lags["slave.q -> controller.q_s"] == 3 and lags["controller.tau_s -> slave.tau"] == 5
    assert lags["master.q -> controller.q_m"] == 0


def test_remote_placement_swaps_the_delayed_links():
    system = configure(case=1, delay_fwd=0.005, delay_bwd=0.003, placement="remote")
    assert system.component("controller").site == "remote"
    delays = {c.label: c.delay for c in system.connections}
    assert delays["slave.q -> controller.q_s"] == 0.0
    assert delays["controller.tau_s -> slave.tau"] == 0.0
    assert delays["master.q -> controller.q_m"] == 0.005         # local -> remote
    assert delays["operator.f -> controller.f_h"] == 0.005
    assert delays["controller.tau_m -> master.tau"] == 0.003     # remote -> local
    for c in system.connections:
        assert c.delay == _expected_delay(system, c, 0.005, 0.003), c.label
    assert sum(c.delay == 0.005 for c in system.connections) == 4
    assert sum(c.delay == 0.003 for c in system.connections) == 1


def test_delay_sets_both_directions():
    system = configure(case=1, delay=0.004)
    assert system.channel == {"forward": 0.004, "backward": 0.004}
    delays = {c.label: c.delay for c in system.connections}
    assert delays["slave.q -> controller.q_s"] == 0.004 and delays["controller.tau_s -> slave.tau"] == 0.004


def test_a_delay_must_be_whole_steps_of_the_sending_controller():
    # controller step 4 ms: its 3 ms link to the slave is 0.75 of its steps; the plants' 3 ms are fine
    problems = invalid(configure, case=1, controller_step=0.004, delay=0.003)
    problem_with(problems, "controller.tau_s -> slave.tau", "(0.004 s)", "nearest valid: 0.0 or 0.004")
    assert len(problems) == 1
    assert configure(case=1, controller_step=0.004, delay=0.008).component("controller").steps == 4


# -- configure errors ---------------------------------------------------------------------------
def test_delay_together_with_delay_fwd_is_refused():
    problem_with(invalid(configure, case=1, delay=0.01, delay_fwd=0.01), "--delay", "--delay-fwd")
    problem_with(invalid(configure, case=1, delay=0.01, delay_bwd=0.01), "--delay", "--delay-bwd")


def test_controller_step_not_a_multiple_names_the_nearest_valid_values():
    problem = problem_with(invalid(configure, case=1, controller_step=0.0025), "controller_step = 0.0025")
    assert "nearest valid: 0.002 or 0.003" in problem
    # the base step is the overridden one
    problem = problem_with(invalid(configure, case=1, step=0.25, controller_step=0.6), "controller_step = 0.6")
    assert "0.25" in problem and "nearest valid: 0.5 or 0.75" in problem
    assert configure(case=1, controller_step=0.004).component("controller").steps == 4


def test_unknown_controller_choice():
    problem = problem_with(invalid(configure, case=1, controller="pid"), "'pid'")
    for name in CONTROLLERS:
        assert name in problem


def test_configure_reports_its_problems_together():
    problems = invalid(configure, case=1, controller="pid", delay=0.01, delay_fwd=0.01,
                       controller_step=0.0025, placement="moon")
    problem_with(problems, "'pid'")
    problem_with(problems, "--delay-fwd")
    problem_with(problems, "controller_step")
    problem_with(problems, "placement", "'moon'")
    assert len(problems) == 4


def test_controller_choice_picks_the_fmu_and_label():
    system = configure(case=1, controller="occ")
    assert system.component("controller").fmu.name == "ControllerOCC.fmu"
    assert system.labels["controller"] == "occ"
    assert configure(case=1).labels["controller"] == "ndob"     # inferred from the default FMU


def test_no_scenario_and_no_case():
    problem_with(invalid(configure), "--case")


# -- variable-level checks against the real FMUs ------------------------------------------------
@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_the_shipped_systems_pass_the_variable_checks(case, controller):
    system = configure(case=case, controller=controller)
    assert variable_problems(system) == []
    check_variables(system)                       # does not raise
    configure(case=case, controller=controller, check=variable_problems)


def _replace_connection(data, old_from, old_to, new_from, new_to):
    for conn in data["connections"]:
        if conn == {"from": old_from, "to": old_to}:
            conn["from"], conn["to"] = new_from, new_to
            return
    raise AssertionError(f"no connection {old_from} -> {old_to}")


def test_every_variable_problem_is_reported_together():
    data = case_data(1)
    _replace_connection(data, "master.xd", "operator.xd", "master.xd", "operator.f")    # output -> output
    _replace_connection(data, "slave.x", "environment.x", "slave.bogus", "environment.x")
    start = data["components"]
    start["master"]["start"]["bogus_param"] = 1.0        # no such variable
    start["slave"]["start"]["q"] = 0.0                   # an output
    start["operator"]["start"]["fr_profile"] = 1.0       # a named value: its name or its whole number
    start["controller"]["start"]["knows_f_r_dot"] = 1    # a Boolean parameter (1 is not a bool)
    start["environment"]["start"]["k"] = True            # a Real parameter (a bool is not a Real)
    start["master"]["start"]["d_count"] = 1.5            # an Integer parameter
    data["record"]["variables"].append("master.tau")     # an input
    system = build_system(data)                          # structurally fine
    problems = invalid(check_variables, system)
    problem_with(problems, "slave.bogus -> environment.x", "slave has no variable 'bogus'")
    problem_with(problems, "components.master.start", "no variable 'bogus_param'")
    problem_with(problems, "master.xd -> operator.f", "output wired to output")
    # operator.xd is left unconnected: FMI 2.0 inputs declare a start value, so it is valid and a warning
    assert not any("operator.xd" in p for p in problems)
    assert input_warnings(system) == ["input operator.xd is not connected: it keeps its declared start value 0"]
    problem_with(problems, "components.slave.start.q", "cannot be given a start value")
    problem_with(problems, "components.operator.start.fr_profile = 1.0: expected one of 'constant' (1)")
    problem_with(problems, "components.controller.start.knows_f_r_dot", "Boolean")
    problem_with(problems, "components.environment.start.k", "Real")
    # the controller's k_e is { same_as = "environment.k" }: it gets the same wrong value
    problem_with(problems, "components.controller.start.k_e", "Real")
    problem_with(problems, "components.master.start.d_count", "Integer")
    problem_with(problems, "record", "master.tau", "only outputs")
    assert len(problems) == 10


def test_configure_reports_structural_and_variable_problems_together():
    problems = invalid(configure, case=1, controller_step=0.0025, sets=("master.bogus=1.0", "slave.q=0.0"),
                       check=variable_problems)
    problem_with(problems, "controller_step = 0.0025")
    problem_with(problems, "master has no variable 'bogus'")
    problem_with(problems, "components.slave.start.q", "cannot be given a start value")
    assert len(problems) == 3


def test_an_unconnected_input_with_a_start_value_is_fine():
    """Declared by its FMU (a warning says it is not connected) or given in the system (silent)."""
    data = case_data(1)
    data["connections"] = [c for c in data["connections"] if c["to"] != "operator.xd"]
    system = build_system(copy.deepcopy(data))
    check_variables(system)
    assert input_warnings(system) == ["input operator.xd is not connected: it keeps its declared start value 0"]
    data["components"]["operator"]["start"]["xd"] = 0.0
    system = build_system(data)
    check_variables(system)
    assert input_warnings(system) == []


# -- structural problems found by review, now reported ------------------------------------------
def test_an_instance_repeated_in_the_order_is_reported():
    data = case_data(1)
    data["system"]["order"] = ["master", "master", "slave", "operator", "environment", "controller"]
    with pytest.raises(InvalidSystem) as err:
        build_system(data)
    problem_with(err.value.problems, "system.order", "master")


def test_a_non_numeric_divergence_limit_is_a_reported_problem():
    data = case_data(1)
    data["divergence"]["limit"] = "big"
    data["system"]["coupling"] = "newton"             # reported with it, not instead of it
    problems = invalid(build_system, data)
    problem_with(problems, "divergence.limit", "'big'")
    problem_with(problems, "system.coupling")


def _gain_description(path: Path, dependencies: str | None) -> Path:
    """A modelDescription.xml of y = f(u): the output's dependencies as given (None: undeclared)."""
    declared = "" if dependencies is None else f' dependencies="{dependencies}"'
    path.write_text(f'''<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{path.stem}" guid="{{{path.stem}}}">
  <CoSimulation modelIdentifier="{path.stem}"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="continuous" initial="exact"><Real start="0"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2"{declared}/></Outputs></ModelStructure>
</fmiModelDescription>
''')
    return path


@pytest.mark.parametrize("a_deps,b_deps,coupling,expected", [
    ("1", "1", "gauss-seidel", "gauss-seidel (order a -> b): b.y -> a.u carries the previous step's output"),
    ("1", None, "jacobi", "jacobi: every connection carries the previous step's output"),   # undeclared: all
    ("1", "", "gauss-seidel", None),            # b's output does not depend on its input: no loop
])
def test_an_algebraic_loop_is_named_with_how_it_is_broken(tmp_path, a_deps, b_deps, coupling, expected):
    from orchestrator.checks import algebraic_loops
    data = {"system": {"step": 0.01, "stop_time": 0.1, "coupling": coupling, "order": ["a", "b"]},
            "components": {"a": {"fmu": str(_gain_description(tmp_path / "A.xml", a_deps))},
                           "b": {"fmu": str(_gain_description(tmp_path / "B.xml", b_deps))}},
            "connections": [{"from": "a.y", "to": "b.u"}, {"from": "b.y", "to": "a.u"}]}
    warnings = algebraic_loops(build_system(data))
    if expected is None:
        assert warnings == []
    else:
        assert warnings == [f"algebraic loop: a.y -> b.u, b.y -> a.u (each output depends directly on the input "
                            f"before it, as its model description declares or leaves undeclared); broken with one "
                            f"step of delay, not iterated: {expected}"]


@pytest.mark.parametrize("case", [1, 2])
def test_the_shipped_systems_have_no_algebraic_loop(case):
    """Every output of the project's FMUs declares no dependency on an input (they change in
    doStep only): the feedbacks through the robots are no algebraic loops."""
    from orchestrator.checks import algebraic_loops
    assert algebraic_loops(configure(case=case)) == []

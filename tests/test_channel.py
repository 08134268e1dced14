"""The Channel: the pure delay line, the FMU against it, and Channel FMUs against the master's
connection delays (orchestrator/channels.py states why they agree; here: exactly, both couplings)."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from conftest import ROOT, fmu_path
from orchestrator.results import read_results
from network.channel import ChannelError as ParameterError
from network.channel import ChannelParams, DelayLine
from orchestrator.checks import variable_problems
from orchestrator.run import run_system
from orchestrator.system import InvalidSystem
from studies.system import configure

H = 1e-3


def drive(params, inputs, at_step_end=False, h=H):
    """The pure line driven as the FMU drives it: initial = the input at t0; the input of step k
    stamped t_k (or t_k+1); output read at t_k+1. Returns the outputs at t_0..t_n."""
    line = DelayLine(params, 0.0, tuple(inputs[0]), tolerance=1e-6 * h)
    out = [tuple(inputs[0])]
    for k in range(len(inputs) - 1):
        line.send((k + 1) * h if at_step_end else k * h, tuple(inputs[k]))
        out.append(line.receive((k + 1) * h))
    return np.array(out)


def ramp(n, lanes=2):
    return np.array([[100.0 * (i + 1) + k for i in range(lanes)] for k in range(n)])


# -- the pure model -------------------------------------------------------------------------------
@pytest.mark.parametrize("lag", [1, 2, 5])
def test_line_delays_by_whole_steps_from_the_start_of_each_step(lag):
    u = ramp(40)
    y = drive(ChannelParams(delay=lag * H), u)
    for k in range(len(u)):
        expected = u[max(k - lag, 0)]          # y(t_k) = u(t_k - D), u(t) = u(t0) before t0
        assert tuple(y[k]) == tuple(expected), k


@pytest.mark.parametrize("lag", [0, 1, 3])
def test_line_stamped_at_the_step_end_delays_the_input_of_each_step(lag):
    u = ramp(40)
    y = drive(ChannelParams(delay=lag * H), u, at_step_end=True)
    for k in range(1, len(u)):
        assert tuple(y[k]) == tuple(u[max(k - 1 - lag, 0)]), k   # the input given L steps before


def test_zero_delay_cannot_be_ahead_of_its_inputs():
    u = ramp(10)
    assert np.array_equal(drive(ChannelParams(delay=0.0), u), drive(ChannelParams(delay=H), u))


def test_jitter_and_loss_are_reproducible_from_the_seed():
    u = ramp(300)
    p = ChannelParams(delay=2 * H, jitter=4 * H, loss=0.2, seed=11)
    a, b = drive(p, u), drive(p, u)
    c = drive(ChannelParams(delay=2 * H, jitter=4 * H, loss=0.2, seed=12), u)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_jitter_delivers_old_data_late_but_never_out_of_order_nor_early():
    n, lag, extra = 400, 2, 5
    u = ramp(n, lanes=1)
    y = drive(ChannelParams(delay=lag * H, jitter=extra * H, seed=3), u)[:, 0]
    sent = np.rint(y - 100.0).astype(int)           # index of the sample delivered at t_k
    ages = np.arange(n) - sent
    assert np.all(np.diff(sent) >= 0)                # the newest data wins
    assert np.all(ages[lag:] >= lag)                 # never earlier than the fixed delay
    assert np.all(ages[lag + extra + 1:] <= lag + extra)   # and at most D + jitter late
    assert len(set(ages[lag:].tolist())) > 2         # the jitter really varies the delay


def test_loss_drops_about_the_given_fraction_of_packets():
    n, p = 20000, 0.3
    u = ramp(n, lanes=1)
    y = drive(ChannelParams(delay=H, loss=p, seed=5), u)[:, 0]
    delivered = len(set(y.tolist())) - 1             # distinct samples seen after the initial one
    lost = 1 - delivered / (n - 2)
    sigma = math.sqrt(p * (1 - p) / n)
    assert abs(lost - p) <= 4 * sigma, (lost, p)


@pytest.mark.parametrize("kwargs,message", [
    ({"delay": -0.001}, "delay = -0.001: expected a finite number >= 0"),
    ({"jitter": math.inf}, "jitter = inf: expected a finite number >= 0"),
    ({"loss": 1.0}, "loss = 1.0: expected a probability in [0, 1)"),
    ({"seed": 1.5}, "seed = 1.5: expected a whole number"),
    ({"seed": 2 ** 31}, "seed = 2147483648: expected a whole number in [-2147483648, 2147483647]"),
    ({"loss_model": "gilbert-elliott", "ge_loss_good": 1.0},
     "ge_loss_good = 1.0: the channel would lose every packet in the good state it never leaves"),
    ({"loss_model": "gilbert-elliott", "ge_p_gb": 0.1, "ge_loss_good": 1.0},
     "ge_loss_good = 1.0: the channel would lose every packet in the good state it shares with a bad state"),
    ({"stream": "sideways"}, "stream = 'sideways': expected one of '', 'forward', 'backward'"),
])
def test_bad_channel_parameters_are_named(kwargs, message):
    with pytest.raises(ParameterError, match="^" + re.escape(message)):
        ChannelParams(**kwargs)


# -- the FMU against the pure model -------------------------------------------------------------
@pytest.mark.parametrize("start", [
    {"delay": 3e-3},
    {"delay": 3e-3, "input_at_step_end": True},
    {"delay": 0.0, "input_at_step_end": True},
    {"delay": 2e-3, "jitter": 5e-3, "loss": 0.25, "seed": 9},
])
def test_channel_fmu_matches_the_pure_line(run_fmu, start):
    n = 201
    t = np.arange(n) * H
    inputs = {f"u{i}": (np.sin((i + 1) * 7.0 * t) + i).tolist() for i in range(1, 5)}
    res = run_fmu("Channel", (n - 1) * H, H, start, inputs)
    assert res["error"] is None, res
    params = ChannelParams(**{k: v for k, v in start.items() if k != "input_at_step_end"})
    u = np.array([inputs[f"u{i}"] for i in range(1, 5)]).T
    expected = drive(params, u, at_step_end=start.get("input_at_step_end", False))
    for i in range(4):
        assert np.array_equal(np.array(res[f"y{i + 1}"]), expected[:, i]), f"y{i + 1}"
    assert not np.array_equal(np.array(res["y1"]), u[:, 0])   # it did delay


@pytest.mark.parametrize("start,expected", [
    ({"loss": 1.5}, "loss = 1.5: expected a probability in [0, 1)"),
    ({"delay": -0.002}, "delay = -0.002: expected a finite number >= 0"),
])
def test_bad_channel_parameter_fails_initialization_naming_it(run_fmu, start, expected):
    res = run_fmu("Channel", 0.01, H, start)
    assert res["error"] is not None and "fmi2ExitInitializationMode" in res["error"]
    assert any(expected in line for line in res["log"]), res["log"]


# -- Channel FMUs == connection delays ------------------------------------------------------------
VARIANTS = {
    "case2 2ms": dict(case=2, delay=2e-3),
    "case2 3ms fwd 1ms bwd": dict(case=2, delay_fwd=3e-3, delay_bwd=1e-3),
    "case1 multi-rate": dict(case=1, delay=2e-3, controller_step=2e-3),
    "case1 remote controller": dict(case=1, delay=1e-3, placement="remote"),
}


def run(tmp_path, label, **kw):
    system = configure(controller="ndob", t_end=1.0, check=variable_problems, **kw)
    result = run_system(system, tmp_path / label, progress=False, plot=False)
    assert result.status == "completed", result.summary
    return system, read_results(tmp_path / label / "results.csv")


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_channel_fmus_give_exactly_the_connection_delays(tmp_path, coupling, variant):
    kw = dict(VARIANTS[variant], coupling=coupling)
    plain, a = run(tmp_path, "connections", **kw)
    channels, b = run(tmp_path, "channels", channel_fmus=True, **kw)
    assert plain.channel_fmus == () and channels.channel_fmus            # the second really has Channels
    assert not any(c.delay for c in channels.connections)                # ... and no connection delays
    assert list(a) == list(b) and len(a["time"]) == 1001
    for name in a:
        assert np.array_equal(a[name], b[name]), name


def test_one_step_more_delay_would_be_seen(tmp_path):
    """The equality above is sharp: a Channel one step longer changes the results."""
    _, a = run(tmp_path, "d2", case=2, delay=2e-3, coupling="jacobi")
    _, b = run(tmp_path, "d3", case=2, delay=3e-3, coupling="jacobi", channel_fmus=True)
    assert np.max(np.abs(a["e_F"] - b["e_F"])) > 1e-6 * np.max(np.abs(a["e_F"]))


def test_channels_sit_right_after_their_senders():
    system = configure(case=1, delay_fwd=2e-3, delay_bwd=1e-3, channel_fmus=True)
    order = list(system.order)
    assert order == ["master", "slave", "operator", "environment", "channel_bwd", "controller", "channel_fwd"]
    lanes = {(c.source, c.output): (c.target, c.input) for c in system.connections if c.target.startswith("channel")}
    assert lanes[("controller", "tau_s")] == ("channel_fwd", "u1")
    assert {lanes[(s, o)][0] for s, o in [("slave", "q"), ("slave", "qd"), ("environment", "f"),
                                          ("environment", "f_r_dot")]} == {"channel_bwd"}
    fwd, bwd = system.component("channel_fwd"), system.component("channel_bwd")
    assert (fwd.start["delay"], bwd.start["delay"]) == (2e-3, 1e-3)
    assert fwd.start["input_at_step_end"] is True                        # gauss-seidel by default
    assert configure(case=1, delay=2e-3, channel_fmus=True, coupling="jacobi") \
        .component("channel_fwd").start["input_at_step_end"] is False


def scenario_with(tmp_path, name, channel: str) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'extends = "{ROOT / "scenarios" / "case1.toml"}"\n[channel]\n{channel}\n')
    return str(path)


def test_jitter_and_loss_in_a_system_are_reproducible(tmp_path):
    base = 'forward = 0.002\nbackward = 0.002\nvia = "fmu"\njitter = 0.003\nloss = 0.2\n'
    results = {}
    for label, seed in (("a", 1), ("b", 1), ("c", 2)):
        system = configure(scenario_with(tmp_path, label, base + f"seed = {seed}"), t_end=1.0, check=variable_problems)
        assert system.component("channel_fwd").start["jitter"] == 0.003
        run_system(system, tmp_path / label, progress=False, plot=False)
        results[label] = read_results(tmp_path / label / "results.csv")["e_F"]
    assert np.array_equal(results["a"], results["b"]) and not np.array_equal(results["a"], results["c"])


@pytest.mark.parametrize("channel,message", [
    ("forward = 0.002\njitter = -0.001", "channel.jitter = -0.001: expected a finite number >= 0"),
    ("forward = 0.002\njittr = 0.001", "channel.jittr: unknown key (did you mean 'jitter'?)"),
    ('forward = 0.002\nvia = "fmu"\nloss = 1.0', "channel.loss = 1.0: expected a probability in [0, 1)"),
    ('via = "pigeons"', "channel.via = 'pigeons': expected one of connections, fmu"),
    ('forward = 0.002\nvia = "fmu"\nfmu = "Nope.fmu"', "Nope.fmu does not exist (build the FMUs with `make fmus`)"),
    ('forward = 0.002\nvia = "fmu"\nseed = "x"', "channel.seed = 'x': expected a whole number"),
])
def test_channel_settings_are_checked(tmp_path, channel, message):
    with pytest.raises(InvalidSystem) as err:
        configure(scenario_with(tmp_path, "bad", channel))
    assert any(message in p for p in err.value.problems), err.value.problems


def test_the_channel_fmu_is_found_where_the_scenario_says():
    assert fmu_path("Channel") == configure(case=1, delay=1e-3, channel_fmus=True).component("channel_fwd").fmu

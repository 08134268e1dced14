"""controllers/four_channel.py: Lawrence's four channels with local force feedback and the
passivity layer, against its closed forms (docs/MODEL.md 4.8).

With no delay and the passivity controllers idle, the operator feels (beta / alpha) Z_e + M s
+ b_c; the runs are the pure loop (reference/loop.py, which tests/test_loop.py holds equal to
the FMUs' co-simulation), except the random channel, which only the co-simulation has.
"""
from __future__ import annotations

import numpy as np
import pytest

from controllers.four_channel import FourChannelGains
from orchestrator.results import read_results
from orchestrator.run import run_system
from reference.loop import Loop
from studies.frontier import RANDOM_CHANNEL
from studies.sweep import Point, point_system
from studies.system import configure
from studies.transparency import JND, identify

GAINS = FourChannelGains()
CHANNEL = tuple(f"{k}={v}" for k, v in RANDOM_CHANNEL)


def felt(case: int, law: str = "four-channel-dob") -> dict:
    system = point_system(Point(case, law, excite=True))
    data = Loop(system).simulate()
    env, ctrl = system.component("environment").start, system.component("controller").start
    return identify(data, system.component("operator").start, env["b"], env["k"], ctrl["alpha"], ctrl["beta"])


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def test_without_delay_the_operator_feels_the_environment_plus_the_mass_m_and_the_damping_b_c():
    """Case I's soft environment (ideal 40 N s/m, 20 N/m), where M and b_c stand out: the fit
    gives B within 5 % of (beta / alpha) b_e + b_c, K within 10 % of (beta / alpha) k_e and m
    within 20 % of M. The closed form is the continuous-time loop; the sampling (a zero-order
    hold and one exchange step each way at 1 ms) shifts what is felt by O(w dT), up to 6 % at
    the band's 60 rad/s (measured: B +1.8 %, K -4.2 %, m -12 %)."""
    ident = felt(1)
    assert ident["felt_residual"] < 0.05
    assert ident["felt_B"] == pytest.approx(ident["ideal_B"] + GAINS.b_c, rel=0.05)
    assert ident["felt_K"] == pytest.approx(ident["ideal_K"], rel=0.10)
    assert ident["felt_m"] == pytest.approx(GAINS.M, rel=0.20)


def test_without_delay_case_ii_is_felt_within_the_jnd_and_meets_the_zero_delay_targets():
    """The issue's 0 ms targets for a two-site law (Case II): felt K within 0.9-1.1 of the ideal,
    RMS e_P <= 4.6e-4 m, drift <= 1e-4 m, RMS e_F <= 1.5 N with the site observers; and the
    perceptual error below the JND (M = 0.25 kg is chosen for it at the band's top,
    docs/MODEL.md 4.8)."""
    ident = felt(2)
    assert 0.9 <= ident["felt_K_ratio"] <= 1.1
    assert ident["perceptual_error"] < JND
    system = configure(case=2, controller="four-channel-dob", t_end=12.0)
    run = Loop(system).simulate()
    assert not run["diverged"]
    assert rms(run["e_P"]) <= 4.6e-4 and rms(run["e_F"]) <= 1.5
    last = run["time"] > 12.0 - 2.0           # Case II's forcing period is 2 s
    assert abs(float(np.mean(run["e_P"][last]))) <= 1e-4


def test_without_the_passivity_layer_the_delayed_channel_generates_energy_and_with_it_never_below_two_credits():
    """At 100 ms each way the four channels are active: with the layer switched off (credit and
    reserve far beyond any run's energy) the channel's work-based energy falls below -2 E_c; with
    it, it stays above -2 E_c up to what one step's prediction misses (1e-5 J allowed here; one
    step of a Case II port moves up to 2.3e-3 J), and the passivity controllers do act."""
    bound = 2.0 * GAINS.credit
    off = Loop(configure(case=2, controller="four-channel-dob", t_end=12.0, delay_fwd=0.1, delay_bwd=0.1,
                         sets=("controller.credit=1e9", "controller.reserve=1e9"))).simulate()
    on = Loop(configure(case=2, controller="four-channel-dob", t_end=12.0, delay_fwd=0.1, delay_bwd=0.1)).simulate()
    assert not off["diverged"] and not on["diverged"]
    assert np.min(off["channel_energy"]) < -bound
    assert np.min(on["channel_energy"]) >= -bound - 1e-5
    assert np.mean(np.abs(on["controller.pc_force"]) > 0) > 0.01


def test_with_jitter_and_loss_the_channel_holds_its_bound_in_the_cosimulation(tmp_path):
    """The same bound over Case II's random channel at 100 ms (10 ms jitter, 5 % Gilbert-Elliott
    loss): what the passivity argument is for, a channel whose delay varies and drops samples."""
    system = configure(case=2, controller="four-channel-dob", t_end=12.0, delay_fwd=0.1, delay_bwd=0.1,
                       channel=CHANNEL)
    result = run_system(system, tmp_path / "run", progress=False, plot=False)
    data = read_results(tmp_path / "run" / "results.csv")
    assert result.status == "completed"
    assert np.min(data["channel_energy"]) >= -2.0 * GAINS.credit - 1e-5
    assert np.max(np.abs(data["e_P"])) < 0.05           # bounded: the motion is 0.02 m at most

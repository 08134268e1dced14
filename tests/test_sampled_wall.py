"""Colgate and Schenkel's passivity bound, found by the project's identification on FMUs that are
not ours.

A device (mass m, physical damping b) touches a virtual wall that samples its position every
T and holds F_w = -(K x_k + B (x_k - x_{k-1}) / T) over the next period; the operator is our
Operator FMU, a damper b_h pushing with a multisine. The device and the wall are built here with
pythonfmu's plain API. What the operator feels is Z(jw) = F_h / V = m jw + b + Z_w(jw), and
Colgate and Schenkel (1997) show the sampled loop is passive iff b > K T / 2 + |B|: below it the
real part of Z is negative somewhere. For the wall's fundamental response (zero-order hold, the
sample taken when the device publishes, no computational delay)
Re Z_w = sinc^2(wT/2) (B cos(wT) - K T / 2), so with B <= 0 the bound is reached at low
frequency, where the multisine excites (w T <= 0.6 over the band, T = 10 ms: sinc^2 and cos move
the crossing by at most 3 %, 0.01 % at the lowest frequency, 2 rad/s). With B > 0 the worst case
is at the Nyquist frequency, where a sampled loop has no LTI impedance to identify; not checked.
The test finds the crossing b_c = b - min Re Z and states it within 1 % of K T / 2 + |B|, that
min Re Z changes sign between b = 0.9 and 1.1 times the bound, and that Re Z - b follows Re Z_w
over the band within 1 % of the bound (measured with B = 0: crossing 0.02 % low, the band within
0.07 %; the held force's conjugate velocity is the step's mean, studies.transparency.held_ports).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import FMU_DIR, ROOT
from orchestrator.results import read_results
from plant.profiles import ProfileSpec
from studies.transparency import responses, step_mean_velocity

DEVICE = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class Device(Fmi2Slave):
    """a mass with viscous damping pushed by two held forces: m v' = f_h + f_w - b v"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.m, self.b, self.f_h, self.f_w, self.x, self.xd = 1.0, 1.0, 0.0, 0.0, 0.0, 0.0
        fixed = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        self.register_variable(Real("m", start=1.0, **fixed))
        self.register_variable(Real("b", start=1.0, **fixed))
        self.register_variable(Real("f_h", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("f_w", causality=Fmi2Causality.input, start=0.0))
        out = dict(causality=Fmi2Causality.output, initial=Fmi2Initial.exact)
        self.register_variable(Real("x", start=0.0, **out))
        self.register_variable(Real("xd", start=0.0, **out))

    def do_step(self, current_time, step_size):
        # exact for forces held over the step
        a, f = self.b / self.m, self.f_h + self.f_w
        decay = math.exp(-a * step_size)
        x = self.x + self.xd * (1 - decay) / a + f / self.b * (step_size - (1 - decay) / a)
        self.xd = self.xd * decay + f / self.b * (1 - decay)
        self.x = x
        return True
'''

WALL = '''
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real


class SampledWall(Fmi2Slave):
    """a virtual spring-damper sampled once per communication step T:
    f = -(K x_k + B (x_k - x_{k-1}) / T), x_k the input when the step is taken, held until the next"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.K, self.B, self.x, self.x_prev, self.f = 0.0, 0.0, 0.0, 0.0, 0.0
        fixed = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        self.register_variable(Real("K", start=0.0, **fixed))
        self.register_variable(Real("B", start=0.0, **fixed))
        self.register_variable(Real("x", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("f", causality=Fmi2Causality.output, initial=Fmi2Initial.exact, start=0.0))

    def exit_initialization_mode(self):
        self.x_prev, self.f = self.x, -self.K * self.x

    def do_step(self, current_time, step_size):
        self.f = -(self.K * self.x + self.B * (self.x - self.x_prev) / step_size)
        self.x_prev = self.x
        return True
'''

MASS, K, T, B_H = 1.0, 2000.0, 0.01, 20.0
EXCITATION = {"amplitude": 2.0, "omega": 2.0, "omega_end": 60.0, "count": 14, "base_period": 4.0}
# Gauss-Seidel in this order: the wall and the operator read the position the device has just
# published (the wall samples it with no delay); the device steps with the forces of the row before
SYSTEM = '''
[system]
fmu_dir = "{folder}"
step = 0.001
stop_time = 16.0
coupling = "gauss-seidel"
order = ["device", "wall", "operator"]

[components.device]
fmu = "Device.fmu"
start = {{ m = {m}, b = {b} }}

[components.wall]
fmu = "SampledWall.fmu"
steps = {steps}
start = {{ K = {K}, B = {B} }}

[components.operator]
fmu = "Operator.fmu"
[components.operator.start]
b = {b_h}
k = 0.0
fr_profile = "multisine"
fr_offset = 0.0
fr_amplitude = {amplitude}
fr_omega = {omega}
fr_omega_end = {omega_end}
fr_count = {count}
fr_base_period = {base_period}

[[connections]]
from = "operator.f"
to = "device.f_h"
[[connections]]
from = "wall.f"
to = "device.f_w"
[[connections]]
from = "device.x"
to = "wall.x"
[[connections]]
from = "device.x"
to = "operator.x"
[[connections]]
from = "device.xd"
to = "operator.xd"

[record]
variables = ["device.x", "device.xd", "operator.f", "wall.f"]
'''


@pytest.fixture(scope="module")
def fmu_folder(tmp_path_factory, built_fmu):
    folder = tmp_path_factory.mktemp("sampled_wall")
    for text in (DEVICE, WALL):
        shutil.copy(built_fmu("pythonfmu", textwrap.dedent(text)), folder)
    shutil.copy(FMU_DIR / "Operator.fmu", folder)
    return folder


def felt_real_part(folder, b: float, B: float, tmp_path) -> tuple[np.ndarray, np.ndarray]:
    """Re Z(jw) = Re F_h / V at the excited frequencies, identified from one co-simulation."""
    system = tmp_path / f"wall_b{b:g}_B{B:g}.toml"
    system.write_text(SYSTEM.format(folder=folder, m=MASS, b=b, steps=round(T / 1e-3), K=K, B=B, b_h=B_H,
                                    **EXCITATION))
    out = tmp_path / system.stem
    proc = subprocess.run([sys.executable, "-m", "orchestrator", "run", system, "--out", out, "--no-progress"],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = read_results(out / "results.csv")
    spec = ProfileSpec(profile="multisine", offset=0.0, **EXCITATION)
    # the operator's force of a row is held over the step: its conjugate velocity is the step's mean
    ports = {"time": data["time"][:-1], "f_h": data["operator.f"][:-1],
             "v": step_mean_velocity(data["time"], data["device.x"])}
    w, s, coherence = responses(ports, spec, {"f_h": ports["f_h"], "v": ports["v"]})
    assert min(coherence["f_h"].min(), coherence["v"].min()) > 0.999
    return w, (s["f_h"] / s["v"]).real


@pytest.mark.parametrize("B", [0.0, -3.0])
def test_the_sampled_walls_felt_damping_changes_sign_at_colgate_and_schenkels_bound(fmu_folder, tmp_path, B):
    bound = K * T / 2 + abs(B)
    below, above = (felt_real_part(fmu_folder, f * bound, B, tmp_path) for f in (0.9, 1.1))
    assert below[1].min() < 0 < above[1].min()
    for factor, (w, re_z) in zip((0.9, 1.1), (below, above)):
        crossing = factor * bound - re_z.min()
        assert crossing == pytest.approx(bound, rel=0.01), (factor, crossing, bound)
        assert w[np.argmin(re_z)] == w.min()        # reached at the lowest frequency, as the bound says
        # and the whole band follows the wall's fundamental response
        wall = np.sinc(w * T / 2 / np.pi) ** 2 * (B * np.cos(w * T) - K * T / 2)
        assert np.max(np.abs(re_z - factor * bound - wall)) < 0.01 * bound

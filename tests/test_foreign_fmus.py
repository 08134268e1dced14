"""The orchestrator runs FMUs that are not ours, with Real, Integer, Boolean and String variables.

The FMUs are built here, with pythonfmu's plain API (none of fmus/fmisupport), into a temporary
folder: a typed source (every type as outputs), a typed sink (every type as inputs and
outputs) and a stair (an Integer counter, like the Modelica Reference-FMUs' Stair). Expected
values come from fmpy's simulate_fmu on the same FMUs, and for the String values, which fmpy
cannot feed as a time series, from the sink's rule (upper case, "!").
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy import simulate_fmu

from conftest import ROOT
from orchestrator.results import read_results

SOURCE = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String


class TypedSource(Fmi2Slave):
    """a counter with one output of each FMI type"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gain, self.start_count, self.prefix, self.invert = 2.0, 3, "n=", False
        self.y, self.n, self.even, self.label = 0.0, 3, False, "n=3"
        fixed = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed)
        self.register_variable(Real("gain", **fixed))
        self.register_variable(Integer("start_count", **fixed))
        self.register_variable(String("prefix", **fixed))
        self.register_variable(Boolean("invert", **fixed))
        out = dict(causality=Fmi2Causality.output, initial=Fmi2Initial.exact)
        self.register_variable(Real("y", variability=Fmi2Variability.continuous, start=0.0, **out))
        self.register_variable(Integer("n", variability=Fmi2Variability.discrete, start=3, **out))
        self.register_variable(Boolean("even", variability=Fmi2Variability.discrete, start=False, **out))
        self.register_variable(String("label", variability=Fmi2Variability.discrete, start="n=3", **out))

    def _publish(self, t):
        self.y = self.gain * t
        self.even = (self.n % 2 == 0) != self.invert
        self.label = f"{self.prefix}{self.n}"

    def exit_initialization_mode(self):
        self.n = self.start_count
        self._publish(0.0)

    def do_step(self, current_time, step_size):
        self.n += 1
        self._publish(current_time + step_size)
        return True
'''

SINK = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String


class TypedSink(Fmi2Slave):
    """one input and one output of each FMI type, direct feedthrough"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u, self.k, self.b, self.s = 0.0, 0, False, ""
        self.total, self.twice, self.flipped, self.shout, self.length = 0.0, 0, True, "!", 0
        self.register_variable(Real("u", causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Integer("k", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete,
                                       start=0))
        self.register_variable(Boolean("b", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete,
                                       start=False))
        self.register_variable(String("s", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete,
                                      start=""))
        out = dict(causality=Fmi2Causality.output, initial=Fmi2Initial.exact)
        self.register_variable(Real("total", variability=Fmi2Variability.continuous, start=0.0, **out))
        self.register_variable(Integer("twice", variability=Fmi2Variability.discrete, start=0, **out))
        self.register_variable(Boolean("flipped", variability=Fmi2Variability.discrete, start=True, **out))
        self.register_variable(String("shout", variability=Fmi2Variability.discrete, start="!", **out))
        self.register_variable(Integer("length", variability=Fmi2Variability.discrete, start=0, **out))

    def _publish(self):
        self.total = self.u + self.k + (1.0 if self.b else 0.0)
        self.twice = 2 * self.k
        self.flipped = not self.b
        self.shout = self.s.upper() + "!"
        self.length = len(self.s)

    def exit_initialization_mode(self):
        self._publish()

    def do_step(self, current_time, step_size):
        self._publish()
        return True
'''

STAIR = '''
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer


class Stair(Fmi2Slave):
    """an Integer counter that goes up by one every second (after the Reference-FMUs' Stair)"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.counter = 1
        self.register_variable(Integer("counter", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                       initial=Fmi2Initial.exact, start=1))

    def do_step(self, current_time, step_size):
        self.counter = 1 + int(round(current_time + step_size, 9))
        return True
'''

SYSTEM = '''
[system]
fmu_dir = "{fmu_dir}"
step = 0.1
stop_time = 2.0
coupling = "jacobi"
order = ["source", "sink"]

[components.source]
fmu = "TypedSource.fmu"
[components.source.start]
prefix = "k="
start_count = 5

[components.sink]
fmu = "TypedSink.fmu"

[[connections]]
from = "source.y"
to = "sink.u"
[[connections]]
from = "source.n"
to = "sink.k"
[[connections]]
from = "source.even"
to = "sink.b"
[[connections]]
from = "source.label"
to = "sink.s"

[signals.sum]
"source.y" = 1.0
"source.n" = 0.5

[record]
variables = ["source.y", "source.n", "source.even", "source.label",
             "sink.total", "sink.twice", "sink.flipped", "sink.shout", "sink.length"]

[metrics]
signals = ["sum"]

[[plot]]
title = "counter"
signals = ["source.n", "sink.twice", "sum"]
'''


@pytest.fixture(scope="module")
def foreign(tmp_path_factory, built_fmu):
    """The three FMUs, built by pythonfmu from the scripts above, and a system file using two."""
    folder = tmp_path_factory.mktemp("foreign")
    for name, text in (("TypedSource", SOURCE), ("TypedSink", SINK), ("Stair", STAIR)):
        fmu = built_fmu("pythonfmu", textwrap.dedent(text))
        assert fmu.name == f"{name}.fmu"
        shutil.copy(fmu, folder)
    system = folder / "typed.toml"
    system.write_text(SYSTEM.format(fmu_dir=folder))
    return folder


def orchestrator(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


def teleop(*args):
    return subprocess.run([sys.executable, "-m", "studies", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def fmpy_run(path, **kwargs):
    """fmpy.simulate_fmu in a fresh process (pythonfmu FMUs share one interpreter per process)."""
    code = textwrap.dedent(f"""
        import json, sys
        import numpy as np
        from fmpy import simulate_fmu
        kwargs = json.loads(sys.argv[1])
        signals = kwargs.pop("input", None)
        if signals is not None:
            names = list(signals)
            dtype = [(n, np.int32 if isinstance(signals[n][0], int) and not isinstance(signals[n][0], bool)
                      else np.bool_ if isinstance(signals[n][0], bool) else np.float64) for n in names]
            kwargs["input"] = np.array(list(zip(*[signals[n] for n in names])), dtype=dtype)
        r = simulate_fmu({str(path)!r}, **kwargs)
        print(json.dumps({{n: [x.item() if hasattr(x, "item") else x for x in r[n]] for n in r.dtype.names}}))
    """)
    proc = subprocess.run([sys.executable, "-I", "-c", code, json.dumps(kwargs)], capture_output=True, text=True,
                          timeout=300, cwd=ROOT.parent)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def test_a_system_of_typed_fmus_runs_and_matches_fmpy(foreign, tmp_path):
    out = tmp_path / "typed"
    proc = orchestrator("run", foreign / "typed.toml", "--out", out)
    assert proc.returncode == 0, proc.stderr
    ours = read_results(out / "results.csv")
    source = fmpy_run(foreign / "TypedSource.fmu", start_time=0.0, stop_time=2.0, output_interval=0.1,
                      start_values={"prefix": "k=", "start_count": 5})
    np.testing.assert_array_equal(ours["time"], np.arange(21) * 0.1)   # t_k = t0 + k h, from the counter
    np.testing.assert_allclose(ours["source.y"], source["y"], rtol=0, atol=1e-12)
    assert ours["source.n"].tolist() == source["n"] == list(range(5, 26))
    assert [bool(v) for v in ours["source.even"]] == source["even"]
    assert ours["source.label"].tolist() == [f"k={n}" for n in range(5, 26)]
    # the sink, fed by fmpy with the source's numeric outputs (Jacobi: the value at t_k), as ours is
    sink = fmpy_run(foreign / "TypedSink.fmu", start_time=0.0, stop_time=2.0, output_interval=0.1,
                    input={"time": source["time"], "u": source["y"], "k": source["n"], "b": source["even"]})
    np.testing.assert_allclose(ours["sink.total"], sink["total"], rtol=0, atol=1e-12)
    assert ours["sink.twice"].tolist() == sink["twice"]
    assert [bool(v) for v in ours["sink.flipped"]] == sink["flipped"]
    # Strings: Jacobi delays every link one step; at t0 the sink sees the source's initial label
    labels = ours["source.label"].tolist()
    assert ours["sink.shout"].tolist() == [labels[0].upper() + "!"] + [s.upper() + "!" for s in labels[:-1]]
    assert ours["sink.length"].tolist() == [len(labels[0])] + [len(s) for s in labels[:-1]]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["rms_sum"] > 0
    assert "rms_eP" not in summary and "case" not in summary       # nothing of robots in a foreign system
    assert (out / "plot.png").stat().st_size > 5000


@pytest.mark.parametrize("fmu,inputs,params,fmpy_inputs,fmpy_start", [
    ("TypedSink", ["u=1.5", "k=3", "b=true", "s=hello"], [],
     {"u": [1.5, 1.5], "k": [3, 3], "b": [True, True]}, {"s": "hello"}),
    ("TypedSource", [], ["prefix=x", "start_count=-2", "invert=true", "gain=0.5"], None,
     {"prefix": "x", "start_count": -2, "invert": True, "gain": 0.5}),
    ("Stair", [], [], None, {}),
])
def test_simulate_runs_any_typed_fmu_as_fmpy_does(foreign, tmp_path, fmu, inputs, params, fmpy_inputs, fmpy_start):
    out = tmp_path / fmu
    args = ["simulate", foreign / f"{fmu}.fmu", "--t-end", 3.0, "--step", 0.5, "--out", out]
    args += [a for i in inputs for a in ("--input", i)] + [a for p in params for a in ("--param", p)]
    for cli in (orchestrator, teleop):
        proc = cli(*args)
        assert proc.returncode == 0, proc.stderr
        ours = read_results(out / "results.csv")
        kwargs = dict(start_time=0.0, stop_time=3.0, output_interval=0.5, start_values=fmpy_start)
        if fmpy_inputs:
            kwargs["input"] = {"time": [0.0, 3.0], **fmpy_inputs}
        theirs = fmpy_run(foreign / f"{fmu}.fmu", **kwargs)
        for name, values in theirs.items():
            mine = ours[name].tolist()
            expected = [float(v) if isinstance(v, bool) else v for v in values]
            assert mine == pytest.approx(expected, abs=1e-12) if isinstance(values[0], float) else mine == expected, \
                (name, mine, values)


def test_validate_reports_type_problems_with_the_nearest_names(foreign, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(SYSTEM.format(fmu_dir=foreign).replace('from = "source.n"\nto = "sink.k"',
                                                          'from = "source.n"\nto = "sink.u2"')
                   .replace('from = "source.y"\nto = "sink.u"', 'from = "source.label"\nto = "sink.u"')
                   .replace('[signals.sum]\n"source.y" = 1.0', '[signals.sum]\n"source.label" = 1.0')
                   .replace('"sink.length"]', '"sink.lenght"]'))
    proc = orchestrator("validate", bad)
    assert proc.returncode == 3, proc.stderr
    for needle in ("source.label -> sink.u: type mismatch: source.label is String, sink.u is Real",
                   "sink has no variable 'u2' (did you mean 'u'?)",
                   "signal sum: source.label is a String",
                   "sink has no variable 'lenght' (did you mean 'length'?)"):
        assert needle in proc.stderr, (needle, proc.stderr)
    assert "Traceback" not in proc.stderr


def test_an_unconnected_input_keeps_its_declared_start_value(foreign, tmp_path):
    """As in fmpy, libcosim and OMSimulator: valid, with a warning from validate; the run uses the
    start value the FMU declares (the sink's k starts at 0: twice = 0 throughout)."""
    system = tmp_path / "open.toml"
    system.write_text(SYSTEM.format(fmu_dir=foreign).replace('[[connections]]\nfrom = "source.n"\nto = "sink.k"\n', ""))
    proc = orchestrator("validate", system)
    assert proc.returncode == 0, proc.stderr
    assert "warning: input sink.k is not connected: it keeps its declared start value 0" in proc.stderr
    out = tmp_path / "open"
    assert orchestrator("run", system, "--out", out, "--no-plot").returncode == 0
    assert read_results(out / "results.csv")["sink.twice"].tolist() == [0] * 21


def test_info_shows_every_type(foreign):
    proc = orchestrator("info", foreign / "TypedSink.fmu")
    assert proc.returncode == 0, proc.stderr
    kinds = {line.split()[0]: line.split()[3] for line in proc.stdout.splitlines()[2:]}
    assert kinds == {"u": "Real", "k": "Integer", "b": "Boolean", "s": "String", "total": "Real",
                     "twice": "Integer", "flipped": "Boolean", "shout": "String", "length": "Integer"}

"""The FMI 3.0 builds (`make fmus3`, build/fmus3): the same models as the FMI 2.0 FMUs.

Every FMI 3.0 FMU passes fmpy's validation and declares the same variables as its FMI 2.0 build
(types mapped Real -> Float64, Integer -> Int32, plus FMI 3.0's independent variable); each FMU
alone through fmpy.simulate_fmu gives the outputs of its FMI 2.0 build; Case I and Case II
through `teleop run --fmu-dir build/fmus3` give the results of the FMI 2.0 runs; so does a
mixed system (FMI 2.0 plants, FMI 3.0 controller and Channel FMUs); the orchestrator moves
Float64, Int32, Boolean and String between FMUs of both versions and refuses mismatched types;
a second FMI 3.0 importer, ecos (ecospy, fmi4c inside), runs exported FMI 3.0 systems with the
results of `teleop run --coupling jacobi` on the FMI 2.0 builds; fmutool finds no FMI 3.0
conformity or semantic error; a C host of the FMI 3.0 C API runs them with libpython preloaded.

Measured on this machine (the assertions allow 1e-12 relative, 1e-9 for ecos; `pytest -s` prints
the numbers): every FMI 3.0 vs FMI 2.0 comparison is exact (difference 0); ecos vs teleop is 0
(Case I) and 1.1e-13 (Case II with delays: ecos's nanosecond clock); a C host of the FMI 3.0 C
API vs fmpy 3.8e-16 and 2.1e-14 (fmpy's step sizes are differences of accumulated times).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from conftest import FMU_DIR, FMU_NAMES, HARNESS, PROFILE, ROOT
from fmus.build import targets
from orchestrator.fmu import describe, fmi_version
from orchestrator.results import read_results
from studies.system import configure

FMU3_DIR = ROOT / "build" / "fmus3"
FMU3_NAMES = tuple(t.name for t in targets(ROOT / "build" / "fmu3_scripts", 3))
TBB_DIR = Path(sys.prefix) / "lib"          # libtbb.so.12 for ecos (the tbb wheel)
RUNNER = Path(__file__).with_name("interop_runner.py")
TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
STEP, STOP = 1e-3, 1.0


def fmu3_path(name: str) -> Path:
    path = FMU3_DIR / f"{name}.fmu"
    if not path.is_file():
        pytest.fail(f"{path} is missing: `make test` builds the FMI 3.0 FMUs first (make fmus3)")
    return path


def teleop(*args, check=True, env=None):
    proc = subprocess.run([sys.executable, "-m", "studies", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=600, env=env)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def orchestrator(*args):
    return subprocess.run([sys.executable, "-m", "orchestrator", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


def max_rel_diff(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300)) if a.size else 0.0


# -- the builds ------------------------------------------------------------------------------------
def test_every_model_has_an_fmi3_build():
    assert FMU3_NAMES == FMU_NAMES
    for name in FMU3_NAMES:
        assert read_model_description(str(fmu3_path(name))).fmiVersion == "3.0"
        assert fmi_version(FMU_DIR / f"{name}.fmu") == "2.0"


@pytest.mark.parametrize("name", FMU3_NAMES)
def test_fmi3_fmu_passes_fmpy_validate(name):
    assert validate_fmu(str(fmu3_path(name))) == []


@pytest.mark.parametrize("name", FMU3_NAMES)
def test_fmi3_fmu_declares_the_variables_of_its_fmi2_build(name):
    """One list of declarations, two versions: names, order, causality, variability, initial,
    units, descriptions and start values are the FMI 2.0 build's; the types are mapped."""
    v2 = read_model_description(str(FMU_DIR / f"{name}.fmu")).modelVariables
    v3 = read_model_description(str(fmu3_path(name))).modelVariables
    assert [v.name for v in v3] == [v.name for v in v2] + ["time"]
    for a, b in zip(v2, v3):
        assert TYPES[a.type] == b.type, a.name
        for field in ("causality", "variability", "initial", "unit", "description"):
            assert getattr(a, field) == getattr(b, field), (a.name, field)
        assert (a.start is None) == (b.start is None), a.name
        if a.start is not None:
            assert (float(a.start) == float(b.start)) if a.type == "Real" else (str(a.start) == str(b.start)), a.name
    time = v3[-1]
    assert (time.causality, time.type, time.unit) == ("independent", "Float64", "s")


@pytest.mark.parametrize("name", ["Channel", "ControllerPFPDRemote", "SlavePlant"])
def test_fmutool_finds_no_fmi3_conformity_or_semantic_error(name):
    proc = subprocess.run([str(Path(sys.executable).with_name("fmutool")), "-input", str(fmu3_path(name)), "-check"],
                          capture_output=True, text=True, timeout=120)
    assert "This FMU seems to be compliant with FMI-3.0." in proc.stdout + proc.stderr, proc.stdout + proc.stderr
    assert "No semantic error against the FMI-3 standard." in proc.stdout + proc.stderr


def test_fmi3_unit_definitions_carry_si_base_units():
    md = read_model_description(str(fmu3_path("ControllerNDOB")))
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    exponents = {name: {k: getattr(base, k) for k in ("kg", "m", "s", "rad") if getattr(base, k)}
                 for name, base in units.items() if base is not None}
    assert exponents["N.m"] == {"kg": 1, "m": 2, "s": -2}
    assert exponents["N.m.s2/rad2"] == {"kg": 1, "m": 2, "rad": -2}
    assert exponents["rad/s"] == {"s": -1, "rad": 1}
    used = {v.unit for v in md.modelVariables if v.unit}
    assert used <= set(units)
    assert read_model_description(str(FMU_DIR / "ControllerNDOB.fmu")).unitDefinitions[0].baseUnit is None


# -- each FMU alone: fmpy.simulate_fmu, FMI 3.0 against FMI 2.0 ------------------------------------
CASE2_PLANT = {"m0": 10.0, "m1": 2.0, "c_q": -20.0, "c_qd": -40.0, "g0": 4.0, "g1": 1.5, "q0": 0.05, "qd0": -0.1,
               "d_profile": PROFILE["piecewise_sine"], "d_offset": 0.0, "d_amplitude": 5.0, "d_omega": np.pi, "d_t1": 0.2,
               "d_t2": 0.6}
START = {   # non-default start values where they change what the FMU computes (every FMI type)
    "MasterPlant": CASE2_PLANT, "SlavePlant": CASE2_PLANT,
    "Operator": {"k": 5000.0, "fr_profile": PROFILE["raised_cosine"], "fr_offset": 0.0, "fr_amplitude": 50.0,
                 "fr_omega": np.pi},
    "Environment": {"b": 50.0, "k": 2000.0, "x0": 0.002},
    "Channel": {"delay": 0.003, "jitter": 0.002, "loss": 0.1, "seed": 11, "stream": 2, "reorder": True,   # stream 2: forward
                "input_at_step_end": True},
}


def inputs_of(fmu: Path) -> dict:
    times = np.arange(round(STOP / STEP) + 1) * STEP
    names = [v.name for v in read_model_description(str(fmu)).modelVariables if v.causality == "input"]
    return {n: (0.02 * (i + 1) * np.sin((i + 2) * times) + 0.01 * i).tolist() for i, n in enumerate(names)}


def simulate(fmu: Path, tmp: Path, label: str) -> dict:
    name = fmu.stem
    spec = {"fmu": str(fmu), "stop": STOP, "step": STEP, "start_values": START.get(name, {}),
            "inputs": inputs_of(fmu)}
    spec_file, result_file = tmp / f"{label}_spec.json", tmp / f"{label}_result.json"
    spec_file.write_text(json.dumps(spec))
    proc = subprocess.run([sys.executable, "-I", str(HARNESS), str(spec_file), str(result_file)], cwd=tmp,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(result_file.read_text())
    assert result["error"] is None, (result["error"], result["log"][-5:])
    return result


@pytest.mark.parametrize("name", FMU3_NAMES)
def test_each_fmi3_fmu_alone_equals_its_fmi2_build(name, tmp_path):
    two = simulate(FMU_DIR / f"{name}.fmu", tmp_path, "fmi2")
    three = simulate(fmu3_path(name), tmp_path, "fmi3")
    outputs = [v.name for v in read_model_description(str(fmu3_path(name))).modelVariables if v.causality == "output"]
    assert set(outputs) <= set(two) and len(three["time"]) == round(STOP / STEP) + 1
    worst = max(max_rel_diff(three[n], two[n]) for n in ["time"] + outputs)
    print(f"{name}: FMI 3.0 vs FMI 2.0, {len(outputs)} outputs x {len(two['time'])} points: max rel. diff {worst:.1e}")
    assert worst <= 1e-12
    assert any(np.ptp(two[n]) > 0 for n in outputs)   # the inputs and start values did drive it


def test_fmi3_fmu_refuses_a_start_time_it_cannot_honour(tmp_path):
    """pythonfmu3 0.3.4 does not pass the start time to the model: a run from t0 = 1 would start
    the model's clock at 0, so the FMU says so and fails instead of computing wrong outputs."""
    proc = orchestrator("simulate", fmu3_path("Operator"), "--t-end", 0.01, "--step", 0.001, "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    system = tmp_path / "late.toml"
    system.write_text(textwrap.dedent(f"""
        [system]
        fmu_dir = "{FMU3_DIR}"
        step = 0.001
        start_time = 1.0
        stop_time = 1.01
        [components.operator]
        fmu = "Operator.fmu"
        start = {{ x = 0.0, xd = 0.0 }}
        [record]
        variables = ["operator.f"]
        """))
    proc = orchestrator("run", system, "--out", tmp_path / "late", "--no-plot")
    assert proc.returncode != 0
    assert "operator refused to start (enterInitializationMode): fmi3EnterInitializationMode: startTime = 1 s" in proc.stderr
    assert "the FMI 3.0 builds start at t = 0 only" in proc.stderr


# -- systems through `teleop run` ------------------------------------------------------------------
SYSTEMS = {
    "case1_occ": ["--case", 1, "--controller", "occ", "--t-end", 2],
    "case2_ndob_delayed": ["--case", 2, "--controller", "ndob", "--t-end", 3, "--delay-fwd", 2e-3,
                           "--delay-bwd", 3e-3],
    "case2_pfpd_channel_fmus": ["--case", 2, "--controller", "pf-pd", "--t-end", 3, "--delay", 2e-3,
                                "--channel-fmus", "--channel", "jitter=0.001", "--channel", "loss=0.05",
                                "--channel", "seed=7"],
}


def run(tmp: Path, label: str, *args) -> tuple[dict, dict]:
    out = tmp / label
    teleop("run", *args, "--out", out, "--no-plot")
    return read_results(out / "results.csv"), json.loads((out / "summary.json").read_text())


def assert_same_run(a: tuple, b: tuple, label: str) -> None:
    (ra, sa), (rb, sb) = a, b
    assert list(ra) == list(rb)
    worst = max(max_rel_diff(ra[c], rb[c]) for c in ra)
    print(f"{label}: {len(ra)} columns x {len(ra['time'])} rows, max rel. diff FMI 3.0 vs FMI 2.0 {worst:.1e}")
    assert worst <= 1e-12
    assert sa["status"] == sb["status"] == "completed"
    for key in ("rms_eP", "rms_eF", "max_abs_eP", "max_abs_eF"):
        assert sa[key] == pytest.approx(sb[key], rel=1e-12, abs=0), key


@pytest.mark.parametrize("label", SYSTEMS)
def test_teleop_run_of_fmi3_fmus_equals_the_fmi2_run(label, tmp_path):
    args = SYSTEMS[label]
    two = run(tmp_path, "fmi2", *args)
    three = run(tmp_path, "fmi3", *args, "--fmu-dir", FMU3_DIR)
    assert_same_run(three, two, label)
    if "--channel" in args:   # the FMI 3.0 Channel FMUs' network model did something
        assert three[1]["channel_fmus"] == ["channel_fwd", "channel_bwd"]
        plain = [a for i, a in enumerate(args) if a != "--channel" and (i == 0 or args[i - 1] != "--channel")]
        ideal = run(tmp_path, "ideal", *plain, "--fmu-dir", FMU3_DIR)
        assert max_rel_diff(ideal[0]["e_F"], three[0]["e_F"]) > 1e-6


def test_a_mixed_system_runs_and_equals_the_fmi2_run(tmp_path):
    """FMI 2.0 plants and environment, FMI 3.0 operator, controller and Channel FMUs, in one run."""
    scenario = tmp_path / "mixed.toml"
    scenario.write_text(textwrap.dedent(f"""
        extends = "{ROOT / 'scenarios' / 'case2.toml'}"
        [components.master]
        fmu = "{FMU_DIR / 'MasterPlant.fmu'}"
        [components.slave]
        fmu = "{FMU_DIR / 'SlavePlant.fmu'}"
        [components.environment]
        fmu = "{FMU_DIR / 'Environment.fmu'}"
        """))
    args = ["--controller", "ndob", "--t-end", 3, "--delay", 2e-3, "--channel-fmus"]
    system = configure(str(scenario), controller="ndob", fmu_dir=str(FMU3_DIR), delay=2e-3, channel_fmus=True)
    versions = {c.name: fmi_version(c.fmu) for c in system.components}
    assert versions == {"operator": "3.0", "master": "2.0", "slave": "2.0", "environment": "2.0",
                        "controller": "3.0", "channel_fwd": "3.0", "channel_bwd": "3.0"}
    # a Float64 output drives a Real input and the other way round
    assert any(versions[c.source] != versions[c.target] for c in system.connections)
    mixed = run(tmp_path, "mixed", scenario, *args, "--fmu-dir", FMU3_DIR)
    two = run(tmp_path, "fmi2", "--case", 2, *args)
    assert_same_run(mixed, two, "case2 mixed 2.0/3.0")


def test_the_orchestrator_cli_on_fmi3_fmus(tmp_path):
    proc = teleop("validate", "--case", 2, "--controller", "pf-pd", "--fmu-dir", FMU3_DIR, "--channel-fmus",
                  "--delay", 1e-3)
    assert "valid" in proc.stdout
    csv = tmp_path / "tau.csv"
    csv.write_text("time,tau\n0,0\n0.5,2\n1,-1\n")
    runs = {}
    for fmi, folder in ((2, FMU_DIR), (3, FMU3_DIR)):
        out = tmp_path / f"sim{fmi}"
        proc = orchestrator("simulate", folder / "SlavePlant.fmu", "--input", f"tau={csv}", "--input", "f_ext=0.5",
                            "--param", "d_profile=sine", "--param", "d_amplitude=0.3", "--param", "d_count=2",
                            "--t-end", 1.0, "--step", 0.01, "--out", out)
        assert proc.returncode == 0, proc.stderr
        runs[fmi] = read_results(out / "results.csv")
    assert list(runs[3]) == list(runs[2]) and len(runs[3]["time"]) == 101
    for column in runs[2]:
        assert runs[3][column].tolist() == runs[2][column].tolist(), column
    proc = orchestrator("info", fmu3_path("Channel"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0].endswith("(FMI 3.0)")
    kinds = {line.split()[0]: line.split()[3] for line in proc.stdout.splitlines()[2:]}
    assert kinds["packets_sent"] == "Int32" and kinds["loss_model"] == "Int32" and kinds["delay"] == "Float64"
    assert kinds["time"] == "Float64"


# -- every type between FMUs of both versions ------------------------------------------------------
SOURCE3 = '''
from pythonfmu3 import Boolean, Fmi3Causality, Fmi3Initial, Fmi3Slave, Fmi3Variability, Float64, Int32, String


class TypedSource3(Fmi3Slave):
    """a counter with one output of each FMI 3.0 type the orchestrator moves"""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.gain, self.start_count, self.prefix, self.invert = 2.0, 3, "n=", False
        self.y, self.n, self.even, self.label = 0.0, 3, False, "n=3"
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        fixed = dict(causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed)
        self.register_variable(Float64("gain", **fixed))
        self.register_variable(Int32("start_count", **fixed))
        self.register_variable(String("prefix", **fixed))
        self.register_variable(Boolean("invert", **fixed))
        out = dict(causality=Fmi3Causality.output, initial=Fmi3Initial.exact)
        self.register_variable(Float64("y", variability=Fmi3Variability.continuous, **out))
        self.register_variable(Int32("n", variability=Fmi3Variability.discrete, **out))
        self.register_variable(Boolean("even", variability=Fmi3Variability.discrete, **out))
        self.register_variable(String("label", variability=Fmi3Variability.discrete, **out))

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

def typed_system(folder: Path, source: str) -> str:
    """test_foreign_fmus's typed system (source -> sink, every type) with another source FMU."""
    from test_foreign_fmus import SYSTEM
    return SYSTEM.format(fmu_dir=folder).replace('fmu = "TypedSource.fmu"', f'fmu = "{source}"')


@pytest.fixture(scope="module")
def typed(tmp_path_factory, built_fmu):
    """TypedSource3 (FMI 3.0, built here with pythonfmu3's plain API) and test_foreign_fmus's
    TypedSource and TypedSink (FMI 2.0, the same builds)."""
    from test_foreign_fmus import SINK, SOURCE
    folder = tmp_path_factory.mktemp("typed3")
    for tool, name, text in (("pythonfmu3", "TypedSource3", SOURCE3), ("pythonfmu", "TypedSource", SOURCE),
                             ("pythonfmu", "TypedSink", SINK)):
        fmu = built_fmu(tool, textwrap.dedent(text))
        assert fmu.name == f"{name}.fmu"
        shutil.copy(fmu, folder)
    assert validate_fmu(str(folder / "TypedSource3.fmu")) == []
    return folder


def test_every_fmi3_type_drives_its_fmi2_counterpart(typed, tmp_path):
    """Float64 -> Real, Int32 -> Integer, Boolean, String across versions, batched per type: the
    mixed run equals the all-FMI 2.0 run of the same counter."""
    results = {}
    for label, source in (("mixed", "TypedSource3.fmu"), ("fmi2", "TypedSource.fmu")):
        system = tmp_path / f"{label}.toml"
        system.write_text(typed_system(typed, source))
        proc = orchestrator("run", system, "--out", tmp_path / label, "--no-plot")
        assert proc.returncode == 0, proc.stderr
        results[label] = read_results(tmp_path / label / "results.csv")
    mixed, two = results["mixed"], results["fmi2"]
    assert mixed["source.n"].tolist() == list(range(5, 26))
    assert mixed["source.label"].tolist() == [f"k={n}" for n in range(5, 26)]
    for column in two:
        assert mixed[column].tolist() == two[column].tolist(), column


def test_mismatched_types_across_versions_are_refused(typed, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(typed_system(typed, "TypedSource3.fmu")
                   .replace('from = "source.y"\nto = "sink.u"', 'from = "source.n"\nto = "sink.u"')
                   .replace('from = "source.n"\nto = "sink.k"', 'from = "source.y"\nto = "sink.k"'))
    proc = orchestrator("validate", bad)
    assert proc.returncode == 3, proc.stderr
    assert "source.n -> sink.u: type mismatch: source.n is Int32, sink.u is Real" in proc.stderr
    assert "source.y -> sink.k: type mismatch: source.y is Float64, sink.k is Integer" in proc.stderr
    assert "Traceback" not in proc.stderr


# -- another FMI 3.0 importer: ecos ----------------------------------------------------------------
ECOS_SYSTEMS = {   # name: (stop time, arguments)
    "case1": (1.0, ["--case", 1, "--controller", "ndob"]),
    "case2_delayed": (2.0, ["--case", 2, "--controller", "dc", "--delay-fwd", 2e-3, "--delay-bwd", 3e-3]),
}


@pytest.mark.parametrize("name", ECOS_SYSTEMS)
def test_ecos_runs_exported_fmi3_systems_as_teleop_runs_the_fmi2_ones(name, tmp_path):
    """ecos (ecospy 0.7.2; its C++ core loads FMUs with fmi4c) runs an SSP of FMI 3.0 FMUs (Channel
    FMUs on the delayed links); the signals equal `teleop run --coupling jacobi` of the FMI 2.0
    builds."""
    stop, args = ECOS_SYSTEMS[name]
    args = args + ["--t-end", stop]
    ssp = tmp_path / f"{name}.ssp"
    teleop("export-ssp", *args, "--fmu-dir", FMU3_DIR, "--out", ssp)
    reference, _ = run(tmp_path, "ref", *args, "--coupling", "jacobi")
    variables = ["master.x", "slave.x", "operator.f", "environment.f", "controller.tau_m", "controller.tau_s"]
    spec = {"tool": "ecos", "ssp": str(ssp), "step": 1e-3, "stop": stop,
            "variables": variables, "parameter_set": "scenario"}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    assert (TBB_DIR / "libtbb.so.12").exists(), f"libtbb.so.12 missing in {TBB_DIR}: pip install tbb"
    env = dict(os.environ, LD_LIBRARY_PATH=os.pathsep.join(
        [str(TBB_DIR)] + [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]))
    proc = subprocess.run([sys.executable, "-I", str(RUNNER), "spec.json", "result.json"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Loading FMI version 3" in proc.stdout + proc.stderr    # fmi4c's word that it took the FMI 3.0 path
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["error"] is None, result.get("traceback")
    n = len(reference["time"])
    assert len(result["time"]) == n and np.allclose(result["time"], reference["time"], rtol=0, atol=1e-12)
    worst = max(max_rel_diff(result[v], reference[v]) for v in variables)
    print(f"ecos {result['version']} {name} (FMI 3.0) vs teleop jacobi (FMI 2.0): max rel. diff {worst:.1e}")
    assert worst <= 1e-9


# -- a C host driving the FMI 3.0 C API in a clean environment (the native loader starts Python) ---
@pytest.mark.parametrize("name,start", [("MasterPlant", {"tau": 3.0, "f_ext": 0.2}),
                                        ("ControllerNDOB", {"q_m": 0.01, "qd_m": 0.02, "q_s": 0.03, "qd_s": -0.01,
                                                            "f_h": 1.0, "f_e": 0.2, "f_rh_dot": 0.1})])
def test_a_c_host_runs_the_fmi3_fmu_as_fmpy_does(name, start, tmp_path):
    import shutil
    import zipfile
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "no C compiler (cc)"
    host = tmp_path / "fmi3_host"
    proc = subprocess.run([cc, "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(host),
                           str(Path(__file__).with_name("hosts") / "fmi3_host.c"), "-ldl", "-lpthread"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    fmu = fmu3_path(name)
    md = read_model_description(str(fmu))
    folder = tmp_path / "unpacked"
    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
    binary = folder / "binaries" / "x86_64-linux" / f"{md.coSimulation.modelIdentifier}.so"
    variables = {v.name: v for v in md.modelVariables}
    outputs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Float64"]
    args = [str(host), str(binary), f"{folder / 'resources'}/", md.guid, "0.5", "0.001"]
    args += [a for k, value in start.items() for a in ("s", str(variables[k].valueReference), repr(value))]
    args += [a for v in outputs for a in ("r", str(v.valueReference))]
    proc = subprocess.run(args, env={"PATH": "/usr/bin:/bin"}, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [line.split(",") for line in proc.stdout.splitlines()]
    c = np.array([[float(x) for x in row] for row in rows[1:]])
    spec = {"fmu": str(fmu), "stop": 0.5, "step": 0.001, "start_values": start, "inputs": {}}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    proc = subprocess.run([sys.executable, "-I", str(HARNESS), "spec.json", "result.json"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    ref = json.loads((tmp_path / "result.json").read_text())
    assert ref["error"] is None, ref["error"]
    assert c.shape == (501, len(outputs) + 1)
    worst = max(max_rel_diff(c[:, 1 + j], ref[v.name]) for j, v in enumerate(outputs))
    print(f"{name}: C host (FMI 3.0 C API) vs fmpy, {len(outputs)} outputs x 501 points: max rel. diff {worst:.1e}")
    # (not bit-identical: the C host steps from (k - 1) h, fmpy from its accumulated time)
    assert worst <= 1e-12 and any(np.ptp(c[:, 1 + j]) > 0 for j in range(len(outputs)))


def test_doctor_checks_the_fmi3_builds():
    proc = teleop("doctor", "--fmu-dir", FMU3_DIR.relative_to(ROOT), check=False)
    assert proc.returncode == 0, proc.stdout
    for name in FMU3_NAMES:
        assert f"ok    FMU {name}.fmu: loads and steps in" in proc.stdout and "(x86_64-linux)" in proc.stdout
    assert f"ok    FMUs in a non-Python host (clean environment): {len(FMU3_NAMES)} FMU(s) load and step" in proc.stdout
    assert "result: ready" in proc.stdout


def test_repeated_runs_in_one_process_as_a_sweep_worker_does():
    """pythonfmu3 imports an FMU's script once per process (pythonfmu re-runs it per instance): a
    second run of the same FMI 3.0 FMUs, from a fresh extraction folder after the first one was
    deleted, and FMI 2.0 runs in between, all give the same numbers."""
    from orchestrator.run import run_system

    def once(fmu_dir=None, controller="ndob"):
        options = {"fmu_dir": str(fmu_dir)} if fmu_dir else {}
        result = run_system(configure(case=1, controller=controller, t_end=0.3, **options), plot=False)
        assert result.status == "completed"
        return result.summary["rms_eP"], result.summary["rms_eF"]

    first = once(FMU3_DIR)
    other = once(FMU3_DIR, "occ")
    two = once()
    again = once(FMU3_DIR)
    assert first == again == two and other != first


def test_a_model_error_reads_as_for_the_fmi2_build(tmp_path):
    """An invalid parameter: exitInitializationMode fails, the FMU's own message in the error, the
    same text whichever FMI version (exit code 3, invalid system: nothing ran).

    Both runs are made with Python's debug allocator (PYTHONMALLOC=debug), which turns a use of
    freed memory into a crash: pythonfmu 0.7 and pythonfmu3 0.3.4 release the model's Python
    objects when an exception reaches them (cleanPyObject, the pointers kept), so the models
    refuse by logging an error and the loader answers Error (exit code -11 here when the
    exception reached pythonfmu3 and the orchestrator then terminated and freed the FMU)."""
    texts = {}
    for fmi, folder in ((2, FMU_DIR), (3, FMU3_DIR)):
        env = dict(os.environ, PYTHONMALLOC="debug")
        proc = teleop("run", "--case", 1, "--t-end", 0.1, "--fmu-dir", folder, "--set", "master.h_int=-1",
                      "--out", tmp_path / f"bad{fmi}", "--no-plot", check=False, env=env)
        assert proc.returncode == 3, (proc.returncode, proc.stderr)
        texts[fmi] = proc.stderr.replace(str(tmp_path / f"bad{fmi}"), "OUT")
    assert ("master refused to start (exitInitializationMode): invalid parameter: h_int = -1.0: expected a "
            "finite internal step of at least 1e-09 s") in texts[3]
    assert texts[3] == texts[2]


def test_a_step_that_would_take_unbounded_work_is_refused_alike_in_both_versions(tmp_path):
    """h_int = 1e-9 s is valid, but a 1 ms step would then take 1e6 internal steps: the plant
    refuses the step (fmi2Error / fmi3Error, the count in the message) rather than work for
    minutes; the run stops with its partial results."""
    texts = {}
    for fmi, folder in ((2, FMU_DIR), (3, FMU3_DIR)):
        out = tmp_path / f"slow{fmi}"
        proc = teleop("run", "--case", 1, "--t-end", 0.01, "--fmu-dir", folder, "--set", "master.h_int=1e-9",
                      "--out", out, "--no-plot", check=False, env=dict(os.environ, PYTHONMALLOC="debug"))
        assert proc.returncode == 1, (proc.returncode, proc.stderr)
        texts[fmi] = proc.stderr.replace(str(out), "OUT").replace(f"fmi{fmi}DoStep", "DoStep")
    assert ("master: doStep: communicationStepSize = 0.001 s takes 1000000 internal steps of h_int = 1e-09 s; "
            "at most 100000 per doStep") in texts[2]
    assert texts[3] == texts[2]


@pytest.mark.parametrize("name,variable,names", [
    ("MasterPlant", "d_profile", PROFILE), ("Environment", "fr_profile", PROFILE),
    ("Channel", "loss_model", {"bernoulli": 1, "gilbert-elliott": 2})])
def test_a_choice_is_an_integer_with_its_names_in_the_description_and_the_annotation(name, variable, names):
    """Integers every importer sets (not Strings, not Enumerations: docs/INTEROP.md); teleop reads
    the names from the annotation, a person from the description; the same in both builds."""
    for path, kind in ((FMU_DIR / f"{name}.fmu", "Integer"), (fmu3_path(name), "Int32")):
        v = describe(path)[variable]
        assert (v.type, v.causality, v.variability) == (kind, "parameter", "fixed")
        assert dict(v.items) == names and int(v.start) == 1
        assert v.description.endswith(": " + ", ".join(f"{value} ({n})" for n, value in names.items()))

"""The FMUs in hosts that are not Python programs, in a clean environment.

Every host here runs under `env -i PATH=/usr/bin:/bin` with nothing preloaded: no LD_PRELOAD,
no PYTHONHOME, /usr/bin/python3 (another Python than the FMUs' builder) first on PATH. The FMUs'
loader (fmus/native) finds and starts the Python they were built with by itself.

* tests/hosts/fmi2_host.c, compiled here with cc, runs every FMU of build/fmus alone, two
  instances of one FMU in one process, and the closed loop MasterPlant + ControllerNDOB;
  tests/hosts/fmpy_host.py runs the same specification through fmpy (the same calls in the same
  order) and the two must agree to 1e-12 (measured: exactly equal).
* The loader's fixes to the layer below: resource URIs of every valid form, a wrong GUID, the
  Python error that stops a model from starting, and the message when no Python is found.
* The ecos command line (a C++ program from the ecospy wheel) runs the exported Case I and
  Case II SSP files; they match `teleop run --coupling jacobi` to the 6 decimals of its CSV.
"""
from __future__ import annotations

import csv
import glob
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest
from fmpy import read_model_description

from conftest import FMU_NAMES, PROFILE, ROOT, fmu_path
from orchestrator.fmu import describe

HOSTS = Path(__file__).with_name("hosts")
CLEAN = {"PATH": "/usr/bin:/bin"}
TOL = 1e-12
TBB_DIR = Path(sys.prefix) / "lib"          # where the tbb wheel puts libtbb.so.12 (the ecos tool's need)

# start values set by the C host and by fmpy alike (the inputs are held at these values)
START = {
    "MasterPlant": {"m0": 4.0, "q0": 0.05, "d_offset": 0.3, "tau": 2.0, "f_ext": 1.0},
    "SlavePlant": {"m0": 6.0, "qd0": 0.1, "d_profile": PROFILE["sine"], "d_amplitude": 0.2, "d_omega": 3.0,
                   "d_count": 2, "tau": -1.0, "f_ext": 0.5},
    "Operator": {"k": 150.0, "fr_profile": PROFILE["sine"], "fr_amplitude": 0.5, "fr_omega": 4.0, "x": 0.02, "xd": 0.1},
    "Environment": {"x0": 0.0, "fr_profile": PROFILE["step"], "fr_offset": 0.2, "fr_amplitude": 0.4, "fr_t1": 0.3,
                    "x": 0.01, "xd": -0.05},
    "ControllerNDOB": {"knows_f_r_dot": False, "k_F": 15.0, "q_m": 0.01, "qd_m": 0.02, "q_s": 0.03,
                       "qd_s": -0.01, "f_h": 1.0, "f_e": 0.2, "f_rh_dot": 0.1, "f_re_dot": 0.0},
    "ControllerOCC": {"g_m": 80.0, "q_m": 0.01, "qd_m": 0.02, "q_s": 0.03, "qd_s": -0.01, "f_h": 1.0, "f_e": 0.2},
    "ControllerDC": {"k_F": 90.0, "q_m": 0.01, "qd_m": 0.02, "q_s": 0.03, "qd_s": -0.01, "f_h": 1.0, "f_e": 0.2},
    "ControllerMSSMC": {"eta_X": 90.0, "q_m": 0.01, "qd_m": 0.02, "q_s": 0.03, "qd_s": -0.01, "f_h": 1.0,
                        "f_e": 0.2},
    "Channel": {"delay": 0.003, "jitter": 0.001, "loss": 0.1, "seed": 7, "input_at_step_end": True,
                "u1": 1.0, "u2": -2.0, "u3": 0.5, "u4": 3.0},
    "ControllerPFPDLocal": {"b_m": 30.0, "q_m": 0.01, "qd_m": 0.02, "f_h": 1.0, "f_e_rx": 0.2},
    "ControllerPFPDRemote": {"q_s": 0.03, "qd_s": -0.01, "f_e": 0.2, "x_m_rx": 0.004, "xd_m_rx": 0.01},
}
KIND = {"Real": "real", "Integer": "integer", "Boolean": "boolean", "String": "string"}


def inputs_held(name: str) -> dict:
    """For an FMU without its own entry in START (any law the registry gains): every Real input
    held at its own small value, so that each one shows in the outputs."""
    variables = describe(fmu_path(name))
    reals = [n for n, v in variables.items() if v.causality == "input" and v.type == "Real"]
    return {n: 0.01 * (i + 1) * (-1) ** i for i, n in enumerate(reals)}


# -- helpers ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "no C compiler (cc): the FMUs' loader needs one too"
    out = tmp_path_factory.mktemp("host") / "fmi2_host"
    proc = subprocess.run([cc, "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-o", str(out), str(HOSTS / "fmi2_host.c"),
                           "-ldl", "-lpthread"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out


class Fmu:
    """An FMU unpacked into a folder whose name has a space (so its URI has a %20)."""

    def __init__(self, path: Path, where: Path, folder: str = "unpacked with space"):
        self.md = read_model_description(str(path))
        self.guid, self.identifier = self.md.guid, self.md.coSimulation.modelIdentifier
        self.folder = where / folder / path.stem
        self.folder.mkdir(parents=True)
        with zipfile.ZipFile(path) as z:
            z.extractall(self.folder)
        self.binary = self.folder / "binaries" / "linux64" / f"{self.identifier}.so"
        self.variables = {v.name: v for v in self.md.modelVariables}

    @property
    def resources(self) -> Path:
        return self.folder / "resources"

    def uri(self, form: str = "file:///") -> str:
        encoded = quote(str(self.resources))
        return {"file:///": f"file://{encoded}", "file:/": f"file:{encoded}",
                "file://localhost/": f"file://localhost{encoded}", "path": str(self.resources)}[form]


class Spec:
    def __init__(self):
        self.lines: list[str] = []

    def add(self, *fields) -> "Spec":
        self.lines.append("\t".join(map(str, fields)))
        return self

    def fmu(self, label: str, fmu: Fmu) -> "Spec":
        return self.add("fmu", label, fmu.binary)

    def instance(self, name: str, label: str, fmu: Fmu, uri: str | None = None, guid: str | None = None,
                 logging: bool = False) -> "Spec":
        return self.add("instance", name, label, guid or fmu.guid, uri or fmu.uri(), int(logging))

    def start(self, name: str, fmu: Fmu, values: dict) -> "Spec":
        for key, value in values.items():
            v = fmu.variables[key]
            text = int(value) if v.type == "Boolean" else value
            self.add(KIND[v.type], name, v.valueReference, text)
        return self

    def record(self, name: str, fmu: Fmu, variables=None, prefix: str = "") -> "Spec":
        for v in fmu.md.modelVariables:
            if (variables is None and v.causality == "output" and v.type == "Real") or (variables and v.name in
                                                                                         variables):
                self.add("record", name, v.valueReference, f"{prefix}{v.name}")
        return self

    def write(self, path: Path) -> Path:
        path.write_text("\n".join(self.lines) + "\n")
        return path


def run_c(host: Path, spec: Path, out: Path, env: dict | None = None, expect: int = 0) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(host), str(spec), str(out)], env=env or CLEAN, cwd=spec.parent, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == expect, f"exit code {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def run_fmpy(spec: Path, out: Path) -> None:
    proc = subprocess.run([sys.executable, "-I", str(HOSTS / "fmpy_host.py"), str(spec), str(out)], cwd=spec.parent,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}


def max_difference(a: dict, b: dict) -> float:
    assert list(a) == list(b) and len(a["time"]) == len(b["time"])
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in a)


def logs(proc: subprocess.CompletedProcess) -> list[list[str]]:
    """[instance, status, category, message] of every logger call the C host saw."""
    return [line.split("\t")[1:] for line in proc.stdout.splitlines() if line.startswith("log\t")]


def statuses(proc: subprocess.CompletedProcess) -> dict[tuple[str, str], str]:
    return {tuple(p[1:3]): p[3] for p in (l.split("\t") for l in proc.stdout.splitlines()) if p[0] == "status"}


# -- every FMU, two instances, a closed loop: C host == fmpy ----------------------------------------
@pytest.mark.parametrize("name", FMU_NAMES)
def test_the_c_host_runs_each_fmu_alone_as_fmpy_does(host, tmp_path, name):
    fmu = Fmu(fmu_path(name), tmp_path)
    spec = (Spec().fmu("f", fmu).instance("one", "f", fmu).start("one", fmu, START.get(name) or inputs_held(name))
            .record("one", fmu)
            .add("state", "one", 400).add("run", 0.0, 1.0, 0.001).write(tmp_path / "spec.txt"))
    proc = run_c(host, spec, tmp_path / "c.csv")
    run_fmpy(spec, tmp_path / "fmpy.csv")
    c, ref = read_csv(tmp_path / "c.csv"), read_csv(tmp_path / "fmpy.csv")
    assert len(c["time"]) == 1001 and len(c) > 1
    difference = max_difference(c, ref)
    print(f"{name}: max |C host - fmpy| = {difference:.3g} over {len(c) - 1} outputs x 1001 points")
    assert difference <= TOL
    moved = [k for k in c if k != "time" and (np.ptp(c[k]) > 0 or c[k][0] != float(fmu.variables[k].start))]
    assert moved, "every output stayed at its start value: the start values did not arrive"
    # canGetAndSetFMUstate is false: every FMU state function refused, and the run goes on unchanged
    state_calls = {k: v for k, v in statuses(proc).items() if "FMUstate" in k[1]}
    assert len(state_calls) == 9 and set(state_calls.values()) == {"Error"}, proc.stdout
    assert all(v == "OK" for k, v in statuses(proc).items() if k not in state_calls), proc.stdout
    errors = [l for l in logs(proc) if l[1] in ("Error", "Fatal")]
    assert errors and all("(canGetAndSetFMUstate = false)" in l[3] for l in errors), proc.stdout


def test_two_instances_of_one_fmu_in_one_process(host, tmp_path):
    fmu = Fmu(fmu_path("MasterPlant"), tmp_path)
    starts = {"a": {"q0": 0.05, "tau": 2.0, "f_ext": 1.0, "d_table": "unread.csv"},   # (profile constant)
              "b": {"m0": 3.0, "q0": -0.02, "tau": -1.5}}
    both = Spec().fmu("m", fmu)
    for name in starts:
        both.instance(name, "m", fmu)
    for name, values in starts.items():
        both.start(name, fmu, values).record(name, fmu, prefix=f"{name}.")
    both.add("getstring", "a", fmu.variables["d_table"].valueReference).add("run", 0.0, 1.0, 0.001)
    proc = run_c(host, both.write(tmp_path / "both.txt"), tmp_path / "both.csv")
    run_fmpy(tmp_path / "both.txt", tmp_path / "both_fmpy.csv")
    together = read_csv(tmp_path / "both.csv")
    difference = max_difference(together, read_csv(tmp_path / "both_fmpy.csv"))
    print(f"two instances: max |C host - fmpy| = {difference:.3g}")
    assert difference <= TOL
    assert f"string\ta\t{fmu.variables['d_table'].valueReference}\tunread.csv" in proc.stdout
    for name, values in starts.items():         # each instance as if it were alone
        alone = (Spec().fmu("m", fmu).instance(name, "m", fmu).start(name, fmu, values)
                 .record(name, fmu, prefix=f"{name}.").add("run", 0.0, 1.0, 0.001).write(tmp_path / f"{name}.txt"))
        run_c(host, alone, tmp_path / f"{name}.csv")
        for column, values_alone in read_csv(tmp_path / f"{name}.csv").items():
            assert np.array_equal(together[column], values_alone), column
    assert not np.array_equal(together["a.q"], together["b.q"])


def test_different_fmus_instantiated_at_once_from_several_threads(host, tmp_path):
    """Each FMU has its own copy of the loader: the first instantiations race to start Python
    (one thread each, released together); then the main thread, which did not start it, steps."""
    names = ("MasterPlant", "SlavePlant", "Operator", "Environment", "ControllerNDOB")
    fmus = {name: Fmu(fmu_path(name), tmp_path) for name in names}
    spec = Spec().add("parallel")
    for name, fmu in fmus.items():
        spec.fmu(name, fmu)
    for name, fmu in fmus.items():
        spec.instance(name, name, fmu).instance(f"{name}2", name, fmu)
    for name, fmu in fmus.items():
        spec.start(name, fmu, START[name]).record(name, fmu, prefix=f"{name}.").record(f"{name}2", fmu,
                                                                                         prefix=f"{name}2.")
    spec.add("run", 0.0, 0.2, 0.001).write(tmp_path / "spec.txt")
    run_fmpy(tmp_path / "spec.txt", tmp_path / "fmpy.csv")
    ref = read_csv(tmp_path / "fmpy.csv")
    for attempt in range(5):
        run_c(host, tmp_path / "spec.txt", tmp_path / f"c{attempt}.csv")
        assert max_difference(read_csv(tmp_path / f"c{attempt}.csv"), ref) <= TOL


def test_closed_loop_master_and_ndob_controller(host, tmp_path):
    """Case I-like: the controller reads the master's q, q' and drives its torque; the slave-side
    inputs and the forces are held."""
    master, controller = Fmu(fmu_path("MasterPlant"), tmp_path), Fmu(fmu_path("ControllerNDOB"), tmp_path)
    mv, cv = master.variables, controller.variables
    spec = (Spec().fmu("m", master).fmu("c", controller).instance("master", "m", master)
            .instance("controller", "c", controller)
            .start("master", master, {"m0": 5.0, "q0": 0.0, "d_offset": 0.5, "f_ext": 1.0})
            .start("controller", controller, {"knows_f_r_dot": True, "q_s": 0.02, "qd_s": 0.0, "f_h": 1.0,
                                              "f_e": 0.0, "f_rh_dot": 0.0, "f_re_dot": 0.0})
            .add("connect", "master", mv["q"].valueReference, "controller", cv["q_m"].valueReference)
            .add("connect", "master", mv["qd"].valueReference, "controller", cv["qd_m"].valueReference)
            .add("connect", "controller", cv["tau_m"].valueReference, "master", mv["tau"].valueReference)
            .record("master", master, ["q", "qd", "d"], "master.").record("controller", controller, prefix="controller.")
            .add("unsupported", "controller").add("reset", "master").add("run", 0.0, 2.0, 0.001)
            .write(tmp_path / "loop.txt"))
    proc = run_c(host, spec, tmp_path / "loop.csv")
    run_fmpy(spec, tmp_path / "loop_fmpy.csv")
    mine = read_csv(tmp_path / "loop.csv")
    difference = max_difference(mine, read_csv(tmp_path / "loop_fmpy.csv"))
    print(f"closed loop: max |C host - fmpy| = {difference:.3g}")
    assert difference <= TOL
    assert np.ptp(mine["master.q"]) > 1e-3 and np.ptp(mine["controller.tau_m"]) > 1e-3     # it moved
    # what pythonfmu does not implement comes back as a status, with a message, not a crash
    got = statuses(proc)
    assert got[("controller", "fmi2GetDirectionalDerivative")] == "Error"
    assert got[("controller", "fmi2CancelStep")] == "Error" and got[("controller", "fmi2GetStatus")] == "Error"
    assert got[("controller", "fmi2GetRealStatus")] == "OK" and got[("controller", "fmi2GetBooleanStatus")] == "OK"
    assert got[("controller", "fmi2GetIntegerStatus")] == "Discard"
    assert got[("controller", "fmi2GetStringStatus")] == "Discard"
    assert got[("controller", "fmi2SetDebugLogging")] == "OK" and got[("master", "fmi2Reset")] == "OK"
    assert "lastSuccessfulTime\tcontroller\t2" in proc.stdout
    assert any("fmi2GetDirectionalDerivative" in l[3] for l in logs(proc) if l[1] == "Error")


# -- what the loader fixes in the layer below -------------------------------------------------------
def test_every_valid_form_of_the_resource_uri_works(host, tmp_path):
    """pythonfmu 0.7.0 alone: file:/abs crashes the process (SIGSEGV), %XX other than %20 and
    file://localhost/ give a wrong path. One process, one instance per form: all run the same."""
    fmu = Fmu(fmu_path("Operator"), tmp_path)
    forms = ["file:///", "file:/", "file://localhost/", "path"]
    spec = Spec().fmu("o", fmu)
    for i, form in enumerate(forms):
        spec.instance(f"i{i}", "o", fmu, uri=fmu.uri(form))
    spec.instance("raw", "o", fmu, uri=f"file://{fmu.resources}/")            # unescaped, trailing slash
    for i in range(len(forms)):
        spec.start(f"i{i}", fmu, {"x": 0.02, "fr_profile": PROFILE["sine"], "fr_amplitude": 0.5, "fr_omega": 4.0}).record(f"i{i}", fmu,
                                                                                               prefix=f"i{i}.")
    spec.start("raw", fmu, {"x": 0.02, "fr_profile": PROFILE["sine"], "fr_amplitude": 0.5, "fr_omega": 4.0}).record("raw", fmu, prefix="raw.")
    run_c(host, spec.add("run", 0.0, 0.5, 0.001).write(tmp_path / "spec.txt"), tmp_path / "out.csv")
    out = read_csv(tmp_path / "out.csv")
    assert " " in str(fmu.resources) and "%20" in fmu.uri("file:/")
    assert np.ptp(out["i0.f"]) > 0
    for prefix in [f"i{i}" for i in range(1, len(forms))] + ["raw"]:
        for name in ("f", "f_r", "f_r_dot"):
            assert np.array_equal(out[f"{prefix}.{name}"], out[f"i0.{name}"]), (prefix, name)


def test_an_fmu_unpacked_into_a_folder_with_non_ascii_characters(host, tmp_path):
    """fmpy's URI for it is file:///.../caf%C3%A9/resources: pythonfmu 0.7.0 alone decodes only
    %20, finds no slavemodule.txt and crashes (SIGSEGV), in fmpy too."""
    fmu = Fmu(fmu_path("Operator"), tmp_path, folder="café ünïcode")
    assert "%C3%A9" in fmu.uri() and fmu.uri() == fmu.resources.as_uri()
    spec = (Spec().fmu("o", fmu).instance("op", "o", fmu).start("op", fmu, START["Operator"]).record("op", fmu)
            .add("run", 0.0, 0.5, 0.001).write(tmp_path / "spec.txt"))
    run_c(host, spec, tmp_path / "c.csv")
    run_fmpy(spec, tmp_path / "fmpy.csv")        # fmpy makes its own URI, the same
    assert max_difference(read_csv(tmp_path / "c.csv"), read_csv(tmp_path / "fmpy.csv")) <= TOL


@pytest.mark.parametrize("uri, needle", [
    ("file://elsewhere{path}", "names the host 'elsewhere'"),
    ("file:///nonexistent/resources", "'/nonexistent/resources' is not a folder"),
    ("http://localhost{path}", "neither a file: URI nor an absolute path"),
    ("file:{path}/%zz", "invalid percent-escape"),
    ("file:{parent}", "slavemodule.txt' cannot be read"),
])
def test_a_resource_location_that_cannot_be_used_is_refused_with_a_message(host, tmp_path, uri, needle):
    fmu = Fmu(fmu_path("Operator"), tmp_path)
    uri = uri.format(path=quote(str(fmu.resources)), parent=quote(str(fmu.folder)))
    spec = Spec().fmu("o", fmu).instance("op", "o", fmu, uri=uri).add("run", 0, 0.01, 0.001).write(tmp_path / "s.txt")
    proc = run_c(host, spec, tmp_path / "out.csv", expect=3)
    messages = [l for l in logs(proc) if l[1] == "Error"]
    assert messages and needle in messages[0][3], proc.stdout
    assert f"the resource location '{uri}' cannot be used" in messages[0][3]


def test_a_wrong_guid_is_refused_naming_both(host, tmp_path):
    fmu = Fmu(fmu_path("MasterPlant"), tmp_path)
    wrong = "{00000000-0000-0000-0000-000000000000}"
    spec = (Spec().fmu("m", fmu).instance("m1", "m", fmu, guid=wrong).add("run", 0, 0.01, 0.001)
            .write(tmp_path / "s.txt"))
    proc = run_c(host, spec, tmp_path / "out.csv", expect=3)
    assert "instantiate\tm1\tNULL" in proc.stdout
    message = next(l[3] for l in logs(proc) if l[1] == "Error")
    assert wrong in message and fmu.guid in message and "modelDescription.xml" in message


BOOM = '''
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Real


class Boom(Fmi2Slave):
    """Starts at build time (pythonfmu instantiates it once), refuses to start in a host."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output, initial=Fmi2Initial.exact, start=0.0))
        if kwargs["instance_name"] != "dummyInstance":
            raise ValueError("boom: the calibration table is missing (100% certain)")

    def do_step(self, current_time, step_size):
        return True
'''


def test_the_python_error_that_stops_a_model_reaches_the_c_hosts_logger(host, tmp_path):
    """pythonfmu alone logs it only when the host turned logging on (and then as a printf format)."""
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "Boom.py").write_text(BOOM)
    pythonfmu = Path(sys.executable).parent / "pythonfmu"
    proc = subprocess.run([str(pythonfmu), "build", "-f", str(tmp_path / "src" / "Boom.py"), "-d", str(tmp_path)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    install = subprocess.run([sys.executable, "-m", "fmus.native.install", str(tmp_path / "Boom.fmu")],
                             capture_output=True, text=True, timeout=300, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert install.returncode == 0, install.stderr
    assert "loader installed" in install.stdout
    fmu = Fmu(tmp_path / "Boom.fmu", tmp_path)
    spec = Spec().fmu("b", fmu).instance("boom", "b", fmu, logging=False).add("run", 0, 0.01, 0.001)
    proc = run_c(host, spec.write(tmp_path / "s.txt"), tmp_path / "out.csv", expect=3)
    fatal = [l for l in logs(proc) if l[1] == "Fatal"]
    assert any("ValueError" in l[3] and "boom: the calibration table is missing (100% certain)" in l[3]
               for l in fatal), proc.stdout          # with logging off, and the '%' intact through printf
    assert "the model's Python code did not start" in fatal[-1][3]
    # an import that fails in the host (the build imported the script before this line was added)
    script = fmu.resources / "Boom.py"
    script.write_text("import a_module_this_host_does_not_have\n" + script.read_text())
    proc = run_c(host, spec.write(tmp_path / "s.txt"), tmp_path / "out.csv", expect=3)
    assert any("ModuleNotFoundError" in l[3] and "a_module_this_host_does_not_have" in l[3]
               for l in logs(proc) if l[1] == "Fatal"), proc.stdout


def test_the_loaders_own_set_and_get_behave_as_pythonfmus(tmp_path):
    """The loader calls the model's set_real/get_real itself (fmus/native/loader.c, fast path):
    the values go in and come out, an unknown value reference is refused (Error, where pythonfmu
    alone answers Fatal), and after fmi2Reset (pythonfmu makes a new Python slave) the calls
    reach the new one."""
    proc = subprocess.run([sys.executable, "-I", str(HOSTS / "loader_fast_path.py"), str(fmu_path("MasterPlant"))],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["attribute_left"] is False                       # the loader took the slave
    assert out["set"] == 0 and out["get"] == [0, [2.0, -1.5, 0.25]]
    assert out["step"] == 0 and out["after_step"][0] == 0 and out["after_step"][1][0] > 0.25   # pushed by tau
    assert out["unknown_set"] == out["unknown_get"] == 3         # Error: the instance stays usable
    assert [m for _, m in out["unknown_log"]] == [
        f"fmi2{call}: no variable has value reference 987654; the call had no effect" for call in ("SetReal", "GetReal")]
    assert out["reset"] == 0 and out["after_reset"] == [0, [-0.5, 0.0]]   # the new slave's start values
    assert out["set_after_reset"] == 0 and out["get_after_reset"] == [0, [3.0]]


def test_install_is_idempotent_and_keeps_the_rest_of_the_archive(tmp_path):
    """A fresh pythonfmu build of Operator (as make fmus does it), then the loader, twice."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([str(Path(sys.executable).parent / "pythonfmu"), "build", "-f", "fmus/fmu_operator.py",
                           "-d", str(tmp_path), "plant", "controllers", "fmus/fmisupport"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    fmu = tmp_path / "Operator.fmu"
    with zipfile.ZipFile(fmu) as z:
        built = {i.filename: z.read(i) for i in z.infolist()}

    def install():
        proc = subprocess.run([sys.executable, "-m", "fmus.native.install", str(fmu)], capture_output=True,
                              text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout

    assert "loader installed" in install()
    once = fmu.read_bytes()
    assert "loader unchanged" in install() and fmu.read_bytes() == once
    main, moved, config = ("binaries/linux64/" + n for n in ("Operator.so", "pythonfmu-export.so",
                                                               "teleop-fmu-loader.cfg"))
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        now = {n: z.read(n) for n in names}
    assert len(names) == len(set(names)) and set(names) == set(built) | {moved, config}
    assert [n for n in names if n not in (moved, config)] == list(built)        # order kept
    assert all(now[n] == data for n, data in built.items() if n != main)       # every other member as built
    assert now[moved] == built[main] and b"TELEOP_FMU_LOADER" in now[main]
    assert b"TELEOP_FMU_LOADER" not in now[moved] and "binaries/win64/Operator.dll" in names
    text = now[config].decode()
    assert f"guid={read_model_description(str(fmu)).guid}\n" in text
    assert f"home={sys.base_prefix}\n" in text and "pythonfmu_library=pythonfmu-export.so\n" in text
    assert f"python_version={sys.version_info.major}.{sys.version_info.minor}\n" in text
    with zipfile.ZipFile(fmu) as z:
        assert (z.getinfo(main).external_attr >> 16) & 0o777 == 0o755


def _broken_config(fmu: Fmu, **changes):
    path = fmu.folder / "binaries" / "linux64" / "teleop-fmu-loader.cfg"
    lines = [line.split("=", 1) for line in path.read_text().splitlines() if "=" in line and line[0] != "#"]
    values = dict(lines) | changes
    path.write_text("".join(f"{k}={v}\n" for k, v in values.items()))


@pytest.mark.parametrize("case", ["variable", "home_variable", "nothing_found"])
def test_without_a_usable_python_instantiate_says_what_is_missing_and_how_to_fix_it(host, tmp_path, case):
    fmu = Fmu(fmu_path("Environment"), tmp_path)
    env = dict(CLEAN)
    if case == "variable":
        env["TELEOP_FMU_LIBPYTHON"] = "/nonexistent/libpython3.so"
        needles = ["TELEOP_FMU_LIBPYTHON=/nonexistent/libpython3.so cannot be loaded", "Fix: set TELEOP_FMU_LIBPYTHON"]
    elif case == "home_variable":
        env["TELEOP_FMU_PYTHONHOME"] = str(tmp_path)
        needles = [f"TELEOP_FMU_PYTHONHOME={tmp_path} has no standard library of Python", "Fix: set"]
    else:     # as on a machine without that Python: nothing recorded exists, nothing to find
        _broken_config(fmu, libpython="/nonexistent/lib/libpython3.99.so.1.0", python_version="3.99",
                       libpython_soname="libpython3.99.so.1.0", home="/nonexistent")
        needles = ["no Python 3.99 runtime found", "/nonexistent/lib/libpython3.99.so.1.0 (recorded at build time",
                   "Fix: install Python 3.99 with a shared libpython, or set TELEOP_FMU_LIBPYTHON",
                   "TELEOP_FMU_PYTHONHOME"]
    spec = Spec().fmu("e", fmu).instance("env", "e", fmu).add("run", 0, 0.01, 0.001).write(tmp_path / "s.txt")
    proc = run_c(host, spec, tmp_path / "out.csv", env=env, expect=3)
    message = next(l[3] for l in logs(proc) if l[1] == "Fatal")
    for needle in needles:
        assert needle in message, message
    if case != "home_variable":
        assert f"The FMU was built with Python {sys.version.split()[0]}" in message


def other_libpythons() -> list[Path]:
    """Shared libpythons of this machine other than the builder's (for the override)."""
    mine = Path(sysconfig.get_config_var("LIBDIR") or "") / (sysconfig.get_config_var("INSTSONAME") or "")
    found = []
    for pattern in ("/usr/lib/*-linux-gnu/libpython3.*.so.1.0", "/usr/lib64/libpython3.*.so.1.0",
                    "/usr/local/lib/libpython3.*.so.1.0", str(Path.home() / ".pyenv/versions/3.*/lib/libpython3.*.so.1.0")):
        found += [p for p in map(Path, sorted(glob.glob(pattern)))
                  if p.resolve() != mine.resolve() and "3.1" in p.name]
    return found[:3]


@pytest.mark.parametrize("lib", other_libpythons() or [None], ids=lambda p: p.name if p else "none")
def test_another_python_given_by_the_variable_runs_the_fmu_alike(host, tmp_path, lib):
    if lib is None:
        pytest.skip("no other shared libpython 3.1x on this machine")
    fmu = Fmu(fmu_path("MasterPlant"), tmp_path)
    spec = (Spec().fmu("m", fmu).instance("m", "m", fmu).start("m", fmu, START["MasterPlant"]).record("m", fmu)
            .add("run", 0.0, 0.5, 0.001).write(tmp_path / "spec.txt"))
    run_c(host, spec, tmp_path / "c.csv", env=dict(CLEAN, TELEOP_FMU_LIBPYTHON=str(lib)))
    run_fmpy(spec, tmp_path / "fmpy.csv")
    difference = max_difference(read_csv(tmp_path / "c.csv"), read_csv(tmp_path / "fmpy.csv"))
    print(f"{lib}: max |C host - fmpy| = {difference:.3g}")
    assert difference <= TOL


# -- the ecos command line -------------------------------------------------------------------------
ECOS_SYSTEMS = {1: 2.0, 2: 2.0}       # case -> t_end


def teleop(*args) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "studies", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc


@pytest.fixture(scope="module")
def ecos(tmp_path_factory) -> Path:
    spec = importlib.util.find_spec("ecospy")                           # not imported: it needs libtbb
    assert spec is not None, "ecospy is not installed (pip install -e '.[test]')"
    binary = tmp_path_factory.mktemp("ecos") / "ecos"
    shutil.copy(Path(spec.origin).parent / "binaries" / "ecos", binary)  # shipped without the x bit
    binary.chmod(0o755)
    return binary


def ecos_env() -> dict:
    """The clean environment plus the tool's own need: libtbb.so.12 (the binary has no RPATH). No
    libpython there, nothing preloaded."""
    assert (TBB_DIR / "libtbb.so.12").is_file(), f"libtbb.so.12 missing in {TBB_DIR}: pip install tbb"
    assert not list(TBB_DIR.glob("libpython*")), f"{TBB_DIR} holds a libpython: the test would not be clean"
    return dict(CLEAN, LD_LIBRARY_PATH=str(TBB_DIR))


@pytest.mark.parametrize("case", list(ECOS_SYSTEMS))
def test_the_ecos_command_line_runs_the_exported_case_as_teleop(ecos, tmp_path, case):
    t_end = ECOS_SYSTEMS[case]
    args = ["--case", case, "--controller", "ndob", "--t-end", t_end]
    ssp = tmp_path / f"case{case}.ssp"
    teleop("export-ssp", *args, "--out", ssp)
    teleop("run", *args, "--coupling", "jacobi", "--out", tmp_path / "ref", "--no-plot")
    with open(tmp_path / "ref" / "results.csv", newline="") as f:
        rows = list(csv.reader(f))
    ref = {name: np.array([float(r[i]) for r in rows[1:]]) for i, name in enumerate(rows[0])}
    run = tmp_path / "run"
    run.mkdir()
    proc = subprocess.run([str(ecos), "simulate", "--path", str(ssp), "--stopTime", str(t_end), "--stepSize", "0.001",
                           "--parameterSet", "scenario", "--noParallel"], cwd=run, env=ecos_env(),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = np.genfromtxt(run / f"case{case}.csv", delimiter=",", names=True, deletechars="")
    names = {n.split("[")[0].strip().replace("::", "."): n for n in rows.dtype.names}
    k = np.rint(rows[names["time"]] / 1e-3).astype(int)
    assert len(k) >= round(t_end / 1e-3) and np.array_equal(k, np.arange(len(k)))
    compared = [c for c in ref if c in names and c != "time"]
    assert len(compared) >= 10, compared               # robots, forces, controller outputs
    worst = 0.0
    for column in compared:
        # the CSV has 6 decimals: agreement to its printing precision
        scale = float(np.max(np.abs(ref[column])))
        difference = float(np.max(np.abs(rows[names[column]] - ref[column][k])))
        assert difference <= 0.5e-6 + 1e-9 * scale, column
        worst = max(worst, difference)
    print(f"Case {case}: ecos CLI vs teleop run --coupling jacobi, {len(compared)} signals, max abs difference "
          f"{worst:.3g} (CSV printed to 1e-6)")
    assert np.ptp(ref["master.q"]) > 1e-3


# -- teleop doctor ---------------------------------------------------------------------------------
def test_doctor_checks_the_fmus_in_a_clean_c_host_and_names_the_variable_that_breaks_it(tmp_path):
    for name in ("Operator", "MasterPlant"):
        shutil.copy(fmu_path(name), tmp_path)

    def doctor(**env):
        base = {k: v for k, v in os.environ.items() if not k.startswith("TELEOP_FMU_")}
        return subprocess.run([sys.executable, "-m", "orchestrator", "doctor", "--fmu-dir", str(tmp_path)],
                              capture_output=True, text=True, cwd=ROOT, timeout=600, env=dict(base, **env))

    good = doctor()
    assert good.returncode == 0, good.stdout + good.stderr
    built = f"Python for non-Python hosts: 2 FMU(s) built with Python {sys.version.split()[0]}"
    assert f"ok    {built}" in good.stdout and "(not numpy)" in good.stdout, good.stdout
    assert ("ok    FMUs in a non-Python host (clean environment): 2 FMU(s) load and step in a C program "
            "(env -i PATH=/usr/bin:/bin, nothing preloaded)") in good.stdout, good.stdout
    assert "LD_PRELOAD" not in good.stdout
    broken = doctor(TELEOP_FMU_LIBPYTHON="/nonexistent/libpython3.so")
    assert broken.returncode == 0                         # the Python host (fmpy) is what teleop needs
    lines = broken.stdout.splitlines()
    line = next(l for l in lines if "FMUs in a non-Python host" in l)
    assert line.startswith("  warn") and "2 of 2 fail" in line, broken.stdout
    assert "TELEOP_FMU_LIBPYTHON=/nonexistent/libpython3.so cannot be loaded" in line
    assert "libpython MISSING" in next(l for l in lines if "Python for non-Python hosts" in l)

"""Other FMI tools run our FMUs and whole systems: SSP export, libcosim, ecos, fmpy.ssp, fmutool,
`teleop run` of SSP files (ours and hand-written), non-Python hosts, `teleop doctor`.

Agreement. libcosim and ecos are Jacobi masters: they are compared with `teleop run --coupling
jacobi` at the same step, with TOL = 1e-9 on max |difference| / max |reference| of e_P and e_F
(the project's tolerance for the same arithmetic done by different code). Measured: about
1e-15 for Case I and 1e-11 for Case II (libcosim's integer-nanosecond clock gives the profiles
times that differ in the last bits). A controller stepped every 2 ms (osp:StepSizeHint) agrees
in libcosim; ecos shows its new outputs too early (xfail, strict).
fmpy.ssp.simulation.simulate_ssp is Jacobi too, but it
starts every connection at 0.0 instead of the sender's initial output and cannot set String
parameters: Case I differs during the first transient (shown, then shown to die out), Case II
does not run (xfail, strict). Every foreign importer runs in its own process
(tests/interop_runner.py): pythonfmu FMUs share the interpreter of the process they run in.
"""
from __future__ import annotations

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.ssp.ssd import read_ssd, read_ssv

from conftest import FMU_DIR, FMU_NAMES, ROOT, fmu_path
from orchestrator.fmu import describe
from orchestrator.results import read_results
from studies.system import configure
from orchestrator.ssp import PARAMETER_SET

TOL = 1e-9
RUNNER = Path(__file__).with_name("interop_runner.py")
TBB_DIR = Path(sys.prefix) / "lib"          # where the tbb wheel puts libtbb.so.12
SYSTEMS = {
    "case1": ["--case", "1", "--controller", "ndob", "--t-end", "2"],
    "case2": ["--case", "2", "--controller", "ndob", "--t-end", "5"],
    "case2_delayed": ["--case", "2", "--controller", "ndob", "--t-end", "5", "--delay-fwd", "2e-3",
                      "--delay-bwd", "3e-3"],
    "case2_multirate": ["--case", "2", "--controller", "ndob", "--t-end", "2", "--controller-step", "2e-3"],
}
FLAGS = {"--case": ("case", int), "--controller": ("controller", str), "--t-end": ("t_end", float),
         "--delay-fwd": ("delay_fwd", float), "--delay-bwd": ("delay_bwd", float),
         "--controller-step": ("controller_step", float)}


def system_of(name: str):
    """The System that `teleop export-ssp` exports for SYSTEMS[name]."""
    args = SYSTEMS[name]
    kw = {FLAGS[flag][0]: FLAGS[flag][1](value) for flag, value in zip(args[::2], args[1::2])}
    return configure(coupling="jacobi", channel_fmus=True, **kw)


def teleop(*args, env=None, cwd=None):
    return subprocess.run([sys.executable, "-m", "studies", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=600, env=env)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("interop")


@pytest.fixture(scope="module")
def exported(work):
    """name -> the .ssp `teleop export-ssp` wrote (after `make fmus`)."""
    for name in FMU_NAMES:
        fmu_path(name)
    out = {}
    for name, args in SYSTEMS.items():
        path = work / f"{name}.ssp"
        proc = teleop("export-ssp", *args, "--out", path)
        assert proc.returncode == 0, proc.stderr
        out[name] = path
    return out


@pytest.fixture(scope="module")
def reference(work):
    """name -> results.csv of `teleop run ... --coupling jacobi` (connection delays)."""
    out = {}
    for name, args in SYSTEMS.items():
        folder = work / f"ref_{name}"
        proc = teleop("run", *args, "--coupling", "jacobi", "--out", folder, "--no-plot")
        assert proc.returncode == 0, proc.stderr
        out[name] = read_results(folder / "results.csv")
    return out


def signal_terms():
    system = configure(case=1)
    return system.signals["e_P"], system.signals["e_F"]


def foreign(tool, ssp, step, stop, tmp, **extra):
    spec = {"tool": tool, "ssp": str(ssp), "step": step, "stop": stop,
            "variables": sorted({ref for terms in signal_terms() for ref in terms}), **extra}
    spec.setdefault("parameter_set", PARAMETER_SET if tool == "ecos" else f"resources/{PARAMETER_SET}.ssv")
    spec_file, result_file = tmp / f"{tool}_spec.json", tmp / f"{tool}_result.json"
    spec_file.write_text(json.dumps(spec))
    env = dict(os.environ)
    if tool == "ecos":   # the loader reads LD_LIBRARY_PATH once, at process start
        assert (TBB_DIR / "libtbb.so.12").exists(), f"libtbb.so.12 missing in {TBB_DIR}: pip install tbb"
        env["LD_LIBRARY_PATH"] = os.pathsep.join([str(TBB_DIR)] + [p for p in env.get("LD_LIBRARY_PATH", "").split(
            os.pathsep) if p])
    proc = subprocess.run([sys.executable, "-I", str(RUNNER), str(spec_file), str(result_file)], cwd=tmp, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(result_file.read_text())


def errors(result, ref, step, after=0.0):
    """(relative max error of e_P, of e_F) of a foreign result against our results, matched by time
    (from t = `after` on; relative to the largest values of the whole run)."""
    assert result["error"] is None, result.get("traceback", result["error"])
    k = np.rint(np.asarray(result["time"]) / step).astype(int)
    keep = k < len(ref["time"])
    k = k[keep]
    assert len(k) >= 0.99 * (len(ref["time"]) - 1), "the tool stopped early"
    assert np.allclose(np.asarray(result["time"])[keep], ref["time"][k], rtol=0, atol=1e-12)
    out = []
    for name, terms in zip(("e_P", "e_F"), signal_terms()):
        mine = sum(c * np.asarray(result[v])[keep] for v, c in terms.items())
        scale = np.max(np.abs(ref[name][k]))
        assert scale > 0
        late = ref["time"][k] >= after
        out.append(float(np.max(np.abs(mine - ref[name][k])[late]) / scale))
    return out


# -- the exported archive ------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(SYSTEMS))
def test_export_passes_fmpy_validation_and_holds_the_whole_system(exported, name):
    path = exported[name]
    ssd = read_ssd(str(path), validate=True)                 # raises on a schema violation
    ssv = read_ssv(str(path), resource=f"resources/{PARAMETER_SET}.ssv", validate=True)
    system = system_of(name)
    components = {c.name: c for c in ssd.system.elements}
    assert set(components) == {c.name for c in system.components}
    with zipfile.ZipFile(path) as z:
        text = z.read("SystemStructure.ssd").decode()
        for comp in system.components:
            assert components[comp.name].source == f"resources/{comp.fmu.name}"
            assert z.read(f"resources/{comp.fmu.name}") == comp.fmu.read_bytes()
    root_tag = text[text.index("<ssd:SystemStructureDescription"):].split(">", 1)[0]
    assert 'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"' in root_tag
    assert f'<osp:FixedStepAlgorithm baseStepSize="{system.step!r}"' in text
    assert f'stopTime="{system.stop_time!r}"' in text
    wired = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert wired == {(c.source, c.output, c.target, c.input) for c in system.connections}
    types = {}
    for comp in system.components:
        types.update({(comp.name, v.name): v.type for v in read_model_description(str(comp.fmu)).modelVariables})
    inline = {}
    for comp in components.values():
        for binding in comp.parameterBindings:
            for pset in binding.parameterValues:
                assert pset.name == PARAMETER_SET
                inline.update({(comp.name, p.name): (p.type, p.value) for p in pset.parameters})
    in_file = {tuple(p.name.split(".", 1)): (p.type, p.value) for p in ssv.parameters}
    expected = {(c.name, k): v for c in system.components for k, v in c.start.items()}
    assert set(inline) == set(in_file) == set(expected) and expected
    for key, value in expected.items():
        kind, text_value = inline[key]
        assert in_file[key] == (kind, text_value)
        assert kind == {"Enumeration": "Integer"}.get(types[key], types[key])
        parsed = {"Real": float, "Integer": int, "String": str,
                  "Boolean": lambda s: s == "true"}[kind](text_value)
        names = dict(describe(system.component(key[0]).fmu)[key[1]].items)   # a profile kind: its number
        assert parsed == names.get(value, value), key
    if name == "case2_delayed":
        assert {c.name: c.start["delay"] for c in system.components if c.name.startswith("channel")} == \
            {"channel_fwd": 2e-3, "channel_bwd": 3e-3}
    if name == "case2_multirate":
        assert '<osp:StepSizeHint value="0.002"' in text


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_teleop_runs_its_export_exactly_as_the_scenario(exported, reference, work, name):
    folder = work / f"ssp_{name}"
    proc = teleop("run", exported[name], "--out", folder, "--no-plot")
    assert proc.returncode == 0, proc.stderr
    mine, ref = read_results(folder / "results.csv"), reference[name]
    assert list(mine) == list(ref)
    for column in ref:
        assert np.array_equal(mine[column], ref[column]), column
    summary = json.loads((folder / "summary.json").read_text())
    assert (summary["case"], summary["coupling"], summary["delays_via"]) == (int(SYSTEMS[name][1]), "jacobi", "fmu")
    assert summary["controller_step"] == system_of(name).component("controller").steps * 1e-3


def test_export_to_a_folder_runs_as_the_archive(tmp_path):
    args = ["--case", "1", "--controller", "dc", "--t-end", "0.2", "--delay", "2e-3"]
    runs = {}
    for label in ("system.ssp", "system_folder"):
        proc = teleop("export-ssp", *args, "--out", tmp_path / label)
        assert proc.returncode == 0, proc.stderr
        proc = teleop("run", tmp_path / label, "--out", tmp_path / f"run_{label}", "--no-plot")
        assert proc.returncode == 0, proc.stderr
        runs[label] = read_results(tmp_path / f"run_{label}" / "results.csv")
    assert (tmp_path / "system_folder" / "SystemStructure.ssd").is_file()
    assert (tmp_path / "system_folder" / "resources" / "Channel.fmu").is_file()
    for column in runs["system.ssp"]:
        assert np.array_equal(runs["system.ssp"][column], runs["system_folder"][column]), column


def test_export_refuses_what_ssp_cannot_hold(tmp_path):
    proc = teleop("export-ssp", "--case", "1", "--delay", "1.5e-3", "--out", tmp_path / "x.ssp")
    assert proc.returncode == 3 and "nearest valid: 0.001 or 0.002" in proc.stderr
    assert not (tmp_path / "x.ssp").exists()


# -- foreign importers ---------------------------------------------------------------------------
ECOS_MULTIRATE = pytest.mark.xfail(strict=True, reason=(
    "ecos 0.7.2 reads osp:StepSizeHint, but the new outputs of the controller stepped every 2 ms appear "
    "one base step (1 ms) after its step starts, not when the step ends as in libcosim and teleop "
    "(observed: tau_m changes at t = 3 ms, teleop and libcosim at 4 ms, with the same value)"))
IMPORTER_CASES = [pytest.param(tool, name, marks=ECOS_MULTIRATE if (tool, name) == ("ecos", "case2_multirate") else ())
                  for name in SYSTEMS for tool in ("libcosim", "ecos")]


@pytest.mark.parametrize("tool,name", IMPORTER_CASES)
def test_foreign_importer_agrees_with_teleop_jacobi(exported, reference, tmp_path, tool, name):
    step = 1e-3
    result = foreign(tool, exported[name], step, system_of(name).stop_time, tmp_path)
    e_p, e_f = errors(result, reference[name], step)
    print(f"{tool} {result['version']} {name}: relative max error e_P {e_p:.2e}, e_F {e_f:.2e}")
    assert e_p <= TOL and e_f <= TOL


def test_libcosim_needs_the_osp_algorithm_element_around_the_step(exported, tmp_path):
    """Why the export nests osp:FixedStepAlgorithm in osp:Algorithm: libcosimpy 0.0.6 refuses
    the bare form."""
    folder = tmp_path / "bare_form"
    with zipfile.ZipFile(exported["case1"]) as z:
        z.extractall(folder)
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text()
    start, end = text.index("<osp:Algorithm>"), text.index("</osp:Algorithm>") + len("</osp:Algorithm>")
    inner = text[start + len("<osp:Algorithm>"):end - len("</osp:Algorithm>")]
    ssd.write_text(text[:start] + inner.strip() + text[end:])
    result = foreign("libcosim", folder, 1e-3, 0.01, tmp_path)
    assert result["error"] is not None and "Unable to create execution" in result["error"]
    ssd.write_text(text)                                     # the form we write
    assert foreign("libcosim", folder, 1e-3, 0.01, tmp_path)["error"] is None


def fmpy_drop_list(ssp: Path) -> tuple[list[str], list[str]]:
    """Parameters fmpy's simulate_ssp cannot apply (it raises on String and turns Boolean "false"
    into true): those equal to the FMU's default can be left out without changing the system;
    the others are returned as the second list."""
    ssv = read_ssv(str(ssp), resource=f"resources/{PARAMETER_SET}.ssv")
    ssd = read_ssd(str(ssp))
    sources = {c.name: c.source for c in ssd.system.elements}
    defaults = {}
    with zipfile.ZipFile(ssp) as z:
        for inst, src in sources.items():
            extracted = Path(z.extract(src, ssp.parent / f"_{ssp.stem}"))
            defaults.update({f"{inst}.{v.name}": str(v.start).lower() if v.type == "Boolean" else v.start
                             for v in read_model_description(str(extracted)).modelVariables})
    drop, keep = [], []
    for p in ssv.parameters:
        if p.type in ("String", "Boolean"):
            (drop if p.value == defaults[p.name] else keep).append(p.name)
    return drop, keep


@pytest.mark.xfail(strict=True, reason="fmpy 0.3.32 simulate_ssp starts every connection at 0.0, not at the "
                                       "sender's initial output, so Case I (non-zero initial forces) differs "
                                       "during its first transient; see the next test")
def test_fmpy_simulate_ssp_agrees_with_teleop_jacobi_case1(exported, reference, tmp_path):
    drop, keep = fmpy_drop_list(exported["case1"])
    assert keep == []
    e_p, e_f = errors(foreign("fmpy", exported["case1"], 1e-3, 2.0, tmp_path, drop=drop), reference["case1"], 1e-3)
    assert e_p <= TOL and e_f <= TOL, (e_p, e_f)


def test_fmpy_simulate_ssp_differs_only_by_its_zero_start(exported, reference, tmp_path):
    """The whole Case I difference is fmpy's start: the environment's first step sees x = 0
    (not x_s(0) = l q_s0), so its force is the spring force at x = 0; afterwards the same loop
    forgets the different start and both runs meet."""
    from plant.interaction import ImpedanceParams, interaction_force
    drop, _ = fmpy_drop_list(exported["case1"])
    result = foreign("fmpy", exported["case1"], 1e-3, 2.0, tmp_path, drop=drop)
    assert result["error"] is None, result
    ref = reference["case1"]
    env = configure(case=1).component("environment").start
    zero_input_force = interaction_force(ImpedanceParams(env["b"], env["k"], env["x0"]), env["fr_offset"], 0.0, 0.0)
    assert result["environment.f"][0] == pytest.approx(zero_input_force, rel=1e-12)   # at t1
    assert ref["environment.f"][1] != pytest.approx(zero_input_force, rel=1e-3)       # ours: x = x_s(0)
    e_f = np.asarray(result["operator.f"]) + env_beta() * np.asarray(result["environment.f"])
    n = len(ref["time"]) - 1
    diff = np.abs(e_f[:n] - ref["e_F"][1:n + 1])
    early, late = np.max(diff[:100]), np.max(diff[-500:])
    print(f"fmpy {result['version']} case1: |delta e_F| max {early:.2e} in the first 0.1 s, "
          f"{late:.2e} in the last 0.5 s")
    assert early > 1e-2 and late <= 1e-6 * early


def env_beta() -> float:
    return signal_terms()[1]["environment.f"]


def test_fmpy_simulate_ssp_runs_case2(exported, reference, tmp_path):
    """Case II's profile kinds are Integers with named values, so fmpy's SSP runner applies them
    (it applies no String parameter: "Unsupported type: String"). As in Case I, fmpy starts the
    connections at 0: the runs differ in the first steps, then agree to round-off."""
    drop, keep = fmpy_drop_list(exported["case2"])
    assert keep == [], "no String or Boolean parameter off its default"
    result = foreign("fmpy", exported["case2"], 1e-3, 5.0, tmp_path, drop=drop)
    assert result["error"] is None, result["error"]
    whole = errors(result, reference["case2"], 1e-3)
    settled = errors(result, reference["case2"], 1e-3, after=2.0)
    print(f"fmpy {result['version']} case2: e_P, e_F {whole[0]:.2e}, {whole[1]:.2e} over 5 s; "
          f"{settled[0]:.2e}, {settled[1]:.2e} after 2 s")
    assert whole[1] > 1e-3                      # the zero start is seen ...
    assert max(settled) <= TOL, settled         # ... and forgotten


def test_the_fmus_need_no_numpy(exported, reference, tmp_path):
    """Only the hosts (fmpy, teleop) need numpy: libcosim runs Case I with numpy unimportable."""
    result = foreign("libcosim", exported["case1"], 1e-3, 2.0, tmp_path, block=["numpy"])
    e_p, e_f = errors(result, reference["case1"], 1e-3)
    assert e_p <= TOL and e_f <= TOL


def test_outputs_are_available_in_initialization_mode(tmp_path):
    """libcosim and ecos read outputs before exitInitializationMode to pass start values on."""
    import shutil as sh
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from plant.interaction import interaction_force, ImpedanceParams
    path = fmu_path("Operator")
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    start = {v.name: float(v.start) for v in md.modelVariables if v.name in ("b", "k", "x0", "fr_offset")}
    folder = extract(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="operator")
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([vr["x"], vr["xd"]], [0.02, -0.1])
        f = fmu.getReal([vr["f"]])[0]
        fmu.exitInitializationMode()
        after = fmu.getReal([vr["f"]])[0]
        fmu.terminate()
    finally:
        fmu.freeInstance()
        sh.rmtree(folder, ignore_errors=True)
    expected = interaction_force(ImpedanceParams(start["b"], start["k"], start["x0"]), start["fr_offset"], 0.02, -0.1)
    assert f == pytest.approx(expected, rel=1e-12) and after == f and expected != 0.0


# -- a non-Python host ---------------------------------------------------------------------------
def test_a_non_python_host_runs_the_fmus_without_preloading_anything(exported, reference, tmp_path):
    """The ecos command line (a C++ program shipped in the ecospy wheel) runs the exported Case I
    in a clean environment: no LD_PRELOAD, no PYTHONHOME, /usr/bin/python3 first on PATH. The
    FMUs' loader (fmus/native) starts the Python they were built with. LD_LIBRARY_PATH is the
    tool's own need (libtbb.so.12; the binary has no RPATH) and holds no libpython."""
    import importlib.util
    binary = tmp_path / "ecos"
    package = Path(importlib.util.find_spec("ecospy").origin).parent     # not imported: it needs libtbb here
    shutil.copy(package / "binaries" / "ecos", binary)                     # shipped without the x bit
    binary.chmod(0o755)
    assert (TBB_DIR / "libtbb.so.12").exists() and not list(TBB_DIR.glob("libpython*"))
    env = {"PATH": "/usr/bin:/bin", "LD_LIBRARY_PATH": str(TBB_DIR)}
    args = [str(binary), "simulate", "--path", str(exported["case1"]), "--stopTime", "1.0", "--stepSize", "0.001",
            "--parameterSet", PARAMETER_SET, "--noParallel"]
    bare = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert bare.returncode == 0, bare.stdout[-2000:] + bare.stderr[-2000:]
    rows = np.genfromtxt(tmp_path / "case1.csv", delimiter=",", names=True, deletechars="")
    names = {n.split("[")[0].strip().replace("::", "."): n for n in rows.dtype.names}
    ref = reference["case1"]
    k = np.rint(rows[names["time"]] / 1e-3).astype(int)
    e_p = sum(c * rows[names[v]] for v, c in signal_terms()[0].items())
    # the CSV has 6 decimals: agreement to its printing precision (half a unit in the last place per term)
    assert np.max(np.abs(e_p - ref["e_P"][k])) <= 0.5e-6 * len(signal_terms()[0]) + 1e-12
    assert len(k) >= 1000


# -- fmutool -------------------------------------------------------------------------------------
def fmutool(path: Path) -> subprocess.CompletedProcess:
    tool = Path(sys.executable).parent / "fmutool"
    return subprocess.run([str(tool), "-input", str(path), "-check"], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("name", FMU_NAMES)
def test_fmu_passes_fmutool_check(name):
    proc = fmutool(fmu_path(name))
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "No semantic error" in out and "ERROR" not in out, out


def test_fmutool_check_finds_a_broken_fmu(tmp_path):
    """Guards the test above against a check that passes everything."""
    broken = tmp_path / "Broken.fmu"
    with zipfile.ZipFile(fmu_path("Operator")) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'causality="parameter" variability="fixed"',
                                    b'causality="parameter" variability="continuous"', 1)
            dst.writestr(item, data)
    proc = fmutool(broken)
    assert proc.returncode != 0 and "cannot be combined" in proc.stdout + proc.stderr


# -- SSP files we did not write --------------------------------------------------------------------
NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
      'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"')

HAND_SSD = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription {NS} version="1.0" name="pushed">
  <ssd:System name="pushed" description="a robot pushed by a hand, written by hand">
    <ssd:Elements>
      <ssd:Component name="robot" source="resources/MasterPlant.fmu">
        <ssd:Connectors>
          <ssd:Connector name="f_ext" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="x" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="xd" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding source="params/robot.ssv"/></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="hand" source="resources/Operator.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
          <ssd:Connector name="x" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="xd" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="f" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="mine"><ssv:Parameters>
            <ssv:Parameter name="k"><ssv:Real value="400"/></ssv:Parameter>
            <ssv:Parameter name="fr_profile"><ssv:Integer value="3"/></ssv:Parameter>
            <ssv:Parameter name="fr_amplitude"><ssv:Real value="2.5"/></ssv:Parameter>
            <ssv:Parameter name="fr_omega"><ssv:Real value="6"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="robot" startConnector="x" endElement="hand" endConnector="x"/>
      <ssd:Connection startElement="robot" startConnector="xd" endElement="hand" endConnector="xd"/>
      <ssd:Connection startElement="hand" startConnector="f" endElement="robot" endConnector="f_ext"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="1.5">
    <ssd:Annotations><ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>
      <osp:FixedStepAlgorithm baseStepSize="0.002"/></osp:Algorithm></ssc:Annotation></ssd:Annotations>
  </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""
HAND_SSV = """<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="mine">
  <ssv:Parameters>
    <ssv:Parameter name="m0"><ssv:Real value="2"/></ssv:Parameter>
    <ssv:Parameter name="c_q"><ssv:Real value="0"/></ssv:Parameter>
    <ssv:Parameter name="c_qd"><ssv:Real value="0"/></ssv:Parameter>
    <ssv:Parameter name="g0"><ssv:Real value="0"/></ssv:Parameter>
    <ssv:Parameter name="q0"><ssv:Real value="0.1"/></ssv:Parameter>
    <ssv:Parameter name="d_offset"><ssv:Real value="0"/></ssv:Parameter>
    <ssv:Parameter name="tau"><ssv:Real value="0.5"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
"""
HAND_TOML = """[system]
fmu_dir = "{fmu_dir}"
stop_time = 1.5
step = 0.002
coupling = "jacobi"
[components.robot]
fmu = "MasterPlant.fmu"
start = {{ m0 = 2.0, c_q = 0.0, c_qd = 0.0, g0 = 0.0, q0 = 0.1, d_offset = 0.0, tau = 0.5 }}
[components.hand]
fmu = "Operator.fmu"
start = {{ k = 400.0, fr_profile = "sine", fr_amplitude = 2.5, fr_omega = 6.0 }}
[[connections]]
from = "robot.x"
to = "hand.x"
[[connections]]
from = "robot.xd"
to = "hand.xd"
[[connections]]
from = "hand.f"
to = "robot.f_ext"
[record]
variables = ["robot.x", "robot.xd", "hand.f"]
"""


@pytest.fixture
def hand_written(tmp_path):
    folder = tmp_path / "pushed"
    (folder / "resources").mkdir(parents=True)
    (folder / "params").mkdir()
    for name in ("MasterPlant", "Operator"):
        shutil.copy(fmu_path(name), folder / "resources")
    (folder / "SystemStructure.ssd").write_text(HAND_SSD)
    (folder / "params" / "robot.ssv").write_text(HAND_SSV)
    (tmp_path / "pushed.toml").write_text(HAND_TOML.format(fmu_dir=FMU_DIR))
    return folder


def test_teleop_runs_a_hand_written_ssp_as_the_same_system_in_toml(hand_written, tmp_path):
    runs = {}
    for label, source in (("folder", hand_written), ("ssd", hand_written / "SystemStructure.ssd"),
                          ("toml", tmp_path / "pushed.toml")):
        proc = teleop("run", source, "--coupling", "jacobi", "--out", tmp_path / label, "--no-plot")
        assert proc.returncode == 0, proc.stderr
        runs[label] = read_results(tmp_path / label / "results.csv")
    assert {"robot.x", "robot.xd", "hand.f"} <= set(runs["folder"])   # SSP: every declared output recorded
    for label in ("folder", "ssd"):
        for column in ("time", "robot.x", "robot.xd", "hand.f"):
            assert np.array_equal(runs[label][column], runs["toml"][column]), (label, column)
    assert len(runs["toml"]["time"]) == 751 and np.ptp(runs["toml"]["robot.x"]) > 1e-3   # it moved


def test_libcosim_runs_the_hand_written_ssp_as_teleop_does(hand_written, tmp_path):
    proc = teleop("run", hand_written, "--coupling", "jacobi", "--out", tmp_path / "mine", "--no-plot")
    assert proc.returncode == 0, proc.stderr
    ref = read_results(tmp_path / "mine" / "results.csv")
    result = foreign("libcosim", hand_written, 2e-3, 1.5, tmp_path, variables=["robot.x", "hand.f"])
    assert result["error"] is None, result
    k = np.rint(np.asarray(result["time"]) / 2e-3).astype(int)
    for v in ("robot.x", "hand.f"):
        assert np.max(np.abs(np.asarray(result[v]) - ref[v][k])) <= TOL * np.max(np.abs(ref[v])), v


def test_every_problem_of_a_foreign_ssp_is_reported_at_once(tmp_path):
    folder = tmp_path / "bad"
    (folder / "resources").mkdir(parents=True)
    shutil.copy(fmu_path("MasterPlant"), folder / "resources")
    (folder / "SystemStructure.ssd").write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription {NS} version="1.0" name="bad">
  <ssd:System name="bad">
    <ssd:Elements>
      <ssd:Component name="robot" source="resources/MasterPlant.fmu">
        <ssd:Connectors>
          <ssd:Connector name="f_ext" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="x" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>
          <ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>
            <ssv:Parameter name="m0"><ssv:Real value="heavy"/></ssv:Parameter>
          </ssv:Parameters></ssv:ParameterSet>
        </ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="ghost" source="resources/Ghost.fmu"/>
      <ssd:System name="inner"/>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="robot" startConnector="nosuch" endElement="robot" endConnector="f_ext"/>
    </ssd:Connections>
  </ssd:System>
</ssd:SystemStructureDescription>
""")
    proc = teleop("run", folder, "--out", tmp_path / "x")
    assert proc.returncode == 3, proc.stderr
    for needle in ("element 'inner': ssd:System is not supported",
                   "component 'robot' declares no connector 'nosuch' (connectors: f_ext, x)",
                   "parameter 'm0' = 'heavy': not a valid Real value",
                   "Ghost.fmu does not exist",
                   "the SSP gives no step size (osp:FixedStepAlgorithm baseStepSize): give --step",
                   "the SSP gives no stop time (DefaultExperiment stopTime): give --t-end"):
        assert needle in proc.stderr, (needle, proc.stderr)
    assert "Traceback" not in proc.stderr


def test_options_that_do_not_apply_to_an_ssp_are_refused(exported, tmp_path):
    proc = teleop("run", exported["case1"], "--delay", "1e-3", "--controller", "occ", "--out", tmp_path / "x")
    assert proc.returncode == 3
    assert "--delay 0.001: applies to scenario files, not to the SSP system" in proc.stderr
    assert "--controller 'occ': applies to scenario files" in proc.stderr


def test_a_set_reaches_the_channel_inside_an_exported_ssp(exported, tmp_path):
    """Delays of an exported system are changed on its Channel FMUs."""
    runs = {}
    for label, extra in (("as_exported", []), ("longer", ["--set", "channel_fwd.delay=0.004"])):
        proc = teleop("run", exported["case2_delayed"], "--t-end", "1", *extra, "--out", tmp_path / label, "--no-plot")
        assert proc.returncode == 0, proc.stderr
        runs[label] = read_results(tmp_path / label / "results.csv")
    proc = teleop("run", "--case", "2", "--controller", "ndob", "--t-end", "1", "--delay-fwd", "4e-3", "--delay-bwd",
                  "3e-3", "--coupling", "jacobi", "--out", tmp_path / "toml", "--no-plot")
    assert proc.returncode == 0, proc.stderr
    toml = read_results(tmp_path / "toml" / "results.csv")
    assert np.array_equal(runs["longer"]["e_F"], toml["e_F"])
    assert not np.array_equal(runs["as_exported"]["e_F"], toml["e_F"])
    summary = json.loads((tmp_path / "longer" / "summary.json").read_text())
    assert (summary["delay_fwd"], summary["delay_bwd"]) == (4e-3, 3e-3)   # read from the Channel FMUs


# -- teleop doctor -------------------------------------------------------------------------------
@pytest.fixture
def doctor_with_tbb(once):
    """`teleop doctor` with libtbb on the library path (and nothing else there), run once per session."""
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    return once("teleop doctor, LD_LIBRARY_PATH=" + str(TBB_DIR), lambda: teleop("doctor", env=dict(env, LD_LIBRARY_PATH=str(TBB_DIR))))


def test_doctor_passes_here_and_tries_every_fmu(doctor_with_tbb):
    proc = doctor_with_tbb
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for name in FMU_NAMES:
        assert f"ok    FMU {name}.fmu: loads and steps" in proc.stdout, proc.stdout
    assert "ok    ecos (ecospy)" in proc.stdout and "result: ready" in proc.stdout


def test_doctor_gives_the_command_that_puts_libtbb_on_the_library_path(doctor_with_tbb):
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    proc = teleop("doctor", env=env)
    failed = [l for l in proc.stdout.splitlines() if l.startswith("  FAIL")]
    assert proc.returncode == 0, "\n".join(failed) + proc.stderr     # ecos is optional
    line = next(l for l in proc.stdout.splitlines() if "ecos (ecospy)" in l)
    assert line.startswith("  warn") and "libtbb.so.12" in line
    fix = proc.stdout.splitlines()[proc.stdout.splitlines().index(line) + 1]
    assert fix.strip() == f"fix: export LD_LIBRARY_PATH={TBB_DIR}${{LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}}"
    # and the fix works
    assert "ok    ecos (ecospy)" in doctor_with_tbb.stdout


def test_doctor_on_a_bare_interpreter_names_what_is_missing_and_how_to_install_it(tmp_path):
    env = tmp_path / "bare"
    venv.create(env, with_pip=False)
    python = env / "bin" / "python"
    proc = teleop("doctor", "--python", python)
    assert proc.returncode == 1, proc.stdout
    for name in ("numpy", "fmpy"):
        assert f"FAIL  {name} in the host: not importable" in proc.stdout, proc.stdout
        assert f"fix: {python} -m pip install {name}=={importlib.metadata.version(name)}" in proc.stdout
    assert "result: NOT READY" in proc.stdout


def test_doctor_names_an_fmu_that_does_not_load(tmp_path):
    shutil.copy(fmu_path("Operator"), tmp_path)
    (tmp_path / "Broken.fmu").write_text("not a zip")
    proc = teleop("doctor", "--fmu-dir", tmp_path)
    assert proc.returncode == 1
    assert "ok    FMU Operator.fmu: loads and steps" in proc.stdout
    assert "FAIL  FMU Broken.fmu: cannot read" in proc.stdout and "fix: rebuild the FMUs: make fmus" in proc.stdout

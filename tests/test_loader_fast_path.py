"""The FMI 2.0 loader's own fmi2DoStep path (fmus/native/loader.c, fast_do_step): the model's
do_step called without pythonfmu's layer, and what pythonfmu would otherwise have known about
the step (the last successful time, whether the slave asks to end) answered by the loader.
Each case in a clean child process (python -I), the FMU loaded by fmpy as a user would."""
from __future__ import annotations

import json
import subprocess
import sys

from conftest import fmu_path

CHILD = r'''
import gc, json, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2LastSuccessfulTime, fmi2Terminated
from fmpy.fmi1 import FMICallException

path, case = sys.argv[1], sys.argv[2]
md = read_model_description(path)
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="plant")
fmu.instantiate(callbacks=None, loggingOn=True)
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode()
if case == "discard":
    fmu.setReal([vr["tau"]], [1e308])
fmu.exitInitializationMode()
out = {"steps": []}
if case == "raise":
    slave = next(o for o in gc.get_objects() if type(o).__name__ == "MasterPlant" and hasattr(o, "adapter"))
    def broken(current_time, step_size):
        raise RuntimeError("a bug in the model")
    slave.adapter.do_step = broken
t = 0.0
for k in range(3):
    try:
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
        out["steps"].append("ok")
        t += 1e-3
    except FMICallException as err:
        out["steps"].append(err.status)
        break
out["last_successful_time"] = fmu.getRealStatus(fmi2LastSuccessfulTime)
out["terminated"] = fmu.getBooleanStatus(fmi2Terminated)
print("RESULT " + json.dumps(out))
'''


def _child(case: str, tmp_path) -> tuple[dict, str]:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.run([sys.executable, "-I", str(script), str(fmu_path("MasterPlant")), case],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    line = next(l for l in proc.stdout.splitlines() if l.startswith("RESULT "))
    return json.loads(line[len("RESULT "):]), proc.stdout


def test_steps_done_on_the_fast_path_are_the_loader_s_to_report(tmp_path):
    out, _ = _child("plain", tmp_path)
    assert out["steps"] == ["ok"] * 3
    assert abs(out["last_successful_time"] - 3e-3) < 1e-15 and out["terminated"] is False


def test_a_discarded_step_ends_the_simulation_at_its_start(tmp_path):
    out, _ = _child("discard", tmp_path)
    assert out["steps"] == [2]                      # fmi2Discard at once: tau = 1e308 overflows the state
    assert out["last_successful_time"] == 0.0 and out["terminated"] is True


def test_a_python_exception_in_a_step_is_an_error_that_names_it(tmp_path):
    out, stdout = _child("raise", tmp_path)
    assert out["steps"] == [3]                      # fmi2Error, not a crash nor Fatal
    assert "fmi2DoStep: the model raised a Python exception: a bug in the model" in stdout, stdout
    assert out["last_successful_time"] == 0.0

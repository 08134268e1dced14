"""The FMUs (FMI 2.0 and FMI 3.0 builds) run outside the repo, in a fresh virtual environment that has
only fmpy and numpy."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import venv

import pytest

from conftest import FMU_NAMES, HARNESS, ROOT, fmu_path

PINS = ("fmpy==0.3.32", "numpy==2.4.6")


@pytest.fixture(scope="module")
def bare_python(tmp_path_factory):
    env = tmp_path_factory.mktemp("bare-venv")
    # no pip of its own (ensurepip is most of the set-up's time): this project's pip installs into it
    venv.create(env, with_pip=False)
    python = env / "bin" / "python"
    pip = [sys.executable, "-m", "pip", "--python", str(python)]
    proc = subprocess.run([*pip, "install", "--quiet", *PINS], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    listed = subprocess.run([*pip, "list", "--format=json"], capture_output=True, text=True)
    names = {p["name"].lower() for p in json.loads(listed.stdout)}
    assert not names & {"pythonfmu", "pythonfmu3", "scipy", "teleop-fmi"}
    return python


@pytest.mark.slow
def test_every_fmu_runs_in_an_environment_with_only_fmpy_and_numpy(bare_python, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(HARNESS, elsewhere)
    for fmi, name in [(2, n) for n in FMU_NAMES] + [(3, n) for n in FMU_NAMES]:
        built = fmu_path(name) if fmi == 2 else ROOT / "build" / "fmus3" / f"{name}.fmu"
        (elsewhere / f"fmi{fmi}").mkdir(exist_ok=True)
        fmu = shutil.copy(built, elsewhere / f"fmi{fmi}")
        spec = elsewhere / f"{name}_{fmi}.json"
        spec.write_text(json.dumps({"fmu": str(fmu), "stop": 0.05, "step": 1e-3, "start_values": {}, "inputs": {}}))
        result = elsewhere / f"{name}_{fmi}.out.json"
        proc = subprocess.run([str(bare_python), "-I", str(elsewhere / HARNESS.name), str(spec), str(result)],
                              cwd=elsewhere, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        res = json.loads(result.read_text())
        assert res["error"] is None, (name, fmi, res["error"], res["log"])
        assert len(res["time"]) == 51
        assert res["modules"] and all(str(ROOT) not in f for f in res["modules"]), res["modules"]
    assert str(ROOT) not in str(elsewhere)

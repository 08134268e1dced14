"""CoFmuPy runs the exported Case II of the FMI 3.0 builds as teleop does (`make cofmupy`).

CoFmuPy 1.0.0 pins fmpy 0.3.20 and pythonfmu 0.6.3, which the project's environment cannot hold
beside its own fmpy and pythonfmu: it lives in an environment of its own (.venv-cofmupy, made by
`make cofmupy`, which runs these tests with TELEOP_COFMUPY_PYTHON set); `make test` leaves them
out (marker cofmupy). Run without that interpreter they fail, they do not skip.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT
from orchestrator.results import read_results

pytestmark = pytest.mark.cofmupy
RUNNER = ROOT / "tests" / "hosts" / "cofmupy_runner.py"
TELEOP = ROOT / ".venv" / "bin" / "teleop"
STEP, STOP = 1e-3, 5.0
SETTLED = 2.0   # s: by then the start transient has died out (below)


def cofmupy_python() -> str:
    python = os.environ.get("TELEOP_COFMUPY_PYTHON", "")
    assert python and Path(python).is_file(), "TELEOP_COFMUPY_PYTHON: the Python of an environment with " \
                                              "cofmupy==1.0.0 (make cofmupy makes one)"
    return python


def run_both(tmp_path: Path, fmu_dir: Path):
    ssp = tmp_path / "case2.ssp"
    args = ["--case", "2", "--controller", "ndob", "--t-end", str(STOP), "--fmu-dir", str(fmu_dir)]
    subprocess.run([str(TELEOP), "export-ssp", *args, "--out", str(ssp)], check=True, capture_output=True)
    subprocess.run([str(TELEOP), "run", *args, "--coupling", "jacobi", "--out", str(tmp_path / "ref"),
                    "--no-plot"], check=True, capture_output=True)
    proc = subprocess.run([cofmupy_python(), "-I", str(RUNNER), str(ssp), str(STEP), str(STOP),
                           str(tmp_path / "cofmupy.csv")], capture_output=True, text=True, timeout=600)
    return proc, read_results(tmp_path / "ref" / "results.csv")


def test_cofmupy_runs_case2_of_the_fmi3_builds_and_differs_only_by_its_start(tmp_path):
    """CoFmuPy starts every input at 0 (no initialisation of the connections): the first steps
    differ (largest on tau_m, 1.3e-2 of its peak at the fourth step), then the runs agree to
    round-off."""
    proc, ref = run_both(tmp_path, ROOT / "build" / "fmus3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    mine = read_results(tmp_path / "cofmupy.csv")
    assert np.array_equal(mine["time"], ref["time"])
    late = ref["time"] >= SETTLED
    start, settled = {}, {}
    for column in ("master.q", "slave.q", "operator.f", "environment.f", "controller.tau_m", "controller.tau_s"):
        scale = np.max(np.abs(ref[column]))
        difference = np.abs(mine[column] - ref[column]) / scale
        start[column], settled[column] = difference.max(), difference[late].max()
    print("CoFmuPy 1.0.0, Case II (FMI 3.0): largest relative difference "
          + ", ".join(f"{c} {start[c]:.1e} ({settled[c]:.1e} from {SETTLED} s)" for c in start))
    assert max(start.values()) > 1e-3                # the zero start is seen ...
    assert max(settled.values()) <= 1e-9, settled    # ... and forgotten


def test_cofmupy_cannot_set_the_fmi2_builds_integer_parameters(tmp_path):
    """CoFmuPy 1.0.0's FMI 2.0 handler sets every variable with fmi2SetReal, also an Integer
    (Fmu2Handler._set_variable): the loader refuses that (fmi2Error, the variable named) and
    CoFmuPy stops. A finding about CoFmuPy; its FMI 3.0 handler sets each type with its own
    function (above)."""
    proc, _ = run_both(tmp_path, ROOT / "build" / "fmus")
    assert proc.returncode != 0
    assert "fmi2SetReal: d_profile (value reference 10) is not a real variable" in proc.stdout + proc.stderr

"""Every FMU of both builds under random FMI call sequences (tests/fmi_fuzz.py): no signal, no
hang, no OK answer followed by non-finite outputs. A bounded, seeded run here; `make fuzz` runs
the full one. Each sequence runs in a child forked from a process with the FMU instantiated.
And the instantiations that crashed hosts before the native loader stood in front of pythonfmu
and pythonfmu3 (tests/hosts/instantiate_cases.py), as regression tests."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import FMU_DIR, FMU_NAMES, ROOT

FUZZER = Path(__file__).with_name("fmi_fuzz.py")
FMU3_DIR = ROOT / "build" / "fmus3"
SEQUENCES = 16         # per FMU and build: 19 FMUs x 2 builds x 16 = 608 sequences


@pytest.mark.parametrize("folder", [FMU_DIR, FMU3_DIR], ids=["fmi2", "fmi3"])
def test_random_call_sequences_never_crash_hang_or_answer_ok_with_nonsense(folder, tmp_path):
    fmus = [str(folder / f"{name}.fmu") for name in FMU_NAMES]
    missing = [f for f in fmus if not Path(f).is_file()]
    assert not missing, f"{missing}: `make test` builds the FMUs first"
    proc = subprocess.run([sys.executable, "-I", str(FUZZER), *fmus, "--sequences", str(SEQUENCES), "--seed", "7",
                           "--timeout", "20", "--json", str(tmp_path / "verdicts.json")],
                          capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert proc.stdout.count(f"clean {SEQUENCES}") == len(fmus), proc.stdout


def test_the_fuzzer_finds_a_crash_a_hang_and_nonsense(tmp_path):
    """The fuzzer itself: an FMU-like target that crashes, hangs or answers nonsense on its step
    is judged so (a check that could not fail would prove nothing)."""
    sys.path.insert(0, str(FUZZER.parent))
    import fmi_fuzz

    class Fake:
        def __init__(self, behaviour):
            self.behaviour = behaviour

        def __getattr__(self, name):
            return lambda *args, **kwargs: None

        def doStep(self, **kwargs):
            import os
            import signal
            import time
            if self.behaviour == "crash":
                os.kill(os.getpid(), signal.SIGSEGV)
            if self.behaviour == "hang":
                time.sleep(60)

        def getReal(self, vrs):
            return [float("nan")] * len(vrs) if self.behaviour == "nonsense" else [0.0] * len(vrs)

    class FakeTarget(fmi_fuzz.Target):
        def __init__(self, behaviour):
            self.path, self.fmi, self.behaviour = f"{behaviour}.fmu", 2, behaviour
            self.reals, self.outputs, self.inputs = [0, 1], [1], [0]

        def instantiate(self):
            return Fake(self.behaviour)

    for behaviour in ("crash", "hang", "nonsense"):
        verdicts = fmi_fuzz.fuzz(FakeTarget(behaviour), sequences=4, seed=3, timeout=1.0)
        assert {v["verdict"] for v in verdicts} <= {behaviour, "clean"}, verdicts
        assert any(v["verdict"] == behaviour for v in verdicts), verdicts


REFUSED = {   # case -> what the refusal's message says
    "missing folder": "is not a folder", "relative path": "", "very long path": "",
    "literal %20": "which pythonfmu would rewrite", "binaries folder": "is not the resources folder",
    "another FMU's resources": "belong to another FMU", "wrong token": "does not match this FMU's",
    "empty token": "does not match this FMU's", "NULL token": "does not match this FMU's",
    "another FMU's token": "does not match this FMU's",
}


@pytest.mark.parametrize("folder", [FMU_DIR, FMU3_DIR], ids=["fmi2", "fmi3"])
@pytest.mark.parametrize("name", ["MasterPlant", "ControllerTDPALocal"])
def test_bad_instantiations_are_refused_with_a_message_and_never_crash(folder, name, tmp_path):
    """A bad resource location (missing, relative, too long, a literal %20, binaries/, another
    FMU's), a wrong, empty, NULL or foreign GUID / instantiation token: NULL and a message. A NULL
    logger, and five instances made at once from five threads: instances that step."""
    proc = subprocess.run([sys.executable, "-I", str(FUZZER.with_name("hosts") / "instantiate_cases.py"),
                           str(folder / f"{name}.fmu"), str(folder / "Channel.fmu")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    cases = {r["case"]: r for r in map(json.loads, proc.stdout.splitlines())}
    assert set(cases) == {*REFUSED, "valid", "NULL logger", "five threads"}
    assert all(r["signal"] is None for r in cases.values()), [r for r in cases.values() if r["signal"]]
    for case in ("valid", "NULL logger", "five threads"):
        assert cases[case]["instance"] and cases[case]["stepped"], cases[case]
    for case, words in REFUSED.items():
        record = cases[case]
        assert record["instance"] is False and record["log"], record
        assert words in record["log"][-1], record

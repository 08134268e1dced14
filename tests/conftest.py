"""Shared fixtures: paths, and FMU runs in clean subprocesses.

FMUs built with pythonfmu load into this interpreter and bring their own copies of `plant`
and `controllers`; comparing an FMU with the pure model in the same process could silently
run the project's copy. Tests that compare FMUs with the models run them through
fmu_harness.py in a separate `python -I` process with its working folder outside the repo.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import pickle
import re
import subprocess
import sys
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import pytest

from fmus.build import targets
from plant.profiles import PROFILE_KINDS

ROOT = Path(__file__).resolve().parent.parent
FMU_DIR = ROOT / "build" / "fmus"
# every FMU `make fmus` builds: the plant side and one per part of each law in the registry
FMU_NAMES = tuple(t.name for t in targets(ROOT / "build" / "fmu_scripts"))
# the value of each profile kind in the FMUs' Enumeration ProfileKind: hosts such as fmpy and the C
# host set the number (teleop's system files name the kind)
PROFILE = {name: value for value, name in enumerate(PROFILE_KINDS, 1)}
HARNESS = Path(__file__).with_name("fmu_harness.py")


def fmu_path(name: str) -> Path:
    path = FMU_DIR / f"{name}.fmu"
    if not path.is_file():
        pytest.fail(f"{path} is missing: `make test` builds the FMUs first")
    return path


@pytest.fixture
def run_fmu(tmp_path):
    """run_fmu(name, stop, step, start_values, inputs, python=sys.executable) -> result dict."""
    def run(name, stop, step, start_values=None, inputs=None, python=sys.executable):
        spec = {"fmu": str(fmu_path(name)), "stop": stop, "step": step,
                "start_values": start_values or {}, "inputs": inputs or {}}
        spec_file, result_file = tmp_path / f"{name}_spec.json", tmp_path / f"{name}_result.json"
        spec_file.write_text(json.dumps(spec))
        proc = subprocess.run([python, "-I", str(HARNESS), str(spec_file), str(result_file)],
                              cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return json.loads(result_file.read_text())
    return run


@pytest.fixture(scope="session")
def shared_dir(tmp_path_factory) -> Path:
    """A folder every worker of this pytest session sees (pytest-xdist: the parent of the
    workers' base folders), for results computed once per session."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder = root / "shared"
    folder.mkdir(exist_ok=True)
    return folder


@contextmanager
def _locked(path: Path):
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def once(shared_dir):
    """once(name, compute) -> compute(), computed by one worker of the session and read back
    (pickled) by the others; `name` must say everything the value depends on."""
    def get(name: str, compute):
        path = shared_dir / f"once-{hashlib.sha256(name.encode()).hexdigest()[:16]}"
        with _locked(path.with_suffix(".lock")):
            if not path.exists():
                path.write_bytes(pickle.dumps(compute()))
        return pickle.loads(path.read_bytes())
    return get


@pytest.fixture(scope="session")
def built_fmu(shared_dir):
    """built_fmu(tool, script_text) -> the FMU `tool build` (pythonfmu or pythonfmu3) makes of
    the script, built once per session; the script's class names the FMU."""
    def build(tool: str, text: str) -> Path:
        folder = shared_dir / f"fmu-{tool}-{hashlib.sha256(text.encode()).hexdigest()[:16]}"
        with _locked(folder.with_suffix(".lock")):
            built = sorted(folder.glob("*.fmu")) if folder.is_dir() else []
            if not built:
                folder.mkdir(exist_ok=True)
                # pythonfmu names the FMU's module after the script: one name per FMU
                model = re.search(r"^class (\w+)\(", text, re.M).group(1)
                script = folder / f"{model.lower()}_script.py"
                script.write_text(text)
                proc = subprocess.run([sys.executable, "-m", tool, "build", "-f", str(script), "-d", str(folder)],
                                      capture_output=True, text=True, cwd=folder, timeout=300,
                                      env=dict(os.environ, PYTHONDONTWRITEBYTECODE="1"))
                assert proc.returncode == 0, proc.stdout + proc.stderr
                built = sorted(folder.glob("*.fmu"))
        assert len(built) == 1, built
        return built[0]
    return build


@pytest.fixture(scope="session")
def paper_runs(shared_dir):
    """paper_runs(jobs) -> {job.key: reply of studies.runs.execute}: each co-simulation once per
    session, whichever worker asks first; the others wait for it. A job is computed by the
    first test that needs it, and a test asking for several computes the missing ones in
    parallel (two processes) while the rest are computed elsewhere."""
    from studies.runs import run_all
    out = shared_dir / "runs"
    out.mkdir(exist_ok=True)

    def file(job, suffix):   # a job's key names its run folder; the whole job names its result
        return out / f"{job.key}-{hashlib.sha256(repr(job).encode()).hexdigest()[:12]}{suffix}"

    def load(job):
        return pickle.loads(file(job, ".pickle").read_bytes())

    def get(jobs):
        replies, mine = {}, []
        with _held_locks([file(j, ".lock") for j in jobs]) as held:
            mine = [j for j in jobs if file(j, ".lock") in held]
            todo = [j for j in mine if not file(j, ".pickle").exists()]
            if todo:
                done = run_all(todo, out, workers=min(2, len(todo)), progress=False)
                for job in todo:
                    file(job, ".pickle").write_bytes(pickle.dumps(done[job.key]))
            replies.update({j.key: load(j) for j in mine})
        for job in jobs:
            if job not in mine:
                with _locked(file(job, ".lock")):
                    if not file(job, ".pickle").exists():
                        reply = run_all([job], out, workers=1, progress=False)[job.key]
                        file(job, ".pickle").write_bytes(pickle.dumps(reply))
                replies[job.key] = load(job)
        return replies

    return get


def every_step(job):
    """A studies.runs.Job recorded at every step (the paper's main runs: tests/test_paper.py
    judges them decimated, tests/test_cosim.py checks them at every step), its series kept in
    memory (no results.csv of 100001 rows to write and read back: tests/test_results.py checks
    the file)."""
    return replace(job, record_every=1, files=False)


@contextmanager
def _held_locks(paths: list[Path]):
    """The lock files of `paths` this process got without waiting (held inside the block)."""
    handles, held = [], set()
    try:
        for path in paths:
            handle = open(path, "a")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.close()
                continue
            handles.append(handle)
            held.add(path)
        yield held
    finally:
        for handle in handles:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()


@pytest.fixture(autouse=True)
def _keep_project_modules():
    """An in-process FMU replaces sys.modules' plant/controllers with its bundled copies
    (fmus/fmisupport/bootstrap.py); put the project's back after each test."""
    saved = {k: m for k, m in sys.modules.items() if k.split(".")[0] in ("plant", "controllers", "network", "fmisupport")}
    path = list(sys.path)
    yield
    for k in [k for k in sys.modules if k.split(".")[0] in ("plant", "controllers", "network", "fmisupport")]:
        del sys.modules[k]
    sys.modules.update(saved)
    sys.path[:] = path


# pytest-xdist hands the tests out in collection order: the longest ones first, so that the
# workers do not end the session waiting on one of them (`--durations` names them)
LONGEST_FIRST = ("tests/test_frontier.py", "tests/test_fresh_environment.py", "tests/test_cosim.py",
                 "tests/test_sweep.py", "tests/test_hybrid.py", "tests/test_stability.py", "tests/test_interop.py")


def pytest_collection_modifyitems(config, items):
    def rank(item):
        path = item.nodeid.split("::")[0]
        return LONGEST_FIRST.index(path) if path in LONGEST_FIRST else len(LONGEST_FIRST)
    items.sort(key=rank)

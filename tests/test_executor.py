"""The studies' worker pool (studies.sweep.Executor): never more processes than --workers, the
tasks of a dead worker run again, and no worker outlives the process that started it."""
from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from conftest import ROOT
from studies.sweep import Executor


def pid_of_worker(_: int) -> int:
    time.sleep(0.02)
    return os.getpid()


def dies_once(marker: str) -> str:
    """Kills its worker the first time it runs (the marker file says it already did)."""
    if not os.path.exists(marker):
        open(marker, "w").close()
        os.kill(os.getpid(), signal.SIGKILL)
    return "second try"


def always_dies(_: int) -> None:
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.parametrize("workers", [1, 2])
def test_the_pool_never_holds_more_processes_than_workers(monkeypatch, workers):
    """Twelve tasks with a pool retired every 2 tasks per worker: several pools in turn, never two
    at once."""
    monkeypatch.setattr(Executor, "POOL_TASKS", 2)
    executor = Executor(workers)
    seen, most = set(), 0
    try:
        for _, future in executor.imap(pid_of_worker, [(i,) for i in range(12)]):
            seen.add(future.result())
            most = max(most, len(multiprocessing.active_children()))
    finally:
        executor.close()
    assert most <= workers
    assert len(seen) > workers          # the pools were replaced (so the bound was put to the test)


def test_a_task_whose_worker_died_runs_again_and_a_second_death_is_its_failure(tmp_path):
    executor = Executor(2)
    try:
        results = dict(executor.imap(dies_once, [(str(tmp_path / "marker"),)]))
        assert results[0].result() == "second try"
        results = dict(executor.imap(always_dies, [(0,)]))
        with pytest.raises(BrokenProcessPool):
            results[0].result()
        # and the executor still works afterwards
        assert dict(executor.imap(pid_of_worker, [(0,)]))[0].result() > 0
    finally:
        executor.close()


def test_workers_exit_when_the_process_that_started_them_is_killed(tmp_path):
    script = textwrap.dedent("""
        import multiprocessing, sys, time
        sys.path[:0] = [sys.argv[1]]
        from studies.sweep import Executor
        executor = Executor(2)
        futures = [executor.submit(time.sleep, 60) for _ in range(2)]
        time.sleep(3)
        print(" ".join(str(p.pid) for p in multiprocessing.active_children()), flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script, str(ROOT)], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in pids)
    finally:
        proc.kill()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().split(") ")[1][0] != "Z"     # a zombie has exited
    except FileNotFoundError:
        return False

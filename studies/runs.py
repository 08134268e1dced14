"""Batches of co-simulation runs in parallel worker processes.

Each run is a co-simulation of the FMUs through the orchestrator, in a worker process of
studies.sweep.Executor (never in this one: pythonfmu FMUs share one interpreter per process).
A run writes its folder (results.csv decimated to `record_every`, summary.json) and returns
the summary and the series the studies need.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

SERIES = ("time", "master.x", "slave.x", "operator.f", "environment.f", "e_P", "e_F", "minus_beta_f_e")


@dataclass(frozen=True)
class Job:
    key: str                      # unique name, also the run folder
    case: int
    controller: str
    step: float
    sets: tuple[str, ...] = ()
    record_every: int = 1
    reference: bool = False       # also solve the continuous-time reference on the recorded grid
    literal_slave_coriolis: bool = False
    t_end: float | None = None
    extra: dict = field(default_factory=dict)
    files: bool = True            # write the run folder (results.csv, summary.json); else memory only


def execute(job: Job, out: str) -> dict:
    """Worker: one co-simulation (and its reference). Returns plain data only."""
    from orchestrator.run import Simulation
    from studies.system import case_constants, configure

    system = configure(case=job.case, controller=job.controller, step=job.step, sets=job.sets,
                       record_every=job.record_every, t_end=job.t_end)
    wants_reference = job.reference or job.literal_slave_coriolis
    if wants_reference:
        # the pure models before the FMUs load: an FMU puts its own bundled copies of plant/ and
        # controllers/ in sys.modules (fmus/fmisupport/bootstrap.py)
        from reference import continuous, models
        teleop, breakpoints = models.teleop(system), case_constants(job.case).breakpoints
    # the series from memory, decimated as results.csv is (whose %.17g text reads back to the
    # same doubles): no file to write and read again when the run folder is not wanted
    run = Simulation(system, Path(out) / job.key if job.files else None, progress=False, plot=False, keep=SERIES)
    if run.refused is not None:
        raise run.abandon()
    run.advance(system.stop_time)
    series = {name: values[::job.record_every] for name, values in run.series().items()}
    result = run.finish()
    reply = {"job": job, "summary": result.summary, "status": result.status, "series": series}
    if wants_reference:
        reply["beta"] = teleop.beta
        ref = continuous.simulate(teleop, series["time"], breakpoints=breakpoints,
                                  literal_slave_coriolis=job.literal_slave_coriolis, torques=False)
        reply["reference"] = {"time": ref[:, 0], "master.x": ref[:, 1], "slave.x": ref[:, 2], "operator.f": ref[:, 3],
                              "environment.f": ref[:, 4], "e_P": ref[:, 7], "e_F": ref[:, 8]}
    return reply


def run_tasks(fn, tasks: list[tuple], workers: int | None = None, progress: bool = True,
              desc: str = "co-simulations") -> list[dict]:
    """fn(*task) for every task, in worker processes: the results in the order of the tasks. A
    failing task gives {"status": "failed", "error": ...} and does not stop the others."""
    from studies.sweep import Executor
    results: list[dict | None] = [None] * len(tasks)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), unit="run", desc=desc)
    executor = Executor(workers)
    try:
        for i, future in executor.imap(fn, tasks):
            try:
                results[i] = future.result()
            except Exception as err:  # recorded, reported, never silent
                results[i] = {"status": "failed", "error": f"{type(err).__name__}: {err}"}
            if bar is not None:
                bar.update(1)
    finally:
        executor.close()
        if bar is not None:
            bar.close()
    return results


def run_all(jobs: list[Job], out: Path, workers: int | None = None, progress: bool = True) -> dict[str, dict]:
    """Run every job; a failing job is recorded with its error and does not stop the others."""
    done = run_tasks(execute, [(job, str(out)) for job in jobs], workers, progress)
    return {job.key: {"job": job, **reply} for job, reply in zip(jobs, done)}

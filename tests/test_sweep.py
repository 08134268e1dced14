"""Sweeps: the grid, points.csv, resuming without recomputing, failing points, determinism,
boundaries by bisection, transparency identification, and the Dask backend on loopback."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from orchestrator.system import InvalidSystem
from studies.boundaries import bisect, find_all
from studies import sweep
from studies.transparency import JND
from studies.sweep import COLUMNS, Point, grid, run_sweep

REQUIRED = ("case", "controller", "step", "controller_step", "delay_fwd", "delay_bwd", "coupling", "stable",
            "diverged", "rms_eP", "rms_eF", "max_abs_eP", "max_abs_eF")


@pytest.fixture(scope="module")
def dask_scheduler():
    from distributed import LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        yield cluster.scheduler_address


@pytest.fixture(params=["local", "dask"])
def backend(request):
    """The same tests run on the local process pool and on a Dask cluster on loopback."""
    if request.param == "local":
        return {"workers": 2, "scheduler": None}
    return {"workers": None, "scheduler": request.getfixturevalue("dask_scheduler")}


def rows_of(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def test_grid_is_the_product_and_symmetric_delays_pair_up():
    pts = grid(case=(1, 2), controller=("ndob", "occ"), step=(1e-3, 5e-4), delay=(0.0, 2e-3))
    assert len(pts) == 16 and all(p.delay_fwd == p.delay_bwd for p in pts)
    pts = grid(case=(1,), controller=("ndob",), delay_fwd=(0.0, 1e-3), delay_bwd=(0.0, 2e-3, 3e-3))
    assert {(p.delay_fwd, p.delay_bwd) for p in pts} == {(f, b) for f in (0.0, 1e-3) for b in (0.0, 2e-3, 3e-3)}
    assert len({p.key for p in pts}) == len(pts)


def test_sweep_writes_rows_resumes_and_refuses_points_that_can_never_run(tmp_path, backend):
    out = tmp_path / "sweep"
    good = [Point(1, "ndob"), Point(1, "mssmc", delay_fwd=1e-3, delay_bwd=1e-3)]
    # not a whole number of 1 ms steps: refused before any run, nothing written
    with pytest.raises(InvalidSystem, match="delay 0.0015 s on .* nearest valid: 0.001 or 0.002"):
        run_sweep(good + [Point(1, "ndob", delay_fwd=1.5e-3)], out, progress=False, **backend)
    assert not (out / "points.csv").exists()
    # a start value the model refuses when it initialises: the others run and are cached, it is not
    with pytest.raises(InvalidSystem, match=r"case 1 wave .* controller.b=0: controller refused to start "
                                            r"\(exitInitializationMode\): invalid parameter: b = 0.0"):
        run_sweep(good + [Point(1, "wave", sets=("controller.b=0",))], out, progress=False, **backend)
    rows = rows_of(out / "points.csv")
    assert len(rows) == 2 and set(REQUIRED) <= set(rows[0]) and list(rows[0]) == list(COLUMNS)
    assert all(r["stable"] == "True" and r["status"] == "completed" for r in rows)
    first = rows_of(out / "points.csv")
    # interrupted and re-run: nothing that finished is recomputed (the file is only appended to)
    more = good + [Point(1, "occ", )]
    rows = run_sweep(more, out, progress=False, **backend)
    again = rows_of(out / "points.csv")
    assert again[:2] == first and len(again) == 3
    assert json.loads((out / "points.json").read_text())[2]["controller"] == "occ"


def test_identical_inputs_give_identical_rows(tmp_path):
    """Two pools give the same row (dask gives the local rows: the backend test below)."""
    p = [Point(2, "dc", t_end=12.0, delay_fwd=2e-3, delay_bwd=2e-3)]
    a = run_sweep(p, tmp_path / "a", workers=2, progress=False)[0]
    b = run_sweep(p, tmp_path / "b", workers=1, progress=False)[0]
    assert {k: v for k, v in a.items() if k != "wall_time_s"} == {k: v for k, v in b.items() if k != "wall_time_s"}


def test_bisection_finds_the_crossing_with_few_evaluations():
    calls = []

    def stable_below_17(n):
        calls.append(n)
        return n < 17

    assert bisect(stable_below_17, 0, 50) == (16, 17, len(calls))
    assert len(calls) <= 2 + 6
    assert bisect(lambda n: True, 0, 10)[:2] == (10, None)     # still stable at the top
    assert bisect(lambda n: False, 1, 10)[:2] == (None, 1)     # unstable at once


def test_delay_boundaries_on_the_real_loop_bracket_a_stable_and_an_unstable_point(tmp_path, backend):
    found = find_all((1,), ("ndob",), tmp_path / "b", step=1e-3, top=0.02, kinds=("delay", "delay_fwd"), **backend)
    by_kind = {b.kind: b for b in found}
    sym, fwd = by_kind["delay"], by_kind["delay_fwd"]
    assert sym.largest_stable is not None and sym.smallest_unstable == pytest.approx(sym.largest_stable + 1e-3)
    # one-way delay in one direction only tolerates about the round trip of the symmetric one
    assert fwd.largest_stable >= 1.5 * sym.largest_stable
    rows = {(float(r["delay_fwd"]), float(r["delay_bwd"])): r for r in rows_of(tmp_path / "b" / "points.csv")}
    assert rows[(sym.largest_stable, sym.largest_stable)]["stable"] == "True"
    assert rows[(sym.smallest_unstable, sym.smallest_unstable)]["stable"] == "False"


def test_transparency_of_the_proposed_controller_without_delay_is_near_ideal(tmp_path, backend):
    rows = run_sweep([Point(2, "ndob", excite=True), Point(2, "ndob", excite=True, delay_fwd=2e-3, delay_bwd=2e-3)],
                     tmp_path / "t", progress=False, **backend)
    by_delay = {float(r["delay_fwd"]): r for r in rows}
    assert all(r["stable"] == "True" for r in rows)
    spectra = np.load(tmp_path / "t" / "spectra" / f"{by_delay[0.0]['key']}.npz")
    assert np.all(spectra["coherence_vm"] > 0.99) and np.all(spectra["coherence_fh"] > 0.99)
    # e_P, e_F -> 0 makes Z_t = (beta/alpha) Z_e: within 5 % over the band
    assert np.max(np.abs(np.abs(spectra["ratio"]) - 1)) < 0.05
    # the magnitude-only score is the band mean of |log10 |ratio||, and the phase is near 0 too
    assert float(by_delay[0.0]["transparency_error_magnitude"]) == pytest.approx(
        np.mean(np.abs(np.log10(np.abs(spectra["ratio"])))))
    # the scalar error scores magnitude and phase together: the band mean of |ln ratio|
    assert float(by_delay[0.0]["transparency_error"]) == pytest.approx(np.mean(np.abs(np.log(spectra["ratio"]))))
    assert np.max(np.abs(np.angle(spectra["ratio"], deg=True))) < 5
    # what is felt: the ideal's stiffness and damping, no mass, below the JND everywhere in the band
    ideal = by_delay[0.0]
    assert abs(float(ideal["felt_K_ratio"]) - 1) < 0.05 and abs(float(ideal["felt_B_ratio"]) - 1) < 0.05
    assert abs(float(ideal["felt_m"])) < 0.1
    assert float(ideal["perceptual_error"]) == pytest.approx(np.max(np.abs(spectra["ratio"] - 1)))
    assert float(ideal["perceptual_error"]) < JND


def test_sweep_command_line(tmp_path):
    out = tmp_path / "cli"
    proc = subprocess.run([sys.executable, "-m", "studies", "sweep", "--case", "1", "--controller", "ndob,occ",
                           "--delay", "0,0.02", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rows = rows_of(out / "points.csv")
    assert len(rows) == 4 and sorted(r["stable"] for r in rows) == ["False", "False", "True", "True"]
    bad = subprocess.run([sys.executable, "-m", "studies", "sweep", "--case", "3", "--out", str(out)],
                         capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 3 and "case = 3: expected 1 or 2" in bad.stderr


def test_dask_backend_gives_the_same_rows_as_the_local_one(tmp_path, dask_scheduler):
    points = [Point(1, "ndob"), Point(1, "occ", delay_fwd=5e-3, delay_bwd=5e-3), Point(1, "ndob", delay_fwd=3e-3)]
    local = run_sweep(points, tmp_path / "local", workers=2, progress=False)
    remote = run_sweep(points, tmp_path / "dask", scheduler=dask_scheduler, progress=False)

    def comparable(rows):
        return sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in rows), key=lambda r: r["key"])

    assert comparable(local) == comparable(remote)
    assert {r["status"] for r in remote} == {"completed"} and {r["stable"] for r in remote} == {"True", "False"}


def test_study_document_covers_every_case_and_controller():
    text = (ROOT / "docs" / "STUDY.md").read_text()
    for case in (1, 2):
        for ctrl in ("ndob", "occ", "dc", "mssmc"):
            assert f"| {case} | {ctrl} |" in text
    for name in ("boundaries.png", "heatmap_case1.png", "heatmap_case2.png", "bode_case1.png", "bode_case2.png"):
        assert (ROOT / "docs" / "figures" / name).stat().st_size > 10_000


def test_a_new_version_of_the_verdict_makes_a_cached_point_run_again(monkeypatch):
    point = Point(1, "ndob")
    before = point.key
    monkeypatch.setattr(sweep, "VERDICT_VERSION", sweep.VERDICT_VERSION + 1)
    assert point.key != before


def test_fmus_built_from_other_sources_make_a_cached_point_run_again(tmp_path):
    """The key follows the FMUs' build stamps (fmus/build.py rewrites a stamp when the sources
    bundled into that FMU change), and only them."""
    (tmp_path / ".ControllerTDPALocal.stamp").write_text("a" * 64)
    (tmp_path / "notes.txt").write_text("not a stamp")
    first = Point(2, "tdpa", fmus=sweep.fmus_version(tmp_path))
    (tmp_path / "notes.txt").write_text("changed")
    assert Point(2, "tdpa", fmus=sweep.fmus_version(tmp_path)).key == first.key
    (tmp_path / ".ControllerTDPALocal.stamp").write_text("b" * 64)
    again = Point(2, "tdpa", fmus=sweep.fmus_version(tmp_path))
    assert again.key != first.key and again == first        # the same settings, other models
    assert Point(2, "tdpa").fmus == sweep.fmus_version()    # by default the FMUs the sweep runs


def test_one_sweep_per_output_folder_at_a_time(tmp_path):
    """A second store on a folder in use is refused (no duplicate rows from two sweeps); the
    lock goes with close(), and with the process that held it."""
    from studies.sweep import OutputInUse, PointStore
    first = PointStore(tmp_path)
    with pytest.raises(OutputInUse, match="is in use by another sweep"):
        PointStore(tmp_path)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[1]); "
                               "from studies.sweep import PointStore; store = PointStore(sys.argv[2]); print(flush=True); "
                               "time.sleep(60)", str(ROOT), str(tmp_path / "other")], stdout=subprocess.PIPE, text=True)
    try:
        holder.stdout.readline()
        proc = subprocess.run([sys.executable, "-m", "studies", "sweep", "--case", "1", "--controller", "ndob",
                               "--out", tmp_path / "other", "--no-progress"], capture_output=True, text=True,
                              cwd=ROOT, timeout=120)
        assert proc.returncode == 2 and "is in use by another sweep" in proc.stderr, proc.stderr
    finally:
        holder.kill()
        holder.wait()
    first.close()
    PointStore(tmp_path).close()
    PointStore(tmp_path / "other").close()     # its holder died: the lock went with it


def test_a_points_file_with_other_columns_is_rewritten_with_these(tmp_path):
    """A folder from a version with fewer columns: its rows are kept and the new rows line up
    with the header (appended under the old header, every cell after the new column would shift)."""
    from studies.sweep import PointStore
    old = [c for c in COLUMNS if c != "pc_share"]
    with open(tmp_path / "points.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=old)
        writer.writeheader()
        writer.writerow({**{c: "" for c in old}, "case": "1", "controller": "ndob", "status": "completed", "key": "a"})
    store = PointStore(tmp_path)
    store.add({"case": 2, "controller": "tdpa", "pc_share": 0.25, "status": "completed", "key": "b"})
    rows = {r["key"]: r for r in store.close()}
    assert list(rows["b"]) == list(COLUMNS)
    assert rows["a"]["controller"] == "ndob" and rows["a"]["status"] == "completed" and rows["a"]["pc_share"] == ""
    assert rows["b"]["pc_share"] == "0.25" and rows["b"]["status"] == "completed"


def test_the_passivity_share_is_small_where_tdpa_s_port_damping_covers_the_delay_and_large_where_not():
    """tdpa in Case II (controllers/tdpa.py): with b_c = 10 N s/m its passivity controllers are
    idle once the motion repeats at 10 ms, and act on most samples at 100 ms (docs/MODEL.md 4.7:
    the damping that would keep them idle there is 750 N s/m). Counted on the reference loop's
    outputs over 12 s, as the sweep counts them on the co-simulation's (measured: 5.0 % and 94.5 %)."""
    from reference.loop import Loop
    from studies.sweep import passivity_share
    from studies.system import configure
    names = ("controller.pc_force", "controller_remote.pc_velocity")
    share = {}
    for d in (0.01, 0.1):
        run = Loop(configure(case=2, controller="tdpa", t_end=12.0, delay_fwd=d, delay_bwd=d)).simulate()
        share[d] = passivity_share(run, names, 12.0)
    assert share[0.01] < 0.10 < 0.5 < share[0.1]

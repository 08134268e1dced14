"""The hybrid matrix identified by co-simulation (studies/hybrid.py): it predicts what the
operator feels with another environment, it agrees with the linearised loop's, an ideal law has
the ideal structure, and `teleop transparency` writes its report (docs only when asked)."""
from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from studies.hybrid import experiment, identify_point, linearised_hybrid
from studies.transparency import hybrid_difference, identify, transmitted


@pytest.fixture
def pf_pd_delayed(once):
    """pf-pd in Case I behind 100 ms each way: its two excited runs and its identified point."""
    def compute():
        runs = [experiment(1, "pf-pd", 0.1, side) for side in ("operator", "environment")]
        return runs, identify_point(*runs)
    return once("hybrid pf-pd case 1 100 ms", compute)


@pytest.fixture
def ndob_report(once, shared_dir):
    """`teleop transparency` on Case I's ndob at 0 ms, run once: its output folder."""
    out = shared_dir / "transparency-case1-ndob"

    def compute():
        proc = subprocess.run([sys.executable, "-m", "studies", "transparency", "--cases", "1", "--controllers",
                               "ndob", "--delays", "0", "--out", out, "--no-progress", "--workers", "2"],
                              capture_output=True, text=True, cwd=ROOT, timeout=600)
        return proc.returncode, proc.stderr
    code, stderr = once("teleop transparency case 1 ndob 0 ms", compute)
    assert code == 0, stderr
    return out


def test_the_hybrid_matrix_predicts_what_another_environment_feels(pf_pd_delayed):
    """H from two runs with Case I's environment (k_e = 100 N/m) predicts Z_t with k_e = 400 N/m,
    identified from a third run, behind 100 ms each way. pf-pd is linear about its operating point
    but the robots are not: the stiffer spring moves the slave's operating point. Tolerance 2e-3
    (measured 3e-4), against a change of Z_t itself of more than 10 %."""
    _, point = pf_pd_delayed
    assert point["h"]["coherence"] > 0.999
    stiffer = experiment(1, "pf-pd", 0.1, "operator", ("environment.k=400",))
    env, ctrl = stiffer["start"]["environment"], stiffer["start"]["controller"]
    assert env["k"] == 400.0
    direct = identify(stiffer["series"], stiffer["start"]["operator"], env["b"], env["k"], ctrl["alpha"],
                      ctrl["beta"])["z_t"]
    w = point["h"]["omega"]
    predicted = transmitted(point["h"], env["b"] + env["k"] / (1j * w))
    assert np.max(np.abs(predicted / direct - 1)) < 2e-3
    assert np.max(np.abs(point["felt"]["z_t"] / direct - 1)) > 0.1


def _identified_h(csv_path) -> dict:
    with open(csv_path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    h = {n: np.array([complex(float(r[f"{n}_re"]), float(r[f"{n}_im"])) for r in rows])
         for n in ("h11", "h12", "h21", "h22")}
    return {"omega": np.array([float(r["omega"]) for r in rows]), **h}


def test_the_identified_hybrid_matrix_agrees_with_the_linearised_loops(pf_pd_delayed, ndob_report):
    """The two ways to H: identified from co-simulations of the FMUs, and exactly from the
    linearised loop about the equilibrium (studies.hybrid.linearised_hybrid). They differ by what
    the linearisation leaves out: the robots' nonlinearity over the multisine's amplitude (5 N)
    and what is left of the start's transient in the identification window (coherence 0.99994,
    not 1). Tolerance 3e-3 of the largest entry, h11 and h22 scaled by |Z_ideal| (measured in
    Case I: ndob 2e-5, pf-pd 3e-4 at 0 and 100 ms, pd-damping 6e-4, occ and dc 1.5e-3; with a
    tenth of the amplitude the transient's share grows and so does the difference). Against
    getting it wrong: without the laws' f_r' input the ndob's h11 differs by a factor 2.9, with
    the sampled instead of the steps' mean velocity pf-pd's h11 by 0.5."""
    _, point = pf_pd_delayed
    ndob = _identified_h(ndob_report / "hybrid.csv")
    for controller, delay, h, z_ideal in (("pf-pd", 0.1, point["h"], point["felt"]["z_ideal"]),
                                          ("ndob", 0.0, ndob, 0.2 * (200.0 + 100.0 / (1j * ndob["omega"])))):
        exact = linearised_hybrid(1, controller, delay, h["omega"])
        assert exact["stable"]
        assert hybrid_difference(exact, h, np.abs(z_ideal)) < 3e-3, controller


def test_teleop_transparency_writes_its_report_and_leaves_docs_alone(ndob_report):
    text = (ndob_report / "TRANSPARENCY.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| ndob | 0 ms |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # the paper's law renders the ideal: K within 5 %, the scaled force reflection h12 h21 = beta/alpha = 0.2
    assert float(cells[4].split("(")[1].rstrip(")")) == pytest.approx(1.0, abs=0.05)
    assert float(cells[7]) == pytest.approx(0.2, rel=0.05)
    assert cells[8].startswith(("holds", "fails"))
    assert cells[9].startswith("differs from the identified by ") and " rad/s (min eta " in cells[9]
    assert len(_identified_h(ndob_report / "hybrid.csv")["omega"]) == 14
    for name in ("hybrid_case1.png", "zwidth_case1.png", "eta_case1.png"):
        assert (ndob_report / name).stat().st_size > 10_000
    # docs only with --docs: the repository's report (every law) is not this one-law report
    assert (ROOT / "docs" / "TRANSPARENCY.md").read_text() != text


@pytest.mark.parametrize("args, message", [
    (["--delays", "-0.1"], "'-0.1': expected a one-way delay >= 0 in s"),
    (["--controllers", "bogus"], "invalid choice: 'bogus'"),
    (["--workers", "0"], "argument --workers: '0': expected a number of worker processes >= 1"),
])
def test_teleop_transparency_refuses_bad_values_before_any_run(tmp_path, args, message):
    proc = subprocess.run([sys.executable, "-m", "studies", "transparency", "--out", tmp_path, *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "hybrid.csv").exists()

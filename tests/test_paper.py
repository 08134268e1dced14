"""The paper reproduction: every verdict of the claims table, with margins, from fresh
co-simulations at the default step; and docs/REPRODUCTION.md is true to them.

The expected verdicts are this project's findings (docs/REPRODUCTION.md explains each one that
does not reproduce). A regression that flips a verdict, or brings its deciding number close to
its threshold, fails here.
"""
from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from conftest import ROOT, every_step
from studies.claims import judge
from studies.paper import main_jobs, reference_agreement

R, N = "reproduced", "not reproduced"
EXPECTED = {  # (case, claim): (verdict, smallest margin accepted)
    (1, "all four controllers drive e_P to zero"): (R, 100),
    # fragile by nature: ndob settles 6 % before DC/OCC in the 1e-4 m band
    (1, "the proposed controller's e_P converges fastest"): (R, 1.03),
    (1, "OCC's e_F converges only to a bounded region (not to zero)"): (N, 5),
    (1, "DC, MSSMC and the proposed controller drive e_F to zero"): (R, 5),
    (1, "the proposed controller's e_F converges fastest"): (R, 3),
    (1, "MSSMC's e_F converges faster than DC's"): (R, 1.5),
    (2, "OCC's e_P diverges"): (N, 3),
    (2, "OCC's e_F diverges"): (N, 3),
    (2, "DC and MSSMC keep e_P bounded"): (R, 2),
    (2, "the proposed controller drives e_P to zero for t <= 2"): (R, 100),
    (2, "the proposed controller drives e_P to zero for t > 4.5"): (R, 100),
    (2, "the proposed controller keeps e_P bounded for 2 < t <= 4.5"): (R, 50),
    (2, "DC's and MSSMC's e_F do not reach zero"): (R, 10),
    (2, "the proposed controller's e_F goes to zero for t > 4.5"): (R, 100),
    (2, "the proposed controller's e_F stays bounded during the sinusoidal disturbance (2 < t <= 4.5)"): (R, 10),
}


def decimated(reply: dict, every: int) -> dict:
    """A reply recorded at every step as the same job recorded every `every` steps would be
    (the recorder writes rows k = 0, every, 2 every, ...; the reference's solver steps do not
    depend on the times it is asked for)."""
    return {**reply, "job": replace(reply["job"], record_every=every),
            "series": {k: np.asarray(v)[::every] for k, v in reply["series"].items()},
            "reference": {k: np.asarray(v)[::every] for k, v in reply["reference"].items()}}


@pytest.fixture(scope="module")
def main_runs(paper_runs):
    jobs = main_jobs(1e-4)
    results = paper_runs([every_step(j) for j in jobs])
    failed = {k: r.get("error") for k, r in results.items() if r["status"] == "failed"}
    assert not failed, failed
    return {(j.case, j.controller): decimated(results[j.key], j.record_every) for j in jobs}


@pytest.fixture(scope="module")
def verdicts(main_runs):
    return judge(main_runs)


@pytest.mark.slow
def test_every_claim_of_section_v_is_judged(verdicts):
    assert {(v.case, v.claim) for v in verdicts} == set(EXPECTED)


@pytest.mark.slow
@pytest.mark.parametrize("key", list(EXPECTED), ids=[f"case{c}: {t}" for c, t in EXPECTED])
def test_verdict_and_margin(verdicts, key):
    verdict = next(v for v in verdicts if (v.case, v.claim) == key)
    expected, margin = EXPECTED[key]
    assert verdict.verdict == expected, verdict.evidence
    assert verdict.margin >= margin, (verdict.margin, verdict.evidence)


@pytest.mark.slow
def test_cosimulation_agrees_with_the_reference_within_the_stated_tolerance(main_runs):
    for row in reference_agreement(main_runs):
        assert row["rms_e_P_rel_diff"] <= 0.02 and row["rms_e_F_rel_diff"] <= 0.02, row


@pytest.mark.slow
def test_reproduction_document_is_true_to_the_runs(verdicts):
    text = (ROOT / "docs" / "REPRODUCTION.md").read_text()
    rows = re.findall(r"^\| (\d) \| (.+?) \| \*\*(reproduced|not reproduced)\*\* \|", text, re.M)
    documented = {(int(c), claim): v for c, claim, v in rows}
    assert documented == {(v.case, v.claim): v.verdict for v in verdicts}
    for name in ("fig5_case1.png", "fig6_case2.png"):
        assert (ROOT / "docs" / "figures" / name).stat().st_size > 20_000
    n_ok = sum(v.verdict == R for v in verdicts)
    assert f"**{n_ok} of {len(verdicts)} claims reproduce**" in text

"""`teleop frontier` on a small grid: its table and findings come from the points it ran."""
from __future__ import annotations

import csv

from studies.frontier import findings, run_frontier


def test_a_small_frontier(tmp_path):
    report = run_frontier(tmp_path, workers=2, progress=False, cases=(1,), controllers=("ndob", "wave"),
                          delays=(0.0, 0.1), random=False)
    text = (tmp_path / "DELAY.md").read_text()
    rows = list(csv.DictReader(open(tmp_path / "points.csv")))
    assert len(rows) == 8                                   # 2 laws x 2 delays, each plain and excited
    table = report["table"]
    ndob_100, wave_100 = table[(1, "ndob", 0.1, False, False)], table[(1, "wave", 0.1, False, False)]
    assert ndob_100["verdict"] == "unstable" and wave_100["verdict"] == "stable"
    assert "Case 1, **ndob**: stable up to 0 ms, not at 100 ms" in text
    assert "Case 1, **wave**: stable at every delay up to 100 ms" in text
    ex = table[(1, "wave", 0.1, False, True)]
    assert f"| {float(ex['felt_m']):.3g} | {float(ex['felt_B']):.3g} ({float(ex['felt_B_ratio']):.3g}) |" in text
    # the headline: ndob is felt as the ideal at 0 ms (Case I: within 5 % in stiffness), wave is not
    ndob_0 = table[(1, "ndob", 0.0, False, True)]
    assert abs(float(ndob_0["felt_K_ratio"]) - 1) < 0.05
    assert float(ndob_0["perceptual_error"]) <= 0.15 < float(table[(1, "wave", 0.0, False, True)]["perceptual_error"])
    assert report["t_star"] == {(1, "ndob"): 0.0, (1, "wave"): None}
    assert "| ndob | 0 ms |" in text and "| wave | none |" in text
    # which law for which delay: the transparent one with what is felt there, the robust one with its cost
    assert (f"- Case 1: up to 0 ms **ndob** (felt K {float(ndob_0['felt_K_ratio']):.3g} of the ideal, felt mass "
            f"{abs(float(ndob_0['felt_m'])):.2g} kg at 0 ms); stable at every delay but not felt as the environment: "
            f"wave (felt K {float(ex['felt_K_ratio']):.2g} of the ideal at 100 ms).") in text
    # absolute stability where a law is linear: from the excited run and one excited at the environment
    for key in ((1, "ndob", 0.0), (1, "wave", 0.0), (1, "wave", 0.1)):
        verdict = report["absolute"][key]
        if verdict["frequency_conditions"]:
            assert f"| holds (min eta {verdict['eta_min']:.3g}) |" in text
        else:       # the cell names what fails
            assert verdict["eta_min"] < 1 or min(verdict["re_h11_min"], verdict["re_h22_min"]) < 0
            assert "| fails: " in text
    assert (1, "ndob", 0.1) not in report["absolute"]           # unstable: nothing to judge
    assert len(list((tmp_path / "spectra").glob("*.environment.npz"))) == 3
    for fig in report["figures"]:
        assert fig.stat().st_size > 10_000


def test_the_findings_name_the_delays_that_fail_between_stable_ones():
    reason = ("sustained oscillation e_P with 3 times the forcing period (0.0022 of the scale; R repeats over 3 "
              "periods (6 s: round-off); over windows of 6 s factor 1 +- 0.0002)")
    rows = {0.0: {"stable": "True", "verdict": "stable"},
            0.002: {"stable": "False", "verdict": "unstable", "reason": reason},
            0.005: {"stable": "False", "verdict": "undecided", "reason": "undecided at the end of the run"},
            0.02: {"stable": "True", "verdict": "stable"}}
    table = {(2, "tdpa", d, False, False): row for d, row in rows.items()}
    text = "\n".join(findings(table, (2,), ("tdpa",), tuple(rows), False))
    assert ("Case 2, **tdpa**: stable at every delay up to 20 ms except 2 ms (unstable: a sustained oscillation "
            "of 3 forcing periods), 5 ms (undecided).") in text


def test_a_failing_value_is_never_printed_as_its_bound():
    from studies.frontier import _below
    assert _below(0.99996, 1.0) == "1 - 4e-05" and _below(0.998, 1.0) == "0.998"
    assert _below(-4.23, 0.0) == "-4.23" and _below(-2e-19, 0.0) == "-2e-19"


def test_the_figure_is_drawn_when_no_point_is_stable(tmp_path):
    """Every point failed (a sweep whose workers died, say): the table still gets its figure."""
    from studies.frontier import frontier_plot
    failed = {"stable": "", "status": "failed"}
    table = {(1, law, d, False, ex): failed for law in ("ndob", "mmt") for d in (0.0, 0.1) for ex in (False, True)}
    path = frontier_plot(table, (1,), ("ndob", "mmt"), (0.0, 0.1), tmp_path / "frontier.png")
    assert path.stat().st_size > 10_000

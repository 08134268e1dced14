"""Bad command lines, in-process: each is answered before any work with its documented exit code
(2 usage, 3 invalid system), the one problem named in one line, and no traceback.

tests/test_cli.py runs further cases as subprocesses (usage errors, refused start values, sweeps,
boundaries); these add the rest of the surface: events, windows, channel models, single-FMU
simulation, SSP export, info.
"""
from __future__ import annotations

import pytest

from conftest import ROOT
from studies.cli import main

FMU = ROOT / "build" / "fmus" / "MasterPlant.fmu"

CASES = [
    # scenario events
    (["validate", "--case", "2", "--event", "1:master.m0=5"], 3,
     "events[0].set = 'master.m0': a fixed parameter cannot change during a run"),
    (["validate", "--case", "2", "--event", "0.0005:environment.k=1"], 3,
     "events[0].time = 0.0005: expected a communication point t0 + k h"),
    (["validate", "--case", "2", "--event", "1:ghost.k=1"], 3, "events[0].set = 'ghost.k': unknown instance 'ghost'"),
    (["validate", "--case", "2", "--event", "1:environment.nosuch=1"], 3,
     "environment has no variable 'nosuch'"),
    (["validate", "--case", "2", "--event", "bogus"], 3, "--event 'bogus': expected TIME[+DURATION]:INSTANCE"),
    (["validate", "--case", "2", "--event", "1+0:environment.k=5"], 3, "events[0].duration = 0.0: expected a number > 0"),
    (["validate", "--case", "2", "--event", "1+0.0015:environment.k=5"], 3,
     "events[0].duration = 0.0015: expected a whole number of steps"),
    (["validate", "--case", "2", "--event", "20:environment.k=5"], 3, "events[0].time = 20.0: expected a communication"),
    (["validate", "--case", "2", "--event", "1:environment.k=soft"], 3, "events[0].value = 'soft': expected a Real"),
    (["validate", "--case", "2", "--event", "1:master.q=0"], 3, "an output cannot change during a run"),
    (["export-ssp", "--case", "2", "--event", "1:environment.k=5", "--out", "/nonexistent/x.ssp"], 3,
     "events[0]: SSP 1.0 has no timed events"),
    # named values
    (["validate", "--case", "1", "--set", "master.d_profile=bogus"], 3,
     "components.master.start.d_profile = 'bogus': expected one of 'constant' (1)"),
    (["validate", "--case", "1", "--set", "master.d_profile=0"], 3, "components.master.start.d_profile = 0: expected"),
    (["validate", "--case", "1", "--set", "master.d_profile=2.5"], 3, "components.master.start.d_profile = 2.5"),
    # start values and the system's own values
    (["validate", "--case", "1", "--set", "master.h_int=abc"], 3, "components.master.start.h_int = 'abc': expected a Real"),
    (["validate", "--case", "1", "--set", "nosuch"], 3, "--set 'nosuch': expected instance.variable=value"),
    (["validate", "--case", "1", "--set", "ghost.x=1"], 3, "--set 'ghost.x=1': unknown instance 'ghost'"),
    (["validate", "--case", "1", "--t-end", "0.0105"], 3, "the run must be a whole number of steps"),
    (["validate", "--case", "1", "--record-every", "0"], 3, "record.every = 0"),
    (["validate", "--case", "1", "--window", "a:b"], 3, "--window 'a:b': expected T0:T1 in seconds"),
    # the channel's network model
    (["validate", "--case", "2", "--delay", "0.002", "--channel", "jitter=-1"], 3, "jitter = -1"),
    (["validate", "--case", "2", "--delay", "0.002", "--channel", "bogus=1"], 3, "bogus"),
    (["validate", "--case", "2", "--delay", "0.002", "--channel", "nokey"], 3, "--channel 'nokey': expected KEY=VALUE"),
    (["validate", "--case", "2", "--delay", "0.002", "--channel", "seed=2147483648"], 3, "seed = 2147483648"),
    (["validate", "--case", "2", "--delay", "0.002", "--channel", "loss=1"], 3, "loss = 1"),
    # one FMU alone
    (["simulate", str(FMU), "--param", "d_profile=bogus", "--t-end", "0.1", "--out", "/nonexistent/sim"], 3,
     "--param 'd_profile=bogus': expected one of 'constant' (1)"),
    (["simulate", str(FMU), "--param", "nosuch=1", "--t-end", "0.1", "--out", "/nonexistent/sim"], 3,
     "--param 'nosuch=1': expected NAME=VALUE with NAME a parameter of MasterPlant.fmu"),
    (["simulate", str(FMU), "--input", "tau=abc", "--t-end", "0.1", "--out", "/nonexistent/sim"], 3,
     "--input tau='abc': expected a number (Real) or an existing CSV file"),
    (["simulate", str(FMU), "--input", "q=1", "--t-end", "0.1", "--out", "/nonexistent/sim"], 3,
     "--input 'q': not an input of this FMU"),
    (["simulate", str(FMU), "--t-end", "0.0105", "--step", "0.001", "--out", "/nonexistent/sim"], 3,
     "--t-end 0.0105: expected a positive whole number of steps"),
]


@pytest.mark.parametrize("argv,code,needle", CASES, ids=[" ".join(c[0][:4]) + " " + c[0][-1] for c in CASES])
def test_a_bad_command_line_is_answered_with_its_code_and_one_line(capsys, argv, code, needle):
    try:
        returned = main(argv)
    except SystemExit as exit_:          # argparse's own usage errors
        returned = exit_.code
    err = capsys.readouterr().err
    assert returned == code, err
    assert "Traceback" not in err
    problems = [line for line in err.splitlines() if line.startswith("  - ")] or err.strip().splitlines()[-1:]
    assert len(problems) == 1 and needle in problems[0], err

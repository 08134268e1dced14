"""The README stays true: FMU tables match the FMUs, the documented commands exist."""
from __future__ import annotations

import re

from conftest import ROOT
from studies.cli import parser
from tools.update_readme import BLOCK, README, render


def test_fmu_tables_match_the_fmus():
    text = README.read_text()
    names = [m.group(2) for m in BLOCK.finditer(text)]
    assert sorted(names) == sorted(["MasterPlant", "SlavePlant", "Operator", "Environment", "ControllerNDOB",
                                    "ControllerOCC", "ControllerDC", "ControllerMSSMC", "Channel"])
    assert render(text) == text, "README tables are stale: run `make readme`"


def test_readme_shows_the_two_commands_and_valid_cli_examples():
    text = README.read_text()
    assert "make run" in text and "make test" in text
    commands = re.findall(r"^\s*teleop (.+)$", text, re.M)
    assert len(commands) >= 5
    for line in commands:
        args = line.split("#")[0].split()
        parser().parse_args(args)  # raises SystemExit on a flag that does not exist
    assert (ROOT / ".ci" / "run").read_text().count("make test") == 1

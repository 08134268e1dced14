"""Regenerate the FMU variable tables in README.md from the built FMUs (`make readme`).

Each table sits between `<!-- fmu:NAME -->` and `<!-- /fmu -->`; tests/test_readme.py fails
when a table no longer matches its FMU.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from orchestrator.cli import DEFAULT_FMU_DIR, variable_table

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCK = re.compile(r"(<!-- fmu:(\w+) -->\n)(.*?)(<!-- /fmu -->)", re.S)


def render(text: str, fmu_dir: Path = DEFAULT_FMU_DIR) -> str:
    return BLOCK.sub(lambda m: m.group(1) + variable_table(fmu_dir / f"{m.group(2)}.fmu") + "\n" + m.group(4), text)


if __name__ == "__main__":
    README.write_text(render(README.read_text()))
    sys.exit(0)

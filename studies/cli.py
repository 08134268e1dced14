"""`teleop`: the orchestrator's commands plus the studies built on them (`teleop paper`).

The orchestrator's own CLI (`python -m orchestrator`) knows nothing of robots; this one adds
the commands that do, on the same parser.
"""
from __future__ import annotations

import sys
from pathlib import Path

from orchestrator import cli as base

DOCS = Path(__file__).resolve().parent.parent / "docs"


def cmd_paper(args) -> int:
    from studies.paper import run_paper
    out = Path(args.out)
    report = run_paper(out, step=args.step, workers=args.workers, progress=not args.no_progress,
                       docs=None if args.no_docs else DOCS)
    for claim in report["claims"]:
        print(f"case {claim['case']}: {claim['verdict']:15s} {claim['claim']}")
    print(f"figures, metrics.(md|csv|json), claims.(md|json), REPRODUCTION.md in {out}"
          + ("" if args.no_docs else f"; {DOCS / 'REPRODUCTION.md'} updated"), file=sys.stderr)
    return base.EXIT_OK


def parser():
    p = base.parser()
    sub = next(a for a in p._actions if a.dest == "command")
    paper = sub.add_parser("paper", help="reproduce the paper's Section V (Figs. 5, 6, claims) by co-simulation")
    paper.add_argument("--out", default="out/paper", help="output folder (default: out/paper)")
    paper.add_argument("--step", type=float, default=1e-4, help="communication step of the main runs [s]")
    paper.add_argument("--workers", type=int, help="parallel worker processes (default: all cores)")
    paper.add_argument("--no-docs", action="store_true", help="do not rewrite docs/REPRODUCTION.md")
    paper.add_argument("--no-progress", action="store_true")
    paper.set_defaults(execute=cmd_paper)
    return p


def main(argv=None) -> int:
    return base.main(argv, parser())


if __name__ == "__main__":
    sys.exit(main())

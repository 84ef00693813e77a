"""The bad-input corpus (``make badinput``): every case of
:mod:`ctendo_cli.evaluation.badinput_cases` against the error contract, one process each.

    python benchmarks/badinput.py [--short] [--only SUBSTRING] [--work out/badinput]

Prints one line per case and the summary; exit 1 if any case breaks the contract.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ctendo_cli.evaluation.badinput import build_base, run_corpus, summary
from ctendo_cli.evaluation.badinput_cases import CASES, SHORT


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", action="store_true", help="only the CI form's cases")
    ap.add_argument("--only", default="", help="cases whose name contains this")
    ap.add_argument("--work", type=Path, default=Path("out/badinput"))
    a = ap.parse_args()
    cases = [c for c in (SHORT if a.short else CASES) if a.only in c.name]
    base = build_base(a.work / "base")
    outs = run_corpus(cases, base, a.work / "cases")
    print(summary(outs))
    bad = [o for o in outs if not o.ok]
    for o in bad:
        print(f"  {o.name}: {'; '.join(o.problems)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

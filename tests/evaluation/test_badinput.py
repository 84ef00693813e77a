"""The bad-input corpus, short form (the whole corpus: `make badinput`): each case through
the real `ctendo` process holds the error contract (exit 1 or 2, one line on stderr naming the
file or flag, no traceback, nothing written, within the time and memory bounds)."""

from __future__ import annotations

import pytest

from ctendo_cli.evaluation.badinput import build_base, run_case
from ctendo_cli.evaluation.badinput_cases import CASES, SHORT


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return build_base(tmp_path_factory.mktemp("badinput") / "base", log=None)


def test_corpus_covers_every_command_with_200_cases():
    commands = {c.argv[c.argv.index("--config") + 2] if c.argv[0] == "--config" else c.argv[0]
                for c in CASES}
    assert len(CASES) >= 200 and len({c.name for c in CASES}) == len(CASES)
    assert {"phantom", "segment-ct", "landmarks", "plan", "register", "calibrate", "detect-tip",
            "run-control", "evaluate", "simulate"} <= commands


@pytest.mark.parametrize("case", SHORT, ids=lambda c: c.name)
def test_bad_input_holds_the_contract(case, base, tmp_path):
    out = run_case(case, base, tmp_path)
    assert out.ok, f"{case.name}: {out.problems}; stderr: {out.stderr.strip()[-300:]}"

"""Rules every option follows (cli/params.py): finite numbers, seeds in range, and the message
naming what is wrong even where an option's range check runs first."""

from __future__ import annotations

import pytest

from ctendo_cli.cli.main import run_captured


@pytest.mark.parametrize("args,flag", [
    (["detect-tip", "x.png", "--pixel-mm", "nan"], "--pixel-mm"),        # ranged float
    (["detect-tip", "x.png", "--pixel-mm", "-inf"], "--pixel-mm"),
    (["detect-tip", "x.png", "--fps", "nan"], "--fps"),                  # float with a minimum
    (["run-control", "--path", "a", "--cavity", "b", "--frames", "c", "--out-dir", "o",
      "--dt-ms", "inf"], "--dt-ms"),                                      # optional ranged float
])
def test_a_non_finite_number_is_named_as_such(args, flag):
    code, err = run_captured(args)
    assert code == 2 and f"'{flag}'" in err and "is not a finite number" in err
    assert len(err.strip().splitlines()) == 1


def test_out_of_range_and_choices_keep_their_own_messages():
    code, err = run_captured(["detect-tip", "x.png", "--pixel-mm", "100"])
    assert code == 2 and "less than or equal to 5" in err
    code, err = run_captured(["run-control", "--path", "a", "--cavity", "b", "--frames", "c",
                              "--out-dir", "o", "--plant", "nan"])
    assert code == 2 and "'sim'" in err and "finite" not in err


@pytest.mark.parametrize("seed", ["-1", str(2 ** 32)])
def test_seeds_are_in_numpys_range(seed):
    code, err = run_captured(["phantom", "--seed", seed, "--out-dir", "o"])
    assert code == 2 and "'--seed'" in err and len(err.strip().splitlines()) == 1

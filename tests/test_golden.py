"""Moving code changes no digit of training: each golden run's eval.csv and progress.csv (less timing) are
exactly the reference's (tests/golden.py), for SAC, DP-SAC, TD3 and a 2-seed population."""

from __future__ import annotations

import pytest

from golden import ROOT, RUNS, reference, train


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_golden_run_is_the_reference_digit_for_digit(name: str, tmp_path_factory: pytest.TempPathFactory) -> None:
    scratch = tmp_path_factory.getbasetemp() / "golden"  # one reference source for every run of a worker
    expected = reference(name, scratch)
    got = train(name, tmp_path_factory.mktemp(name), ROOT / "src")
    assert sorted(got) == sorted(expected)
    assert len(got) == (4 if name == "population" else 2)
    for rel, text in expected.items():
        assert got[rel] == text, f"{name}/{rel} differs from the golden run"
    assert all(len(text.splitlines()) > 2 for text in got.values())  # real rows, not a header alone

"""Behaviour is unchanged: the golden scenarios record byte-identical samples.csv and
measurements.csv (regenerate with `python -m tests.golden` only when behaviour changes on purpose,
and say why in that commit)."""

import pytest

from tests.golden import FILES, SCENARIOS, read_fixture, record


def first_difference(a: bytes, b: bytes) -> str:
    for i, (x, y) in enumerate(zip(a.splitlines(), b.splitlines()), start=1):
        if x != y:
            return f"line {i}:\n  golden: {x.decode()}\n  now:    {y.decode()}"
    return f"lengths differ: golden {len(a.splitlines())} lines, now {len(b.splitlines())}"


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_session_matches_golden(name, tmp_path):
    session = record(name, tmp_path)
    for file in FILES:
        now = (session / file).read_bytes()
        golden = read_fixture(name, file)
        assert now == golden, f"{name}/{file} changed, {first_difference(golden, now)}"

"""Fixtures of the solver tier: Example 5 solved once per session (a witness solve of
4912 paths, ~4 s here), shared by every test that only reads its answer."""

import json
from pathlib import Path

import pytest

EXAMPLE5 = Path(__file__).resolve().parents[2] / "examples" / "example5.json"


@pytest.fixture(scope="session")
def example5_text():
    return EXAMPLE5.read_text()


@pytest.fixture(scope="session")
def example5_result(example5_text):
    """The SolveResult of the seed paper's Example 5, as `trifocal solve` computes it."""
    from solver_core.solve import solve

    return solve(example5_text)


@pytest.fixture(scope="session")
def example5_real_only(example5_text, example5_result):
    """Example 5 again with real_only and the first solve's seed given explicitly."""
    from solver_core.solve import solve

    payload = json.loads(example5_text)
    payload["options"] = {**payload["options"], "real_only": True,
                          "seed": example5_result.stats["seed"]}
    return solve(payload)

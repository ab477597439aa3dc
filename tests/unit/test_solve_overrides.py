"""solve()'s keyword overrides are validated as the payload's options are: an unknown
method was silently run as the witness method."""

import json
from pathlib import Path

import pytest

from solver_core.payload import InputError, option_override_errors, parse_payload
from solver_core.solve import solve

EXAMPLE5 = json.loads((Path(__file__).resolve().parents[2] / "examples" / "example5.json")
                      .read_text())


@pytest.mark.parametrize("kw,loc", [
    ({"method": "anchr"}, "method"), ({"method": 3}, "method"), ({"seed": -1}, "seed"),
    ({"seed": 2**63}, "seed"), ({"seed": True}, "seed"), ({"seed": 1.5}, "seed"),
])
def test_a_bad_override_is_an_input_error_naming_it(kw, loc):
    with pytest.raises(InputError) as e:
        solve(EXAMPLE5, **kw)
    assert [x["loc"] for x in e.value.errors] == [loc]


def test_the_messages_are_the_payloads():
    [(k, v)] = {"method": "anchr"}.items()
    with pytest.raises(InputError) as e:
        parse_payload({**EXAMPLE5, "options": {k: v}})
    assert option_override_errors(method=v) == [
        {"loc": "method", "msg": e.value.errors[0]["msg"]}]
    assert "unknown method 'anchr'" in e.value.errors[0]["msg"]


def test_valid_or_absent_overrides_pass():
    assert option_override_errors() == []
    assert option_override_errors(method="witness", seed=0) == []
    assert option_override_errors(method=None, seed=2**63 - 1) == []

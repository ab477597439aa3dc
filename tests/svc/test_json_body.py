"""service.json_body: the fast body path accepts exactly what the standard path accepts,
with the same values, and leaves every error to the standard path."""

import json

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import ValidationError

from service import errors
from service.json_body import ValidatedJsonRoute, loads
from service.routes import batches, jobs
from service.schemas import BatchCreate, SolveRequest

P = [0.6132, 0.8549, 0.5979]
L = [0.4970, 0.6532, 0.8429]


def _payload(**over):
    p = {"correspondences": [{"type": "PPP", "views": [P, P, P]}] +
         [{"type": "PPL", "views": [P, P, L]} for _ in range(4)],
         "options": {"method": "optimal", "seed": 7}}
    p.update(over)
    return p


VALID = [
    _payload(),
    _payload(options=None),
    _payload(intrinsics=None),
    _payload(intrinsics=[[[1000, 0, 320], [0, 1000, 240], [0, 0, 1]]] * 3),  # ints
    _payload(correspondences=[{"type": "PPP", "views": [[1, 2], [3.5, 4], [5, 6]]}]),
    _payload(options={"seed": None, "real_only": True, "time_limit_s": 2,
                      "anchor_tries": 3, "certify": False, "method": "anchor"}),
    _payload(correspondences=[{"type": "PPP", "views": [[10 ** 30, 1, 1], P, P]}]),
]
INVALID = [
    '{"correspondences": [{"type": "PPP", "views": [[NaN, 1, 1], [1, 1, 1], [1, 1, 1]]}]}',
    '{"correspondences": [{"type": "PPP", "views": [[Infinity, 1, 1], [1, 1, 1], [1, 1, 1]]}]}',
    '{"correspondences": [{"type": "PPP", "views": [[1e400, 1, 1], [1, 1, 1], [1, 1, 1]]}]}',
    '{"correspondences": [{"type": "PPP", "views": [["1", 1, 1], [1, 1, 1], [1, 1, 1]]}]}',
    '{"correspondences": [{"type": "PPP", "views": [[true, 1, 1], [1, 1, 1], [1, 1, 1]]}]}',
    '{"correspondences": [{"type": "PPP", "views": [[1, 1, 1], [1, 1, 1]]}]}',
    '{"correspondences": [{"type": "PXP", "views": [[1, 1, 1], [1, 1, 1], [1, 1, 1]]}]}',
    json.dumps(_payload(options={"seed": 1.0})),
    json.dumps(_payload(options={"seed": True})),
    json.dumps(_payload(options={"seed": 2 ** 63})),
    json.dumps(_payload(options={"real_only": 1})),
    json.dumps(_payload(options={"method": "fast"})),
    json.dumps(_payload(extra=1)),
    json.dumps({"correspondences": []}),
    json.dumps([_payload()]),
    json.dumps(_payload())[:-1] + ', "k\\ud800": 1}',
    json.dumps(_payload()) + " x",
]


@pytest.mark.parametrize("p", VALID)
def test_the_fast_path_gives_the_standard_paths_values(p):
    """model_validate_json of the bytes == model_validate of json.loads (the dump the
    worker receives), in a batch too."""
    text = json.dumps(p)
    assert SolveRequest.model_validate_json(text).model_dump(exclude_none=True) == \
        SolveRequest.model_validate(json.loads(text)).model_dump(exclude_none=True)
    text = json.dumps({"items": [p, p]})
    assert BatchCreate.model_validate_json(text) == BatchCreate.model_validate(json.loads(text))


@pytest.mark.parametrize("text", INVALID)
def test_the_fast_path_refuses_what_the_standard_path_refuses(text):
    with pytest.raises((ValidationError, ValueError)):
        SolveRequest.model_validate(json.loads(text))
    with pytest.raises(ValidationError):
        SolveRequest.model_validate_json(text)


@pytest.mark.parametrize("text", [b'{"a": [1, 2.5, null, true, "x"]}', b'[1e400]', b'NaN',
                                  b'[-9223372036854775808, 18446744073709551615]',
                                  '{"é": 1}'.encode("utf-16"), b'{"k": "\\ud800"}'])
def test_loads_is_json_loads(text):
    want = json.loads(text)
    got = loads(text)
    assert repr(got) == repr(want)  # NaN != NaN: compare the values' text


def test_loads_gives_an_int_beyond_64_bits_as_the_nearest_float():
    n = 123456789012345678901234567890
    assert loads(b'{"n": %d}' % n) == {"n": float(n)}


def test_loads_raises_what_json_loads_raises():
    for text in (b"{", b'{"a": 1} x', b"\xff"):
        with pytest.raises(ValueError):
            loads(text)


def _echo_app(seen, route_class):
    from fastapi import APIRouter, Request
    from fastapi.routing import APIRoute

    app = FastAPI()
    errors.install(app)
    r = APIRouter(route_class=route_class or APIRoute)

    @r.post("/echo")
    async def echo(body: SolveRequest, request: Request):
        seen.append((type(request).__name__, type(await request.json()).__name__))
        return body.model_dump(exclude_none=True)

    app.include_router(r)
    return app


def test_a_validated_route_hands_the_model_through_and_reports_errors_as_before():
    seen = []
    fast, plain = TestClient(_echo_app(seen, ValidatedJsonRoute)), TestClient(_echo_app([], None))
    with fast, plain:
        p = _payload(intrinsics=[[[1000, 0, 320], [0, 1000, 240], [0, 0, 1]]] * 3)
        r = fast.post("/echo", json=p)
        assert r.status_code == 200
        assert r.json() == SolveRequest.model_validate(p).model_dump(exclude_none=True)
        assert seen == [("JsonRequest", "SolveRequest")]  # the bytes validated once
        hdr = {"content-type": "application/json"}
        for text in INVALID + ['{"a": ', "", "[1e400]"]:
            got, want = (c.post("/echo", content=text, headers=hdr) for c in (fast, plain))
            assert got.status_code == want.status_code >= 400, text
            assert got.json() == want.json(), text
        assert len(seen) == 1


def test_the_job_routers_use_the_validated_route():
    for router in (jobs.router, batches.router):
        posts = [r for r in router.routes if "POST" in r.methods]
        assert posts and all(isinstance(r, ValidatedJsonRoute) for r in posts)

"""Malformed, extreme and degenerate solve payloads against the API.

Every malformed payload must be a 422 (413 for a body above the limit) problem+json that
names the element (the exact `loc` of at least one error is asserted), with no
traceback or internal path; valid but extreme numbers must be accepted (202); degenerate
but well-formed geometry must be refused (422) or end as a finished or failed job with
a reason, never a 500, a hang or a crash.
"""

import copy
import json
import math

import pytest

from tests.svc.conftest import ROOT, burst

pytestmark = pytest.mark.redis

PROBLEM_JSON = "application/problem+json"
JSON = {"content-type": "application/json"}
EXAMPLE5 = json.loads((ROOT / "examples" / "example5.json").read_text())
# What a problem+json body must never contain: tracebacks, source paths, Redis addresses.
LEAKS = ("Traceback", 'File "', ".py", "/work/", "site-packages", "redis://", "unix://",
         "/tmp/")


def _is_problem(r, status):
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith(PROBLEM_JSON)
    body = r.json()
    assert body["status"] == status and body["title"]
    for leak in LEAKS:
        assert leak not in r.text, (leak, r.text[:500])
    return body


def _locs(body):
    errs = body.get("errors") or []
    assert errs, body
    assert all(isinstance(e["loc"], str) and e["loc"] and e["msg"] for e in errs), errs
    return [e["loc"] for e in errs]


def _ex():
    return copy.deepcopy(EXAMPLE5)


def _with(fn):
    """example5 changed by fn (which edits it in place), as a JSON body."""
    def make():
        b = _ex()
        fn(b)
        return {"json": b}
    return make


def _raw(text):
    """Raw body text with a JSON content type (httpx refuses to encode NaN)."""
    def make():
        return {"content": text if isinstance(text, bytes) else text.encode(),
                "headers": JSON}
    return make


def _raw_example(old, new):
    """example5 as JSON text with one literal replaced (each literal of example5 occurs
    once: its first coordinate is 0.6132, correspondences[0].views[0][0])."""
    text = json.dumps(EXAMPLE5)
    assert text.count(old) == 1
    return _raw(text.replace(old, new))


def _set(path, value):
    """An edit of example5 setting the element at path (keys and indices)."""
    def fn(b):
        node = b
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return fn


def _views(i, j, value):
    return _set(("correspondences", i, "views", j), value)


def _entry(i, j, k, value):
    return _set(("correspondences", i, "views", j, k), value)


def _drop(path):
    def fn(b):
        node = b
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
    return fn


def _corrs(value):
    return _set(("correspondences",), value)


def _option(name, value):
    return _set(("options", name), value)


def _kinds_payload(kinds):
    """A payload with the given kinds and generic (all distinct, nonzero) vectors."""
    def fn(b):
        b["correspondences"] = [
            {"type": k, "views": [[0.1 + 0.01 * i + 0.1 * j, 0.3 - 0.02 * i, 1.0]
                                  for j in range(3)]}
            for i, k in enumerate(kinds)]
    return fn


I3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
K = [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]]
DEEP = "[" * 10000 + "]" * 10000

# (id, body maker, loc that must be among the errors). All POST /v1/jobs, all 422.
MALFORMED = [
    # non-finite numbers (raw JSON text: NaN, Infinity, -Infinity; 1e400 overflows to inf)
    ("nan", _raw_example("0.6132", "NaN"), "correspondences[0].views[0][0]"),
    ("infinity", _raw_example("0.6132", "Infinity"), "correspondences[0].views[0][0]"),
    ("minus-infinity", _raw_example("0.1497", "-Infinity"), "correspondences[3].views[2][1]"),
    ("1e400", _raw_example("0.6132", "1e400"), "correspondences[0].views[0][0]"),
    ("-1e400", _raw_example("0.8861", "-1e400"), "correspondences[1].views[2][1]"),
    ("nan-in-intrinsics",
     _raw(json.dumps({**EXAMPLE5, "intrinsics": "KS"}).replace(
         '"KS"', "[[[1, 0, 0], [0, 1, 0], [0, 0, NaN]], " + json.dumps([I3, I3])[1:])),
     "intrinsics[0][2][2]"),
    # zero vectors (a homogeneous vector must be nonzero; -0.0 is zero too)
    ("zero-point", _with(_views(0, 1, [0, 0, 0])), "correspondences[0].views[1]"),
    ("zero-line", _with(_views(3, 2, [0.0, 0.0, 0.0])), "correspondences[3].views[2]"),
    ("negative-zero", _with(_views(2, 0, [-0.0, 0.0, -0.0])), "correspondences[2].views[0]"),
    # wrong lengths
    ("vector-of-1", _with(_views(0, 0, [1.0])), "correspondences[0].views[0]"),
    ("vector-of-4", _with(_views(0, 2, [1.0, 2.0, 3.0, 1.0])), "correspondences[0].views[2]"),
    ("empty-vector", _with(_views(1, 1, [])), "correspondences[1].views[1]"),
    ("line-of-2", _with(_views(1, 2, [0.3, 0.2])), "correspondences[1].views[2]"),
    ("two-views", _with(_set(("correspondences", 0, "views"), [[1, 2], [3, 4]])),
     "correspondences[0].views"),
    ("four-views", _with(_set(("correspondences", 0, "views"), [[1, 2]] * 4)),
     "correspondences[0].views"),
    # wrong JSON types
    ("string-entry", _with(_entry(0, 0, 0, "0.6")), "correspondences[0].views[0][0]"),
    ("string-vector", _with(_views(0, 0, "0.6 0.8 0.5")), "correspondences[0].views[0]"),
    ("boolean-entry", _with(_entry(2, 1, 2, True)), "correspondences[2].views[1][2]"),
    ("null-entry", _with(_entry(4, 0, 1, None)), "correspondences[4].views[0][1]"),
    ("null-vector", _with(_views(4, 2, None)), "correspondences[4].views[2]"),
    ("nested-garbage", _with(_views(0, 0, [[1.0, 2.0], {"x": [3]}, "4"])),
     "correspondences[0].views[0][0]"),
    ("object-vector", _with(_views(0, 0, {"x": 1, "y": 2})), "correspondences[0].views[0]"),
    ("views-string", _with(_set(("correspondences", 0, "views"), "abc")),
     "correspondences[0].views"),
    ("item-is-list", _with(_set(("correspondences", 1), [[1, 2], [1, 2], [1, 2]])),
     "correspondences[1]"),
    ("correspondences-object", _with(_corrs({"type": "PPP"})), "correspondences"),
    # types
    ("type-PPX", _with(_set(("correspondences", 1, "type"), "PPX")), "correspondences[1].type"),
    ("type-lowercase", _with(_set(("correspondences", 0, "type"), "ppp")),
     "correspondences[0].type"),
    ("type-number", _with(_set(("correspondences", 2, "type"), 3)), "correspondences[2].type"),
    # missing and extra fields
    ("missing-correspondences", _with(_drop(("correspondences",))), "correspondences"),
    ("missing-type", _with(_drop(("correspondences", 3, "type"))), "correspondences[3].type"),
    ("missing-views", _with(_drop(("correspondences", 4, "views"))),
     "correspondences[4].views"),
    ("extra-top-field", _with(_set(("cameras",), [])), "cameras"),
    ("extra-item-field", _with(_set(("correspondences", 2, "weight"), 1)),
     "correspondences[2].weight"),
    ("extra-option", _with(_option("verbose", True)), "options.verbose"),
    # counts
    ("empty-correspondences", _with(_corrs([])), "correspondences"),
    ("12-correspondences", _with(lambda b: b.__setitem__(
        "correspondences", (b["correspondences"] * 3)[:12])), "correspondences"),
    # intrinsics
    ("singular-intrinsics",
     _with(_set(("intrinsics",), [[[1, 0, 0], [0, 1, 0], [0, 0, 0]], I3, I3])), "intrinsics[0]"),
    ("ill-conditioned-intrinsics",
     _with(_set(("intrinsics",), [I3, [[1, 0, 0], [0, 1, 0], [0, 0, 1e-13]], I3])),
     "intrinsics[1]"),
    ("zero-intrinsics", _with(_set(("intrinsics",), [I3, I3, [[0] * 3] * 3])), "intrinsics[2]"),
    ("2x2-intrinsics", _with(_set(("intrinsics",), [[[1, 0], [0, 1]], I3, I3])),
     "intrinsics[0][0]"),
    ("3x4-intrinsics", _with(_set(("intrinsics",), [I3, I3, [[1, 0, 0, 0]] * 3])),
     "intrinsics[2][0]"),
    ("two-intrinsics", _with(_set(("intrinsics",), [I3, I3])), "intrinsics"),
    ("intrinsics-string", _with(_set(("intrinsics",), "identity")), "intrinsics"),
    # minimality (codimensions PPP 3; PPL, PLP, LPP, LLL 2; PLL, LPL, LLP 1; sum 11)
    ("too-few-codims-9", _with(_drop(("correspondences", 4))), "correspondences"),
    ("too-many-codims-13", _with(lambda b: b["correspondences"].append(
        copy.deepcopy(b["correspondences"][1]))), "correspondences"),
    ("11-PPP-codim-33", _with(_kinds_payload(["PPP"] * 11)), "correspondences"),
    ("10-PLL-codim-10", _with(_kinds_payload(["PLL"] * 10)), "correspondences"),
    # minimal (2+2+2+1+2+2 = 11) but no view is a point in every non-LLL correspondence,
    # so no relabelling makes it one of the 66 (solver_core.problems.relabel)
    ("minimal-not-relabellable",
     _with(_kinds_payload(["LPP", "PLP", "PPL", "LPL", "LLL", "LLL"])), "correspondences"),
    # options
    ("method-fast", _with(_option("method", "fast")), "options.method"),
    ("seed-negative", _with(_option("seed", -1)), "options.seed"),
    ("seed-2**63", _with(_option("seed", 2**63)), "options.seed"),
    ("seed-1.5", _with(_option("seed", 1.5)), "options.seed"),
    ("seed-string", _with(_option("seed", "7")), "options.seed"),
    ("seed-bool", _with(_option("seed", True)), "options.seed"),
    ("time-limit-0", _with(_option("time_limit_s", 0)), "options.time_limit_s"),
    ("time-limit-negative", _with(_option("time_limit_s", -1)), "options.time_limit_s"),
    ("time-limit-huge", _with(_option("time_limit_s", 1e300)), "options.time_limit_s"),
    ("time-limit-above-server-max", _with(_option("time_limit_s", 601)),
     "options.time_limit_s"),
    ("time-limit-string", _with(_option("time_limit_s", "10")), "options.time_limit_s"),
    ("real-only-string", _with(_option("real_only", "yes")), "options.real_only"),
    ("options-list", _with(_set(("options",), [])), "options"),
    # the body itself
    ("top-level-array", _raw("[]"), "body"),
    ("top-level-string", _raw('"solve this"'), "body"),
    ("top-level-number", _raw("42"), "body"),
    ("top-level-null", _raw("null"), "body"),
    ("empty-body", _raw(""), "body"),
    ("invalid-json", _raw('{"correspondences": ['), "body"),
    ("trailing-garbage", _raw(json.dumps(EXAMPLE5) + " x"), "body"),
    ("single-quotes", _raw("{'correspondences': []}"), "body"),
    ("deeply-nested", _raw(DEEP), "body"),
    ("deeply-nested-vector", _raw_example("0.6132", DEEP), "body"),
    ("5000-digit-integer", _raw_example("0.6132", "1" * 5000), "body"),
    ("not-utf8", _raw(b'{"correspondences": "\xff\xfe"}'), "body"),
]


@pytest.mark.parametrize("name,make,loc", MALFORMED, ids=[c[0] for c in MALFORMED])
def test_malformed_payload_is_a_422_naming_the_element(client, name, make, loc):
    body = _is_problem(client.post("/v1/jobs", **make()), 422)
    assert loc in _locs(body), body["errors"]
    assert body["instance"] == "/v1/jobs"


def test_messages_say_what_is_wrong(client):
    cases = [
        (_views(3, 2, [0, 0, 0]), "zero vector"),
        (_views(1, 2, [0.3, 0.2]), "a line has 3 entries"),
        (_drop(("correspondences", 4)), "not minimal"),
        (_kinds_payload(["LPP", "PLP", "PPL", "LPL", "LLL", "LLL"]), "no view is a point"),
        (_set(("intrinsics",), [[[1, 0, 0], [0, 1, 0], [0, 0, 0]], I3, I3]), "singular"),
    ]
    for fn, words in cases:
        body = _is_problem(client.post("/v1/jobs", **_with(fn)()), 422)
        assert words in body["detail"], body
    body = _is_problem(client.post("/v1/jobs", content=DEEP, headers=JSON), 422)
    assert body["errors"] == [{"loc": "body", "msg": "invalid JSON: nested too deeply"}]


def test_bodies_above_the_limit_are_413(client, settings):
    settings.max_body_bytes = 2048
    big = json.dumps({**EXAMPLE5, "pad": "x" * 4000})
    _is_problem(client.post("/v1/jobs", content=big, headers=JSON), 413)

    def chunks():  # no Content-Length: counted as it arrives
        for _ in range(8):
            yield b" " * 1000

    body = _is_problem(client.post("/v1/jobs", content=chunks(), headers=JSON), 413)
    assert "2048" in body["detail"]


BATCH_BAD = [
    ("empty-items", {"items": []}, "items"),
    ("items-object", {"items": EXAMPLE5}, "items"),
    ("extra-field", {"items": [EXAMPLE5], "priority": 1}, "priority"),
    ("zero-vector-in-item-1",
     {"items": [EXAMPLE5, {**EXAMPLE5, "correspondences": [
         {**EXAMPLE5["correspondences"][0], "views": [[0, 0, 0], [1, 2], [1, 2]]},
         *EXAMPLE5["correspondences"][1:]]}]},
     "items[1].correspondences[0].views[0]"),
    ("non-minimal-item-0", {"items": [{**EXAMPLE5, "correspondences":
                                       EXAMPLE5["correspondences"][:4]}]},
     "items[0].correspondences"),
    ("bad-option-in-item-2",
     {"items": [EXAMPLE5, EXAMPLE5, {**EXAMPLE5, "options": {"seed": -1}}]},
     "items[2].options.seed"),
]


@pytest.mark.parametrize("name,payload,loc", BATCH_BAD, ids=[c[0] for c in BATCH_BAD])
def test_malformed_batch_names_the_item(client, name, payload, loc):
    body = _is_problem(client.post("/v1/batches", json=payload), 422)
    assert loc in _locs(body), body["errors"]


@pytest.mark.parametrize("name,req,loc", [
    ("nan", {"content": json.dumps(EXAMPLE5).replace("0.6132", "NaN"), "headers": JSON},
     "correspondences[0].views[0][0]"),
    ("deeply-nested", {"content": DEEP, "headers": JSON}, "body"),
    ("batch-deeply-nested", {"content": '{"items": ' + DEEP + "}", "headers": JSON}, "body"),
    ("non-minimal", {"json": {"correspondences": EXAMPLE5["correspondences"][:2]}},
     "correspondences"),
    ("top-level-array", {"json": [EXAMPLE5]}, "body"),
])
def test_malformed_solve_and_batch_bodies(client, name, req, loc):
    path = "/v1/batches" if name.startswith("batch") else "/v1/solve"
    body = _is_problem(client.post(path, params={"wait_s": 0}, **req), 422)
    assert loc in _locs(body), body["errors"]


def test_solve_rejects_a_negative_wait(client):
    body = _is_problem(client.post("/v1/solve", json=EXAMPLE5, params={"wait_s": -1}), 422)
    assert "query.wait_s" in _locs(body)


# --- valid but extreme: accepted --------------------------------------------------------

EXTREME = [
    # every vector is divided by its largest-magnitude entry: [1e308]*3 is the point [1,1,1]
    ("1e308-point", _views(0, 0, [1e308, 1e308, 1e308])),
    ("max-float-line", _views(1, 2, [1.7976931348623157e308, -1e308, 3.0])),
    ("tiny-1e-300", lambda b: b["correspondences"][2].__setitem__(
        "views", [[v * 1e-300 for v in vec] for vec in b["correspondences"][2]["views"]])),
    ("denormal-point", _views(0, 1, [5e-324, 5e-324, 5e-324])),
    ("integer-coordinates", lambda b: [c.__setitem__("views", [[k + 2 * i + 1 for k in range(3)]
                                                               for i in range(3)])
                                       for c in b["correspondences"]]),
    ("negative-zeros-in-nonzero", _views(0, 0, [-0.0, 0.5, 1.0])),
    ("affine-2-vectors", lambda b: [c.__setitem__("views", [v[:2] if c["type"][j] == "P" else v
                                                            for j, v in enumerate(c["views"])])
                                    for c in b["correspondences"]]),
    ("pixel-intrinsics", _set(("intrinsics",), [K, K, K])),
    ("null-options", _set(("options",), None)),
    ("all-options", _set(("options",), {"method": "optimal", "seed": 2**63 - 1,
                                        "real_only": True, "time_limit_s": 600})),
]


@pytest.mark.parametrize("name,fn", EXTREME, ids=[c[0] for c in EXTREME])
def test_valid_extreme_numbers_are_accepted(client, name, fn):
    r = client.post("/v1/jobs", **_with(fn)())
    assert r.status_code == 202, r.text
    assert r.json()["status"] == "queued" and r.json()["problem"] == "1PPP+4PPL"


def test_scale_is_normalised_before_deduplication(client):
    """[1e308, 1e308, 1e308], [1, 1, 1] and [3e-300, 3e-300, 3e-300] are one vector after
    scaling: the same job. (A negative scale is not: the divisor is |largest entry|,
    which keeps the orientation.)"""
    a = client.post("/v1/jobs", **_with(_views(0, 0, [1e308, 1e308, 1e308]))())
    b = client.post("/v1/jobs", **_with(_views(0, 0, [1, 1, 1]))())
    c = client.post("/v1/jobs", **_with(_views(0, 0, [3e-300, 3e-300, 3e-300]))())
    assert a.status_code == 202 and b.status_code == c.status_code == 200
    assert a.json()["id"] == b.json()["id"] == c.json()["id"]


# --- degenerate but well-formed geometry ------------------------------------------------

def _degenerate_payloads():
    import numpy as np

    from solver_core.geometry import make_correspondence, project_point, synthetic_scene

    rng = np.random.default_rng(20240611)
    out = {}
    lines = [[0.3, -1.0, 0.2], [1.0, 0.5, -0.4], [-0.2, 0.7, 1.0], [0.6, 0.6, -1.0]]
    x = [0.1, 0.2, 1.0]
    out["identical-points"] = [("PPP", [x, x, x])] + [("PPL", [x, x, lines[i]])
                                                      for i in range(4)]
    pts = iter([[u, 0.5 * u + 0.1, 1.0] for u in np.linspace(-0.8, 0.9, 15)])
    out["collinear-points"] = [("PPP", [next(pts), next(pts), next(pts)])] + [
        ("PPL", [next(pts), next(pts), lines[i]]) for i in range(4)]
    A, B, C = synthetic_scene(rng).cams
    good = [make_correspondence(k, (A, B, C), rng) for k in ("PPP", "PPL", "PPL", "PPL")]
    out["duplicated-correspondences"] = [good[0]] + [good[1]] * 4
    # PPL whose line in view C joins the image of X and the epipole C·(centre of A)
    X = np.array([0.3, -0.2, 5.0])
    e = np.asarray(C)[:, 3]
    line = np.cross(project_point(C, X), e)
    out["line-through-epipole"] = good + [("PPL", [project_point(A, X), project_point(B, X),
                                                   line])]
    return {name: {"correspondences": [{"type": k, "views": [[float(t) for t in v] for v in vs]}
                                       for k, vs in corr],
                   # bounded: a solve that needs the witness fallback stops at 1 s
                   "options": {"time_limit_s": 1}}
            for name, corr in out.items()}


def test_degenerate_geometry_is_refused_or_ends_with_a_reason(client, settings, redis):
    """What each did when written (2-core machine, other jobs running):
    - identical-points: finished, result status "degenerate": "the 21 constraint rows
      have rank 6 < 12 = 11 + #PPP" (nothing is tracked, 0.003 s), 0 solutions;
    - duplicated-correspondences: finished, "degenerate" (rank 6 < 12) likewise;
    - collinear-points: accepted; failed at the 1 s limit, result "time_limit", error
      "time limit: the solve stopped after its time limit of 1 s (0 of 160 solutions
      found)", 141 of 160 paths unfinished (unlimited, outside the API: "incomplete",
      0 of 160 after the witness fallback, ~30 s);
    - line-through-epipole: accepted; failed at the 1 s limit in the optimal method's
      second gamma, 159 of 160 found (with 3 s it reached the witness fallback, 4 of
      160; unlimited: "incomplete", 159 of 160, ~30 s; the true configuration is the
      one lost, so no epipole warning shows).
    Which of finished/failed the last two give depends on the machine's speed; none is
    ever a 500, and the worker survives every one."""
    payloads = _degenerate_payloads()
    jobs = {}
    for name, p in payloads.items():
        r = client.post("/v1/jobs", json=p)
        assert r.status_code in (202, 422), (name, r.text)
        if r.status_code == 422:
            _locs(_is_problem(r, 422))
        else:
            jobs[name] = r.json()["id"]
    burst(settings, redis)
    outcome = {}
    for name, jid in jobs.items():
        r = client.get(f"/v1/jobs/{jid}")
        assert r.status_code == 200, r.text
        j = r.json()
        assert j["status"] in ("finished", "failed"), (name, j)
        assert j["attempts"] == 1, (name, j)
        if j["status"] == "failed":
            assert j["error"], (name, j)
            assert not any(leak in j["error"] for leak in LEAKS), j["error"]
        res = j["result"]
        if res is not None:
            assert res["status"] in ("complete", "incomplete", "excess", "degenerate", "time_limit")
            assert 0 <= res["n_solutions"] <= res["degree"] == 160
            assert all(math.isfinite(x) for s in res["solutions"] for cam in s["cameras"]
                       for row in cam for x in row)
        outcome[name] = (j["status"], res and res["status"])
    assert outcome["identical-points"] == ("finished", "degenerate")
    assert outcome["duplicated-correspondences"] == ("finished", "degenerate")


def test_openapi_example_is_an_accepted_instance(client):
    """The request example in the OpenAPI document (what schemathesis and API explorers
    send first) must be a minimal set the API accepts."""
    schema = client.get("/openapi.json").json()
    [example] = schema["components"]["schemas"]["SolveRequest"]["examples"]
    r = client.post("/v1/jobs", json=example)
    assert r.status_code == 202, r.text
    assert r.json()["problem"] == "1PPP+4PPL"


# --- numbers that reach Redis, and what a Redis error answers ----------------------------

@pytest.mark.parametrize("cursor", [2**31, 2**63 - 1, 2**63, 10**30])
def test_a_cursor_beyond_the_bound_is_a_422_naming_it(client, cursor):
    """Schemathesis's cursor=9223372036854775807 reached LRANGE, whose refusal was
    answered as an outage (503) while Redis was fine."""
    bid = client.post("/v1/batches", json={"items": [EXAMPLE5]}).json()["id"]
    jid = client.post("/v1/jobs", json=EXAMPLE5).json()["id"]
    for path in (f"/v1/batches/{bid}/results", f"/v1/jobs/{jid}/solutions"):
        body = _is_problem(client.get(path, params={"cursor": cursor}), 422)
        assert _locs(body) == ["query.cursor"], body


def test_the_largest_cursor_is_an_empty_page(client):
    from service.responses import MAX_CURSOR

    bid = client.post("/v1/batches", json={"items": [EXAMPLE5]}).json()["id"]
    r = client.get(f"/v1/batches/{bid}/results", params={"cursor": MAX_CURSOR})
    assert r.status_code == 200 and r.json()["items"] == [], r.text


def test_a_redis_command_error_is_a_logged_500(client, settings, redis, caplog):
    """A command Redis refuses (here WRONGTYPE: the batch's hash replaced by a string)
    is an internal error with its traceback in the log, not an outage."""
    from service.store import Keys

    bid = client.post("/v1/batches", json={"items": [EXAMPLE5]}).json()["id"]
    redis.set(Keys(settings.key_prefix).batch(bid), "not a hash")
    with caplog.at_level("ERROR", logger="trifocal.service"):
        r = client.get(f"/v1/batches/{bid}")
    body = _is_problem(r, 500)
    assert "Retry-After" not in r.headers and "logged" in body["detail"]
    [rec] = [x for x in caplog.records if x.name == "trifocal.service"]
    assert rec.exc_info and "WRONGTYPE" in str(rec.exc_info[1])


def test_an_unreachable_redis_is_a_503(settings):
    import warnings

    from fastapi.testclient import TestClient
    from redis import Redis
    from redis.backoff import NoBackoff
    from redis.retry import Retry

    from service.app import create_app
    from tests.svc.stack import free_port

    down = Redis(port=free_port(), socket_connect_timeout=1,  # nothing listens there
                 retry=Retry(NoBackoff(), 0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with TestClient(create_app(settings, down), raise_server_exceptions=False) as c:
            r = c.get("/v1/batches/" + "0" * 32)
    _is_problem(r, 503)
    assert r.headers["Retry-After"] == "5"

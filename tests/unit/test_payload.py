"""Validation and normalisation of the solve payload (solver_core.payload)."""

import copy
import json
import math

import numpy as np
import pytest

from solver_core.payload import (
    MAX_CORRESPONDENCES,
    METHODS,
    InputError,
    Instance,
    parse_payload,
    parse_payload_json,
)
from solver_core.problems import ALL_KINDS, PROBLEMS
from solver_core.settings import Settings, get_settings

# The time limits are settings, read at validation: the environment's (defaults 60, 600).
DEFAULT_TIME_LIMIT_S = get_settings().time_limit_s
MAX_TIME_LIMIT_S = get_settings().max_time_limit_s

# Example 5 of the paper (1PPP + 4PPL), 4-digit data.
EXAMPLE5 = [
    ("PPP", [[0.6132, 0.8549, 0.5979], [0.4599, 0.5713, 0.1812], [0.6863, 0.4508, 0.1834]]),
    ("PPL", [[0.4970, 0.6532, 0.8429], [0.5405, 0.8342, 0.6734], [0.2692, 0.8861, 0.1333]]),
    ("PPL", [[0.8933, 0.3375, 0.1054], [0.7062, 0.6669, 0.7141], [0.3328, 0.8228, 0.6781]]),
    ("PPL", [[0.6251, 0.9248, 0.9849], [0.3232, 0.5453, 0.6941], [0.3646, 0.1497, 0.1364]]),
    ("PPL", [[0.2896, 0.6909, 0.4914], [0.6898, 0.9855, 0.6777], [0.6519, 0.8469, 0.6855]]),
]


def example5(**top):
    obj = {"correspondences": [{"type": t, "views": copy.deepcopy(v)} for t, v in EXAMPLE5]}
    obj.update(top)
    return obj


def _errors(obj):
    with pytest.raises(InputError) as e:
        parse_payload(obj)
    return e.value.errors


def _locs(obj):
    return [e["loc"] for e in _errors(obj)]


def _scaled(v):
    v = np.asarray(v, float)
    return v / np.abs(v).max()


# ----------------------------------------------------------------------------------
# Valid payloads
# ----------------------------------------------------------------------------------


def test_example5_parses_to_1ppp_4ppl():
    inst = parse_payload(example5())
    assert isinstance(inst, Instance)
    assert inst.problem.name == "1PPP+4PPL" and inst.problem.degree == 160
    assert inst.view_order == (0, 1, 2)
    assert inst.kinds == ("PPP", "PPL", "PPL", "PPL", "PPL")
    assert inst.method == "auto" and inst.real_only is False
    assert inst.time_limit_s == DEFAULT_TIME_LIMIT_S and inst.intrinsics is None
    assert inst.seed_derived and 0 <= inst.seed < 2**63
    for (_, vs), triple in zip(EXAMPLE5, inst.views, strict=True):
        for raw, v in zip(vs, triple, strict=True):
            assert v.dtype == np.float64 and v.shape == (3,)
            assert np.allclose(v, _scaled(raw), rtol=0, atol=1e-15)
            assert not v.flags.writeable
    cc = inst.canonical_correspondences()
    assert [k for k, _ in cc] == list(inst.kinds)
    assert all(cc[i][1][j] is inst.views[i][j] for i in range(5) for j in range(3))


def test_parse_payload_json_matches_parse_payload():
    a = parse_payload(example5())
    b = parse_payload_json(json.dumps(example5()))
    c = parse_payload_json(json.dumps(example5()).encode())
    assert a.data_hash() == b.data_hash() == c.data_hash()
    assert a.seed == b.seed == c.seed


def test_options_are_read():
    inst = parse_payload(
        example5(options={"method": "witness", "seed": 7, "real_only": True, "time_limit_s": 2})
    )
    assert (inst.method, inst.seed, inst.seed_derived) == ("witness", 7, False)
    assert inst.real_only is True and inst.time_limit_s == 2.0
    assert isinstance(inst.time_limit_s, float)
    for m in METHODS:
        assert parse_payload(example5(options={"method": m})).method == m
    assert parse_payload(example5(options=None)).method == "auto"
    assert parse_payload(example5(options={})).method == "auto"
    assert parse_payload(example5(options={"seed": 2**63 - 1})).seed == 2**63 - 1
    top = parse_payload(example5(options={"time_limit_s": MAX_TIME_LIMIT_S})).time_limit_s
    assert top == MAX_TIME_LIMIT_S


def test_time_limits_are_settings():
    """One default and one largest time limit for the API, the CLI and this validator."""
    assert Settings.model_fields["time_limit_s"].default == 60
    assert Settings.model_fields["max_time_limit_s"].default == 600
    inst = parse_payload(example5(), Settings(time_limit_s=5, max_time_limit_s=30))
    assert inst.time_limit_s == 5.0
    with pytest.raises(InputError) as e:
        parse_payload(example5(options={"time_limit_s": 31}), Settings(max_time_limit_s=30))
    assert e.value.errors == [{"loc": "options.time_limit_s",
                               "msg": "out of range: need 0 < time_limit_s <= 30"}]


def test_time_limits_are_read_when_validating(monkeypatch):
    """Not at import: a changed environment applies once the settings are read again."""
    monkeypatch.setenv("TRIFOCAL_TIME_LIMIT_S", "7")
    monkeypatch.setenv("TRIFOCAL_MAX_TIME_LIMIT_S", "20")
    get_settings.cache_clear()
    try:
        assert parse_payload(example5()).time_limit_s == 7.0
        assert parse_payload_json(json.dumps(example5(options={"time_limit_s": 20}))) \
            .time_limit_s == 20.0
        assert _locs(example5(options={"time_limit_s": 21})) == ["options.time_limit_s"]
    finally:
        monkeypatch.undo()
        get_settings.cache_clear()


# ----------------------------------------------------------------------------------
# Normalisation
# ----------------------------------------------------------------------------------


def _one_ppp(views):
    """A valid minimal payload (1PPP + 4PPL) whose first correspondence has the given views."""
    obj = example5()
    obj["correspondences"][0]["views"] = views
    return obj


def test_largest_entry_becomes_plus_minus_one_exactly(rng):
    for _ in range(50):
        vs = [list(rng.standard_normal(3) * 10.0 ** rng.integers(-300, 300)) for _ in range(3)]
        inst = parse_payload(_one_ppp(vs))
        for raw, v in zip(vs, inst.views[0], strict=True):
            i = int(np.argmax(np.abs(raw)))
            assert abs(v[i]) == 1.0
            assert np.abs(v).max() == 1.0
            assert np.sign(v[i]) == np.sign(raw[i])  # orientation (sign of w) is kept
            assert np.allclose(v, np.asarray(raw) / abs(raw[i]), rtol=1e-15, atol=0)


def test_two_vectors_get_w_one():
    # [0, 0] is the principal point, not a zero vector.
    inst = parse_payload(_one_ppp([[0.25, -0.5], [4, 2], [0, -0.0]]))
    a, b, c = inst.views[0]
    assert np.array_equal(a, [0.25, -0.5, 1.0])
    assert np.array_equal(b, [1.0, 0.5, 0.25])
    assert np.array_equal(c, [0.0, 0.0, 1.0])


def test_dynamic_range_does_not_overflow():
    big = 1.7976931348623157e308
    inst = parse_payload(_one_ppp([[1e308, 1e308, 1e308], [-2, 4, 1], [big, -big, 5e-324]]))
    a, b, c = inst.views[0]
    assert np.array_equal(a, [1.0, 1.0, 1.0])
    assert np.array_equal(b, [-0.5, 1.0, 0.25])
    assert c[0] == 1.0 and c[1] == -1.0 and np.isfinite(c).all()
    inst = parse_payload(_one_ppp([[5e-324, 0, 0], [1e-310, 3e-311, 0], [10**300, 1, 1]]))
    assert np.array_equal(inst.views[0][0], [1.0, 0.0, 0.0])
    assert inst.views[0][1][0] == 1.0 and np.isfinite(inst.views[0][1]).all()


def test_negative_zero_is_plain_zero():
    a = parse_payload(_one_ppp([[-0.0, 0.0, 1], [0, -0.0, 2], [1, 1, 1]]))
    b = parse_payload(_one_ppp([[0, 0, 1], [0.0, 0.0, 2.0], [1, 1, 1]]))
    assert a.views[0][0].tobytes() == b.views[0][0].tobytes()
    assert a.data_hash() == b.data_hash() and a.seed == b.seed


# ----------------------------------------------------------------------------------
# Intrinsics
# ----------------------------------------------------------------------------------


def _K(f, cx, cy):
    return [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]


def test_intrinsics_map_points_and_lines_preserving_incidence(rng):
    Ks = [_K(800.0, 320.0, 240.0), _K(1200.0, 640.0, 360.0), _K(500.0, 10.0, -20.0)]
    obj = example5(intrinsics=Ks)
    # Correspondence 1 is PPL: points in views 0, 1 and a line in view 2 through a pixel.
    pix_pts = [np.array([*rng.uniform(0, 1000, 2), 1.0]) for _ in range(3)]
    d = np.array([*rng.standard_normal(2), 0.0])
    line = np.cross(pix_pts[2], pix_pts[2] + d)  # a pixel line through pix_pts[2]
    assert abs(line @ pix_pts[2]) < 1e-9 * np.abs(line).max() * np.abs(pix_pts[2]).max()
    obj["correspondences"][1]["views"] = [list(pix_pts[0][:2]), list(pix_pts[1]), list(line)]
    inst = parse_payload(obj)
    assert all(np.array_equal(K, Kin) for K, Kin in zip(inst.intrinsics, Ks, strict=True))
    a, b, l_cal = inst.views[1]
    for j, x in ((0, a), (1, b)):
        want = np.linalg.solve(np.array(Ks[j]), pix_pts[j])
        assert np.allclose(x, want / np.abs(want).max(), rtol=0, atol=1e-14)
        assert np.abs(x).max() == 1.0
    want = np.array(Ks[2]).T @ line
    assert np.allclose(l_cal, want / np.abs(want).max(), rtol=0, atol=1e-14)
    # The pixel point on the pixel line stays on the line in normalised coordinates.
    x_cal = np.linalg.solve(np.array(Ks[2]), pix_pts[2])
    assert abs(l_cal @ x_cal) < 1e-12 * np.linalg.norm(l_cal) * np.linalg.norm(x_cal)
    # Without the intrinsics the stored data would be the pixel data: the mapping happened.
    raw = parse_payload({**obj, "intrinsics": None})
    assert not np.allclose(raw.views[1][0], a)


def test_intrinsics_are_scale_free_and_huge_entries_are_fine():
    # A subnormal multiple of the identity is well conditioned: it is not singular.
    tiny = [[5e-324, 0, 0], [0, 5e-324, 0], [0, 0, 1.5e-323]]
    assert parse_payload(example5(intrinsics=[tiny] * 3)).intrinsics[1][0, 0] == 5e-324
    a = parse_payload(example5(intrinsics=[_K(2.0, 0.1, 0.2)] * 3))
    b = parse_payload(
        example5(intrinsics=[[[e * 1e307 for e in r] for r in _K(2.0, 0.1, 0.2)]] * 3)
    )
    for ta, tb in zip(a.views, b.views, strict=True):
        for va, vb in zip(ta, tb, strict=True):
            assert np.allclose(va, vb, rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "K",
    [
        [[1, 2, 3], [2, 4, 6], [0, 0, 1]],
        [[0, 0, 0], [0, 0, 0], [0, 0, 0]],
        [[1, 0, 0], [0, 1e-13, 0], [0, 0, 1]],
        [[1e308, 0, 0], [0, 1e-308, 0], [0, 0, 1]],
    ],
)
def test_singular_intrinsics(K):
    obj = example5(intrinsics=[_K(1, 0, 0), K, _K(1, 0, 0)])
    errs = _errors(obj)
    assert [e["loc"] for e in errs] == ["intrinsics[1]"]
    assert "singular" in errs[0]["msg"]


@pytest.mark.parametrize(
    "intr, loc",
    [
        ("K", "intrinsics"),
        ([_K(1, 0, 0)] * 2, "intrinsics"),
        ([_K(1, 0, 0)] * 4, "intrinsics"),
        ([_K(1, 0, 0), _K(1, 0, 0), [[1, 0], [0, 1]]], "intrinsics[2]"),
        ([_K(1, 0, 0), [1, 0, 0, 0, 1, 0, 0, 0, 1], _K(1, 0, 0)], "intrinsics[1]"),
        ([[[1, 0, 0], [0, 1, 0], [0, 0, float("nan")]], _K(1, 0, 0), _K(1, 0, 0)], "intrinsics[0]"),
        ([[[1, 0, 0], [0, True, 0], [0, 0, 1]], _K(1, 0, 0), _K(1, 0, 0)], "intrinsics[0]"),
        ([[[1, 0, 0], [0, 10**400, 0], [0, 0, 1]], _K(1, 0, 0), _K(1, 0, 0)], "intrinsics[0]"),
        ([_K(1, 0, 0), _K(1, 0, 0), {"f": 1}], "intrinsics[2]"),
    ],
)
def test_bad_intrinsics(intr, loc):
    assert _locs(example5(intrinsics=intr)) == [loc]


# ----------------------------------------------------------------------------------
# Seeds and the data hash
# ----------------------------------------------------------------------------------


def test_seed_derivation():
    a = parse_payload(example5())
    b = parse_payload(example5())
    assert a.seed == b.seed and a.seed_derived
    assert a.seed == int(a.data_hash()[:16], 16) & (2**63 - 1)
    assert len(a.data_hash()) == 64 and int(a.data_hash(), 16) >= 0

    changed = example5()
    changed["correspondences"][3]["views"][2][1] += 1e-12
    c = parse_payload(changed)
    assert c.seed != a.seed and c.data_hash() != a.data_hash()

    # method, real_only and time limit enter the hash; the seed does not.
    for opts in ({"method": "witness"}, {"real_only": True}, {"time_limit_s": 5.0}):
        assert parse_payload(example5(options=opts)).data_hash() != a.data_hash()
    explicit = parse_payload(example5(options={"seed": 12345}))
    assert explicit.seed == 12345 and not explicit.seed_derived
    assert explicit.data_hash() == a.data_hash()
    # Spelling the defaults out changes nothing.
    spelled = parse_payload(
        example5(
            options={"method": "auto", "real_only": False, "time_limit_s": DEFAULT_TIME_LIMIT_S}
        )
    )
    assert spelled.seed == a.seed


def test_seed_ignores_dict_key_order_but_not_kind_order():
    obj = example5(intrinsics=None, options={"real_only": True, "method": "optimal"})
    rev = {k: obj[k] for k in reversed(list(obj))}
    rev["options"] = {"method": "optimal", "real_only": True}
    rev["correspondences"] = [
        {"views": c["views"], "type": c["type"]} for c in obj["correspondences"]
    ]
    assert parse_payload(rev).seed == parse_payload(obj).seed
    assert parse_payload_json(json.dumps(rev, sort_keys=True)).seed == parse_payload(obj).seed
    swapped = example5()
    cs = swapped["correspondences"]
    cs[0], cs[1] = cs[1], cs[0]
    assert parse_payload(swapped).data_hash() != parse_payload(example5()).data_hash()


def test_equivalent_spellings_of_the_same_vector_hash_alike():
    a = parse_payload(_one_ppp([[1, 2], [2, 4, 2], [3, 3, 3]]))
    b = parse_payload(_one_ppp([[0.5, 1.0, 0.5], [1.0, 2.0, 1.0], [1, 1, 1]]))
    assert a.data_hash() == b.data_hash()


def test_the_vectorised_path_equals_the_element_wise_one(rng):
    """Lists of finite floats take one numpy normalisation (_well_formed_views); any
    other spelling (tuples, ints) the element-wise validators. Both must give the same
    read-only float64 views, bit for bit, and so the same hash and derived seed."""
    solved = 0
    for _ in range(60):
        # a minimal set in a random view order (relabelled), or a random non-minimal one
        if rng.random() < 0.8:
            perm = rng.permutation(3)
            kinds = ["".join(k[j] for j in perm) for k in PROBLEMS[rng.integers(66)].kinds]
        else:
            kinds = [str(k) for k in rng.choice(ALL_KINDS, size=int(rng.integers(1, 6)))]
        corr = []
        for k in kinds:
            views = []
            for letter in k:
                n = 2 if letter == "P" and rng.random() < 0.5 else 3
                v = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300)
                v[rng.random(n) < 0.2] = -0.0
                views.append([float(x) for x in v])
            corr.append({"type": k, "views": views})
        fast = {"correspondences": corr}
        slow = {"correspondences": [{"type": c["type"], "views": [tuple(v) for v in c["views"]]}
                                    for c in corr]}
        try:
            a = parse_payload(fast)
        except InputError as e:  # zero vectors, or not minimal: the same errors both ways
            with pytest.raises(InputError) as f:
                parse_payload(slow)
            assert f.value.errors == e.errors
            continue
        b = parse_payload(slow)
        assert a.data_hash() == b.data_hash() and a.seed == b.seed
        for ta, tb in zip(a.views, b.views, strict=True):
            for x, y in zip(ta, tb, strict=True):
                assert x.dtype == y.dtype == np.float64 and x.tobytes() == y.tobytes()
                assert not x.flags.writeable and not y.flags.writeable
        solved += 1
    assert solved >= 30


def test_the_hash_kept_from_parsing_is_the_hash_and_follows_replace():
    """parse_payload keeps the hash it derived the seed from; data_hash() returns it only
    while the fields it hashes are unchanged (solve's overrides replace() them)."""
    import dataclasses

    from solver_core.payload import _data_hash  # the computation itself

    inst = parse_payload(example5())
    fresh = _data_hash(inst.kinds, inst.views, inst.method, inst.real_only,
                       inst.time_limit_s, inst.anchor_tries)
    assert inst.data_hash() == fresh
    for change in ({"method": "optimal"}, {"real_only": True}, {"time_limit_s": 7.0},
                   {"certify": True}):
        other = dataclasses.replace(inst, **change)
        want = _data_hash(other.kinds, other.views, other.method, other.real_only,
                          other.time_limit_s, other.anchor_tries, other.certify)
        assert other.data_hash() == want != fresh, change
    assert dataclasses.replace(inst, seed=5).data_hash() == fresh  # the seed is not hashed


# ----------------------------------------------------------------------------------
# Relabelled payloads
# ----------------------------------------------------------------------------------


def _payload(kinds, rng):
    corr = []
    for k in kinds:
        corr.append({"type": k, "views": [list(rng.standard_normal(3)) for _ in k]})
    return {"correspondences": corr}


def test_lpp_payload_is_relabelled(rng):
    kinds = ["PPP", "LPP", "LPP", "LPP", "LPP"]
    inst = parse_payload(_payload(kinds, rng))
    assert inst.problem.name == "1PPP+4PPL"
    assert inst.view_order[0] == 1 and sorted(inst.view_order) == [0, 1, 2]
    assert inst.relabelling.input_problem == "1PPP+4LPP"
    o = inst.view_order
    cc = inst.canonical_correspondences()
    assert [k for k, _ in cc] == ["PPP", "PPL", "PPL", "PPL", "PPL"]
    for (ck, (r, u, v)), triple, k in zip(cc, inst.views, kinds, strict=True):
        assert r is triple[o[0]] and u is triple[o[1]] and v is triple[o[2]]
        assert ck == k[o[0]] + k[o[1]] + k[o[2]]
    # The stored views stay in the user's order.
    assert inst.kinds == tuple(kinds)


def test_plp_payload_swaps_views(rng):
    inst = parse_payload(_payload(["PLP", "PLP", "PPP", "PLP", "PLP"], rng))
    assert inst.view_order == (0, 2, 1) and inst.problem.name == "1PPP+4PPL"
    cc = inst.canonical_correspondences()
    assert np.array_equal(cc[0][1][1], inst.views[0][2])
    assert np.array_equal(cc[0][1][2], inst.views[0][1])


def test_problem_errors_become_input_errors_at_correspondences(rng):
    for kinds, words in (
        (["PPP", "PPL", "PPL", "PPL"], "not minimal"),
        (["PLL"] * 6 + ["LPL"] * 5, "no view is a point"),
        (["LLL"] * 6, "12, not 11"),
    ):
        errs = _errors(_payload(kinds, rng))
        assert [e["loc"] for e in errs] == ["correspondences"]
        assert words in errs[0]["msg"]


# ----------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------


def test_input_error_format():
    e = InputError([{"loc": "a", "msg": "x"}, {"loc": "b[1]", "msg": "y"}])
    assert str(e) == "a: x; b[1]: y"
    assert isinstance(e, ValueError) and e.errors[1] == {"loc": "b[1]", "msg": "y"}


def test_all_correspondence_errors_are_reported_at_once():
    obj = example5()
    cs = obj["correspondences"]
    cs[0]["views"][0] = [1, "x", 3]
    cs[1]["views"][2] = [1, 2]  # a line with 2 entries
    cs[2]["type"] = "PXL"
    cs[3]["views"][1] = [0, 0, 0]
    cs[4]["extra"] = 1
    obj["options"] = {"method": "fast"}
    errs = _errors(obj)
    locs = [e["loc"] for e in errs]
    assert locs == [
        "correspondences[0].views[0]",
        "correspondences[1].views[2]",
        "correspondences[2].type",
        "correspondences[3].views[1]",
        "correspondences[4].extra",
        "options.method",
    ]
    msgs = [e["msg"] for e in errs]
    assert "entry 1" in msgs[0] and "not a number" in msgs[0]
    assert msgs[1] == "wrong length: a line has 3 entries, got 2"
    assert msgs[2].startswith("unknown type 'PXL': expected one of " + ", ".join(ALL_KINDS))
    assert msgs[3] == "zero vector (a homogeneous vector must be nonzero)"
    assert msgs[4] == "unknown field"


@pytest.mark.parametrize(
    "vec, letter_pos, words",
    [
        ([1], 0, "wrong length: a point has 2 or 3 entries, got 1"),
        ([1, 2, 3, 4], 0, "wrong length: a point has 2 or 3 entries, got 4"),
        ([1, 2], 2, "wrong length: a line has 3 entries, got 2"),
        ([], 2, "wrong length: a line has 3 entries, got 0"),
        ([1, float("nan"), 1], 0, "non-finite entry"),
        ([1, float("inf"), 1], 2, "non-finite entry"),
        ([1, -float("inf")], 1, "non-finite entry"),
        ([10**400, 1, 1], 0, "number out of range"),
        ([1, True, 1], 0, "not a number"),
        ([1, None, 1], 0, "not a number"),
        ([1, "2", 1], 2, "not a number"),
        ([1, [2], 1], 2, "not a number"),
        ([1, {"x": 2}, 1], 1, "not a number"),
        ([0, 0, 0], 0, "zero vector"),
        ([0.0, -0.0, 0], 2, "zero vector"),
        ("1,2,3", 0, "expected a list of numbers"),
        ({"x": 1, "y": 2}, 1, "expected a list of numbers"),
        (None, 2, "expected a list of numbers"),
        (3.0, 0, "expected a list of numbers"),
    ],
)
def test_vector_errors(vec, letter_pos, words):
    obj = example5()
    obj["correspondences"][1]["views"][letter_pos] = vec  # PPL: positions 0, 1 points, 2 line
    errs = _errors(obj)
    assert {e["loc"] for e in errs} == {f"correspondences[1].views[{letter_pos}]"}
    assert any(words in e["msg"] for e in errs), errs


@pytest.mark.parametrize(
    "obj, loc, words",
    [
        ([], "body", "expected a JSON object"),
        ("hello", "body", "expected a JSON object"),
        (None, "body", "expected a JSON object"),
        ({}, "correspondences", "required"),
        ({"correspondences": {}}, "correspondences", "expected a list"),
        ({"correspondences": []}, "correspondences", "empty"),
        ({"correspondences": "PPP"}, "correspondences", "expected a list"),
        (
            {"correspondences": [{"type": "PLL", "views": [[1, 1], [1, 1, 1], [1, 1, 1]]}] * 12},
            "correspondences",
            "too many correspondences: 12 > 11 (a minimal problem has at most 11)",
        ),
        ({"correspondences": [3]}, "correspondences[0]", "expected an object"),
        ({"correspondences": [{"views": [[1, 1]] * 3}]}, "correspondences[0].type", "required"),
        ({"correspondences": [{"type": "PPP"}]}, "correspondences[0].views", "required"),
        (
            {"correspondences": [{"type": 5, "views": [[1, 1]] * 3}]},
            "correspondences[0].type",
            "string",
        ),
        (
            {"correspondences": [{"type": "ppp", "views": [[1, 1]] * 3}]},
            "correspondences[0].type",
            "upper",
        ),
        (
            {"correspondences": [{"type": "PPP", "views": [[1, 1]] * 2}]},
            "correspondences[0].views",
            "3 vectors",
        ),
        (
            {"correspondences": [{"type": "PPP", "views": "abc"}]},
            "correspondences[0].views",
            "3 vectors",
        ),
    ],
)
def test_structure_errors(obj, loc, words):
    errs = _errors(obj)
    assert errs[0]["loc"] == loc
    assert words in errs[0]["msg"]


def test_unknown_fields():
    assert _locs(example5(extra=1)) == ["extra"]
    assert _errors(example5(extra=1))[0]["msg"] == "unknown field"
    errs = _errors(example5(options={"seed": 1, "verbose": True}))
    assert [(e["loc"], e["msg"]) for e in errs] == [("options.verbose", "unknown option")]


@pytest.mark.parametrize(
    "opts, loc",
    [
        ("fast", "options"),
        ([1], "options"),
        ({"method": "fast"}, "options.method"),
        ({"method": 1}, "options.method"),
        ({"seed": -1}, "options.seed"),
        ({"seed": 2**63}, "options.seed"),
        ({"seed": 10**400}, "options.seed"),
        ({"seed": True}, "options.seed"),
        ({"seed": 1.0}, "options.seed"),
        ({"seed": "1"}, "options.seed"),
        ({"real_only": 1}, "options.real_only"),
        ({"real_only": "true"}, "options.real_only"),
        ({"time_limit_s": 0}, "options.time_limit_s"),
        ({"time_limit_s": -1.0}, "options.time_limit_s"),
        ({"time_limit_s": MAX_TIME_LIMIT_S + 1}, "options.time_limit_s"),
        ({"time_limit_s": float("nan")}, "options.time_limit_s"),
        ({"time_limit_s": float("inf")}, "options.time_limit_s"),
        ({"time_limit_s": 10**400}, "options.time_limit_s"),
        ({"time_limit_s": True}, "options.time_limit_s"),
        ({"time_limit_s": "60"}, "options.time_limit_s"),
    ],
)
def test_option_errors(opts, loc):
    assert _locs(example5(options=opts)) == [loc]


@pytest.mark.parametrize(
    "text",
    ["", "{", "[1, 2", "{'a': 1}", b"\xff\xfe\xfa", "[" * 100000 + "]" * 100000, "1" * 5000],
)
def test_invalid_json(text):
    with pytest.raises(InputError) as e:
        parse_payload_json(text)
    assert e.value.errors[0]["loc"] == "body"
    assert e.value.errors[0]["msg"].startswith("invalid JSON")


def test_json_text_errors_reach_the_element():
    text = json.dumps(example5()).replace("0.6132", "NaN", 1)
    with pytest.raises(InputError) as e:
        parse_payload_json(text)
    assert e.value.errors[0]["loc"] == "correspondences[0].views[0]"
    assert "non-finite" in e.value.errors[0]["msg"]
    with pytest.raises(InputError) as e:
        parse_payload_json(json.dumps(example5()).replace("0.6132", "1" + "0" * 400, 1))
    assert e.value.errors[0]["loc"] == "correspondences[0].views[0]"
    assert "number out of range" in e.value.errors[0]["msg"]
    with pytest.raises(InputError):
        parse_payload_json(12)


# ----------------------------------------------------------------------------------
# Fuzzing: nothing but InputError, and the loc names the element
# ----------------------------------------------------------------------------------

_ATOMS = [
    None,
    True,
    False,
    0,
    -0.0,
    1,
    -1,
    2.5,
    10**400,
    -(10**400),
    float("nan"),
    float("inf"),
    -float("inf"),
    1e308,
    5e-324,
    "",
    "PPP",
    "x" * 1000,
    "NaN",
    [],
    {},
    [[]],
    [None],
    {"a": []},
]


def _garbage(rng, depth=0):
    r = rng.random()
    if depth > 4 or r < 0.5:
        return _ATOMS[rng.integers(len(_ATOMS))]
    if r < 0.75:
        return [_garbage(rng, depth + 1) for _ in range(rng.integers(0, 5))]
    keys = ["type", "views", "correspondences", "options", "seed", "x", ""]
    return {
        keys[rng.integers(len(keys))]: _garbage(rng, depth + 1) for _ in range(rng.integers(0, 4))
    }


def _element_paths(obj):
    """Every place in a valid payload where garbage can go, with the loc it must yield."""
    out = [((), "body")]
    for i, c in enumerate(obj["correspondences"]):
        out.append((("correspondences", i), f"correspondences[{i}]"))
        out.append((("correspondences", i, "type"), f"correspondences[{i}].type"))
        out.append((("correspondences", i, "views"), f"correspondences[{i}].views"))
        for j in range(3):
            out.append((("correspondences", i, "views", j), f"correspondences[{i}].views[{j}]"))
            for e in range(len(c["views"][j])):
                out.append(
                    (("correspondences", i, "views", j, e), f"correspondences[{i}].views[{j}]")
                )
    out.append((("correspondences",), "correspondences"))
    out.append((("options",), "options"))
    for k in ("method", "seed", "real_only", "time_limit_s"):
        out.append((("options", k), f"options.{k}"))
    out.append((("intrinsics",), "intrinsics"))
    for m in range(3):
        out.append((("intrinsics", m), f"intrinsics[{m}]"))
        out.append((("intrinsics", m, 1, 2), f"intrinsics[{m}]"))
    return out


def _set(obj, path, value):
    if not path:
        return value
    node = obj
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return obj


def test_fuzz_only_input_errors_with_element_locs(rng):
    base = example5(options={"seed": 1, "method": "auto"}, intrinsics=[_K(2, 0.1, 0.2)] * 3)
    parse_payload(base)
    paths = _element_paths(base)
    n_errors = 0
    for _trial in range(400):
        path, loc = paths[rng.integers(len(paths))]
        value = _garbage(rng)
        obj = _set(copy.deepcopy(base), path, value)
        try:
            parse_payload(obj)
        except InputError as e:
            n_errors += 1
            assert e.errors and all(isinstance(x["loc"], str) for x in e.errors)
            assert str(e)
            # The element we broke is named (or something inside it, or the list as a whole
            # where the breakage changed the problem, e.g. a type that is still a valid kind).
            assert any(
                x["loc"] == loc
                or x["loc"].startswith(loc + ".")
                or x["loc"].startswith(loc + "[")
                or (x["loc"] == "correspondences" and loc.startswith("correspondences"))
                or (loc == "body" and x["loc"] in ("body", "correspondences"))
                for x in e.errors
            ), (path, value, e.errors)
        except Exception as e:  # noqa: BLE001 - the point of the test
            pytest.fail(f"{type(e).__name__} for {path}={value!r:.80}: {e}")
    assert n_errors > 300


def test_fuzz_targeted_malformed_payloads():
    good = example5()
    cases = [
        (
            {**good, "correspondences": [{"type": "PPP", "views": [[1, 2]] * 3}, None]},
            "correspondences[1]",
        ),
        ({**good, "correspondences": [[1, 2, 3]] * 5}, "correspondences[0]"),
        ({**good, "correspondences": 10**400}, "correspondences"),
        ({**good, "correspondences": float("nan")}, "correspondences"),
        ({**good, "intrinsics": 10**400}, "intrinsics"),
        ({**good, "intrinsics": [[[10**400] * 3] * 3] * 3}, "intrinsics[0]"),
        ({**good, "intrinsics": [[[-0.0] * 3] * 3] * 3}, "intrinsics[0]"),
        ({**good, "intrinsics": {"K": 1}}, "intrinsics"),
        ({**good, "options": {"seed": -(10**400)}}, "options.seed"),
        ({**good, 1: 2}, "<a number key>"),
        ({**good, (1, 2): 3}, "<a list key>"),
        ({**good, "x" * 100: 3}, "x" * 40 + "..."),
        (
            {"correspondences": [{"type": "PPP", "views": [[1, 2], [3, 4], [5, 6]], 7: 1}]},
            "correspondences[0].<a number key>",
        ),
    ]
    bad_entry = [
        "1",
        None,
        True,
        [1],
        {"a": 1},
        10**400,
        -(10**400),
        float("nan"),
        float("-inf"),
        b"1",
        1j,
        object(),
        (1,),
        set(),
    ]
    for i, b in enumerate(bad_entry):
        obj = example5()
        obj["correspondences"][i % 5]["views"][i % 3][i % 2] = b
        cases.append((obj, f"correspondences[{i % 5}].views[{i % 3}]"))
    bad_vec = [
        [],
        [1],
        [1, 2, 3, 4],
        [[1, 2, 3]],
        "abc",
        5,
        {"x": 1},
        None,
        [0, 0, 0],
        [-0.0, 0.0, -0.0],
    ]
    for i, b in enumerate(bad_vec):
        obj = example5()
        obj["correspondences"][i % 5]["views"][(i + 1) % 3] = b
        cases.append((obj, f"correspondences[{i % 5}].views[{(i + 1) % 3}]"))
    for t in ["", "PP", "PPPP", "XYZ", "LLLL", "p", None, 3, ["PPP"], {"t": 1}]:
        obj = example5()
        obj["correspondences"][2]["type"] = t
        cases.append((obj, "correspondences[2].type"))
    assert len(cases) >= 40
    for obj, loc in cases:
        try:
            errs = _errors(obj)
        except Exception as e:  # noqa: BLE001
            pytest.fail(f"{type(e).__name__}: {e} for loc {loc}")
        assert loc in [e["loc"] for e in errs], (loc, errs)


def test_max_correspondences_constant():
    assert MAX_CORRESPONDENCES == 11
    ok = {"correspondences": [{"type": "PLL", "views": [[1, 2], [1, 1, 1], [1, 2, 3]]}] * 11}
    assert parse_payload(ok).problem.name == "11PLL"
    assert math.isfinite(DEFAULT_TIME_LIMIT_S) and DEFAULT_TIME_LIMIT_S > 0


def test_remembered_intrinsics_give_what_validating_them_gives(rng, monkeypatch):
    """Valid K are remembered by their entries (payload._VALID_INTRINSICS): a payload
    parsed with the cache empty, then again from it, with K spelled in ints, gives the
    same bytes and hash; an invalid K is never remembered and is named every time."""
    import solver_core.payload as payload_module

    monkeypatch.setattr(payload_module, "_VALID_INTRINSICS", {})
    K = [[1200.0, 0.0, 640.0], [0.0, 1180.0, 360.0], [0.0, 0.0, 1.0]]
    Ki = [[1200, 0, 640], [0, 1180, 360], [0, 0, 1]]
    first = parse_payload(example5(intrinsics=[K, K, K]))
    assert len(payload_module._VALID_INTRINSICS) == 1
    again = parse_payload(example5(intrinsics=[Ki, K, Ki]))
    assert again.data_hash() == first.data_hash()
    for ta, tb in zip(first.views, again.views):
        for x, y in zip(ta, tb):
            assert x.tobytes() == y.tobytes() and not y.flags.writeable
    assert all(not k.flags.writeable for k in again.intrinsics)
    singular = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]
    for _ in range(2):
        assert _locs(example5(intrinsics=[K, singular, K])) == ["intrinsics[1]"]
    assert len(payload_module._VALID_INTRINSICS) == 1

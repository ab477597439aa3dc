"""The anchor method (options.method "anchor"): validation, the solve's checks and
answer on held-out synthetic scenes, and the CLI (trifocal solve --method anchor,
trifocal anchors build / verify).

Uses the packaged 3PPP+1PPL anchor set when it is stored, else a small one built once
per session (~20 s) into a temporary directory that anchors.ANCHOR_DIR points to.
"""

import json

import numpy as np
import pytest

from solver_core import anchors, cli
from solver_core import payload as pl
from solver_core.cameras import tight_residuals
from solver_core.filters import empty_stages
from solver_core.payload import InputError, parse_payload
from solver_core.problems import PROBLEMS, REGISTRY, auto_method
from solver_core.solve import DEFAULT_ANCHOR_TRIES, solve, solve_canonical
from solver_core.tolerances import TIGHT_TOL

PROBLEM = "3PPP+1PPL"
KINDS = anchors.LAYOUTS[PROBLEM].kinds
INSTANCES = 20
TRIES = 16  # anchors tried per instance in the truth test (the option's default: 3; the
# small set built here reaches the truth in ~30% of forward scenes with 16, ~15% with 3)


@pytest.fixture(scope="session")
def stored_anchor_dir(tmp_path_factory):
    """A directory holding a 3PPP+1PPL anchor set: the packaged one, else a small one."""
    if anchors.anchor_path(PROBLEM, anchors.ANCHOR_DIR).exists():
        return anchors.ANCHOR_DIR
    from solver_core import anchor_build as ab

    d = tmp_path_factory.mktemp("anchors")
    ab.build_anchor_set(PROBLEM, ab.BuildOptions(candidates=300, train=300)).save(d)
    return d


@pytest.fixture
def anchor_dir(stored_anchor_dir, monkeypatch):
    monkeypatch.setattr(anchors, "ANCHOR_DIR", stored_anchor_dir)
    return stored_anchor_dir


def _held_out_seed(rng):
    """A scene seed that no anchor or training scene was made from."""
    from solver_core.anchor_build import BuildOptions

    seed = int(rng.integers(1, 2**31))
    return seed + 1 if seed == BuildOptions().seed else seed


def _payload(data, **options):
    """Calibrated views (identity intrinsics: intrinsics null) of one sample's rows."""
    return {"correspondences": [{"type": k, "views": [[float(x) for x in v] for v in data[c]]}
                                for c, k in enumerate(KINDS)],
            "options": options or None}


def _random_payload(problem, rng, **options):
    corr = [{"type": k, "views": [rng.standard_normal(3).tolist() for _ in range(3)]}
            for k in REGISTRY[problem].kinds]
    return {"correspondences": corr, "options": options or None}


# ----------------------------------------------------------------------------------
# validation


def test_constants_agree_with_the_anchor_module():
    """payload keeps copies (the API imports no numba): they must be anchors' values."""
    assert pl.ANCHOR_PROBLEMS == anchors.ANCHOR_PROBLEMS
    assert pl.DEFAULT_ANCHOR_TRIES == DEFAULT_ANCHOR_TRIES == anchors.DEFAULT_TRIES
    assert "anchor" in pl.METHODS
    # auto means complete solution sets: it never picks the anchor method
    assert {auto_method(p) for p in PROBLEMS} <= {"elimination", "optimal", "witness"}


def test_payload_accepts_anchor_and_tries(rng):
    S = anchors.scene_samples(PROBLEM, ("forward",), 1, seed=_held_out_seed(rng))
    inst = parse_payload(_payload(S.data[0], method="anchor"))
    assert (inst.method, inst.anchor_tries) == ("anchor", pl.DEFAULT_ANCHOR_TRIES)
    for tries in (1, 5, pl.MAX_ANCHOR_TRIES):
        assert parse_payload(_payload(S.data[0], method="anchor",
                                      anchor_tries=tries)).anchor_tries == tries
    # the option is part of the anchor method's job identity (and derived seed) ...
    a = parse_payload(_payload(S.data[0], method="anchor"))
    b = parse_payload(_payload(S.data[0], method="anchor", anchor_tries=5))
    spelled = parse_payload(_payload(S.data[0], method="anchor", anchor_tries=3))
    assert a.data_hash() != b.data_hash() and a.seed != b.seed
    assert a.data_hash() == spelled.data_hash()
    # ... and changes nothing for the other methods, which ignore it
    w = parse_payload(_payload(S.data[0], method="witness"))
    w5 = parse_payload(_payload(S.data[0], method="witness", anchor_tries=5))
    assert w.data_hash() == w5.data_hash() and w5.anchor_tries == 5


@pytest.mark.parametrize("bad", [0, 65, -1, 2.5, True, "3", [3]])
def test_payload_rejects_bad_anchor_tries(rng, bad):
    obj = _random_payload(PROBLEM, rng, method="anchor", anchor_tries=bad)
    with pytest.raises(InputError) as e:
        parse_payload(obj)
    assert [x["loc"] for x in e.value.errors] == ["options.anchor_tries"]
    assert "anchor_tries" in e.value.errors[0]["msg"] or "integer" in e.value.errors[0]["msg"]


def test_payload_rejects_a_problem_without_anchors(rng):
    other = next(p.name for p in PROBLEMS if p.name not in anchors.ANCHOR_PROBLEMS)
    with pytest.raises(InputError) as e:
        parse_payload(_random_payload(other, rng, method="anchor"))
    (err,) = e.value.errors
    assert err["loc"] == "options.method"
    assert other in err["msg"] and all(p in err["msg"] for p in anchors.ANCHOR_PROBLEMS)
    assert "'auto'" in err["msg"] and "'witness'" in err["msg"]
    # the same answer when the Python API's method= names it
    with pytest.raises(InputError) as e:
        solve(_random_payload(other, rng, method="witness"), method="anchor")
    assert [x["loc"] for x in e.value.errors] == ["options.method"]


def test_unstored_anchor_set_and_complex_data_are_refused(rng, monkeypatch, tmp_path):
    S = anchors.scene_samples(PROBLEM, ("forward",), 1, seed=_held_out_seed(rng))
    monkeypatch.setattr(anchors, "ANCHOR_DIR", tmp_path)  # nothing stored there
    with pytest.raises(InputError) as e:
        solve(_payload(S.data[0], method="anchor"))
    (err,) = e.value.errors
    assert err["loc"] == "options.method" and "trifocal anchors build" in err["msg"]
    corr = [(k, tuple(v * (1 + 0.5j) + 0.1j for v in S.data[0, c])) for c, k in enumerate(KINDS)]
    with pytest.raises(InputError) as e:
        solve_canonical(REGISTRY[PROBLEM], corr, seed=0, method="anchor")
    assert e.value.errors[0]["loc"] == "options.method"
    assert "complex" in e.value.errors[0]["msg"]


# ----------------------------------------------------------------------------------
# solving


def test_anchor_solve_on_held_out_scenes(rng, anchor_dir):
    """Every returned solution is real, passes the tight check and cheirality; across 20
    held-out forward scenes the true configuration is found at least once."""
    S = anchors.scene_samples(PROBLEM, ("forward",), INSTANCES, seed=_held_out_seed(rng))
    version = anchors.load_anchor_set(PROBLEM, anchor_dir).version
    found = 0
    for i in range(INSTANCES):
        res = solve(_payload(S.data[i], method="anchor", anchor_tries=TRIES))
        out = res.to_json()
        n = res.n_solutions
        assert out["status"] == ("partial" if n else "no_solution")
        assert len(out["warnings"]) == 1
        assert res.view_order == (0, 1, 2) and res.problem == PROBLEM
        st = out["stats"]
        assert st["method"] == "anchor" and st["paths"] == st["anchors_tried"] <= TRIES
        assert st["anchors_reached"] <= st["anchors_tried"] and st["anchor_tries"] == TRIES
        assert {"seed", "seed_derived", "seconds"} <= set(st)
        assert set(out["stages"]) == set(empty_stages())
        assert out["stages"]["endpoints"] == st["anchors_tried"]
        assert out["stages"]["distinct"] == n <= out["stages"]["tight"]
        assert out["versions"]["anchor_set"] == version
        assert out["n_real"] == n and all(s["real"] for s in out["solutions"])
        corr = [(k, tuple(S.data[i, c])) for c, k in enumerate(KINDS)]
        hit = False
        for s in res.solutions:
            assert s.real and s.cheiral is True
            assert all(np.isrealobj(a) for a in (s.R2, s.R3, s.t2, s.t3))
            t = np.concatenate([s.t2, s.t3])[None]
            recomputed = tight_residuals(corr, s.R2[None], s.R3[None], t)[0]
            assert s.residual <= TIGHT_TOL and recomputed <= TIGHT_TOL
            hit |= bool(anchors.same_configuration(
                s.R2[None], s.t2[None], s.R3[None], s.t3[None],
                tuple(a[i:i + 1] for a in S.truth_frame), 1e-6)[0])
        if n > 1:  # distinct configurations only (merged when two anchors coincide)
            keys = np.array([s.key() for s in res.solutions])
            gaps = np.abs(keys[:, None] - keys[None]).max(axis=2) + np.eye(n)
            assert gaps.min() > 1e-6
        found += hit
    assert found >= 1, f"the true configuration was found in none of {INSTANCES} scenes"


def test_cli_solve_method_anchor(rng, anchor_dir, tmp_path, capsys):
    S = anchors.scene_samples(PROBLEM, ("forward",), 1, seed=_held_out_seed(rng))
    f = tmp_path / "sample.json"
    f.write_text(json.dumps(_payload(S.data[0])))
    rc = cli.main(["solve", str(f), "--method", "anchor", "--compact"])
    out = json.loads(capsys.readouterr().out)
    assert out["stats"]["method"] == "anchor"
    assert out["status"] in ("partial", "no_solution")
    assert rc == (0 if out["status"] == "partial" else 1)


def test_cli_anchors_build_and_verify(tmp_path, capsys):
    d = tmp_path / "sets"
    argv = ["anchors", "build", "--problem", PROBLEM, "--candidates", "30", "--train", "30",
            "--out", str(d), "--quiet"]
    assert cli.main(argv) == 0
    line = json.loads(capsys.readouterr().out)
    assert line["problem"] == PROBLEM and line["anchors"] >= 1
    assert (d / f"{PROBLEM}.npz").exists() and not (d / f"{PROBLEM}.partial.npz").exists()
    assert cli.main(argv) == 0  # built: skipped
    assert "skipped" in json.loads(capsys.readouterr().out)
    rc = cli.main(["anchors", "verify", "--dir", str(d), "--json"])
    v = json.loads(capsys.readouterr().out)
    assert v["problem"] == PROBLEM and rc == (0 if v["ok"] else 1)
    assert cli.main(["anchors", "verify", "--dir", str(d), "--problem", "1PPP+4PPL",
                     "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["error"] == "not built"
    # retrain: the set's selector on more labelled scenes, written where --out says
    out = tmp_path / "retrained"
    assert cli.main(["anchors", "retrain", "--problem", PROBLEM, "--selector-train", "10",
                     "--dir", str(d), "--out", str(out), "--threads", "1", "--quiet"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["problem"] == PROBLEM and r["selector_scenes"] == 3 * (30 + 30 + 10)
    assert r["anchor_set"] != r["anchor_set_before"]
    again = anchors.load_anchor_set(PROBLEM, out)
    assert again.version == r["anchor_set"]
    assert again.meta["build_options"]["selector_train"] == 10
    assert not (out / f"{PROBLEM}.retrain.partial.npz").exists()
    assert cli.main(["anchors", "retrain", "--problem", "1PPP+4PPL", "--selector-train", "10",
                     "--dir", str(d)]) == 2  # not built there


def _comparable(res):
    out = res.to_json()
    out["stats"].pop("seconds")  # a batched instance's is its share of the batch
    return out


def test_solve_many_gives_each_instance_what_solve_gives(rng, anchor_dir):
    """One batched call (solve_many) over instances of several families, noise, anchor
    tries, one degenerate and one invalid item: each result equals solve()'s of the same
    payload, entry for entry (the same kernel paths and checks, batched), and the
    invalid item's InputError names the same element as solve()'s."""
    from solver_core.solve import solve_many

    payloads = []
    for f, fam in enumerate(("object", "forward", "sideways")):
        S = anchors.scene_samples(PROBLEM, (fam,), 12, seed=_held_out_seed(rng),
                                  noise_px=0.5 * f)
        payloads += [_payload(S.data[i], method="anchor", anchor_tries=1 + i % 4,
                              seed=i) for i in range(12)]
    x = [0.1, 0.2, 1.0]  # identical points: rank-deficient rows
    payloads.insert(5, {"correspondences": [{"type": k, "views": [x, x, [1.0, 0.0, -0.1]]
                                             if k == "PPL" else [x, x, x]} for k in KINDS],
                        "options": {"method": "anchor"}})
    bad = _payload(S.data[0], method="anchor")
    bad["correspondences"][2]["views"][1] = [0.0, 0.0, 0.0]
    payloads.insert(9, bad)
    many = solve_many(payloads)
    assert len(many) == len(payloads)
    solved = 0
    for p, got in zip(payloads, many):
        try:
            want = solve(p)
        except InputError as e:
            assert isinstance(got, InputError) and got.errors == e.errors
            assert any(err["loc"] == "correspondences[2].views[1]" for err in got.errors)
            continue
        assert _comparable(got) == _comparable(want)
        solved += got.n_solutions > 0
    assert many[5].status == "degenerate"
    assert solved >= 5, f"only {solved} of 36 instances got a solution"


def test_solve_many_refuses_what_solve_refuses(rng, monkeypatch, tmp_path):
    """A problem whose anchor set is not stored: every item gets solve()'s InputError
    (loc options.method), not an exception for the whole call."""
    from solver_core.solve import solve_many

    monkeypatch.setattr(anchors, "ANCHOR_DIR", tmp_path)
    S = anchors.scene_samples(PROBLEM, ("object",), 2, seed=_held_out_seed(rng))
    out = solve_many([_payload(S.data[i], method="anchor") for i in range(2)])
    assert all(isinstance(e, InputError) for e in out)
    assert all(e.errors[0]["loc"] == "options.method" for e in out)


# ----------------------------------------------------------------------------------
# 1PPP+4PPL: the closed form's physical mode instead of anchor paths


def _payload_of(problem, data, **options):
    kinds = anchors.LAYOUTS[problem].kinds
    return {"correspondences": [{"type": k, "views": [[float(x) for x in v] for v in data[c]]}
                                for c, k in enumerate(kinds)],
            "options": options or None}


def test_anchor_method_of_1ppp_4ppl_is_the_physical_closed_form(rng):
    """Every held-out noiseless sample's true configuration is among the answers (the
    anchor set reached it on 7-14 %), each answer real, tight and with the points in
    front, and solve_many's batch gives what solve() gives one at a time."""
    from solver_core.solve import solve_many

    S = anchors.scene_samples("1PPP+4PPL", ("object", "forward", "sideways", "wide"), 6,
                              seed=_held_out_seed(rng))
    R2, t2, R3, t3 = S.truth_frame
    pays = [_payload_of("1PPP+4PPL", S.data[n], method="anchor") for n in range(len(S))]
    results = [solve(p) for p in pays]
    for n, r in enumerate(results):
        assert r.status == "partial" and r.solutions, r.warnings
        assert r.stats["closed_form"] is True and r.stats["paths"] == 0
        assert r.versions["anchor_set"] is None
        assert "closed form" in r.warnings[0]
        truth = np.concatenate([t2[n], t3[n]])
        truth /= np.linalg.norm(truth)
        found = 0
        for s in r.solutions:
            assert s.real and s.cheiral is True and s.residual <= TIGHT_TOL
            t = np.concatenate([s.t2, s.t3]) / np.linalg.norm(np.concatenate([s.t2, s.t3]))
            found += (np.abs(s.R2 - R2[n]).max() < 1e-6 and np.abs(s.R3 - R3[n]).max() < 1e-6
                      and min(np.abs(t - truth).max(), np.abs(t + truth).max()) < 1e-6)
        assert found == 1, n
    for a, b in zip(solve_many(pays), results):
        assert len(a.solutions) == len(b.solutions)
        for x, y in zip(a.solutions, b.solutions):
            assert np.array_equal(x.key(), y.key())

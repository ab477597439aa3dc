"""Interval certificates (solver_core.certify): Example 5 certified (160 unique zeros,
pairwise disjoint, 18 proven real, 142 proven non-real), a moved point not certified, a
zero of the randomised system that is no solution excluded, near-duplicates reported
as one cluster, genuineness proven without PPP, options.certify's validation, and the
ball kernels (constant blocks × monomials) against the solver's float kernel."""

import copy
import json

import numpy as np
import pytest

from solver_core import certify as C
from solver_core.geometry import canonical_order, stacked_rows, synthetic_scene
from solver_core.payload import InputError, parse_payload
from solver_core.problems import REGISTRY
from solver_core.solve import solve, solve_canonical
from solver_core.tracker import Code, gamma_homotopy, track
from solver_core.witness_set import load_witness_set

E5 = "1PPP+4PPL"


@pytest.fixture(scope="module")
def e5(example5_text, example5_result):
    """(problem, canonical correspondences, chart system, copies of the solutions)."""
    inst = parse_payload(json.loads(example5_text))
    assert example5_result.stats["method"] == "witness"
    corr = canonical_order(inst.canonical_correspondences())
    return inst.problem, corr, load_witness_set().system, example5_result.solutions


@pytest.fixture(scope="module")
def e5_certified(example5_text):
    payload = json.loads(example5_text)
    payload["options"] = {**(payload.get("options") or {}), "certify": True}
    return solve(payload)


def test_example5_all_160_certified_18_real(e5_certified):
    res = e5_certified
    out = res.to_json()
    st = out["stats"]["certificates"]
    assert out["status"] == "complete" and out["certified"] is True
    assert out["n_solutions"] == 160 and out["n_real"] == 18
    assert st["unique_zero"] == st["distinct"] == 160
    assert (st["real"], st["non_real"], st["real_undecided"]) == (18, 142, 0)
    assert st["excluded"] == 0 and st["clusters"] == 0
    assert out["stages"]["certified"] == 160 and out["stages"]["excluded"] == 0
    # the proof agrees with the numerical realness of every solution
    assert all(s["certified"]["real"] is s["real"] for s in out["solutions"])
    assert all(s["certified"]["genuine"] == "numerical" for s in out["solutions"])  # #PPP > 0
    assert all(s["certified"]["physical"] is True for s in out["solutions"])
    assert all(s["certified"]["bits"] in C.BITS for s in out["solutions"])
    assert max(s["certified"]["radius"] for s in out["solutions"]) < 1e-6


def test_example5_boxes_are_pairwise_disjoint(e5):
    problem, corr, system, sols = e5
    cert = C.certify_points(problem, corr, system, np.array([s.x for s in sols]))
    bounds = np.array([C._intervals(c.box) for c in cert.certificates])
    assert C.overlapping_pairs(bounds) == [] and cert.clusters == []
    # the sweep finds what comparing all pairs finds: the boxes grown until they meet
    grown = bounds.copy()
    mid = bounds.mean(axis=2, keepdims=True)
    grown = mid + (bounds - mid) * 1e9
    brute = [(i, j) for i in range(len(grown)) for j in range(i + 1, len(grown))
             if np.all((grown[i, :, 0] <= grown[j, :, 1]) & (grown[j, :, 0] <= grown[i, :, 1]))]
    assert brute, "grow the boxes more: the comparison is empty"
    assert sorted(tuple(sorted(p)) for p in C.overlapping_pairs(grown)) == brute


def test_certification_is_unaffected_by_solve_of_the_same_seed(example5_result, e5_certified):
    # certify does not change the solve: the same derived seed, the same solutions
    assert e5_certified.stats["seed"] == example5_result.stats["seed"]
    a = sorted(np.round(s.key().real, 8).tolist() for s in example5_result.solutions)
    b = sorted(np.round(s.key().real, 8).tolist() for s in e5_certified.solutions)
    assert a == b


def test_a_moved_solution_is_not_certified(e5):
    problem, corr, system, sols = e5
    x = sols[0].x
    ok = C.certify_points(problem, corr, system, x[None]).certificates[0]
    assert ok.unique_zero
    moved = x.copy()
    moved[0:8] += 1e-3 * (1 + 1j)
    bad = C.certify_points(problem, corr, system, moved[None]).certificates[0]
    assert not bad.unique_zero and bad.radius is None and bad.real is None


def test_a_zero_of_the_randomised_system_off_the_stacked_rows_is_excluded(e5):
    """Endpoints of the witness homotopy that solve the 11 randomised equations but not
    all 21 stacked rows (#PPP = 1: the randomised system has extra zeros): certified
    unique zeros, excluded by the interval evaluation of the rows."""
    problem, corr, _, _ = e5
    ws = load_witness_set()
    rows = stacked_rows(corr)
    target = problem.randomizer() @ rows
    target /= np.linalg.norm(target, axis=1, keepdims=True)
    P, Q = gamma_homotopy(ws.L, target, 0.6 + 0.8j)
    r = track(ws.system, P, Q, ws.points[:120], threads=1)
    phi = ws.system.features(r.x)
    res = np.abs(phi @ rows.T).max(axis=1) / np.linalg.norm(phi, axis=1)
    pick = np.flatnonzero((r.codes == Code.SUCCESS) & (res > 1e-3) & (r.condition < 1e6))[:3]
    assert len(pick), "no regular non-genuine endpoint among the first paths"
    cert = C.certify_points(problem, corr, ws.system, r.x[pick])
    for c in cert.certificates:
        assert c.unique_zero and c.genuine == "excluded"
    # and certify_solutions drops such points, saying so in the summary
    sols = copy.deepcopy(e5[3][:2])
    sols[1].x = r.x[pick[0]]
    kept, summary = C.certify_solutions(problem, corr, ws.system, sols)
    assert len(kept) == 1 and summary["excluded"] == 1


def test_two_near_duplicates_are_one_cluster_proven_one_zero(e5):
    problem, corr, system, sols = e5
    twins = copy.deepcopy([sols[0], sols[0], sols[1]])
    twins[1].x = twins[1].x * (1 + 1e-13)
    kept, summary = C.certify_solutions(problem, corr, system, twins)
    assert len(kept) == 2 and summary["clusters"] == 1 and summary["merged"] == 1
    assert kept[0].certified["cluster"] == 2 and "cluster" not in kept[1].certified
    assert kept[0].certified["same_zero"] is True and summary["duplicates_proven"] == 1
    assert summary["distinct"] == 2


def test_without_ppp_genuineness_is_proven(rng):
    """5PPL+1PLL (#PPP = 0): 11 of the 16 rows cut out the same zeros, so a certified
    zero of them satisfies every stacked row: genuine 'proven'; real data, so realness
    is decided for every solution and agrees with the numerical test."""
    p = REGISTRY["5PPL+1PLL"]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    payload = {"correspondences": [{"type": k, "views": [list(map(float, v)) for v in vs]}
                                   for k, vs in corr], "options": {"certify": True}}
    out = solve(payload).to_json()
    st = out["stats"]["certificates"]
    assert out["status"] == "complete" and out["certified"] is True
    assert st["genuine_proven"] == st["distinct"] == p.degree
    assert st["real"] == out["n_real"] and st["real_undecided"] == 0
    assert all(s["certified"]["real"] is s["real"] for s in out["solutions"])


def test_exact_rows_hold_the_float_rows_and_the_genuine_selection(e5):
    _, corr, _, _ = e5
    ex = C.exact_rows(corr, 53)
    rows = stacked_rows(corr)
    assert ex.keep is None and ex.B is None  # #PPP > 0
    assert all(ex.rows[a, b].contains(C.acb(complex(rows[a, b]))) or
               abs(complex(ex.rows[a, b].mid()) - rows[a, b]) < 1e-15
               for a in range(rows.shape[0]) for b in range(27))
    # no PPP: 2 of each 3-row block and every PLL row, 11 in all, and rows = B·rows[keep]
    no_ppp = [(k, v) for k, v in corr if k == "PPL"] + [("PLL", corr[0][1])] * 3
    ex = C.exact_rows(no_ppp, 106)
    assert ex.keep is not None and len(ex.keep) == 11 and len(set(ex.keep)) == 11
    kept = C.acb_mat([[ex.rows[r, j] for j in range(27)] for r in ex.keep])
    D = ex.B * kept - ex.rows
    assert all(D[a, b].contains(0) and float(D[a, b].rad()) < 1e-12
               for a in range(D.nrows()) for b in range(27))


@pytest.mark.parametrize("bad", ["yes", 1, 0, [], {}])
def test_certify_option_must_be_a_boolean(example5_text, bad):
    payload = json.loads(example5_text)
    payload["options"] = {"certify": bad}
    with pytest.raises(InputError) as e:
        parse_payload(payload)
    assert e.value.errors[0]["loc"] == "options.certify"
    assert "expected a boolean" in e.value.errors[0]["msg"]


def test_certify_option_default_hash_and_seed(example5_text):
    payload = json.loads(example5_text)
    base = payload.get("options") or {}
    plain = parse_payload(payload)
    payload["options"] = {**base, "certify": True}
    cert = parse_payload(payload)
    payload["options"] = {**base, "certify": False}
    off = parse_payload(payload)
    assert plain.certify is False and cert.certify is True
    # another job, but the same derived seed: a certified solve certifies the same answer
    assert cert.data_hash() != plain.data_hash() == off.data_hash()
    assert cert.seed == plain.seed


def test_certify_is_refused_with_the_anchor_method(example5_text):
    payload = json.loads(example5_text)
    payload["options"] = {"certify": True, "method": "anchor"}
    with pytest.raises(InputError) as e:
        parse_payload(payload)
    assert any(err["loc"] == "options.certify" for err in e.value.errors)


def test_an_excess_set_holds_a_proven_duplicate(monkeypatch):
    """An ill-conditioned solution reached by two paths whose endpoints the distinctness
    check does not merge makes the set "excess" (the solve benchmark's 3PPP+1LLL scene 9
    did: 217 of 216, on one CPU and not on another: which scene does it depends on the
    last bits of the arithmetic). Made here on purpose, on every machine: a second
    copy of one solution 1e-11 away is added before the solution checks. The certificate
    proves the two are one zero (each box holds the other's enclosure): 216 distinct
    solutions, complete."""
    import dataclasses

    import solver_core.solve as solve_module

    p = REGISTRY["3PPP+1LLL"]
    seed = 20261221
    rng = np.random.default_rng(seed)
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    base = solve_canonical(p, corr, seed=seed, method="optimal", threads=1)
    assert base.status == "complete" and base.n_solutions == 216  # a well-posed scene

    finish = solve_module.finish_solutions

    def with_a_near_duplicate(sols, corr_):
        s = sols[len(sols) // 2]
        x = s.x * (1 + 1e-11) + 1e-11  # a second endpoint of the same zero
        sols.append(dataclasses.replace(s, x=x, path=-2))
        return finish(sols, corr_)

    monkeypatch.setattr(solve_module, "finish_solutions", with_a_near_duplicate)
    plain = solve_canonical(p, corr, seed=seed, method="optimal", threads=1)
    res = solve_canonical(p, corr, seed=seed, method="optimal", threads=1, certify=True)
    assert plain.status == "excess" and plain.n_solutions == 217
    st = res.stats["certificates"]
    assert res.status == "complete" and res.certified is True and res.n_solutions == 216
    assert st["duplicates_proven"] == 1 and st["distinct"] == 216
    assert any("proven duplicates" in w for w in res.warnings)


def _float_residual_jacobian(L_mid, chart, x):
    """F and ∂F/∂u at the chart point x by the solver's float kernel (the reference)."""
    from solver_core.system import KIND_TRIFOCAL, fold_jacobian, residual_and_jacobian

    m = L_mid.shape[0]
    phi, F = np.empty(27, np.complex128), np.empty(m, np.complex128)
    Jx, Ju = np.empty((m, 14), np.complex128), np.empty((m, chart.d), np.complex128)
    residual_and_jacobian(KIND_TRIFOCAL, np.zeros((0, 0), np.int64), L_mid, x, phi, F, Jx,
                          np.empty(27 * 14 + 200, np.complex128))
    fold_jacobian(Jx, chart.red_index, chart.pivot_of, chart.fold_coef, Ju)
    return F, Ju


@pytest.mark.parametrize("bits", [53, 106])
@pytest.mark.parametrize("chart_kind", ["solver", "coordinate"])
def test_ball_value_and_jacobian_enclose_the_float_kernel(e5, rng, bits, chart_kind):
    """Square.value / jacobian (constant blocks × monomials) against the solver's numba
    kernel: at a point the balls' midpoints agree to rounding; over a box of radius 1e-7
    the Jacobian's balls hold the float Jacobian at random points of the box. On the
    solver's chart (folds) and on a real system's coordinate chart (no folds)."""
    problem, corr, system, sols = e5
    C.ctx.prec = bits
    try:
        rows = C.exact_rows(corr, bits).rows
        sq = C.tracked_square(problem.randomizer(), rows, system)
        x = C.on_chart(sols[3].x, system.chart)
        if chart_kind == "coordinate":
            second = C._real_system(x)
            sq = C.Square(sq.L, second.chart, False)
            x = C.on_chart(C.convert_chart(x[None], second)[0], second.chart)
        L_mid = np.array([complex(e.mid()) for e in sq.L.L.entries()]).reshape(11, 27)
        u = sq.reduce(x)
        point = [C.acb(c.real, c.imag) for c in u.tolist()]
        F0, J0 = _float_residual_jacobian(L_mid, sq.chart, x)
        F = np.array([complex(e.mid()) for e in sq.value(point).entries()])
        J = np.array([complex(e.mid()) for e in sq.jacobian(point).entries()]).reshape(11, 11)
        assert np.abs(F - F0).max() < 1e-12 and np.abs(J - J0).max() < 1e-12 * np.abs(J0).max()
        assert np.abs(sq.float_jacobians(x)[0] - J0).max() < 1e-12 * np.abs(J0).max()
        r = 1e-7
        box = [C.acb(C.arb(c.real, r), C.arb(c.imag, r)) for c in u.tolist()]
        JX = sq.jacobian(box).entries()
        for _ in range(5):
            v = u + r * (rng.uniform(-1, 1, 11) + 1j * rng.uniform(-1, 1, 11))
            xv = x.copy()
            xv[sq.chart.red_index] = v
            xv = C.on_chart(xv, sq.chart)
            _, Jv = _float_residual_jacobian(L_mid, sq.chart, xv)
            # the float kernel's own rounding: 1e-13 of the entries' size
            pad = 1e-13 * np.abs(J0).max()
            assert all(abs(complex(e.mid()) - z) <= float(e.rad()) + pad
                       for e, z in zip(JX, Jv.ravel()))
    finally:
        C.ctx.prec = 53


def test_grouped_contractions_are_the_products_with_z(e5):
    """Rows' columns (L·Z_c) and cubic (L·Z_T), formed by the grouped contractions,
    overlap the direct ball products with the integer matrices Z."""
    _, corr, _, _ = e5
    rows = C.exact_rows(corr, 53).rows
    R = C.Rows(rows, 53)
    Zc, ZT = C._z_matrices()
    for c in range(14):
        direct = (rows * C.acb_mat(Zc[c].tolist())).entries()
        assert all(a.overlaps(b) for a, b in zip(R.columns()[c], direct))
    assert all(a.overlaps(b) for a, b in zip(R.cubic.entries(),
                                             (rows * C.acb_mat(ZT.tolist())).entries()))
    # and vec(T) = Z_T · cubics is the DESIGN §3 tensor
    x = [C.acb(float(v)) for v in np.linspace(-1, 1, 14)]
    T = np.array([complex(e.mid()) for e in C.tensor(x).entries()])
    R2, R3 = (np.array(C._rotation(*[complex(v.mid()) for v in x[s]])) for s in
              (slice(0, 4), slice(4, 8)))
    t2, t3 = np.linspace(-1, 1, 14)[8:11], np.linspace(-1, 1, 14)[11:14]
    ref = [R2[j, i] * t3[k] - t2[j] * R3[k, i] for i in range(3) for j in range(3)
           for k in range(3)]
    assert np.abs(T - ref).max() < 1e-14


def test_certification_stops_at_the_deadline(e5):
    """Points whose turn comes after the deadline are not attempted, and say so."""
    problem, corr, system, sols = e5
    kept, summary = C.certify_solutions(problem, corr, system, copy.deepcopy(sols[:12]),
                                        deadline=0.0)  # long past (time.monotonic())
    assert len(kept) == 12 and summary["skipped"] == 12 and summary["unique_zero"] == 0
    assert all(s.certified["skipped"] == "time limit" and not s.certified["unique_zero"]
               for s in kept)


def test_a_solve_whose_certification_meets_its_time_limit_says_so(example5_text,
                                                                   monkeypatch):
    """The solve's deadline bounds certification too: the result is a time_limit with
    every solution kept, the unattempted ones marked, and certified false."""
    import solver_core.solve as S

    real = S._certify
    monkeypatch.setattr(S, "_certify", lambda *a: real(*a[:6], deadline=0.0))
    payload = json.loads(example5_text)
    payload["options"] = {"method": "optimal", "certify": True, "seed": 5}
    out = solve(payload).to_json()
    assert out["status"] == "time_limit" and out["certified"] is False
    assert out["n_solutions"] == 160 and out["stats"]["certificates"]["skipped"] == 160
    assert any("while certifying" in w for w in out["warnings"])
    assert all(s["certified"]["skipped"] == "time limit" for s in out["solutions"])

"""The closed-form 1PPP+4PPL solver (solver_core.elimination): five-point relative
pose of A, B, then C from three quadrics. Its complete mode must give the 160
solutions of Theorem 6, the true configuration among them; its physical mode the true
configuration among few real ones, each with its points in front of all cameras."""

import json

import numpy as np
import pytest

from solver_core.anchors import scene_samples
from solver_core.degrees import random_complex_instance
from solver_core.elimination import (
    essential_matrices,
    physical_solutions,
    poses_of_essential,
    solve_1ppp_4ppl,
)
from solver_core.estimation import estimate_request, tracks_of
from solver_core.estimation_input import parse_estimation
from solver_core.geometry import synthetic_scene
from solver_core.payload import InputError
from solver_core.problems import REGISTRY
from solver_core.refine import refine
from solver_core.result import solution_keys
from solver_core.scenes import pose_errors_deg, robust_instance
from solver_core.solve import solve, solve_canonical
from solver_core.tolerances import TIGHT_TOL

FAMILIES = ["object", "forward", "sideways", "wide"]


@pytest.fixture(scope="module")
def samples():
    # held-out seed: never the anchor builder's
    return scene_samples("1PPP+4PPL", FAMILIES, 12, seed=4242)


def _split(d):
    """Canonical 1PPP+4PPL data (S, 5, 3, 3) → x1, x2 (S, 5, 3), xc (S, 3), lc (S, 4, 3)."""
    return d[:, :, 0], d[:, :, 1], d[:, 0, 2], d[:, 1:, 2]


def _gap_to_truth(R2, t2, R3, t3, truth):
    """The largest entry difference to the true configuration, t up to scale."""
    tR2, tt2, tR3, tt3 = truth
    t, tt = np.concatenate([t2, t3]), np.concatenate([tt2, tt3])
    s = np.vdot(t, tt) / np.vdot(t, t)
    return max(np.abs(R2 - tR2).max(), np.abs(R3 - tR3).max(), np.abs(s * t - tt).max())


def test_the_five_point_step_gives_essential_matrices_of_the_data(samples):
    x1, x2, _, _ = _split(samples.data)
    for n in range(6):
        E, ok = essential_matrices(np.ascontiguousarray(x1[n]), np.ascontiguousarray(x2[n]))
        assert ok.sum() == 10
        for e in np.flatnonzero(ok):
            cube = max(1.0, np.abs(E[e]).max()) ** 3  # complex E can be large
            # epipolar constraints, the trace constraint and a rank-2 E
            assert np.abs(np.einsum("ia,ab,ib->i", x2[n], E[e], x1[n])).max() < 1e-10 * cube
            EEt = E[e] @ E[e].T
            assert np.abs(2 * EEt @ E[e] - np.trace(EEt) * E[e]).max() < 1e-10 * cube
            R, t = poses_of_essential(E[e])
            for r in range(2):  # E = [t]× R, R a (complex) rotation, both rotations
                tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
                assert np.abs(tx @ R[r] - (-1) ** r * E[e]).max() < 1e-8
                big = max(1.0, np.abs(R[r]).max()) ** 2  # complex rotations grow large
                assert np.abs(R[r] @ R[r].T - np.eye(3)).max() < 1e-9 * big
                assert abs(np.linalg.det(R[r]) - 1) < 1e-9 * big ** 1.5


def test_complete_mode_gives_160_distinct_solutions_with_the_true_one(samples):
    x1, x2, xc, lc = _split(samples.data)
    for n in range(0, len(samples), 4):  # 12 scenes, every family
        R2, t2, R3, t3 = solve_1ppp_4ppl(x1[n], x2[n], xc[n], lc[n])
        assert len(R2) == 160
        truth = tuple(a[n] for a in samples.truth_frame)
        gaps = [_gap_to_truth(R2[k], t2[k], R3[k], t3[k], truth) for k in range(160)]
        # unpolished eigenvectors: measured 1e-14..5e-11 on 47 of 48 scenes, 3.6e-6 on
        # one forward one (the method's polish, Gauss-Newton, takes it to 1e-15)
        assert min(gaps) < 1e-5
        # every solution satisfies the epipolar equations of A-B and, with the points
        # triangulated from A and B, C's point and C's four lines
        for k in range(160):
            assert np.abs(np.einsum("ia,ab,ib->i", x2[n],
                                    _skew(t2[k]) @ R2[k], x1[n])).max() < 1e-7
            X = _triangulated(R2[k], t2[k], x1[n], x2[n])
            Y = X @ R3[k].T + t3[k]  # in C's frame
            size = max(1.0, np.abs(Y).max())
            assert np.abs(np.cross(xc[n], Y[0])).max() < 1e-6 * size
            assert np.abs(np.einsum("ia,ia->i", lc[n], Y[1:])).max() < 1e-6 * size
        # distinct: no two within 1e-6 (normalised keys, t up to sign)
        t = np.concatenate([t2, t3], axis=1)
        t = t / np.sqrt(np.sum(t * t, axis=1))[:, None]
        key = np.concatenate([R2.reshape(160, -1), R3.reshape(160, -1)], axis=1)
        d = np.abs(key[:, None] - key[None]).max(axis=2)
        dt = np.minimum(np.abs(t[:, None] - t[None]).max(axis=2),
                        np.abs(t[:, None] + t[None]).max(axis=2))
        dist = np.maximum(d, dt) + np.eye(160)
        assert dist.min() > 1e-6


def _skew(t):
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _triangulated(R, t, x1, x2):
    """X_i = λ_i x1_i with B = [R|t] mapping it onto x2_i (bilinear: complex too)."""
    a = np.cross(x2, x1 @ R.T)
    c = np.cross(x2, t)
    lam = -np.sum(a * c, axis=1) / np.sum(a * a, axis=1)
    return lam[:, None] * x1


def test_physical_mode_finds_the_true_configuration_on_held_out_scenes(samples):
    x1, x2, xc, lc = _split(samples.data)
    cams, own, gap = physical_solutions(x1, x2, xc, lc)
    assert np.all(gap == 0)  # no third-view points given
    tR2, tt2, tR3, tt3 = samples.truth_frame
    found = np.zeros(len(samples), bool)
    for h in range(len(cams)):
        s, P = own[h], cams[h]
        assert np.linalg.norm(P[1, :, 3]) == pytest.approx(1.0)
        for v in (1, 2):  # real rotations
            assert np.abs(P[v, :, :3] @ P[v, :, :3].T - np.eye(3)).max() < 1e-9
        # the five points on the right epipolar lines and in front of all cameras
        E = _skew(P[1, :, 3]) @ P[1, :, :3]
        assert np.abs(np.einsum("ia,ab,ib->i", x2[s], E, x1[s])).max() < 1e-8
        X = _triangulated(P[1, :, :3], P[1, :, 3], x1[s], x2[s])
        for v in range(3):
            assert np.all((X @ P[v, :, :3].T + P[v, :, 3])[:, 2] > 0)
        t = np.concatenate([P[1, :, 3], P[2, :, 3]])
        tt = np.concatenate([tt2[s], tt3[s]])
        if (np.abs(P[1, :, :3] - tR2[s]).max() < 1e-6 and
                np.abs(P[2, :, :3] - tR3[s]).max() < 1e-6 and
                np.abs(t * np.linalg.norm(tt2[s]) - tt).max() < 1e-6):
            found[s] = True
    # measured: 48 of 48 here (bench/elimination.py: 1200 of 1200 held-out samples)
    assert found.mean() >= 0.95, found
    assert len(cams) <= 12 * len(samples)


def test_the_gap_picks_the_true_configuration_from_full_point_tracks():
    """With the third view's points of the PPL tracks known (full point tracks, as
    in estimation), the solution whose reprojections come nearest to them is the true
    one: estimation scores only that one per sample."""
    inst = robust_instance("sideways", 7, 3, 60, 0, 0.0, 0.0)
    data = tracks_of(parse_estimation(inst.request))
    rng = np.random.default_rng(5)
    ip = np.array([rng.choice(60, 5, replace=False) for _ in range(20)])
    x = data.x[ip]
    pc = x[:, 1:, 2]
    lc = np.cross(pc, [1.0, 0.0, 0.0])  # horizontal lines through them
    cams, own, gap = physical_solutions(x[:, :, 0], x[:, :, 1], x[:, 0, 2], lc, pc)
    assert set(own) == set(range(20))
    for s in range(20):
        mine = np.flatnonzero(own == s)
        best = mine[np.argmin(gap[mine])]
        assert gap[best] < 1e-9
        assert pose_errors_deg(cams[best], inst.scene)["max"] < 1e-5
        others = np.delete(gap[mine], np.argmin(gap[mine]))
        assert np.all(others > 1e-6)  # the wrong ones miss the known points


def test_estimation_with_the_elimination_solver():
    inst = robust_instance("forward", 7, 0, 120, 0, 1.0, 0.3,
                           options={"solver": "elimination", "seed": 3})
    res = estimate_request(inst.request)
    assert res.status == "ok"
    assert res.stats["problems"] == ["1PPP+4PPL"]
    assert res.stats["elimination_samples"] == res.iterations
    assert res.stats["anchor_samples"] == 0
    # one model per sample at most, and most samples give one
    assert 0.5 * res.iterations <= res.stats["elimination_models"] <= res.iterations
    d = tracks_of(parse_estimation(inst.request))
    floor = refine(np.array(inst.scene.cams), d.subset(~inst.outlier_points,
                                                       ~inst.outlier_lines))
    err_floor = pose_errors_deg(floor.cams, inst.scene)["max"]
    assert pose_errors_deg(res.cameras, inst.scene)["max"] < 1.5 * err_floor + 0.2
    assert (res.inliers_points & inst.outlier_points).sum() <= 1


@pytest.mark.parametrize("request_options, words", [
    ({"solver": "elimination", "problems": ["3PPP+1PPL"]}, "solves only 1PPP+4PPL"),
    ({"solver": "elimination"}, "needs 5 point tracks per sample; the request has 4"),
])
def test_elimination_solver_errors_name_the_option(request_options, words):
    inst = robust_instance("object", 7, 0, 40, 0, 1.0, 0.0, options=request_options)
    if "problems" not in request_options:
        inst.request["points"] = inst.request["points"][:4]
    with pytest.raises(InputError) as e:
        estimate_request(inst.request)
    assert any(er["loc"] == "options.solver" and words in er["msg"] for er in e.value.errors)


# ----------------------------------------------------------------------------------
# the "elimination" method of solve()


def _payload(scene, rng, perm=(0, 1, 2), **options):
    p = REGISTRY["1PPP+4PPL"]
    canon = [scene.correspondence(k, rng) for k in p.kinds]
    corr = [{"type": "".join(k[perm[u]] for u in range(3)),
             "views": [list(map(float, np.real(v[perm[u]]))) for u in range(3)]}
            for k, v in canon]
    return {"correspondences": corr, "options": {"seed": 5, **options}}


def _truth_gap(res, scene):
    t = np.concatenate([scene.B[:, 3], scene.C[:, 3]])
    t /= np.linalg.norm(t)
    return min(max(np.abs(s.R2 - scene.B[:, :3]).max(), np.abs(s.R3 - scene.C[:, :3]).max(),
                   min(np.abs(np.concatenate([s.t2, s.t3]) - t).max(),
                       np.abs(np.concatenate([s.t2, s.t3]) + t).max()))
               for s in res.solutions if s.real)


def test_the_method_is_complete_certified_and_equals_the_optimal_solvers_set():
    rng = np.random.default_rng(31)
    scene = synthetic_scene(rng)
    payload = _payload(scene, rng, method="elimination", certify=True)
    res = solve(payload)
    assert res.status == "complete" and res.n_solutions == 160 and res.certified
    assert res.stats["method"] == "elimination" and res.stats["paths"] == 0
    assert res.stats["certificates"]["unique_zero"] == 160
    assert res.versions["witness_set"] is None and res.versions["start_system"] is None
    assert max(s.residual for s in res.solutions) <= TIGHT_TOL
    assert _truth_gap(res, scene) < 1e-10
    opt = solve({**payload, "options": {"seed": 5, "method": "optimal"}})
    assert opt.status == "complete"
    k1, k2 = solution_keys(res.solutions), solution_keys(opt.solutions)
    nearest = np.abs(k1[:, None] - k2[None]).max(axis=2).min(axis=1)
    assert nearest.max() < 1e-8  # the same 160 solutions, one to one
    assert sum(s.real for s in res.solutions) == sum(s.real for s in opt.solutions)


def test_auto_solves_1ppp_4ppl_in_closed_form_also_relabelled():
    rng = np.random.default_rng(32)
    scene = synthetic_scene(rng)
    out = solve(_payload(scene, rng, perm=(0, 2, 1))).to_json()  # 1PPP+4PLP
    assert out["input_problem"] == "1PPP+4PLP" and out["problem"] == "1PPP+4PPL"
    assert out["stats"]["method"] == "elimination" and out["status"] == "complete"
    assert out["n_solutions"] == 160


def test_complex_data():
    """Random complex data (the test instances of the ladder's methods) also give
    160 distinct solutions that pass the filters."""
    p = REGISTRY["1PPP+4PPL"]
    for seed in (1, 2):
        corr = random_complex_instance(p, np.random.default_rng(seed))
        res = solve_canonical(p, corr, seed=seed, method="elimination")
        assert res.status == "complete" and res.n_solutions == 160
        assert res.stages["endpoints"] == res.stages["distinct"] == 160


def test_the_method_is_refused_for_problems_without_a_closed_form():
    rng = np.random.default_rng(33)
    scene = synthetic_scene(rng)
    p = REGISTRY["3PPP+1PPL"]
    corr = [{"type": k, "views": [list(map(float, np.real(v))) for v in vs]}
            for k, vs in (scene.correspondence(k, rng) for k in p.kinds)]
    with pytest.raises(InputError) as e:
        solve({"correspondences": corr, "options": {"method": "elimination"}})
    [err] = e.value.errors
    assert err["loc"] == "options.method" and "1PPP+4PPL, 5PPL+1PLL only" in err["msg"]
    with pytest.raises(InputError):  # the same as an override
        solve({"correspondences": corr}, method="elimination")


def test_the_closed_form_problems_are_exactly_those_that_split():
    """A problem splits when exactly five correspondences carry a point in A and B
    (PPP, PPL: one condition each on A-B, a five-point problem) and what they and the
    rest ask of C, given A and B, is six conditions (PPP 2, PPL 1, PLP 2, LLL 2,
    PLL 1). Of the 66 that holds for the registry's CLOSED_FORM and no other; payload,
    elimination and the estimator read that one list."""
    from solver_core import elimination, estimation_input, payload, problems

    on_c = {"PPP": 2, "PPL": 1, "PLP": 2, "LLL": 2, "PLL": 1}
    split = [p.name for p in problems.PROBLEMS
             if sum(k in ("PPP", "PPL") for k in p.kinds) == 5
             and sum(on_c[k] for k in p.kinds) == 6]
    assert split == list(problems.CLOSED_FORM)
    assert all(problems.REGISTRY[n].degree == 10 * 2 * 8 for n in split)
    assert payload.ELIMINATION_PROBLEMS is elimination.CLOSED_FORM_PROBLEMS \
        is problems.CLOSED_FORM
    assert estimation_input.CLOSED_FORM == ("1PPP+4PPL",)  # 5PPL+1PLL is no sample problem
    assert "elimination" in payload.METHODS


def test_example5_in_closed_form(example5_text):
    """The seed paper's Example 5 (1PPP+4PPL): 160 complex solutions, 18 real, by a
    route that shares nothing with the homotopies; the CLI's summary says how."""
    from solver_core.summary import solve_summary

    payload = json.loads(example5_text)
    payload["options"] = {**payload["options"], "method": "elimination"}
    res = solve(payload)
    assert res.status == "complete" and res.n_solutions == 160
    assert sum(s.real for s in res.solutions) == 18
    text = solve_summary(res.to_json())
    assert "elimination: closed form" in text and "160 (18 real, 142 complex)" in text


def test_5ppl_1pll_splits_the_same_way():
    """5PPL+1PLL: the five PPL points give A-B's five-point problem, their C lines and
    the PLL point (A's ray met with B's line) C's six equations: 10 × 2 × 8 = 160,
    the same set as the optimal solver's; auto uses it."""
    p = REGISTRY["5PPL+1PLL"]
    rng = np.random.default_rng(41)
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    res = solve_canonical(p, corr, seed=2, method="elimination")
    assert res.status == "complete" and res.n_solutions == 160
    assert _truth_gap(res, scene) < 1e-10
    opt = solve_canonical(p, corr, seed=2, method="optimal")
    k1, k2 = solution_keys(res.solutions), solution_keys(opt.solutions)
    assert opt.n_solutions == 160
    assert np.abs(k1[:, None] - k2[None]).max(axis=2).min(axis=1).max() < 1e-8
    auto = solve_canonical(p, corr, seed=2, method="auto")
    assert auto.stats["method"] == "elimination" and auto.status == "complete"
    cx = solve_canonical(p, random_complex_instance(p, np.random.default_rng(3)), seed=3,
                         method="elimination")
    assert cx.status == "complete" and cx.n_solutions == 160


def test_missing_closed_form_solutions_are_said_and_auto_tracks_them(monkeypatch):
    """When endpoints of the closed form fail the checks, method "elimination" says
    so (incomplete, in its own words), and auto goes on to the optimal ladder."""
    from solver_core import elimination

    real = elimination.closed_form_endpoints

    def lossy(name, corr, rows):  # two endpoints spoiled: they fail the first check
        system, r = real(name, corr, rows)
        r.x[:2] += 0.1
        return system, r

    monkeypatch.setattr(elimination, "closed_form_endpoints", lossy)
    rng = np.random.default_rng(34)
    scene = synthetic_scene(rng)
    p = REGISTRY["1PPP+4PPL"]
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    res = solve_canonical(p, corr, seed=4, method="elimination")
    assert res.status == "incomplete" and res.n_solutions == 158
    assert "closed form's other 2 did not pass" in res.warnings[-1]
    auto = solve_canonical(p, corr, seed=4, method="auto")
    assert auto.status == "complete" and auto.n_solutions == 160
    assert auto.stats["method"] == "elimination+optimal"

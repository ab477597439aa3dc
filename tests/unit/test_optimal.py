"""Optimal solvers: deg(w) paths from stored start systems, with fallbacks."""

import dataclasses

import numpy as np
import pytest

import solver_core.start_systems as start_systems
from solver_core.filters import isotropy, physical_mask
from solver_core.geometry import constraint_rows, synthetic_scene
from solver_core.monodromy import complex_normal
from solver_core.payload import InputError
from solver_core.problems import PROBLEMS, REGISTRY
from solver_core.result import solution_keys
from solver_core.solve import solve, solve_canonical
from solver_core.start_build import verify_start_system
from solver_core.start_systems import data_rows_polynomial, load_start_system
from solver_core.tolerances import TIGHT_TOL
from solver_core.tracker import Code
from tests.unit.tiers import tiered

SMALL = ["1PPP+4PPL", "3PPP+1LLL", "2PPP+2LLL+1PLL", "1PPP+2PPL+1PLP+1LLL"]


def _same_set(a, b):
    return a.n_solutions == b.n_solutions and _subset(a, b) and _subset(b, a)


def test_data_homotopy_coefficients_are_exact(rng):
    p = REGISTRY["1PPP+2PPL+4PLL"]
    c0 = [(k, tuple(complex_normal(rng, 3) for _ in range(3))) for k in p.kinds]
    c1 = [(k, tuple(complex_normal(rng, 3) for _ in range(3))) for k in p.kinds]
    g = np.exp(0.7j)
    C = data_rows_polynomial(p.randomizer(), c0, c1, g)
    for s in (0.0, 0.3, 1.0):
        rows = np.vstack([constraint_rows(k, tuple((1 - s) * g * a + s * b for a, b in zip(v0, v1)))
                          for (k, v0), (_, v1) in zip(c0, c1)])
        L = sum(s**i * C[i] for i in range(4))
        assert np.allclose(L, p.randomizer() @ rows, atol=1e-12 * np.abs(L).max())


@pytest.mark.parametrize("name", tiered(SMALL[:2] + [p.name for p in PROBLEMS
                                                     if p.name not in SMALL[:2]]))
def test_stored_start_system_verifies(name):
    ss = load_start_system(name)
    assert ss is not None, f"start system {name} not built"
    out = verify_start_system(ss, threads=2)
    assert out["ok"], out
    assert out["degree"] == REGISTRY[name].degree
    assert out["new_solutions"] == 0


@pytest.mark.parametrize("name", tiered(SMALL))
def test_optimal_matches_witness_and_finds_the_truth(rng, name):
    p = REGISTRY[name]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    # "optimal", not "auto": auto solves 1PPP+4PPL in closed form (test_elimination.py)
    opt = solve_canonical(p, corr, seed=3, method="optimal")
    wit = solve_canonical(p, corr, seed=3, method="witness")
    assert opt.stats["method"] == "optimal" and opt.stats["paths"] == p.degree
    assert opt.status == "complete" and opt.n_solutions == p.degree
    assert _same_set(opt, wit)
    assert opt.versions["start_system"] == load_start_system(name).version
    t = np.concatenate([scene.B[:, 3], scene.C[:, 3]])
    t /= np.linalg.norm(t)
    best = min(max(np.abs(s.R2 - scene.B[:, :3]).max(), np.abs(s.R3 - scene.C[:, :3]).max(),
                   min(np.abs(np.concatenate([s.t2, s.t3]) - t).max(),
                       np.abs(np.concatenate([s.t2, s.t3]) + t).max()))
               for s in opt.solutions if s.real)
    assert best < 1e-8


def test_relabelled_input_uses_the_canonical_start_system(rng):
    p = REGISTRY["1PPP+4PPL"]
    scene = synthetic_scene(rng)
    canon = [scene.correspondence(k, rng) for k in p.kinds]
    perm = (0, 2, 1)  # user views B and C swapped: 1PPP+4PLP
    user = [{"type": "".join(k[perm[u]] for u in range(3)),
             "views": [list(map(float, v[perm[u]])) for u in range(3)]} for k, v in canon]
    out = solve({"correspondences": user, "options": {"method": "optimal"}}).to_json()
    assert out["input_problem"] == "1PPP+4PLP" and out["problem"] == "1PPP+4PPL"
    assert out["stats"]["method"] == "optimal" and out["status"] == "complete"


def _solve_with_lost_starts(rng, monkeypatch, lost=3, certify=False):
    """Solve a 3PPP+1LLL scene from a start system with `lost` solutions removed."""
    ss = load_start_system("3PPP+1LLL")
    crippled = dataclasses.replace(ss, points=ss.points[:-lost])
    monkeypatch.setattr(start_systems, "load_start_system", lambda name, *a: crippled)
    p = REGISTRY["3PPP+1LLL"]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    return p, solve_canonical(p, corr, seed=1, method="auto", certify=certify)


def test_lost_start_solutions_found_by_a_second_gamma(rng, monkeypatch):
    """Another γ is another homotopy: its paths permute the endpoints (monodromy), so
    213 start points reach solutions the first run missed; the merged set is complete."""
    p, res = _solve_with_lost_starts(rng, monkeypatch)
    assert res.stats["method"] == "optimal" and res.stats["optimal_runs"] == 2
    assert res.status == "complete" and res.n_solutions == p.degree


def test_lost_start_solution_falls_back_to_the_witness_method(rng, monkeypatch):
    import solver_core.solve as solve_module

    monkeypatch.setattr(solve_module, "OPTIMAL_EXTRA_GAMMAS", 0)
    p, res = _solve_with_lost_starts(rng, monkeypatch, certify=True)
    assert res.stats["method"] == "optimal+witness"
    assert res.stats["optimal_found"] == p.degree - 3
    # the three lost solutions are back: every one of the 216 proven a distinct zero
    st = res.stats["certificates"]
    assert st["unique_zero"] == st["distinct"] == p.degree
    # On an AMD EPYC machine the witness run of this scene also returned 2 stalled
    # points of the T ≡ 0 family (both quaternions isotropic to ~2e-6, residuals ~1e-15,
    # no certificate): the physical filter (BOTH_ISOTROPIC_TOL) must drop them.
    assert res.status == "complete" and res.n_solutions == p.degree
    assert all(s.certified["unique_zero"] for s in res.solutions)


def test_retrack_keeps_a_solution_whose_coinciding_paths_both_fail(rng, monkeypatch):
    """Path 1 jumps onto path 0's solution S in the first run, and the retrack of both
    (which of the two jumped is unknown) fails: S must stay found. The retrack merges its
    solutions with the run's; it never overwrites the run's endpoints."""
    import solver_core.solve as solve_module

    p = REGISTRY["3PPP+1LLL"]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    clean = solve_canonical(p, corr, seed=1, method="optimal")
    assert clean.status == "complete" and clean.stats["steps"][0]["solutions"] == p.degree
    track_to = start_systems.StartSystem.track_to

    def jump_then_fail(self, corr1, gamma, paths=None, **kw):
        r = track_to(self, corr1, gamma, paths=paths, **kw)
        if paths is None:  # the first run: path 1 ends where path 0 does
            for a in (r.x, r.codes, r.condition, r.residual):
                a[1] = a[0]
        else:  # the retrack: every path is lost
            r.codes[:] = Code.STEP_SIZE_TOO_SMALL
        return r

    monkeypatch.setattr(start_systems.StartSystem, "track_to", jump_then_fail)
    monkeypatch.setattr(solve_module, "ladder", lambda: [solve_module.optimal,
                                                         solve_module.retrack])
    res = solve_canonical(p, corr, seed=1, method="optimal")
    assert [s["strategy"] for s in res.stats["steps"]] == ["optimal", "retrack"]
    assert res.stats["steps"][1]["paths"] >= 2  # both paths of the pair were retracked
    # only path 1's own solution is lost; S, which the pair reached, is kept
    assert res.n_solutions == p.degree - 1 and res.status == "incomplete"
    assert any(s.path == 0 for s in res.solutions)
    assert any(s.path == 0 for s in clean.solutions) and _subset(res, clean)


def _subset(a, b):
    """Every solution of a is one of b's."""
    A, B = solution_keys(a.solutions), solution_keys(b.solutions)
    # relative: complex solutions far from real ones have entries of size 1e2 and more
    scale = np.maximum(1.0, np.abs(A).max(axis=1))
    d = np.abs(A[:, None, :] - B[None, :, :]).max(axis=2) / scale[:, None]
    # ill-conditioned solutions (κ ~ 1e7) agree to ~1e-9 only; distinct ones differ by ≫ 1e-6
    return bool(np.all(d.min(axis=1) < 1e-7))


def test_optimal_is_refused_without_a_start_system(monkeypatch):
    monkeypatch.setattr(start_systems, "load_start_system", lambda name, *a: None)
    x = [0.1, 0.2, 1.0]
    payload = {"correspondences": [{"type": "PPP", "views": [x, x, x]}] * 1,
               "options": {"method": "optimal"}}
    payload["correspondences"] = payload["correspondences"] + [
        {"type": "PPL", "views": [[0.1 * i, 0.3, 1.0], [0.2, 0.1 * i, 1.0], [1.0, 0.5, i]]}
        for i in range(1, 5)]
    with pytest.raises(InputError) as e:
        solve(payload)
    assert e.value.errors[0]["loc"] == "options.method"


def test_every_stored_start_system_loads_with_the_paper_degree():
    names = start_systems.available()
    assert sorted(names) == sorted(p.name for p in PROBLEMS)  # all 66 are committed
    for name in names:
        ss = load_start_system(name)
        assert ss.degree == REGISTRY[name].degree, name
        assert ss.certificate["new_solutions"] == 0 and ss.certificate["loops"] >= 1


def test_auto_uses_the_witness_method_above_the_crossover_degree(rng):
    """Above AUTO_OPTIMAL_MAX_DEGREE the witness method is the faster one (solve.md)."""
    from solver_core.problems import AUTO_OPTIMAL_MAX_DEGREE

    p = REGISTRY["1PPL+9PLL"]
    assert p.degree > AUTO_OPTIMAL_MAX_DEGREE >= REGISTRY["2LLL+7PLL"].degree
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    res = solve_canonical(p, corr, seed=2, method="auto")
    assert res.stats["method"] == "witness" and res.n_solutions == p.degree


def _bench_scene(name, seed):
    """The correspondences bench/solve.py builds for (name, seed)."""
    p = REGISTRY[name]
    rng = np.random.default_rng(seed)
    scene = synthetic_scene(rng)
    return p, scene, [scene.correspondence(k, rng) for k in p.kinds]


def test_genuine_solutions_near_the_isotropic_locus_are_kept():
    # a benchmark scene (seed from results/solve.md) with 4 well-conditioned complex
    # solutions whose q2·q2/|q2|² is ~1e-6: an absolute 1e-6 physical test dropped them
    # and the solve ended "incomplete" at 892 of 896 after two witness runs
    p, scene, corr = _bench_scene("1PPP+1PPL+1PLP+1LLL+2PLL", 29917506)
    res = solve_canonical(p, corr, seed=1, method="optimal", threads=2)
    assert res.status == "complete" and res.n_solutions == p.degree == 896
    assert res.stats["method"] == "optimal"
    iso = np.array([min(isotropy(s.x[None, 0:4])[0], isotropy(s.x[None, 4:8])[0])
                    for s in res.solutions])
    near = np.flatnonzero(iso < 1e-5)
    assert len(near) >= 4
    assert all(res.solutions[i].residual <= TIGHT_TOL and not res.solutions[i].real
               for i in near)


def test_physical_mask_separates_genuine_from_non_physical_points(rng):
    q = complex_normal(rng, 4)
    # q + ε·v with q·q = 0: isotropy ~ε (an isotropic quaternion: (1, i, 0, 0))
    iso_q = np.array([1.0, 1j, 0.0, 0.0])
    near = lambda eps: iso_q + eps * complex_normal(rng, 4)  # noqa: E731
    t = complex_normal(rng, 6)
    X = np.array([np.concatenate([near(1e-8), q, t]),      # genuine, well conditioned
                  np.concatenate([near(1e-8), q, t]),      # same point, condition 1e6
                  np.concatenate([near(1e-13), q, t]),     # on the locus (rounding)
                  np.concatenate([near(1e-8), near(1e-8), t]),   # T ≡ 0 family
                  # a stalled point of that family as a witness run returned one
                  # (isotropies ~2e-6, condition 1e3), and a genuine solution with both
                  # quaternions nearer isotropic than any certified one measured (5e-4)
                  np.concatenate([near(2e-6), near(2e-6), t]),
                  np.concatenate([near(2e-4), near(2e-4), t])])
    cond = np.array([1e3, 1e6, 1e2, 1e2, 1e3, 1e3])
    iso = isotropy(X[:, 0:4])
    assert np.all((iso[[0, 1, 3]] > 1e-9) & (iso[[0, 1, 3]] < 1e-7))
    assert np.all((isotropy(X[4:, 4:8]) > [5e-7, 5e-5]) & (isotropy(X[4:, 4:8]) < [5e-6, 5e-4]))
    assert physical_mask(X, cond).tolist() == [True, False, False, False, False, True]


def test_polished_start_points_are_cached_and_identical(tmp_path, monkeypatch):
    """load() polishes the stored complex64 points by Newton once and keeps the result
    (XDG_CACHE_HOME/trifocal/start_systems): a second load reads the very same points,
    and a cache entry that is not the stored points (another file, a corrupted one) is
    not used."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    path = start_systems.start_system_path("1PPP+4PPL")
    first = start_systems._load(path)
    [cached] = list((tmp_path / "trifocal" / "start_systems").glob("1PPP+4PPL.*.npy"))
    again = start_systems._load(path)
    assert np.array_equal(first.points, again.points)
    assert np.array_equal(first.points, start_systems._load(path, use_cache=False).points)
    bad = np.load(cached)
    bad[0] += 1e-3
    np.save(cached, bad)
    assert np.array_equal(start_systems._load(path).points, first.points)  # polished again
    assert np.array_equal(np.load(cached), first.points)  # and the entry rewritten

"""Solving minimal problems end to end: counts, ground truth, relabelling, Example 5."""

import json
import zlib

import numpy as np
import pytest

from solver_core.cameras import cheirality, normal_forms, tight_residuals
from solver_core.degrees import random_complex_instance
from solver_core.geometry import (
    make_correspondence,
    rotation_about_axis,
    synthetic_scene,
    tight_residual,
)
from solver_core.payload import InputError
from solver_core.problems import PROBLEMS, REGISTRY
from solver_core.solve import solve, solve_canonical
from solver_core.tolerances import TIGHT_TOL
from tests.unit.tiers import tiered

# all five kinds, small and large degrees (sample of Theorem 6); the default tier keeps
# the first two (every kind between them), the slow tier runs all, and every problem
SAMPLE = ["1PPP+4PPL", "2PPL+2PLP+1LLL+1PLL", "3PPP+1LLL", "3PPP+2PLL", "5LLL+1PLL",
          "11PLL"]


def _payload(corr, **options):
    return {"correspondences": [{"type": k, "views": [list(map(float, v)) for v in vs]}
                                for k, vs in corr],
            "options": options or None}


def _normalised_truth(cams, ref=0):
    """The configuration in the normal form of the output: view `ref` = [I | 0],
    translations scaled to unit 6-norm; returned as the three 3×4 cameras."""
    H = np.eye(4)
    R, t = cams[ref][:, :3], cams[ref][:, 3]
    H[:3, :3], H[:3, 3] = R.T, -R.T @ t
    out = [P @ H for P in cams]
    others = [i for i in range(3) if i != ref]
    s = np.linalg.norm(np.concatenate([out[i][:, 3] for i in others]))
    for i in others:
        out[i][:, 3] /= s
    return out


def _distance_to_truth(result_json, truth):
    """Smallest max-abs distance from the true cameras to a real solution (± t)."""
    return _closest_to_truth(result_json, truth)[0]


def _closest_to_truth(result_json, truth):
    """(distance, solution) of the real solution nearest the truth."""
    best, best_s = np.inf, None
    for s in result_json["solutions"]:
        if not s["real"]:
            continue
        cams = [np.array(P) for P in s["cameras"]]
        for sign in (1, -1):
            d = max(np.abs(cams[i][:, :3] - truth[i][:, :3]).max() for i in range(3))
            d = max(d, max(np.abs(sign * cams[i][:, 3] - truth[i][:, 3]).max()
                           for i in range(3)))
            if d < best:
                best, best_s = d, s
    return best, best_s


@pytest.mark.parametrize("name", tiered(SAMPLE))
def test_random_complex_instance_has_the_paper_degree(name):
    _assert_paper_degree(name)


@pytest.mark.slow
@pytest.mark.parametrize("name", [p.name for p in PROBLEMS if p.name not in SAMPLE])
def test_theorem6_every_problem_has_the_paper_degree(name):
    """The sweep of Theorem 6: one random complex instance of each of the 66 problems
    (the sample above covers six; `trifocal degrees` writes the table)."""
    _assert_paper_degree(name)


def _assert_paper_degree(name):
    p = REGISTRY[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))  # hash() differs per process
    res = solve_canonical(p, random_complex_instance(p, rng), seed=7)
    assert res.status == "complete", res.warnings
    assert res.n_solutions == p.degree
    assert max(s.residual for s in res.solutions) <= TIGHT_TOL
    assert res.stats["failed_paths"] == 0


@pytest.mark.parametrize("name", tiered(["1PPP+4PPL", "3PPP+1LLL", "2PPL+2PLP+1LLL+1PLL",
                                         "1PPP+2PPL+4PLL", "4PPL+1LLL+1PLL"]))
def test_synthetic_scene_truth_is_among_the_real_solutions(rng, name):
    p = REGISTRY[name]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    out = solve(_payload(corr)).to_json()
    assert out["status"] == "complete", out["warnings"]
    assert out["n_solutions"] == p.degree
    assert all(s["residual"] <= TIGHT_TOL for s in out["solutions"])
    truth = _normalised_truth(list(scene.cams))
    dist, best = _closest_to_truth(out, truth)
    assert dist < 1e-8
    # the true configuration has its points in front of the cameras (sign of t chosen
    # by cheirality); cheiral is null when no correspondence has two point views
    has_points = any(k.count("P") >= 2 for k in p.kinds)
    assert best["cheiral"] is (True if has_points else None)
    # real solutions come first
    reals = [s["real"] for s in out["solutions"]]
    assert reals == sorted(reals, reverse=True)


def _cams(R2, t2, R3, t3):
    A = np.hstack([np.eye(3), np.zeros((3, 1))])
    return (A, np.hstack([R2, np.reshape(t2, (3, 1))]), np.hstack([R3, np.reshape(t3, (3, 1))]))


def _sampler(cams, depth=(4.0, 8.0)):
    """3D points ahead of camera A (depth range) that are in front of all cameras."""
    def sample(rng):
        for _ in range(1000):
            z = rng.uniform(*depth)
            X = np.array([*(z * rng.uniform(-0.4, 0.4, 2)), z])
            if all((P @ np.append(X, 1.0))[2] > 0.5 for P in cams):
                return X
        raise RuntimeError("no point in front of all cameras")
    return sample


AWKWARD = {
    # forward motion: centres nearly collinear along the optical axis
    "forward": _cams(rotation_about_axis([0, 1, 0], 0.02), [0.001, 0.0, -1.0],
                     rotation_about_axis([1, 0, 0], 0.03), [0.0, 0.002, -2.0]),
    # sideways translation of a rig: t_z = 0 exactly (the paper's chart's infinity)
    "sideways": _cams(np.eye(3), [-1.0, 0.0, 0.0], rotation_about_axis([0, 1, 0], 0.05),
                      [-2.0, 0.1, 0.0]),
    # one camera far away
    "far": _cams(rotation_about_axis([0, 1, 0], 0.1), [-0.5, 0.1, 0.2],
                 rotation_about_axis([1, 1, 0], 0.05), [3.0, -2.0, 40.0]),
}


@pytest.mark.parametrize("geometry", sorted(AWKWARD))
@pytest.mark.parametrize("name", ["1PPP+4PPL", "3PPP+1LLL"])
def test_awkward_real_geometry_still_returns_the_truth(rng, geometry, name):
    cams = AWKWARD[geometry]
    p = REGISTRY[name]
    sampler = _sampler(cams, depth=(4.0, 8.0) if geometry != "far" else (4.0, 12.0))
    corr = [make_correspondence(k, cams, rng, sampler=sampler) for k in p.kinds]
    out = solve(_payload(corr)).to_json()
    truth = _normalised_truth(list(cams))
    assert _distance_to_truth(out, truth) < 1e-8, (out["status"], out["n_solutions"])
    assert all(s["residual"] <= TIGHT_TOL for s in out["solutions"])


@pytest.mark.parametrize("perm,user_name", [((0, 2, 1), "1PPP+4PLP"), ((2, 0, 1), "1PPP+4LPP")])
def test_relabelled_inputs_return_cameras_in_the_user_order(rng, perm, user_name):
    p = REGISTRY["1PPP+4PPL"]
    scene = synthetic_scene(rng)
    canon = [scene.correspondence(k, rng) for k in p.kinds]
    cams = list(scene.cams)
    # the user's view u is canonical view perm[u]
    user_cams = [cams[perm[u]] for u in range(3)]
    user_corr = [("".join(k[perm[u]] for u in range(3)), tuple(v[perm[u]] for u in range(3)))
                 for k, v in canon]
    out = solve(_payload(user_corr)).to_json()
    assert out["problem"] == "1PPP+4PPL" and out["input_problem"] == user_name
    ref = out["view_order"][0]
    assert user_corr[0][0] == "PPP" and all(k[ref] == "P" for k, _ in user_corr)
    assert out["status"] == "complete" and out["n_solutions"] == 160
    for s in out["solutions"][:5]:
        P = [np.array(c) + 1j * np.array(ci) if ci else np.array(c)
             for c, ci in zip(s["cameras"], s["cameras_imag"] or [None] * 3)]
        assert np.allclose(P[ref], np.hstack([np.eye(3), np.zeros((3, 1))]), atol=1e-12)
        worst = max(tight_residual(k, v, *P) for k, v in user_corr)
        assert worst < 1e-9
    truth = _normalised_truth(user_cams, ref=ref)
    assert _distance_to_truth(out, truth) < 1e-8


def test_example5_gives_160_and_18_real(example5_result):
    out = example5_result.to_json()
    assert out["problem"] == "1PPP+4PPL" and out["status"] == "complete"
    assert out["n_solutions"] == 160
    assert out["n_real"] == 18  # the paper's count for its full-precision data
    st = out["stages"]
    # Example 24: 4912 endpoints → ... → 1664 physical → 160
    assert st["endpoints"] == 4912 and st["physical"] == 1664 and st["distinct"] == 160
    assert all(s["residual"] <= TIGHT_TOL for s in out["solutions"])
    # the configuration printed in the paper (2 digits) is among the real solutions; its
    # B and C are printed as −[R | t] (det −1): the same projective cameras
    Bp = np.array([[-0.22, 0.95, -0.18, 1], [0.96, 0.24, 0.08, 1.44], [-0.12, 0.15, 0.97, 0.97]])
    Cp = np.array([[0.17, 0.94, -0.28, 1.41], [-0.95, 0.22, 0.18, -0.13],
                   [-0.24, -0.23, -0.94, -1.16]])
    tp = -np.concatenate([Bp[:, 3], Cp[:, 3]])
    tp /= np.linalg.norm(tp)
    hits = 0
    for sol in out["solutions"]:
        if not sol["real"]:
            continue
        B, C = np.array(sol["cameras"][1]), np.array(sol["cameras"][2])
        t = np.concatenate([B[:, 3], C[:, 3]])
        close_R = max(np.abs(B[:, :3] + Bp[:, :3]).max(), np.abs(C[:, :3] + Cp[:, :3]).max())
        if close_R < 0.015 and min(np.abs(t - tp).max(), np.abs(t + tp).max()) < 0.015:
            hits += 1
    assert hits == 1


def _without_timings(out):
    out = json.loads(json.dumps(out))
    out["stats"].pop("seconds")
    for step in out["stats"]["steps"]:
        step.pop("seconds")
    return out


def test_same_payload_same_answer_and_seed_is_recorded(example5_text, example5_result,
                                                       example5_real_only):
    a, b = (_without_timings(r.to_json()) for r in (example5_result, solve(example5_text)))
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert a["stats"]["seed_derived"] and isinstance(a["stats"]["seed"], int)
    # the recorded seed, given explicitly, reproduces the answer
    c = _without_timings(example5_real_only.to_json())
    assert c["n_solutions"] == 160 and not c["stats"]["seed_derived"]
    assert c["stats"]["seed"] == a["stats"]["seed"]
    assert c["solutions"] == [s for s in a["solutions"] if s["real"]]


def test_real_only_omits_complex_solutions_but_keeps_counts(example5_real_only):
    out = example5_real_only.to_json()
    assert out["n_solutions"] == 160 and out["n_real"] == 18
    assert len(out["solutions"]) == 18 and all(s["real"] for s in out["solutions"])
    assert all(s["cameras_imag"] is None for s in out["solutions"])


def test_output_is_in_the_normal_form(example5_result):
    out = example5_result.to_json()
    for s in out["solutions"]:
        cams = [np.array(c) + 1j * np.array(ci) if ci else np.array(c, complex)
                for c, ci in zip(s["cameras"], s["cameras_imag"] or [None] * 3)]
        assert np.allclose(cams[0], np.hstack([np.eye(3), np.zeros((3, 1))]))
        t = np.concatenate([cams[1][:, 3], cams[2][:, 3]])
        assert abs(t @ t - 1) < 1e-10  # bilinear unit norm
        for P in cams[1:]:
            R = P[:, :3]
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
            assert abs(np.linalg.det(R) - 1) < 1e-9


@pytest.mark.parametrize("kind", ["PPP", "PPL", "PLP", "LLL", "PLL"])
def test_vectorised_tight_residual_matches_the_reference(rng, kind):
    X = np.empty((5, 14), complex)
    X[:] = rng.standard_normal((5, 14)) + 1j * rng.standard_normal((5, 14))
    R2, R3, t = normal_forms(X)
    views = tuple(rng.standard_normal(3) + 1j * rng.standard_normal(3) for _ in range(3))
    batch = tight_residuals([(kind, views)], R2, R3, t)
    for n in range(5):
        A, B, C = _cams(R2[n], t[n, :3], R3[n], t[n, 3:])
        assert batch[n] == pytest.approx(tight_residual(kind, views, A, B, C), rel=1e-8)


def test_duplicated_correspondences_are_degenerate(rng):
    scene = synthetic_scene(rng)
    c = scene.correspondence("PPL", rng)
    corr = [scene.correspondence("PPP", rng)] + [c] * 4
    out = solve(_payload(corr)).to_json()
    assert out["status"] == "degenerate" and out["n_solutions"] == 0
    assert "rank" in out["warnings"][0]


def test_identical_points_are_degenerate():
    x = [0.1, 0.2, 1.0]
    corr = [("PPP", (x, x, x))] + [("PPL", (x, x, [1.0, 0.0, -0.1]))] * 4
    out = solve(_payload(corr)).to_json()
    assert out["status"] == "degenerate"


def test_time_limit_is_reported(rng):
    p = REGISTRY["1PPP+4PPL"]
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    # "optimal": auto solves 1PPP+4PPL in closed form, which runs to its end (~25 ms)
    out = solve(_payload(corr, time_limit_s=0.01, method="optimal")).to_json()
    assert out["status"] == "time_limit"
    assert "time limit" in out["warnings"][0]


def test_bad_input_names_the_element():
    with pytest.raises(InputError) as e:
        solve({"correspondences": [{"type": "PPP", "views": [[1, 2, 3], [0, 0, 0], [1, 1]]}]})
    locs = [err["loc"] for err in e.value.errors]
    assert "correspondences[0].views[1]" in locs


def test_cheirality_counts_the_negated_translation_as_behind(rng):
    p = REGISTRY["1PPP+2PPL+4PLL"]  # 3 correspondences with ≥ 2 point views
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in p.kinds]
    A, B, C = scene.A, scene.B, scene.C
    assert cheirality((A, B, C), corr) == (3, 0, 3)
    flip = np.diag([1.0, 1.0, 1.0, -1.0])  # [R | t] → [R | −t]: the same images
    assert cheirality((A, B @ flip, C @ flip), corr) == (0, 3, 3)


def test_numba_cache_is_keyed_by_the_kernel_sources(tmp_path):
    """A fresh process puts numba's cache under a directory named by the hash of every
    kernel module (a changed callee module cannot leave stale compiled callers), and a
    NUMBA_CACHE_DIR the user set is left alone."""
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    import solver_core

    code = "import os, solver_core; print(os.environ['NUMBA_CACHE_DIR'])"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == str(tmp_path / "trifocal" / "numba" / solver_core.kernel_source_hash())
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == str(tmp_path / "mine")
    # every module with a kernel is hashed
    here = Path(solver_core.__file__).parent
    with_kernels = {p.stem for p in here.glob("*.py")
                    if re.search(r"@(numba\.)?njit", p.read_text())}
    assert set(solver_core.KERNEL_MODULES) == with_kernels


def test_batched_cheirality_matches_the_per_point_definition(rng):
    """cheirality_many over N configurations with one instance's data per row counts
    what triangulate + depths count for each configuration alone (the flipped and the
    true configuration, on scenes of their own)."""
    from solver_core.cameras import cheirality_many, depths, triangulate

    p = REGISTRY["1PPP+2PPL+4PLL"]
    flip = np.diag([1.0, 1.0, 1.0, -1.0])
    cams, corrs = [], []
    for n in range(8):
        scene = synthetic_scene(rng)
        corrs.append([scene.correspondence(k, rng) for k in p.kinds])
        f = flip if n % 2 else np.eye(4)
        cams.append((scene.A, scene.B @ f, scene.C @ f))
    rows = [(k, tuple(np.array([np.real(c[i][1][v]) for c in corrs]) for v in range(3)))
            for i, k in enumerate(p.kinds)]
    A, B, C = (np.array([c[v] for c in cams]) for v in range(3))
    front, back, total = cheirality_many(A, B, C, rows)
    for n in range(8):
        want = [0, 0, 0]
        for kind, views in corrs[n]:
            X = triangulate(cams[n], [np.real(v) for v in views], kind)
            d = None if X is None else depths(cams[n], X)
            if d is not None:
                want[0] += all(z > 0 for z in d)
                want[1] += all(z < 0 for z in d)
                want[2] += 1
        assert (front[n], back[n], total[n]) == tuple(want)
        assert want == ([0, 3, 3] if n % 2 else [3, 0, 3])

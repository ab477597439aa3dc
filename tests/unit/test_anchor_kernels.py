"""The anchor trackers' fast kernels against the slow definitions they replace: the
polar-factor Procrustes against the SVD's U Vᵀ (mirrors and near-planar sets included),
and the SVD-free tight check against the tight residual itself."""

import numpy as np
import pytest

from solver_core import anchors as an
from solver_core.depth_tracker import procrustes
from solver_core.real_tracker import tight_residual, tight_within
from solver_core.tolerances import TIGHT_TOL


def _rotation(rng):
    q = rng.standard_normal(4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    return np.array([[a*a + b*b - c*c - d*d, 2*(b*c - a*d), 2*(b*d + a*c)],
                     [2*(b*c + a*d), a*a - b*b + c*c - d*d, 2*(c*d - a*b)],
                     [2*(b*d - a*c), 2*(c*d + a*b), a*a - b*b - c*c + d*d]])


@pytest.mark.parametrize("kind", ["generic", "near_planar", "mirror", "noisy"])
def test_procrustes_is_the_svd_rotation(kind):
    rng = np.random.default_rng({"generic": 1, "near_planar": 2, "mirror": 3,
                                 "noisy": 4}[kind])
    for _ in range(200):
        P = rng.standard_normal((4, 3))
        if kind == "near_planar":
            P[:, 2] *= 1e-4
        R0 = _rotation(rng)
        if kind == "mirror":
            R0 = R0 @ np.diag([1.0, 1.0, -1.0])
        t0 = rng.standard_normal(3)
        Q = P @ R0.T + t0
        if kind == "noisy":
            Q += 1e-3 * rng.standard_normal(Q.shape)
        R, t, det, fit = procrustes(P, Q)
        cp, cq = P.mean(axis=0), Q.mean(axis=0)
        U, _, Vt = np.linalg.svd((Q - cq).T @ (P - cp))
        assert np.allclose(R, U @ Vt, atol=1e-11)
        assert np.sign(det) == np.sign(np.linalg.det(U @ Vt))
        if kind in ("generic", "mirror"):
            assert np.allclose(R, R0, atol=1e-9) and fit < 1e-9


def test_tight_within_decides_as_the_tight_residual():
    """Every pass/fail decision of the SVD-free test equals the tight residual's, on
    true configurations (pass) and perturbed ones (fail, or pass when the perturbation
    stays under the tolerance)."""
    S = an.scene_samples("3PPP+1PPL", ("object", "forward"), 60, seed=17)
    kinds = an.kind_codes("3PPP+1PPL")
    cams = an.cams_join(*S.truth_frame)
    rng = np.random.default_rng(5)
    decided = {True: 0, False: 0}
    for i in range(len(S)):
        data = np.ascontiguousarray(S.data[i])
        for scale in (0.0, 1e-13, 1e-9, 1e-6, 1e-3):
            c = np.ascontiguousarray(cams[i] + scale * rng.standard_normal(24))
            want = tight_residual(kinds, data, c) <= TIGHT_TOL
            assert tight_within(kinds, data, c, TIGHT_TOL) == want, (i, scale)
            decided[want] += 1
    assert decided[True] >= 60 and decided[False] >= 60  # both outcomes exercised


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_configuration_fails_the_tight_check_without_raising(bad):
    """A polish that diverged leaves non-finite cameras: the tight check refuses them
    (the SVD inside raised LinAlgError, which took a whole batch of samples with it:
    1PPP+4PPL, 1 in 1000 forward scenes)."""
    S = an.scene_samples("1PPP+4PPL", ("forward",), 2, seed=17)
    kinds = an.kind_codes("1PPP+4PPL")
    data = np.ascontiguousarray(S.data[0])
    cams = an.cams_join(*S.truth_frame)[0].copy()
    assert tight_within(kinds, data, cams, TIGHT_TOL)
    for i in (0, 10, 23):
        c = cams.copy()
        c[i] = bad
        assert not tight_within(kinds, data, c, TIGHT_TOL)
        assert tight_residual(kinds, data, c) == np.inf


def test_block_elimination_solves_the_dense_system():
    """eliminate_neg (the tracker's block solve) gives −H_z⁻¹·rhs as a dense solve of
    evaluate_depths' 12 × 12 Jacobian does, along paths between anchors."""
    from solver_core import depth_tracker as dt

    aset = an.load_anchor_set("3PPP+1PPL")
    rng = np.random.default_rng(3)
    for _ in range(20):
        i, j = rng.choice(aset.n_anchors, 2, replace=False)
        a, b = np.ascontiguousarray(aset.data[i]), np.ascontiguousarray(aset.data[j])
        z = aset.x[i] + 0.01 * rng.standard_normal(12)
        s = float(rng.uniform(0, 0.3))
        F, Hs, J = np.empty(12), np.empty(12), np.empty((12, 12))
        Y, dY = np.empty((3, 4, 3)), np.empty((3, 4, 3))
        dt.evaluate_depths(a, b, s, z, F, J, Hs, Y, dY)
        xa, xd = np.empty((4, 3, 3)), np.empty((4, 3, 3))
        dt.path_data(a, b, xa, xd)
        JB, JC = np.empty((6, dt.NB + 1)), np.empty((6, dt.NC + 1))
        F2, Hs2, X = np.empty(12), np.empty(12), np.empty((3, 4, 3))
        dt.evaluate_blocks(xa, xd, s, z, F2, Hs2, JB, JC, X, Y, dY)
        rhs = rng.standard_normal(12)
        out = np.empty(12)
        assert dt.eliminate_neg(JB, JC, np.empty((3, 4)), rhs, out) > 0
        assert np.allclose(F2, F) and np.allclose(Hs2, Hs)
        want = -np.linalg.solve(J, rhs)
        assert np.allclose(out, want, rtol=1e-8, atol=1e-10 * np.abs(want).max())


# every formulation's loose tracker: depths, tensor rows, pose
FORMS = [("3PPP+1PPL", "depths"), ("3PPP+1LLL", "tensor"), ("3PPP+1LLL", "pose")]


@pytest.mark.parametrize("problem,form", FORMS)
@pytest.mark.parametrize("predictor", ["rk4", "midpoint", "euler"])
def test_each_loose_predictor_tracks_to_the_noisy_instances_solution(problem, form,
                                                                     predictor):
    """One loose path per scene, from its noise-free sample (the true configuration as
    start) to its 0.3-px-noisy one, with each predictor: the endpoint is the noisy
    instance's continuation of the truth (scene_samples' truth: the build formulation's
    path, polished) to 1e-6 on at least 80 % of the samples where that is defined (a
    loose step can land on another branch: the tensor rows' midpoint paths did on 2 of
    11 of these)."""
    import dataclasses

    S0 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.0)
    S1 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.3)
    x, chart = an.start_points(problem, S0.data, S0.truth_frame, form)
    opts = dataclasses.replace(an.tracker_options(problem, form), predictor=predictor)
    pairs = np.stack([np.arange(len(S0)), np.arange(len(S0))], 1)
    cams, ok = an.track_pairs_cams(problem, S1.data, S0.data, x, chart, pairs, opts,
                                   form)
    same = an.same_configuration(*an.cams_split(cams), S1.truth_frame, 1e-6)
    defined = S1.truth_defined
    assert defined.sum() >= 6
    assert (ok & same)[defined].sum() >= 0.8 * defined.sum(), (ok, same, defined)


@pytest.mark.parametrize("problem,form", FORMS)
def test_the_predictor_option_reaches_the_kernel(problem, form):
    """The same paths with RK4 and with Euler take other steps (were the option not read,
    both would be the same computation, step for step), and both end where the truth
    continues (on 80 % of the samples, as above)."""
    import dataclasses

    S0 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.0)
    S1 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.3)
    x, chart = an.start_points(problem, S0.data, S0.truth_frame, form)
    order = np.arange(len(S0))[:, None]  # sample i from anchor i (its own noise-free data)
    steps = {}
    for predictor in ("rk4", "euler"):
        opts = dataclasses.replace(an.tracker_options(problem, form), predictor=predictor)
        cams, info = an.solve_samples_cams(problem, S1.data, S0.data, x, chart, order, opts,
                                           form)
        same = an.same_configuration(*an.cams_split(cams), S1.truth_frame, 1e-6)
        assert same[S1.truth_defined].sum() >= 0.8 * S1.truth_defined.sum(), predictor
        steps[predictor] = info[:, 4].copy()
    assert not np.array_equal(steps["rk4"], steps["euler"]), steps


def test_the_triangle_tracker_follows_the_truth_and_refuses_other_predictors():
    """3PPP+1LLL in triangle coordinates (Euler only): from each noise-free sample to its
    0.3-px-noisy one, the endpoint is the noisy instance's continuation of the truth on
    at least 80 % of the samples where that is defined; RK4 is refused, not ignored."""
    import dataclasses

    problem = "3PPP+1LLL"
    S0 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.0)
    S1 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.3)
    x, chart = an.start_points(problem, S0.data, S0.truth_frame, "triangle")
    pairs = np.stack([np.arange(len(S0)), np.arange(len(S0))], 1)
    cams, ok = an.track_pairs_cams(problem, S1.data, S0.data, x, chart, pairs, None,
                                   "triangle")
    same = an.same_configuration(*an.cams_split(cams), S1.truth_frame, 1e-6)
    defined = S1.truth_defined
    assert defined.sum() >= 6
    assert (ok & same)[defined].sum() >= 0.8 * defined.sum(), (ok, same, defined)
    rk4 = dataclasses.replace(an.tracker_options(problem, "triangle"), predictor="rk4")
    with pytest.raises(ValueError, match="euler"):
        an.track_pairs_cams(problem, S1.data, S0.data, x, chart, pairs, rk4, "triangle")


def test_an_unknown_predictor_is_refused():
    import dataclasses

    with pytest.raises(ValueError, match="predictor"):
        dataclasses.replace(an.tracker_options("3PPP+1PPL"), predictor="rk2").vector()


@pytest.mark.parametrize("problem", list(an.ANCHOR_PROBLEMS))
def test_non_finite_sample_data_end_as_failed_paths_not_exceptions(problem):
    """Every formulation's kernel (depths, triangle, pose, detour) returns a Code for a
    sample with a NaN entry, and no configuration: a NaN pivot used to pass the
    elimination's zero test and raise ZeroDivisionError out of the kernel, which took
    the whole batch of samples with it."""
    aset = an.load_anchor_set(problem)
    S = an.scene_samples(problem, ("object",), 3, seed=5)
    bad = S.data.copy()
    bad[:, 1, 2, 0] = np.nan
    order = np.tile(np.arange(2), (len(S), 1))
    cams, info = an.solve_samples_cams(problem, bad, aset.data, aset.x, aset.chart, order,
                                       None, aset.formulation)
    assert (info[:, 1] == -1).all() and (info[:, 0] == 2).all()

"""The pose formulation of the anchor trackers (solver_core.pose_tracker): its derivatives
against central differences, its start points on their data, its LU against numpy's,
and paths that end on the noisy instance's continuation of the truth."""

import numpy as np
import pytest

from solver_core import anchors as an
from solver_core import pose_tracker as pt
from solver_core.real_tracker import aligned
from solver_core.tolerances import TIGHT_TOL

PROBLEMS = ["1PPP+4PPL", "3PPP+1LLL", "1PPP+4LLL", "5LLL+1PLL", "3PPP+1PPL"]


def _evaluate(kinds, a, b, s, z):
    offs = np.empty(len(kinds), np.int64)
    nz = pt.unknown_offsets(kinds, offs)
    F, Hs, J = np.empty(nz), np.empty(nz), np.empty((nz, nz))
    pt.evaluate(kinds, offs, a, b, s, z, F, J, Hs, pt.eval_work(np.empty(1)))
    return F, J, Hs


@pytest.mark.parametrize("problem", PROBLEMS)
def test_jacobians_are_the_derivatives(problem):
    """∂F/∂z and ∂F/∂s of evaluate equal central differences at random points between
    two scenes' data (every kind of row: points, lines, A's line points)."""
    S = an.scene_samples(problem, ("object", "sideways"), 2, seed=5)
    kinds = an.kind_codes(problem)
    rng = np.random.default_rng(11)
    for i in range(3):
        a = np.ascontiguousarray(S.data[i % len(S)])
        b = np.empty_like(a)
        aligned(a, np.ascontiguousarray(S.data[(i + 1) % len(S)]), b)
        nz = pt.unknown_offsets(kinds, np.empty(len(kinds), np.int64))
        z = rng.standard_normal(nz)
        s = float(rng.uniform(0, 1))
        F, J, Hs = _evaluate(kinds, a, b, s, z)
        h = 1e-6
        Jfd = np.array([(_evaluate(kinds, a, b, s, z + h * e)[0]
                         - _evaluate(kinds, a, b, s, z - h * e)[0]) / (2 * h)
                        for e in np.eye(nz)]).T
        Hfd = (_evaluate(kinds, a, b, s + h, z)[0] - _evaluate(kinds, a, b, s - h, z)[0]) / (2 * h)
        assert np.abs(J - Jfd).max() <= 1e-7 * max(1.0, np.abs(J).max())
        assert np.abs(Hs - Hfd).max() <= 1e-7 * max(1.0, np.abs(Hs).max())
        # square: every one of the nz rows is written (a layout with fewer rows than
        # unknowns would leave zero rows here)
        assert (np.abs(J).sum(axis=1) > 0).all() and (np.abs(Hs) > 0).sum() > 0


@pytest.mark.parametrize("problem", PROBLEMS)
def test_start_points_solve_their_data_and_give_back_the_truth(problem):
    S = an.scene_samples(problem, ("object", "forward", "sideways"), 5, seed=9)
    kinds = an.kind_codes(problem)
    z, _ = an.start_points(problem, S.data, S.truth_frame, form="pose")
    truth = an.cams_join(*S.truth_frame)
    for i in range(len(S)):
        assert pt.residual_of(kinds, S.data[i], z[i]) <= 1e-13
        _, J, _ = _evaluate(kinds, np.ascontiguousarray(S.data[i]),
                            np.ascontiguousarray(S.data[i]), 0.0, z[i])
        assert np.linalg.matrix_rank(J) == len(z[i])  # a regular start: tracking can begin
        cams = np.empty(24)
        assert pt.cameras_of_pose(kinds, np.ascontiguousarray(S.data[i]), z[i], cams) == \
            pt.CHECK_OK
        assert an.same_configuration(*an.cams_split(cams[None]),
                                     an.cams_split(truth[i:i + 1]), 1e-9)[0]


def test_a_negated_configuration_fails_cheirality():
    """The same rays with every depth and t negated solve the rows (they are linear in
    the points); the check refuses it."""
    problem = "3PPP+1LLL"
    S = an.scene_samples(problem, ("object",), 3, seed=9)
    kinds = an.kind_codes(problem)
    z, _ = an.start_points(problem, S.data, S.truth_frame, form="pose")
    bad = z[0].copy()
    bad[6:] *= -1.0  # t and every own unknown: the point tracks' depths in A turn negative
    cams = np.empty(24)
    assert pt.cameras_of_pose(kinds, np.ascontiguousarray(S.data[0]), bad, cams) == \
        pt.CHECK_CHEIRALITY


def test_lu_solves_as_numpy():
    """The LU the pose tracker solves with (tracker.lu_factor on real arrays) and its
    negated solve."""
    rng = np.random.default_rng(2)
    for n in (1, 5, 16, 22):
        A = rng.standard_normal((n, n))
        b = rng.standard_normal(n)
        M = A.copy()
        piv = np.empty(n, np.int64)
        assert pt.lu_factor(M, piv) > 0
        out = np.empty(n)
        pt.lu_solve_neg(M, piv, b, out)
        assert np.allclose(out, -np.linalg.solve(A, b), rtol=1e-9, atol=1e-11)


def test_cayley_is_a_rotation_and_its_inverse():
    rng = np.random.default_rng(4)
    R, dR = np.empty((3, 3)), np.empty((3, 3, 3))
    for _ in range(50):
        c = rng.standard_normal(3)
        pt.cayley(c, R, dR)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-13) and np.linalg.det(R) > 0
        assert np.allclose(pt.cayley_of(R), c, rtol=1e-9, atol=1e-12)


# 5LLL+1PLL is left out: 0.3 px moves its solutions so far that the tensor rows' own
# continuation of the truth fails the tight check on 2 of 7 such samples too
@pytest.mark.parametrize("problem", ["1PPP+4PPL", "3PPP+1LLL"])
def test_paths_reach_the_noisy_instances_solution(problem):
    """One pose path per scene from its noise-free sample (the truth as start) to its
    0.3-px-noisy one: the answer, checked as the solvers' (cheirality, tight residual
    after the polish), is the noisy instance's continuation of the truth to 1e-6."""
    S0 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.0)
    S1 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.3)
    z, chart = an.start_points(problem, S0.data, S0.truth_frame, form="pose")
    order = np.arange(len(S0))[:, None]
    opts = an.tracker_options(problem, "pose")
    cams, info = an.solve_samples_cams(problem, S1.data, S0.data, z, chart, order, opts,
                                       form="pose")
    same = an.same_configuration(*an.cams_split(cams), S1.truth_frame, 1e-6)
    defined = S1.truth_defined
    assert defined.sum() >= 6
    assert (same & (info[:, 1] >= 0))[defined].sum() >= defined.sum() - 1, (info, same)
    kinds = an.kind_codes(problem)
    from solver_core.real_tracker import tight_residual

    for n in np.flatnonzero(info[:, 1] >= 0):
        assert tight_residual(kinds, np.ascontiguousarray(S1.data[n]), cams[n]) <= TIGHT_TOL


@pytest.mark.parametrize("problem", an.ANCHOR_PROBLEMS)
def test_a_stored_set_tracks_in_its_own_formulation(problem):
    """Each packaged set names the formulation its anchors' solutions are in, and its
    anchors solved as samples (the path from an anchor to its own data) give back their
    own configurations: a set read in another formulation would not (its solutions
    have another length and meaning)."""
    aset = an.load_anchor_set(problem)
    assert aset.formulation in an.FORMULATION_NAMES
    assert aset.formulation == aset.meta["formulation"]
    idx = np.arange(min(8, aset.n_anchors))
    sols = an.solve_samples_cams(problem, aset.data[idx], aset.data, aset.x, aset.chart,
                                 idx[:, None], form=aset.formulation)
    cams, info = sols
    assert (info[:, 1] == idx).all(), info
    again = an.start_points(problem, aset.data[idx], an.cams_split(cams), aset.formulation)[0]
    assert np.allclose(again, aset.x[idx], atol=1e-8)


# ----------------------------------------------------------------------------------
# the detour formulation: the same rows along a complex path (track_pose_detour)


def _evaluate_complex(kinds, a, b, s, z):
    offs = np.empty(len(kinds), np.int64)
    nz = pt.unknown_offsets(kinds, offs)
    F, Hs = np.empty(nz, complex), np.empty(nz, complex)
    J = np.empty((nz, nz), complex)
    pt.evaluate(kinds, offs, a.astype(complex), b.astype(complex), s, z.astype(complex), F,
                J, Hs, pt.eval_work(np.empty(1, complex)))
    return F, J, Hs


@pytest.mark.parametrize("problem", ["3PPP+1LLL", "1PPP+4LLL", "5LLL+1PLL"])
def test_the_rows_off_the_reals_are_their_analytic_continuation(problem):
    """On complex data and unknowns (where a detour runs) evaluate agrees with the real
    rows at real points, and its J and ∂F/∂s equal complex central differences (the
    rows are holomorphic: Newton and the tangent are right off the reals)."""
    S = an.scene_samples(problem, ("object", "forward"), 2, seed=5)
    kinds = an.kind_codes(problem)
    rng = np.random.default_rng(12)
    nz = pt.unknown_offsets(kinds, np.empty(len(kinds), np.int64))
    for i in range(3):
        a = np.ascontiguousarray(S.data[i % len(S)])
        b = np.empty_like(a)
        aligned(a, np.ascontiguousarray(S.data[(i + 1) % len(S)]), b)
        z = rng.standard_normal(nz)
        s = float(rng.uniform(0, 1))
        assert np.allclose(_evaluate_complex(kinds, a, b, s, z)[0], _evaluate(kinds, a, b, s,
                                                                               z)[0],
                           rtol=0, atol=1e-14)
        ac = a + 0.05j * rng.standard_normal(a.shape)
        bc = b + 0.05j * rng.standard_normal(b.shape)
        zc = z + 0.1j * rng.standard_normal(nz)
        F, J, Hs = _evaluate_complex(kinds, ac, bc, s, zc)
        assert np.abs(F.imag).max() > 1e-3  # off the reals indeed
        h = 1e-6
        for step in (h, 1j * h):  # holomorphic: the same derivative along both directions
            Jfd = np.array([(_evaluate_complex(kinds, ac, bc, s, zc + step * e)[0]
                             - _evaluate_complex(kinds, ac, bc, s, zc - step * e)[0])
                            / (2 * step) for e in np.eye(nz)]).T
            assert np.abs(J - Jfd).max() <= 1e-7 * max(1.0, np.abs(J).max())
        Hfd = (_evaluate_complex(kinds, ac, bc, s + h, zc)[0]
               - _evaluate_complex(kinds, ac, bc, s - h, zc)[0]) / (2 * h)
        assert np.abs(Hs - Hfd).max() <= 1e-7 * max(1.0, np.abs(Hs).max())


def _same_family_pairs(S, n_pairs, seed):
    rng = np.random.default_rng(seed)
    pairs = []
    while len(pairs) < n_pairs:
        i, j = (int(v) for v in rng.integers(len(S), size=2))
        if i != j and S.families[i] == S.families[j]:
            pairs.append((i, j))
    return np.array(pairs)


@pytest.mark.parametrize("problem", ["1PPP+4LLL", "5LLL+1PLL"])
def test_the_detour_reaches_truths_that_real_paths_do_not(problem):
    """Why the line problems' sets are built on detours: on 600 same-family pairs of 60
    seeded scenes the real pose paths almost never end on the target's truth (their
    paths stop at folds), the detour's several times as often; every endpoint that
    counts is real, and solved as a sample it passes the solvers' checks."""
    S = an.scene_samples(problem, ("object", "forward", "sideways"), 20, seed=4242)
    pairs = _same_family_pairs(S, 600, 11)
    z, chart = an.start_points(problem, S.data, S.truth_frame, form="pose")
    truth = tuple(t[pairs[:, 1]] for t in S.truth_frame)
    hits = {}
    for form in ("pose", "detour"):
        cams, ok = an.track_pairs_cams(problem, S.data, S.data, z, chart, pairs, form=form)
        hits[form] = ok & an.same_configuration(*an.cams_split(cams), truth, 1e-6)
    assert hits["detour"].sum() >= 6, hits["detour"].sum()
    assert hits["detour"].sum() >= 4 * hits["pose"].sum(), (hits["detour"].sum(),
                                                            hits["pose"].sum())
    # the same pairs as samples: each detour hit is returned, checked (real, cheirality,
    # the tight residual after the polish); complex endpoints are refused as such
    sel = pairs[hits["detour"]]
    cams, info = an.solve_samples_cams(problem, S.data[sel[:, 1]], S.data, z, chart,
                                       sel[:, :1], form="detour")
    assert (info[:, 1] == sel[:, 0]).all(), info
    from solver_core.real_tracker import tight_residual

    kinds = an.kind_codes(problem)
    for n, j in enumerate(sel[:, 1]):
        assert tight_residual(kinds, np.ascontiguousarray(S.data[j]), cams[n]) <= TIGHT_TOL
    rest = pairs[~hits["detour"]][:200]
    _, info = an.solve_samples_cams(problem, S.data[rest[:, 1]], S.data, z, chart,
                                    rest[:, :1], form="detour")
    assert (info[:, 3] == pt.CHECK_NOT_REAL).sum() > 0  # complex endpoints exist, refused


@pytest.mark.parametrize("problem", ["1PPP+4PPL", "3PPP+1LLL"])
def test_a_short_detour_ends_where_the_real_path_does(problem):
    """From each noise-free sample to its 0.3-px-noisy one the real path reaches the
    noisy instance's continuation of the truth; the detour around it ends there too,
    but where it goes round a branch point that the real path passes by (the real path
    stays on its branch, the detour turns onto the other one: 3PPP+1LLL, 1 of 11)."""
    S0 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.0)
    S1 = an.scene_samples(problem, ("object", "forward"), 6, seed=33, noise_px=0.3)
    z, chart = an.start_points(problem, S0.data, S0.truth_frame, form="pose")
    pairs = np.stack([np.arange(len(S0))] * 2, axis=1)
    got = {}
    for form in ("pose", "detour"):
        cams, ok = an.track_pairs_cams(problem, S1.data, S0.data, z, chart, pairs, form=form)
        got[form] = ok & an.same_configuration(*an.cams_split(cams), S1.truth_frame, 1e-6)
    assert got["pose"][S1.truth_defined].sum() >= S1.truth_defined.sum() - 1
    assert (got["detour"] & got["pose"]).sum() >= got["pose"].sum() - 1, got


def test_a_detour_set_from_another_detour_is_refused(tmp_path):
    """A set's labels say which anchor reaches which scene along its detour: loaded by a
    tracker with another κ or direction it would pick the wrong anchors, so it is
    refused with a message that says to rebuild it."""
    import json

    src = an.anchor_path("1PPP+4LLL")
    with np.load(src) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays["meta"]))
    assert meta["formulation"] == "detour" == an.formulation("1PPP+4LLL")
    meta["detour"] = {"kappa": meta["detour"]["kappa"] * 2, "seed": meta["detour"]["seed"]}
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / src.name, **arrays)
    with pytest.raises(ValueError, match="rebuild"):
        an.load_anchor_set("1PPP+4LLL", tmp_path)

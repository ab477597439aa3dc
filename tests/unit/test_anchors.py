"""Anchor solvers' machinery: the real kernels against finite differences and the tensor
rows, the canonical frames (round trips, invariance), start points that solve their own
data, one real path to a nearby instance, the builder's cover, and the solver's answers
on hidden scenes (only configurations that pass the tight checks, the truth among them).
"""

import dataclasses

import numpy as np
import pytest

from solver_core import anchors as an
from solver_core import depth_tracker as dt
from solver_core import real_tracker as rt
from solver_core.cameras import tight_residuals
from solver_core.geometry import constraint_rows, random_rotation, stacked_rows
from solver_core.scenes import FAMILIES
from solver_core.tolerances import TIGHT_TOL
from tests.unit.tiers import tiered

PROBLEMS = an.ANCHOR_PROBLEMS


def _residual_of_truth(problem, S):
    """max over samples of the stacked rows at the true configuration (relative)."""
    from solver_core.geometry import trifocal_tensor

    worst = 0.0
    for i in range(len(S)):
        corr = [(k, tuple(S.data[i, c])) for c, k in enumerate(an.LAYOUTS[problem].kinds)]
        rows = stacked_rows(corr)
        T = trifocal_tensor(*(a[i] for a in S.truth_frame)).reshape(27)
        worst = max(worst, np.abs(rows @ T).max() / (np.abs(rows).sum(1).max() * np.abs(T).max()))
    return worst


@pytest.mark.parametrize("problem", PROBLEMS)
def test_normalised_samples_keep_their_truth(problem):
    """The canonical frames move the data and the configuration together: the truth in
    the frames satisfies every row, and mapping it back gives the scene's cameras."""
    S = an.scene_samples(problem, ("object", "forward", "sideways"), 4, seed=11)
    assert _residual_of_truth(problem, S) < 1e-13
    back = an.solution_from_frame(S.Q, S.perm, *S.truth_frame)
    assert an.same_configuration(*back, S.truth, 1e-10).all()
    # unit data, fixed entries fixed: the centroid on the axis, f* on +x
    assert np.allclose(np.linalg.norm(S.data, axis=-1), 1.0)


def test_normalisation_is_invariant_to_image_rotations_and_track_order():
    """Rotating each view about its centre and shuffling the tracks gives the same
    canonical data: what lets similar geometry give similar features."""
    problem = "3PPP+1PPL"
    lay = an.LAYOUTS[problem]
    rng = np.random.default_rng(5)
    S = an.scene_samples(problem, ("forward",), 1, seed=3)
    # rebuild the tracks from the normalised data's points (any frame will do)
    P = np.array(S.data[:, :, :, :])
    P[:, 3, 2] = np.array([0.05, -0.02, 1.0])  # a point for the PPL's third view
    data0, _, _ = an.normalise(lay, P, np.zeros((1, 0, 3, 3)))
    Rv = np.stack([random_rotation(rng, 0.3) for _ in range(3)])
    P2 = np.einsum("vij,snvj->snvi", Rv, P)[:, rng.permutation(4)]
    data1, _, _ = an.normalise(lay, P2, np.zeros((1, 0, 3, 3)))
    assert np.allclose(data0, data1, atol=1e-12)


def test_tensor_kernel_matches_rows_and_finite_differences():
    problem = "1PPP+4LLL"
    S = an.scene_samples(problem, ("forward",), 2, seed=2)
    R = an.homotopy_rows(problem)
    kinds = an.kind_codes(problem)
    a, b = S.data[0], S.data[1]
    rp = np.zeros((4, R.shape[1], 27))
    C = np.zeros((4, R.shape[0], 27))
    rt.data_polynomial(R, kinds, a, b, rp, C)
    corr = lambda d: [(k, tuple(d[c])) for c, k in enumerate(an.LAYOUTS[problem].kinds)]  # noqa: E731
    for s in (0.0, 0.4, 1.0):
        L = R @ stacked_rows(corr((1 - s) * a + s * b))
        assert np.abs(L - (C[0] + s * C[1] + s * s * C[2] + s ** 3 * C[3])).max() < 1e-14
    x, chart = an.start_point(*(t[0] for t in S.truth_frame))
    rng = np.random.default_rng(1)
    x = x + 1e-2 * rng.standard_normal(14)
    m = R.shape[0]
    Ls, phi, F, Jx, Ju, sc = (np.zeros((m, 27)), np.zeros(27), np.zeros(m), np.zeros((m, 14)),
                              np.zeros((m, 11)), np.zeros(120))

    def F_at(xx, s):
        rt.form_L(C, s, Ls)
        rt.evaluate(Ls, xx, chart, phi, F, Jx, Ju, sc)
        return F.copy(), Ju.copy()

    F0, J0 = F_at(x, 0.3)
    eps = 1e-7
    for c in range(11):
        dx = np.zeros(14)
        dx[int(chart[0, c])] = 1.0
        if chart[1, c] >= 0:
            dx[int(chart[1, c])] += chart[2, c]
        col = (F_at(x + eps * dx, 0.3)[0] - F0) / eps
        assert np.abs(col - J0[:, c]).max() < 1e-5 * np.abs(J0).max()
    Hs = np.zeros(m)
    rt.tensor_of(x, phi, np.zeros((3, 3)), np.zeros((3, 3)))
    rt.form_Hs(C, 0.3, phi, Hs)
    fd = (F_at(x, 0.3 + eps)[0] - F0) / eps
    assert np.abs(fd - Hs).max() < 1e-5 * np.abs(Hs).max()


def test_depth_kernel_finite_differences_and_start():
    S = an.scene_samples("3PPP+1PPL", ("object",), 2, seed=4)
    z, _ = S.start_points()
    a, b = S.data[0], S.data[1]
    F, J, Hs, Y, dY = np.zeros(12), np.zeros((12, 12)), np.zeros(12), np.zeros((3, 4, 3)), \
        np.zeros((3, 4, 3))
    dt.evaluate_depths(a, a, 0.0, z[0], F, J, Hs, Y, dY)
    assert np.abs(F).max() < 1e-14  # the start solves its own data
    cams = np.zeros(24)
    assert dt.cameras_of_depths(a, z[0], cams) == dt.CHECK_OK
    assert an.same_configuration(*an.cams_split(cams[None]),
                                 tuple(t[:1] for t in S.truth_frame), 1e-12).all()
    zz = z[0] + 0.01
    dt.evaluate_depths(a, b, 0.3, zz, F, J, Hs, Y, dY)
    F0, J0, H0 = F.copy(), J.copy(), Hs.copy()
    eps = 1e-7
    for k in range(12):
        e = np.zeros(12)
        e[k] = eps
        dt.evaluate_depths(a, b, 0.3, zz + e, F, J, Hs, Y, dY)
        assert np.abs((F - F0) / eps - J0[:, k]).max() < 1e-5 * np.abs(J0).max()
    dt.evaluate_depths(a, b, 0.3 + eps, zz, F, J, Hs, Y, dY)
    assert np.abs((F - F0) / eps - H0).max() < 1e-5 * np.abs(H0).max()


def test_mirror_endpoints_are_refused():
    """A mirror image fits exactly but only by an improper map: procrustes says so
    (det −1), and a proper motion of the same points fits with det +1."""
    rng = np.random.default_rng(0)
    P = rng.standard_normal((4, 3))
    _, _, det, res = dt.procrustes(P, P @ np.diag([1.0, 1.0, -1.0]).T + 1.0)
    assert det < 0 and res < 1e-12
    R = random_rotation(rng)
    R_fit, t_fit, det, res = dt.procrustes(P, P @ R.T + 1.0)
    assert det > 0 and res < 1e-12
    assert np.abs(R_fit - R).max() < 1e-12 and np.abs(t_fit - 1.0).max() < 1e-12


@pytest.mark.parametrize("problem", ["3PPP+1PPL", "1PPP+4PPL"])
def test_one_real_path_reaches_a_nearby_instance(problem):
    """A sample tracked from its own noise-free version to a 0.3-px-noisy one ends on
    the noisy instance's solution: every row vanishes and the checks pass."""
    S = an.scene_samples(problem, ("forward",), 6, seed=21, noise_px=0.3)
    assert S.truth_defined.mean() >= 0.5
    for i in np.flatnonzero(S.truth_defined):
        corr = [(k, tuple(S.data[i, c])) for c, k in enumerate(an.LAYOUTS[problem].kinds)]
        R2, t2, R3, t3 = (a[i] for a in S.truth_frame)
        r = tight_residuals(corr, R2[None].astype(complex), R3[None].astype(complex),
                            np.concatenate([t2, t3])[None].astype(complex))
        assert r[0] < TIGHT_TOL


def test_greedy_cover_picks_the_hub_first():
    from solver_core.anchor_build import greedy_cover

    pairs = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (4, 3)])
    hit = np.array([True, True, True, True, False])
    chosen, gains, covered = greedy_cover(5, pairs, hit, max_anchors=5, min_gain=1)
    assert chosen[0] == 0 and gains[0] == 4
    assert covered.all() and set(chosen) == {0, 4}


# the truth among 60 hidden samples × 8 tries at least this often; 1PPP+4LLL and
# 5LLL+1PLL reach it in under 1 % of samples (results/anchor.md): for them the test
# holds only the no-wrong-answer property
TRUTH_AT_LEAST = {"3PPP+1PPL": 12, "1PPP+4PPL": 10, "3PPP+1LLL": 5, "1PPP+4LLL": 0,
                  "5LLL+1PLL": 0}


@pytest.mark.parametrize("problem", tiered(list(PROBLEMS), default=2))
def test_hidden_scenes_only_verified_configurations(problem):
    """On hidden scenes, with the packaged anchor set: every returned configuration
    passes the tight Theorem 8 residual (the complete solvers' check), and the truth
    is among them for some."""
    aset = an.load_anchor_set(problem)
    assert aset is not None, f"{problem}: no packaged anchor set (trifocal anchors build)"
    S = an.scene_samples(problem, ("forward", "object", "sideways"), 20, seed=1234567)
    sol = an.solve_normalised(aset, S.data, S.Q, S.perm, tries=8)
    kinds = an.LAYOUTS[problem].kinds
    for i in np.flatnonzero(sol.ok):
        corr = [(k, tuple(S.data[i, c])) for c, k in enumerate(kinds)]
        R2, t2, R3, t3 = (a[i] for a in an.cams_split(sol.cams))
        r = tight_residuals(corr, R2[None].astype(complex), R3[None].astype(complex),
                            np.concatenate([t2, t3])[None].astype(complex))
        assert r[0] < TIGHT_TOL, f"sample {i}: tight residual {r[0]:.1e}"
    hit = sol.ok & an.same_configuration(sol.R2, sol.t2, sol.R3, sol.t3, S.truth, 1e-6)
    assert hit.sum() >= TRUTH_AT_LEAST[problem], f"truth found in {hit.sum()} of {len(S)}"


def test_a_small_build_covers_and_verifies():
    """The builder end to end on a tiny seeded set: anchors that solve their own data,
    a cover that covers, labels, and verify's report."""
    from solver_core import anchor_build as ab

    aset = ab.build_anchor_set("3PPP+1PPL", ab.BuildOptions(candidates=40, train=40, seed=99))
    assert aset.n_anchors >= 1 and aset.meta["candidates_covered"] > 0
    assert aset.train_labels.shape[0] == len(aset.train_features) == 3 * (40 + 40)
    v = ab.verify_anchor_set(aset, count=10)
    assert v["anchor_start_residual"] < an.ROW_TOL


def test_selector_training_scenes_train_the_mlp_and_are_not_stored(tmp_path):
    """selector_train: more labelled scenes for the MLP only. The anchors and the stored
    training scenes are those of the build without them (the same seeded stages); the
    MLP is trained on both (meta counts them) and its weights differ; the file keeps
    only the stored scenes; an extra scene's label is what its path gives (checked by
    tracking the anchors that label says reach it, and one it says does not)."""
    from solver_core import anchor_build as ab

    base = ab.BuildOptions(candidates=40, train=40, seed=99)
    plain = ab.build_anchor_set("3PPP+1PPL", base)
    more = ab.build_anchor_set("3PPP+1PPL", dataclasses.replace(base, selector_train=30),
                               partial=tmp_path / "p.npz")
    assert np.array_equal(plain.data, more.data)
    assert np.array_equal(plain.train_features, more.train_features)
    assert more.meta["selector_scenes"] == 3 * (40 + 40 + 30)
    assert not np.allclose(plain.selector["w4"], more.selector["w4"])
    assert plain.version != more.version  # a result names which selector picked anchors
    with np.load(tmp_path / "p.npz") as f:
        hit = f["selector_hit"].reshape(more.n_anchors, 90)
    extra = an.scene_samples("3PPP+1PPL", FAMILIES, 30, seed=99, start=80)
    scenes = [j for j in range(90) if hit[:, j].any()][:3]
    assert scenes, "no extra scene reached by any anchor"
    for j in scenes:
        a_yes = int(np.flatnonzero(hit[:, j])[0])
        a_no = int(np.flatnonzero(~hit[:, j])[0])
        got = ab.reach("3PPP+1PPL", (more.data, more.x, more.chart), extra,
                       np.array([[a_yes, j], [a_no, j]]), threads=1)
        assert got.tolist() == [True, False]
    saved = more.save(tmp_path)
    loaded = an.load_anchor_set("3PPP+1PPL", tmp_path)
    assert len(loaded.train_features) == 3 * 80
    assert saved.exists()
    # the built set names the version the stored one reports (the MLP is trained in
    # float64 and stored in float32)
    assert loaded.selector["w0"].dtype == np.float32 != more.selector["w0"].dtype
    assert loaded.version == more.version
    # the plain set as stored, its selector retrained on the same 30 more scenes a
    # family (trifocal anchors retrain): the set the build with them gave
    plain.save(tmp_path / "plain")
    stored = an.load_anchor_set("3PPP+1PPL", tmp_path / "plain")
    again = ab.retrain_selector(stored, 30, threads=1, partial=tmp_path / "r.npz")
    assert again.version == more.version and again.version != stored.version
    assert an.load_anchor_set("3PPP+1PPL", tmp_path / "plain").version == stored.version
    assert again.meta["selector_scenes"] == more.meta["selector_scenes"]
    assert again.meta["build_options"] == more.meta["build_options"]
    # another MLP shape: recorded in the set, and what a later retrain keeps by default
    narrow = ab.retrain_selector(stored, 30, threads=1, partial=tmp_path / "r.npz",
                                 hidden=16, epochs=5)
    assert narrow.selector["w0"].shape[1] == 16 and narrow.version != again.version
    assert narrow.meta["selector_training"]["hidden"] == 16
    assert narrow.meta["build_options"]["selector_hidden"] == 16
    narrow.save(tmp_path / "narrow")
    kept = ab.retrain_selector(an.load_anchor_set("3PPP+1PPL", tmp_path / "narrow"), 30,
                               threads=1, partial=tmp_path / "r.npz")
    assert kept.version == narrow.version


def test_constraint_rows_kernel_matches_geometry():
    rng = np.random.default_rng(3)
    for kind, code in rt.KIND_CODES.items():
        u, v, w = (rng.standard_normal(3) for _ in range(3))
        out = np.zeros((9, 27))
        rt.add_rows(code, u, v, w, out, 0, np.zeros((3, 3)), np.zeros((3, 3)))
        ref = constraint_rows(kind, (u, v, w))
        assert np.abs(out[:len(ref)] - ref).max() < 1e-14

"""3PPP+1LLL's triangle formulation (solver_core.triangle_tracker): its rows vanish at the
true configurations, its Jacobian and s-derivative are the rows' (central differences),
the block elimination solves the dense system, and an endpoint's cameras are the truth."""

import numpy as np
import pytest

from solver_core import anchors as an
from solver_core import triangle_tracker as tt
from solver_core.real_tracker import aligned

PROBLEM = "3PPP+1LLL"


@pytest.fixture(scope="module")
def scenes():
    S = an.scene_samples(PROBLEM, ("object", "forward", "sideways"), 8, seed=21)
    x, _ = an.start_points(PROBLEM, S.data, S.truth_frame, "triangle")
    return S, x


def _path(S, x, i, j, rng):
    a = np.ascontiguousarray(S.data[i])
    b = np.empty_like(a)
    aligned(a, S.data[j], b)
    return a, b, x[i] + 0.01 * rng.standard_normal(tt.NZ)


def _rows(a, b, s, z):
    F, J, Hs = np.empty(tt.NZ), np.empty((tt.NZ, tt.NZ)), np.empty(tt.NZ)
    assert tt.evaluate(a, b, s, z, F, J, Hs, *tt.work_arrays()) > 0
    return F, J, Hs


def test_the_rows_vanish_at_the_true_configurations(scenes):
    S, x = scenes
    res = [tt.residual_of(np.ascontiguousarray(S.data[i]), x[i]) for i in range(len(S))]
    assert max(res) < 1e-12, res


def test_the_jacobian_and_the_s_derivative_are_the_rows_derivatives(scenes):
    S, x = scenes
    rng = np.random.default_rng(4)
    eps = 1e-6
    for _ in range(10):
        i, j = rng.choice(len(S), 2, replace=False)
        a, b, z = _path(S, x, i, j, rng)
        s = float(rng.uniform(0, 1))
        F, J, Hs = _rows(a, b, s, z)
        Jn = np.empty_like(J)
        for k in range(tt.NZ):
            e = np.zeros(tt.NZ)
            e[k] = eps
            Jn[:, k] = (_rows(a, b, s, z + e)[0] - _rows(a, b, s, z - e)[0]) / (2 * eps)
        Hn = (_rows(a, b, s + eps, z)[0] - _rows(a, b, s - eps, z)[0]) / (2 * eps)
        scale = max(1.0, np.abs(J).max())
        assert np.abs(J - Jn).max() < 1e-7 * scale
        assert np.abs(Hs - Hn).max() < 1e-7 * max(1.0, np.abs(Hs).max())


def test_the_block_elimination_solves_the_dense_system(scenes):
    S, x = scenes
    rng = np.random.default_rng(5)
    for _ in range(20):
        i, j = rng.choice(len(S), 2, replace=False)
        a, b, z = _path(S, x, i, j, rng)
        _, J, _ = _rows(a, b, float(rng.uniform(0, 1)), z)
        r1, r2 = rng.standard_normal(tt.NZ), rng.standard_normal(tt.NZ)
        o1, o2 = np.empty(tt.NZ), np.empty(tt.NZ)
        ratio = tt.solve_blocks(J.copy(), r1, r2, np.empty((2, 5, tt.NW)),
                                np.empty((tt.NSH, tt.NSH + 2)), o1, o2)
        assert ratio > 0
        for o, r in ((o1, r1), (o2, r2)):
            want = -np.linalg.solve(J, r)
            assert np.allclose(o, want, rtol=1e-9, atol=1e-10 * np.abs(want).max())


def test_an_endpoint_gives_the_true_cameras_and_a_depth_sign_flip_fails(scenes):
    """At the start point on its own data the cameras are the truth (a proper rotation:
    the triangle's frame keeps the orientation); a negative depth is refused."""
    S, x = scenes
    for i in range(len(S)):
        b = np.ascontiguousarray(S.data[i])
        cams = np.empty(24)
        assert tt.cameras_of_triangle(b, x[i], cams) == tt.CHECK_OK
        R2, t2, R3, t3 = an.cams_split(cams[None])
        assert an.same_configuration(R2, t2, R3, t3,
                                     tuple(t[i:i + 1] for t in S.truth_frame), 1e-9)[0]
        assert np.allclose(np.linalg.det(R2[0]), 1.0) and np.allclose(np.linalg.det(R3[0]), 1)
        bad = x[i].copy()
        bad[5] = -bad[5]  # λ_1B
        assert tt.cameras_of_triangle(b, bad, cams) == tt.CHECK_CHEIRALITY


def test_solve_samples_returns_tight_configurations_of_the_noisy_samples():
    """solve_samples_cams in this formulation, each noisy sample from its own noise-free
    sample as the anchor: what it returns is the noisy instance's continuation of the
    truth (to 1e-6) and passes the tight check; info names the anchor."""
    S0 = an.scene_samples(PROBLEM, ("object", "forward"), 6, seed=34, noise_px=0.0)
    S1 = an.scene_samples(PROBLEM, ("object", "forward"), 6, seed=34, noise_px=0.3)
    x, chart = an.start_points(PROBLEM, S0.data, S0.truth_frame, "triangle")
    order = np.arange(len(S0))[:, None]
    cams, info = an.solve_samples_cams(PROBLEM, S1.data, S0.data, x, chart, order, None,
                                       "triangle")
    ok = info[:, 1] >= 0
    assert np.array_equal(info[ok, 1], np.arange(len(S0))[ok])
    same = an.same_configuration(*an.cams_split(cams), S1.truth_frame, 1e-6)
    assert (ok & same)[S1.truth_defined].sum() >= 0.8 * S1.truth_defined.sum()
    assert not (ok & ~same).any()


def test_a_degenerate_triangle_or_non_finite_data_gives_no_configuration(scenes):
    """A sample whose three points are collinear in A (M_A singular) is refused at the
    start (CODE_SINGULAR_START), and a target with a NaN ends as a failed path: neither
    raises, and neither returns a configuration."""
    from solver_core.real_tracker import CODE_SINGULAR_START, CODE_SUCCESS

    S, x = scenes
    a = np.ascontiguousarray(S.data[0])
    z, info = np.empty(tt.NZ), np.empty(4)
    flat, z0 = a.copy(), x[0].copy()
    mid = flat[0, 0] + z0[0] * flat[1, 0]  # Y_0A + Y_1A (λ_0A = 1)
    flat[2, 0] = mid / np.linalg.norm(mid)
    z0[1] = np.linalg.norm(mid) / 2  # Y_2A halfway between Y_0A and Y_1A: collinear
    code = tt.track_triangle_loose(flat, flat, z0, tt.LOOSE.vector(), z, info)
    assert code == CODE_SINGULAR_START
    bad = np.ascontiguousarray(S.data[1]).copy()
    bad[1, 2, 0] = np.nan
    b = np.empty_like(bad)
    aligned(a, bad, b)
    assert tt.track_triangle_loose(a, b, x[0], tt.LOOSE.vector(), z, info) != CODE_SUCCESS
    cams, info = an.solve_samples_cams(PROBLEM, bad[None], S.data[:1], x[:1],
                                       np.zeros((1, 3, 11)), np.zeros((1, 1), np.int64),
                                       None, "triangle")
    assert info[0, 1] == -1

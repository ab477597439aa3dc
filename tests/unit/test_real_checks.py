"""real_checks' kernels give cameras.py's numbers: the tight residuals, cheirality
counts, centre ratios and epipole warnings of real configurations, against the numpy
definitions (forced by patching real_checks.is_real), on exact, noisy, negated,
degenerate and non-finite cases."""

from unittest import mock

import numpy as np
import pytest

from solver_core import cameras, real_checks
from solver_core.geometry import quaternion_to_rotation
from solver_core.tolerances import TIGHT_TOL

N = 40


def _numpy(f, *args):
    with mock.patch.object(real_checks, "is_real", lambda *a: False):
        return f(*args)


@pytest.fixture
def case():
    """N real configurations with exact data of every kind (rows 0-19), noisy data
    (20-29) and, in rows 30-39, t negated after the data were made: the same images,
    every point behind the cameras."""
    rng = np.random.default_rng(20261225)

    def rot():  # cameras facing the points (within ~20°)
        q = np.hstack([np.ones((N, 1)), 0.1 * rng.standard_normal((N, 3))])
        return quaternion_to_rotation(q / np.linalg.norm(q, axis=1, keepdims=True))

    R2, R3 = rot(), rot()
    t = 0.5 * rng.standard_normal((N, 6))

    def track():
        X = rng.standard_normal((N, 3)) + [0, 0, 5]
        return [X, np.einsum("nij,nj->ni", R2, X) + t[:, :3],
                np.einsum("nij,nj->ni", R3, X) + t[:, 3:]]

    def through(p):
        return np.cross(p, rng.standard_normal((N, 3)))

    a, b, c, d, e = track(), track(), track(), track(), track()
    for x in (a, b):
        x[1][20:30] += 1e-3 * rng.standard_normal((10, 3))
    corr = [("PPP", tuple(a)), ("PPP", tuple(b)),
            ("PPL", (c[0], c[1], through(c[2]))),
            ("PLP", (d[0], through(d[1]), d[2])),
            ("LLL", tuple(np.cross(p, q) for p, q in zip(c, d))),
            ("PLL", (e[0], through(e[1]), through(e[2])))]
    t[30:] *= -1
    return R2, R3, t, corr


def test_tight_residuals_agree(case):
    R2, R3, t, corr = case
    fast = cameras.tight_residuals(corr, R2, R3, t)
    slow = _numpy(cameras.tight_residuals, corr, R2, R3, t)
    assert np.allclose(fast, slow, rtol=1e-9, atol=1e-14)
    # the property they test: exact data pass the tight check, noisy data fail it
    assert (fast[:20] <= TIGHT_TOL).all() and (fast[20:30] > TIGHT_TOL).all()


def test_cheirality_counts_agree(case):
    R2, R3, t, corr = case
    A = cameras.reference_camera(N, float)
    B = np.concatenate([R2, t[:, :3, None]], axis=2)
    C = np.concatenate([R3, t[:, 3:, None]], axis=2)
    fast = cameras.cheirality_many(A, B, C, corr)
    slow = _numpy(cameras.cheirality_many, A, B, C, corr)
    for f, s in zip(fast, slow):
        assert (np.asarray(f) == np.asarray(s)).all()
    front, back, total = fast
    # 4 correspondences with two point views or more (LLL has none, PLL one)
    assert (total == 4).all()
    assert (front[:30] == 4).all()
    assert (back[30:] == 4).all() and (front[30:] == 0).all()


def test_centre_ratios_and_epipoles_agree(case):
    R2, R3, t, corr = case
    t = t.copy()
    # configuration 0: centres collinear (C's centre on the line through A's and B's)
    cB = -R2[0].T @ t[0, :3]
    t[0, 3:] = -R3[0] @ (2.5 * cB)
    fast = cameras.centre_ratios(R2, R3, t)
    assert np.allclose(fast, _numpy(cameras.centre_ratios, R2, R3, t), atol=1e-14)
    assert fast[0] < 1e-12 and (fast[1:] > 1e-6).all()
    # configuration 1: the first point at the epipole of view 1 in view 0, the LLL
    # track's view-2 line through the epipole of view 0 in view 2
    Z = cameras.centres(R2, R3, t).real
    corr = [list(c) for c in corr]
    v0 = np.array(corr[0][1][0])
    v0[1] = 3.0 * Z[1, 1, :3]
    corr[0][1] = (v0, *corr[0][1][1:])
    e = (np.concatenate([R3, t[:, 3:, None]], axis=2) @ Z[:, 0, :, None])[:, :, 0]
    l2 = np.array(corr[4][1][2])
    l2[1] = np.cross(e[1], [0.3, -0.2, 1.0])
    corr[4][1] = (*corr[4][1][:2], l2)
    corr = [tuple(c) for c in corr]
    fast = cameras.epipole_warnings(R2, R3, t, corr)
    assert fast == _numpy(cameras.epipole_warnings, R2, R3, t, corr)
    assert [w.split(":")[0] for w in fast[1]] == ["correspondence 0 (PPP)",
                                                  "correspondence 4 (LLL)"]
    assert "a point at the epipole of view 1 in view 0" in fast[1][0]
    assert "a line through the epipole of view 0 in view 2" in fast[1][1]


def test_non_finite_configurations_fail_the_tight_check(case):
    """A NaN camera (a diverged polish) gets an infinite residual, and the points it
    sees no cheirality count, not an SVD error."""
    R2, R3, t, corr = case
    R2 = R2.copy()
    R2[3, 0, 0] = np.nan
    res = cameras.tight_residuals(corr, R2, R3, t)
    assert res[3] == np.inf and np.isfinite(res[:3]).all()
    A = cameras.reference_camera(N, float)
    B = np.concatenate([R2, t[:, :3, None]], axis=2)
    C = np.concatenate([R3, t[:, 3:, None]], axis=2)
    front, back, total = cameras.cheirality_many(A, B, C, corr)
    # only the PLP track does not see B
    assert total[3] == 1 and total[2] == 4

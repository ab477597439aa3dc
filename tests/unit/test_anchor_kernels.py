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

"""The square trifocal system: features = vec(T), Jacobian, Taylor series, chart."""

import numpy as np
import pytest

from solver_core.geometry import quaternion_to_rotation, trifocal_tensor
from solver_core.monodromy import complex_normal, is_degenerate
from solver_core.system import (
    SERIES_WORK,
    features_series,
    fold_jacobian,
    monomial_system,
    residual_and_jacobian,
    snap_to_chart,
    trifocal_system,
    unfold_step,
)


def _random_trifocal(rng):
    sy = trifocal_system(complex_normal(rng, 4), complex_normal(rng, 4), complex_normal(rng, 6))
    return sy, sy.chart.project(complex_normal(rng, sy.n))


def _eval(sy, L, x):
    phi = np.zeros(sy.n_features, complex)
    F = np.zeros(L.shape[0], complex)
    Jx = np.zeros((L.shape[0], sy.n), complex)
    residual_and_jacobian(sy.kind, sy.exponents, L, x, phi, F, Jx, np.zeros(1000, complex))
    return phi, F, Jx


def test_features_are_the_trifocal_tensor(rng):
    sy, x = _random_trifocal(rng)
    q2, q3, t2, t3 = x[0:4], x[4:8], x[8:11], x[11:14]
    T = trifocal_tensor(quaternion_to_rotation(q2), t2, quaternion_to_rotation(q3), t3)
    assert np.allclose(sy.features(x), T.reshape(27), rtol=0, atol=1e-12 * np.abs(T).max())


@pytest.mark.parametrize("kind", ["trifocal", "monomial"])
def test_jacobian_matches_finite_differences(rng, kind):
    if kind == "trifocal":
        sy, x = _random_trifocal(rng)
    else:
        sy = monomial_system([[3, 0], [1, 2], [2, 1], [0, 1], [0, 0], [1, 1]])
        x = complex_normal(rng, 2)
    L = complex_normal(rng, sy.d, sy.n_features)
    phi, F, Jx = _eval(sy, L, x)
    assert np.allclose(F, L @ phi)
    eps = 1e-6
    for v in range(sy.n):
        e = np.zeros(sy.n, complex)
        e[v] = eps
        fd = (_eval(sy, L, x + e)[1] - _eval(sy, L, x - e)[1]) / (2 * eps)
        assert np.max(np.abs(fd - Jx[:, v])) <= 1e-7 * max(1.0, np.abs(Jx).max()), v


@pytest.mark.parametrize("kind", ["trifocal", "monomial"])
def test_taylor_series_of_features(rng, kind):
    """Coefficients of Φ(x0 + x1 h + ... ) against Φ evaluated on a circle (Cauchy)."""
    if kind == "trifocal":
        sy, x0 = _random_trifocal(rng)
    else:
        sy = monomial_system([[3, 0], [1, 2], [0, 2], [1, 0], [0, 0]])
        x0 = complex_normal(rng, 2)
    K = 5
    xs = np.zeros((8, sy.n), complex)
    xs[0] = x0
    xs[1 : K + 1] = 0.3 * complex_normal(rng, K, sy.n)
    out = np.zeros((8, sy.n_features), complex)
    work = np.zeros(SERIES_WORK, complex)
    features_series(sy.kind, sy.exponents, xs, 0, K, out, work)
    # incremental use: change order K only and recompute orders K-1..K
    features_series(sy.kind, sy.exponents, xs, K - 1, K, out, work)
    M = 64
    hs = 0.5 * np.exp(2j * np.pi * np.arange(M) / M)
    vals = np.array([sy.features(sum(xs[k] * h**k for k in range(K + 1))) for h in hs])
    for k in range(K + 1):
        coef = np.mean(vals * hs[:, None] ** (-k), axis=0)
        assert np.allclose(out[k], coef, atol=1e-10 * np.abs(vals).max()), k


def test_chart_fold_unfold_and_snap(rng):
    sy, x = _random_trifocal(rng)
    ch = sy.chart
    assert ch.d == 11 and ch.residual(x) < 1e-14
    L = complex_normal(rng, 11, 27)
    _, F, Jx = _eval(sy, L, x)
    Ju = np.zeros((11, 11), complex)
    fold_jacobian(Jx, ch.red_index, ch.pivot_of, ch.fold_coef, Ju)
    du = 1e-6 * complex_normal(rng, 11)
    dx = np.zeros(14, complex)
    unfold_step(du, ch.red_index, ch.pivot_of, ch.fold_coef, dx)
    assert ch.residual(x + dx) < 1e-14  # steps stay on the patches
    assert np.allclose(Jx @ dx, Ju @ du, atol=1e-14)
    y = x + 1e-3 * complex_normal(rng, 14)  # off the patches
    snap_to_chart(y, ch.red_index, ch.pivot_of, ch.fold_coef, ch.pivots, ch.pivot_offset)
    assert ch.residual(y) < 1e-14


def test_isotropic_family_with_zero_tensor_is_flagged(rng):
    """Both quaternions isotropic with t2 ∥ t3 ∥ u (R(q) = u vᵀ): T ≡ 0 on the patches.

    Such points solve L·vec(T) = 0 for every L (the trap that jumping paths fall into);
    is_degenerate must flag them and never a generic point.
    """
    sy, x = _random_trifocal(rng)
    a, b = sy.chart.blocks[0][2], sy.chart.blocks[1][2]
    g = sy.chart.blocks[2][2]
    z = complex_normal(rng, 2)
    q = np.array([z[0], 1j * z[0], z[1], 1j * z[1]])  # q·q = 0
    R = quaternion_to_rotation(q)
    assert np.linalg.matrix_rank(R, tol=1e-10 * np.abs(R).max()) == 1
    u = R[:, np.argmax(np.abs(R).max(axis=0))]  # column space of R
    q2, q3 = q / (a @ q), q / (b @ q)
    t = np.concatenate([u / (a @ q) ** 2, u / (b @ q) ** 2])
    t /= g @ t
    bad = np.concatenate([q2, q3, t])
    assert sy.chart.residual(bad) < 1e-12
    assert np.abs(sy.features(bad)).max() < 1e-12 * np.abs(bad).max() ** 3
    assert is_degenerate(sy, bad)[0]
    assert not is_degenerate(sy, x)[0]


def test_convert_chart_keeps_the_projective_tensor(rng):
    from solver_core.system import alternative_trifocal_system, convert_chart

    sy, x = _random_trifocal(rng)
    alt = alternative_trifocal_system(sy)
    y = convert_chart(x, alt)[0]
    assert alt.chart.residual(y) < 1e-13
    T, Ty = sy.features(x), alt.features(y)
    k = (Ty @ T.conj()) / (T @ T.conj())
    assert np.abs(Ty - k * T).max() < 1e-12 * np.abs(Ty).max()
    assert np.abs(convert_chart(y, sy)[0] - x).max() < 1e-12 * np.abs(x).max()


def test_alternative_charts_hook(rng):
    """The tracker's retry hook: other charts of the same projective system (trifocal
    only) and a point conversion that keeps solutions solutions."""
    mono = monomial_system([[2], [1], [0]])
    assert mono.alternative_charts() == ()
    X = complex_normal(rng, 3, 1)
    assert np.array_equal(mono.convert_points(X, mono), X)
    sy, x = _random_trifocal(rng)
    alts = sy.alternative_charts()
    assert len(alts) == 2 and all(a.kind == sy.kind for a in alts)
    again = sy.alternative_charts()  # deterministic: the same retry charts every time
    assert all(np.array_equal(a.chart.fold_coef, b.chart.fold_coef) for a, b in zip(alts, again))
    phi = sy.features(x)
    row = complex_normal(rng, 27)
    row -= (row @ phi) / (phi.conj() @ phi) * phi.conj()  # row·Φ(x) = 0
    for alt in alts:
        y = sy.convert_points(x, alt)
        assert alt.chart.residual(y) < 1e-13
        phi_y = alt.features(y[0])
        assert abs(row @ phi_y) < 1e-12 * np.abs(row).sum() * np.abs(phi_y).max()
        back = alt.convert_points(y, sy)
        assert np.abs(back[0] - x).max() < 1e-12 * np.abs(x).max()

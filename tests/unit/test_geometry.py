"""Unit tests for solver_core.geometry (DESIGN.md sections 2, 3, 6, 8)."""

import zlib

import numpy as np
import pytest

from solver_core.geometry import (
    camera_centre,
    centres_independent,
    constraint_rows,
    cross_matrix,
    make_correspondence,
    project_line,
    project_point,
    quaternion_to_rotation,
    random_rotation,
    rotation_about_axis,
    rotation_to_quaternion,
    synthetic_scene,
    theorem8_matrices,
    tight_residual,
    tight_residual_max,
    trifocal_tensor,
    trifocal_tensor_from_cameras,
)
from solver_core.kinds import ALL_KINDS, CODIM, KINDS5, ROWS_PER_KIND

I34 = np.hstack([np.eye(3), np.zeros((3, 1))])


@pytest.fixture
def rng(request):
    # One Generator per test, seeded by the test's name so a failure reruns identically.
    return np.random.default_rng(zlib.crc32(request.node.name.encode()))


def cnormal(rng, *shape):
    return rng.standard_normal(shape) + 1j * rng.standard_normal(shape)


def complex_cameras(rng, normalise=True):
    """A = [I|0], B = [R2|t2], C = [R3|t3] with R from random complex quaternions."""
    cams = [I34.astype(complex)]
    for _ in range(2):
        q = cnormal(rng, 4)
        R = quaternion_to_rotation(q)
        if normalise:
            R = R / (q @ q)
        cams.append(np.hstack([R, cnormal(rng, 3, 1)]))
    return tuple(cams)


def split(P):
    return P[:, :3], P[:, 3]


def rel_violation(rows, vecT):
    # Largest |r.T| relative to the size of the rows and of T.
    return np.abs(rows @ vecT).max() / (np.abs(rows).max() * np.linalg.norm(vecT))


def rank(M, rtol=1e-9):
    s = np.linalg.svd(M, compute_uv=False)
    return np.linalg.matrix_rank(M, tol=rtol * s[0])


# ---------------------------------------------------------------- quaternions


def test_quaternion_real_gives_scaled_rotation(rng):
    for _ in range(20):
        q = rng.standard_normal(4) * rng.uniform(0.1, 10)
        R = quaternion_to_rotation(q) / (q @ q)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-13)
        assert abs(np.linalg.det(R) - 1) < 1e-13


def test_quaternion_formula_entries():
    # Formula (4) entry by entry at q = (a,b,c,d) = (1,2,3,4).
    a, b, c, d = 1.0, 2.0, 3.0, 4.0
    expected = np.array([
        [a*a + b*b - c*c - d*d, 2*(b*c - a*d), 2*(b*d + a*c)],
        [2*(b*c + a*d), a*a + c*c - b*b - d*d, 2*(c*d - a*b)],
        [2*(b*d - a*c), 2*(c*d + a*b), a*a + d*d - b*b - c*c]])
    assert np.array_equal(quaternion_to_rotation([a, b, c, d]), expected)


def test_quaternion_complex_bilinear_identities(rng):
    for _ in range(20):
        q = cnormal(rng, 4)
        R = quaternion_to_rotation(q)
        qq = q @ q  # bilinear, no conjugation
        scale = abs(qq) ** 2
        assert np.abs(R @ R.T - qq**2 * np.eye(3)).max() < 1e-12 * scale
        assert np.abs(R.T @ R - qq**2 * np.eye(3)).max() < 1e-12 * scale
        assert abs(np.linalg.det(R) - qq**3) < 1e-12 * abs(qq) ** 3
        assert np.array_equal(quaternion_to_rotation(-q), R)
    # Isotropic q (q.q = 0): R R^T = 0, the non-physical locus of Def./Prop. 23.
    q = np.array([1.0, 1j, 0.3, 0.3j])
    R = quaternion_to_rotation(q)
    assert abs(q @ q) < 1e-15 and np.abs(R @ R.T).max() < 1e-14
    assert np.abs(R).max() > 0.5


def test_quaternion_batched(rng):
    Q = cnormal(rng, 5, 4)
    Rs = quaternion_to_rotation(Q)
    assert Rs.shape == (5, 3, 3)
    for q, R in zip(Q, Rs):
        assert np.array_equal(quaternion_to_rotation(q), R)


def test_rotation_to_quaternion_round_trip(rng):
    axes = [np.eye(3)[m] for m in range(3)] + [rng.standard_normal(3) for _ in range(3)]
    # Angle pi (trace -1), near pi, identity, small, and generic.
    rotations = [rotation_about_axis(ax, ang) for ax in axes
                 for ang in (np.pi, np.pi - 1e-9, 0.0, 1e-7, 1.0, -2.5)]
    rotations += [random_rotation(rng) for _ in range(30)]
    for R in rotations:
        q = rotation_to_quaternion(R)
        assert np.isrealobj(q)
        assert abs(q @ q - 1) < 1e-14
        assert np.abs(quaternion_to_rotation(q) - R).max() < 1e-14
    for _ in range(10):
        q0 = rng.standard_normal(4)
        q0 /= np.linalg.norm(q0)
        q = rotation_to_quaternion(quaternion_to_rotation(q0))
        assert min(np.abs(q - q0).max(), np.abs(q + q0).max()) < 1e-14


def test_rotation_to_quaternion_complex(rng):
    for _ in range(10):
        q0 = cnormal(rng, 4)
        R = quaternion_to_rotation(q0) / (q0 @ q0)  # in SO(3, C)
        q = rotation_to_quaternion(R)
        assert abs(q @ q - 1) < 1e-12
        assert np.abs(quaternion_to_rotation(q) - R).max() < 1e-12 * np.abs(R).max()


def test_cross_matrix(rng):
    v, w = cnormal(rng, 3), cnormal(rng, 3)
    X = cross_matrix(v)
    assert np.allclose(X @ w, np.cross(v, w), atol=1e-15)
    assert np.array_equal(X, -X.T)
    assert np.abs(X @ v).max() < 1e-15  # bilinear: v x v = 0 for complex v too


# ---------------------------------------------------------------- trifocal tensor


@pytest.mark.parametrize("normalise", [True, False])
def test_closed_form_equals_definition12_complex(rng, normalise):
    for _ in range(10):
        A, B, C = complex_cameras(rng, normalise)
        T_closed = trifocal_tensor(*split(B), *split(C))
        T_def12 = trifocal_tensor_from_cameras(A, B, C)
        # Exact agreement: no global sign or scale between the two.
        assert np.abs(T_closed - T_def12).max() < 1e-10 * np.abs(T_closed).max()


def test_closed_form_equals_definition12_real(rng):
    for _ in range(10):
        sc = synthetic_scene(rng)
        T_def12 = trifocal_tensor_from_cameras(*sc.cams)
        assert np.isrealobj(T_def12)
        assert np.abs(sc.tensor() - T_def12).max() < 1e-12 * np.abs(T_def12).max()


def test_definition12_paper_derivation_and_seed_slip():
    # The derivation before Def. 12: T_1jk = det(a2|a3|b_j|c_k) (1-based), and the
    # Thm. 20 normal form whose (3,1) entry of T_1** is lambda3, not lambda1 (DESIGN §9).
    y, z = 0.7, -1.3
    A, B = I34, np.hstack([np.eye(3), [[0], [0], [-1]]])
    C = np.hstack([np.eye(3), [[0], [-y], [-z]]])
    T = trifocal_tensor_from_cameras(A, B, C)
    assert np.allclose(T[0], [[0, -y, -z], [0, 0, 0], [1, 0, 0]], atol=1e-15)

    def det(p, q, j, k):
        return np.linalg.det(np.stack([A[p], A[q], B[j], C[k]], axis=1))

    for j in range(3):
        for k in range(3):
            assert np.isclose(T[0, j, k], det(1, 2, j, k))
            assert np.isclose(T[1, j, k], -det(0, 2, j, k))
            assert np.isclose(T[2, j, k], det(0, 1, j, k))


def test_definition12_transforms_with_det_h(rng):
    # (A h, B h, C h) multiplies every 4x4 determinant by det h: the tensor is a
    # projective invariant of the configuration, so nothing assumes A = [I|0].
    A, B, C = complex_cameras(rng)
    h = cnormal(rng, 4, 4)
    T = trifocal_tensor_from_cameras(A, B, C)
    Th = trifocal_tensor_from_cameras(A @ h, B @ h, C @ h)
    assert np.abs(Th - np.linalg.det(h) * T).max() < 1e-10 * np.abs(Th).max()


def test_tensor_vanishes_iff_same_centre(rng):
    R2, R3 = random_rotation(rng), random_rotation(rng)
    assert np.abs(trifocal_tensor(R2, np.zeros(3), R3, np.zeros(3))).max() == 0
    T = trifocal_tensor(R2, rng.standard_normal(3), R3, np.zeros(3))
    assert np.abs(T).max() > 0.1


# ---------------------------------------------------------------- constraint rows


def test_constants():
    assert set(ROWS_PER_KIND) == set(KINDS5)
    assert set(CODIM) == set(ALL_KINDS)
    for kind in KINDS5:
        rows = constraint_rows(kind, tuple(np.ones((3, 3))))
        assert rows.shape == (ROWS_PER_KIND[kind], 27)
    with pytest.raises(ValueError):
        constraint_rows("LPP", tuple(np.ones((3, 3))))


@pytest.mark.parametrize("kind", KINDS5)
def test_rows_vanish_on_true_tensor(rng, kind):
    sc = synthetic_scene(rng)
    vecT = sc.tensor().reshape(27)
    for _ in range(5):
        _, views = sc.correspondence(kind, rng)
        assert rel_violation(constraint_rows(kind, views), vecT) < 1e-12
    # Complex configuration with complex data.
    cams = complex_cameras(rng)
    vecT = trifocal_tensor_from_cameras(*cams).reshape(27)
    for _ in range(5):
        _, views = make_correspondence(kind, cams, rng)
        assert rel_violation(constraint_rows(kind, views), vecT) < 1e-12
    # Inconsistent (random) data must violate the rows.
    assert rel_violation(constraint_rows(kind, tuple(cnormal(rng, 3, 3))), vecT) > 1e-4


def test_rows_match_contraction_definitions(rng):
    # Each row set equals the Prop. 13 expression written with an explicit tensor.
    T = cnormal(rng, 3, 3, 3)
    u, v, w = cnormal(rng, 3, 3)
    vecT = T.reshape(27)
    Txyz = np.einsum("ijk,i,j,k->", T, u, v, w)
    assert np.allclose(constraint_rows("PLL", (u, v, w)) @ vecT, [Txyz])
    assert np.allclose(constraint_rows("LLL", (u, v, w)) @ vecT,
                       cross_matrix(u) @ np.einsum("ijk,j,k->i", T, v, w))
    assert np.allclose(constraint_rows("PLP", (u, v, w)) @ vecT,
                       cross_matrix(w) @ np.einsum("ijk,i,j->k", T, u, v))
    assert np.allclose(constraint_rows("PPL", (u, v, w)) @ vecT,
                       cross_matrix(v) @ np.einsum("ijk,i,k->j", T, u, w))
    Tx = np.einsum("ijk,i->jk", T, u)
    assert np.allclose(constraint_rows("PPP", (u, v, w)) @ vecT,
                       (cross_matrix(v) @ Tx @ cross_matrix(w)).reshape(9))


@pytest.mark.parametrize("kind,expected", [("PLL", 1), ("LLL", 2), ("PLP", 2),
                                           ("PPL", 2), ("PPP", 4)])
def test_single_correspondence_rank(rng, kind, expected):
    sc = synthetic_scene(rng)
    for _ in range(3):
        _, views = sc.correspondence(kind, rng)
        assert rank(constraint_rows(kind, views)) == expected
        assert rank(constraint_rows(kind, tuple(cnormal(rng, 3, 3)))) == expected


WEIGHTS = [(1, 4, 0, 0, 0), (3, 1, 0, 0, 0), (0, 0, 0, 0, 11), (2, 1, 1, 0, 1),
           (3, 0, 0, 1, 0), (0, 2, 1, 1, 3), (1, 1, 1, 1, 2), (0, 0, 0, 5, 1)]


@pytest.mark.parametrize("w", WEIGHTS)
def test_stacked_rank_is_11_plus_w1(rng, w):
    assert sum(CODIM[k] * n for k, n in zip(KINDS5, w)) == 11
    sc = synthetic_scene(rng)
    vecT = sc.tensor().reshape(27)
    generic, consistent = [], []
    for kind, n in zip(KINDS5, w):
        for _ in range(n):
            generic.append(constraint_rows(kind, tuple(cnormal(rng, 3, 3))))
            consistent.append(constraint_rows(kind, sc.correspondence(kind, rng)[1]))
    generic, consistent = np.vstack(generic), np.vstack(consistent)
    # DESIGN §3 "stacked rank is 11 + w1" holds for generic data (L_special of Sec. 6)
    # and, as measured, for generic consistent data too (which must leave T as a null
    # vector, so rank <= 26).
    assert rank(generic) == 11 + w[0]
    assert rank(consistent) == 11 + w[0]
    assert rel_violation(consistent, vecT) < 1e-12


def test_batched_rows_are_the_rows_of_each_instance(rng):
    """stacked_rows_many (the anchor method's batched rank check) gives each instance's
    stacked_rows bit for bit, real and complex (the rank check of an instance must not
    depend on its batch)."""
    from solver_core.geometry import stacked_rows, stacked_rows_many

    for w in WEIGHTS:
        kinds = [k for k, n in zip(KINDS5, w) for _ in range(n)]
        corrs = [[(k, tuple(cnormal(rng, 3, 3))) for k in kinds] for _ in range(2)]
        sc = synthetic_scene(rng)
        corrs.append([sc.correspondence(k, rng) for k in kinds])
        many = stacked_rows_many(corrs)
        assert many.shape == (3, sum(ROWS_PER_KIND[k] for k in kinds), 27)
        for corr, rows in zip(corrs, many):
            one = stacked_rows(corr)
            # a real instance in a batch with complex ones is upcast (exactly)
            assert rows.tobytes() == one.astype(rows.dtype).tobytes()
        real = [[sc.correspondence(k, rng) for k in kinds] for _ in range(3)]
        for corr, rows in zip(real, stacked_rows_many(real)):
            one = stacked_rows(corr)
            assert rows.dtype == one.dtype == np.float64 and rows.tobytes() == one.tobytes()


# ---------------------------------------------------------------- tight residual


@pytest.mark.parametrize("kind", ALL_KINDS)
def test_tight_residual_true_cameras(rng, kind):
    sc = synthetic_scene(rng)
    for _ in range(5):
        _, views = sc.correspondence(kind, rng)
        assert tight_residual(kind, views, *sc.cams) <= 1e-12
        # Invariant under rescaling data and cameras (also by complex scalars).
        scaled = tuple(v * s for v, s in zip(views, (3.0, -0.01j, 1e3 + 2j)))
        cams = tuple(P * s for P, s in zip(sc.cams, (7.0, 1j, -0.2)))
        assert tight_residual(kind, scaled, *cams) <= 1e-12
    # Complex configuration and complex data.
    cams = complex_cameras(rng)
    for _ in range(5):
        _, views = make_correspondence(kind, cams, rng)
        assert tight_residual(kind, views, *cams) <= 1e-12


@pytest.mark.parametrize("kind", ALL_KINDS)
def test_tight_residual_does_not_assume_normal_form(rng, kind):
    # Change of world frame by a similarity: images unchanged, A no longer [I|0].
    sc = synthetic_scene(rng)
    H = np.eye(4)
    H[:3, :3], H[:3, 3] = 2.5 * random_rotation(rng), rng.standard_normal(3)
    cams = tuple(P @ H for P in sc.cams)
    for _ in range(5):
        _, views = sc.correspondence(kind, rng)
        assert tight_residual(kind, views, *cams) <= 1e-12


def perturbed(sc, rng):
    """(A, B with R2 rotated by 1e-3 rad, C) and (A, B, C moved sideways by 1e-2)."""
    A, B, C = sc.cams
    B_rot = B.copy()
    B_rot[:, :3] = rotation_about_axis(rng.standard_normal(3), 1e-3) @ B[:, :3]
    C_shift = C.copy()
    # Sideways (t3 is in C's frame, z = optical axis): a shift along the axis is nearly
    # invisible to lines through a narrow cloud ahead (forward motion is weakly observed).
    side = np.append(rng.standard_normal(2), 0.0)
    C_shift[:, 3] += 1e-2 * side / np.linalg.norm(side)
    return (A, B_rot, C), (A, B, C_shift)


@pytest.mark.parametrize("kind", ALL_KINDS)
def test_tight_residual_perturbed_cameras(rng, kind):
    sc = synthetic_scene(rng)
    corrs = [sc.correspondence(kind, rng) for _ in range(8)]
    assert tight_residual_max(corrs, *sc.cams) <= 1e-12
    for cams in perturbed(sc, rng):
        res = np.array([tight_residual(k, v, *cams) for k, v in corrs])
        # One correspondence fixes only CODIM of the 11 directions, so a few percent of
        # single ones are nearly blind to a given perturbation (measured: 1e-8..1e-7);
        # typical ones sit at 1e-5..1e-4.
        assert np.median(res) >= 1e-6 and res.max() >= 1e-5


@pytest.mark.parametrize("w", WEIGHTS)
def test_tight_residual_max_detects_perturbation_of_minimal_set(rng, w):
    sc = synthetic_scene(rng)
    corrs = [sc.correspondence(k, rng) for k, n in zip(KINDS5, w) for _ in range(n)]
    assert tight_residual_max(corrs, *sc.cams) <= 1e-12
    for cams in perturbed(sc, rng):
        # A minimal set pins the configuration: every 1e-3 perturbation shows.
        assert tight_residual_max(corrs, *cams) >= 1e-6


def test_tight_residual_ppp_uses_all_matrices(rng):
    sc = synthetic_scene(rng)
    _, views = sc.correspondence("PPP", rng)
    mats = theorem8_matrices("PPP", views, *sc.cams)
    assert [(M.shape, r) for M, r in mats] == [((9, 7), 6), ((6, 6), 5), ((6, 6), 5),
                                              ((6, 6), 5)]
    # Moving x'' along its epipolar line of (A, C) keeps that 6x6 singular but breaks
    # the 9x7 rank and the (B, C) determinant: the residual must see it.
    x = views[0]
    X = np.append(2.0 * x, 1.0)  # another point on the ray of x (A = [I|0]): new x''
    bad = (x, views[1], project_point(sc.C, X))
    res_each = []
    for M, r in theorem8_matrices("PPP", tuple(v / np.linalg.norm(v) for v in bad),
                                  *(P / np.linalg.norm(P) for P in sc.cams)):
        s = np.linalg.svd(M, compute_uv=False)
        res_each.append(s[r] / s[0])
    assert res_each[2] < 1e-12 and res_each[0] > 1e-6 and res_each[3] > 1e-6
    assert tight_residual("PPP", bad, *sc.cams) == pytest.approx(max(res_each), rel=1e-9)


def test_tight_residual_formula_on_random_data(rng):
    # Inconsistent complex data: residuals are in [0, 1] (sigma ratios; Cauchy-Schwarz
    # for PLL) and PLL is exactly |T(x,l',l'')| / (|T| |x| |l'| |l''|), any scaling.
    cams = tuple(P * s for P, s in zip(complex_cameras(rng), (3.0, 0.2j, -5.0)))
    for kind in ALL_KINDS:
        for _ in range(3):
            res = tight_residual(kind, tuple(cnormal(rng, 3, 3)), *cams)
            assert 1e-4 < res <= 1.0 + 1e-12
    x, l1, l2 = cnormal(rng, 3, 3) * 4.0
    T = trifocal_tensor_from_cameras(*cams)
    expected = abs(np.einsum("ijk,i,j,k->", T, x, l1, l2)) / (
        np.linalg.norm(T) * np.linalg.norm(x) * np.linalg.norm(l1) * np.linalg.norm(l2))
    assert tight_residual("PLL", (x, l1, l2), *cams) == pytest.approx(expected, rel=1e-12)


def test_tight_residual_max(rng):
    sc = synthetic_scene(rng)
    corrs = [sc.correspondence(k, rng) for k in ("PPP", "PPL", "PPL", "PLL")]
    assert tight_residual_max(corrs, *sc.cams) <= 1e-12
    kind, views = corrs[1]
    wrong = corrs + [(kind, (views[0], views[1] + 0.01, views[2]))]
    assert tight_residual_max(wrong, *sc.cams) == pytest.approx(
        tight_residual(kind, wrong[-1][1], *sc.cams))
    assert tight_residual_max(wrong, *sc.cams) > 1e-6
    assert tight_residual_max([], *sc.cams) == 0.0


# ---------------------------------------------------------------- centres


def test_camera_centre(rng):
    for _ in range(5):
        R, t = random_rotation(rng), rng.standard_normal(3)
        P = np.hstack([R, t[:, None]])
        c = camera_centre(P)
        assert np.abs(P @ c).max() < 1e-14
        assert np.allclose(c[:3] / c[3], -R.T @ t, atol=1e-13)
    P = cnormal(rng, 3, 4)
    c = camera_centre(P)
    assert np.abs(P @ c).max() < 1e-13 and abs(np.linalg.norm(c) - 1) < 1e-14
    # Rank-2 camera: cofactors vanish, a null vector is still returned.
    P = np.vstack([rng.standard_normal((2, 4))] * 2)[:3]
    c = camera_centre(P)
    assert np.abs(P @ c).max() < 1e-13 and abs(np.linalg.norm(c) - 1) < 1e-14


def test_centres_independent_generic_and_collinear(rng):
    sc = synthetic_scene(rng)
    ok, ratio = centres_independent(*sc.cams)
    assert ok and ratio > 1e-3
    # Centres 0, d, 2.5 d (camera [R|t] has centre -R^T t): all on one line.
    d = rng.standard_normal(3)
    R2, R3 = random_rotation(rng, 0.3), random_rotation(rng, 0.3)
    B = np.hstack([R2, (-R2 @ d)[:, None]])
    C = np.hstack([R3, (-R3 @ (2.5 * d))[:, None]])
    ok, ratio = centres_independent(I34, B, C)
    assert not ok and ratio < 1e-12
    ok, ratio = centres_independent(*complex_cameras(rng))
    assert ok and ratio > 1e-4


# ---------------------------------------------------------------- synthetic scenes


def test_synthetic_scene_is_calibrated_and_in_front(rng):
    for _ in range(10):
        sc = synthetic_scene(rng)
        for R, t in ((sc.R2, sc.t2), (sc.R3, sc.t3)):
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
            assert abs(np.linalg.det(R) - 1) < 1e-14
            assert np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)) <= 0.3 + 1e-12
            assert 0.5 - 1e-12 <= np.linalg.norm(t) <= 1.0 + 1e-12
        assert np.array_equal(sc.A, I34)
        X = np.array([sc.sample_point(rng) for _ in range(200)])
        assert np.all((X[:, 2] >= 3) & (X[:, 2] <= 8))
        for P in sc.cams:
            assert np.all((P @ np.vstack([X.T, np.ones(len(X))]))[2] > 0.5)


def test_projections(rng):
    sc = synthetic_scene(rng)
    X1, X2 = sc.sample_point(rng), sc.sample_point(rng)
    for P in sc.cams:
        x1, x2 = project_point(P, X1), project_point(P, X2)
        assert x1[2] == 1.0
        assert np.allclose(np.cross(x1, P @ np.append(X1, 1)), 0, atol=1e-13)
        l = project_line(P, X1, X2)
        assert abs(np.linalg.norm(l) - 1) < 1e-14
        assert abs(l @ x1) < 1e-14 and abs(l @ x2) < 1e-14
        # A point between X1 and X2 projects onto the same line.
        assert abs(l @ project_point(P, 0.3 * X1 + 0.7 * X2)) < 1e-14


@pytest.mark.parametrize("kind", ALL_KINDS)
def test_make_correspondence_structure(rng, kind):
    sc = synthetic_scene(rng)
    drawn = []

    def sampler(r):
        drawn.append(sc.sample_point(r))
        return drawn[-1]

    k, views = make_correspondence(kind, sc.cams, rng, sampler=sampler)
    assert k == kind and len(views) == 3
    if kind == "LLL":
        # One 3D line (through the two drawn points) seen in all three views.
        assert len(drawn) == 2
        for P, l in zip(sc.cams, views):
            for X in drawn:
                assert abs(l @ P @ np.append(X, 1)) < 1e-13
    else:
        # One 3D point X imaged in P views; each L view through its image and a fresh point.
        X, others = drawn[0], drawn[1:]
        assert len(others) == kind.count("L")
        assert len({tuple(Y) for Y in others}) == len(others)
        it = iter(others)
        for f, P, v in zip(kind, sc.cams, views):
            if f == "P":
                assert np.allclose(v, project_point(P, X), atol=1e-15) and v[2] == 1.0
            else:
                Y = next(it)
                assert abs(np.linalg.norm(v) - 1) < 1e-14
                assert abs(v @ project_point(P, X)) < 1e-13
                assert abs(v @ project_point(P, Y)) < 1e-13
    # The default sampler (no scene) gives data consistent with any real cameras.
    _, views2 = make_correspondence(kind, sc.cams, rng)
    assert tight_residual(kind, views2, *sc.cams) <= 1e-12
    with pytest.raises(ValueError):
        make_correspondence("PXL", sc.cams, rng)


def test_epipole_warnings_name_the_features_at_an_epipole():
    """Lemma 10's check, for N configurations at once: a point placed at an epipole of
    one configuration (or a line through one) warns for that configuration only, in
    the order of the correspondences."""
    from solver_core.cameras import centres, epipole_warnings
    from solver_core.geometry import quaternion_to_rotation

    rng = np.random.default_rng(1)
    n = 5
    rot = [np.array([quaternion_to_rotation(q / np.linalg.norm(q))
                     for q in rng.standard_normal((n, 4))]).astype(complex) for _ in range(2)]
    R2, R3 = rot
    t = rng.standard_normal((n, 6)).astype(complex)
    Z = centres(R2, R3, t)
    B = np.concatenate([R2, t[:, :3, None]], axis=2)
    e_b_in_a = Z[0, 1, :3].real  # configuration 0: centre of B seen by A = [I|0]
    e_a_in_b = (B[0] @ Z[0, 0]).real
    e_c_in_b = (B[2] @ Z[2, 2]).real  # configuration 2
    free = lambda: rng.standard_normal(3)  # noqa: E731
    corr = [("PPP", (e_b_in_a, free(), free())),
            ("PLL", (free(), np.cross(e_a_in_b, free()), free())),
            ("LLL", (free(), np.cross(e_c_in_b, free()), free())),
            ("PPL", (e_b_in_a, e_c_in_b, free()))]
    w = epipole_warnings(R2, R3, t, corr)
    said = [[(int(m.split()[1]), m.split("(")[1].split(")")[0]) for m in ws] for ws in w]
    assert said[0] == [(0, "PPP"), (1, "PLL"), (3, "PPL")]
    assert said[2] == [(2, "LLL"), (3, "PPL")]
    assert said[1] == said[3] == said[4] == []
    assert "a line through the epipole of view 0 in view 1" in w[0][1]

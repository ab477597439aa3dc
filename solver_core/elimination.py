"""The problems that split, in closed form: five-point relative pose of views A and B,
then view C from three quadrics in its quaternion. All 160 complex solutions, or only
the real physical ones, in microseconds instead of 160 tracked paths.

Which problems split. When exactly five correspondences carry a point in both A and B
(PPP, PPL), A and B alone are the five-point relative pose problem (Nistér;
Stewénius et al.'s Gröbner form): 10 essential matrices E, each with two rotations (the
twisted pair; t only up to the scale of the reconstruction). With A = [I|0] and
B = [R|t] the points are triangulated, and C = [R₃|t₃] must satisfy equations linear
in t₃, aᵢᵀ(R₃Xᵢ + t₃) = 0: two lines through C's point of a PPP, the C line of a PPL, the
C line of a PLL whose point is A's ray met with B's plane. The count is 6 exactly for
1PPP+4PPL and for 5PPL+1PLL (codimensions: PPP 1 + 2, PPL 1 + 1, PLL 0 + 1; no other of
the 66 problems splits so). t₃ exists iff b(R₃) = (aᵢᵀR₃Xᵢ) lies in the column space of
the 6×3 matrix M = (aᵢᵀ): three linear equations Nᵀb = 0 in R₃'s entries (N the left
null space of M). In the quaternion q = (1, x, y, z), R₃ = R(q)/|q|² with R(q)
quadratic, so they are three quadrics: 8 solutions (Bézout), and 10 × 2 × 8 = 160, the
degree of Theorem 6 for both.

Both polynomial systems are solved the same way (Stewénius' action-matrix method in
its null-space form): the Macaulay matrix of the system multiplied by monomials (10 × 20
for the five-point cubics, 30 × 35 for the quadrics) has a null space that holds the
monomial vectors of the solutions; multiplication by a fixed generic linear form maps
its low-degree rows to the shifted ones, and the eigenvectors of that small matrix
(10 × 10, 8 × 8) are the solutions. Kernels take arrays and return counts; inputs are
calibrated (z = 1 points, lines as 3-vectors).

Dehomogenisations (the 4th null vector's coefficient of E, the quaternion's w) fail on
a set of measure zero: a 180° rotation of C relative to A, say. Solutions whose
coordinates come out huge are such near-degenerate ones and are not returned as
physical (the checks that follow every method still apply to all).
"""

from __future__ import annotations

import functools
import itertools
import time

import numba as nb
import numpy as np
from numba.np.linalg import _LAPACK

from .problems import CLOSED_FORM
from .real_tracker import KIND_CODES, polish_configuration
from .system import fold_jacobian, residual_and_jacobian, rotation_into, trifocal_system
from .tracker import Code, TrackResult, solution_condition
from .tracker import refine as refine_on_rows

# LAPACK's real dgeev through numba's own binding (what np.linalg.eig uses, and
# cacheable): numba's eig of a real matrix refuses complex eigenvalues, and the complex
# one took 32 µs for 8 × 8 against 11 µs for dgeev, the largest cost of a sample.
_RGEEV = _LAPACK().numba_ez_rgeev(nb.types.float64)

__all__ = ["CLOSED_FORM_PROBLEMS", "MAX_SOLUTIONS", "closed_form_endpoints",
           "physical_correspondences_many", "physical_solutions",
           "solve_1ppp_4ppl", "solve_5ppl_1pll"]

MAX_SOLUTIONS = 160
POLISH_STEPS = 3  # Gauss–Newton steps on each small system's solutions (complete mode)
# a physical solution's relative residual on the stacked rows after its polish
# (anchors.ROW_TOL's value: what the anchor kernels accept)
POLISH_TOL = 1e-10
_KINDS = np.array([KIND_CODES["PPP"]] + [KIND_CODES["PPL"]] * 4, np.int64)
N_E = 10  # essential matrices
N_C = 8  # cameras C per (E, rotation)


def _monomials(max_degree):
    out = []
    for d in range(max_degree + 1):
        # within a degree: x-heavy first (any fixed order works for the null-space method)
        for e in itertools.product(range(d, -1, -1), repeat=3):
            if sum(e) == d:
                out.append(e)
    return out


MONOMIALS = _monomials(4)  # (x, y, z) exponents, by degree: 1, 3, 6, 10, 15 = 35
MONOMIALS_ARR = np.array(MONOMIALS, np.int64)
_INDEX = {e: i for i, e in enumerate(MONOMIALS)}
# MUL[i, j]: index of monomial i × monomial j, -1 above degree 4
MUL = np.full((35, 35), -1, np.int64)
for _i, _a in enumerate(MONOMIALS):
    for _j, _b in enumerate(MONOMIALS):
        _e = tuple(p + q for p, q in zip(_a, _b))
        if sum(_e) <= 4:
            MUL[_i, _j] = _INDEX[_e]
# DERIV_IDX[k, v], DERIV_COEF[k, v]: ∂/∂(x, y, z)_v of monomial k = coef × monomial idx
DERIV_IDX = np.zeros((35, 3), np.int64)
DERIV_COEF = np.zeros((35, 3))
for _k, _e in enumerate(MONOMIALS):
    for _v in range(3):
        if _e[_v] > 0:
            _d = list(_e)
            _d[_v] -= 1
            DERIV_IDX[_k, _v], DERIV_COEF[_k, _v] = _INDEX[tuple(_d)], _e[_v]
I_ONE, I_X, I_Y, I_Z = _INDEX[(0, 0, 0)], _INDEX[(1, 0, 0)], _INDEX[(0, 1, 0)], _INDEX[(0, 0, 1)]
# the shift: multiplication by the fixed linear form SHIFT · (x, y, z); generic
# coefficients so that distinct solutions get distinct eigenvalues
SHIFT = np.array([0.8143, -0.5327, 0.2311])


@nb.njit(cache=True)
def _pmul(a, b, out):
    """out += a·b for coefficient vectors over MONOMIALS (products above degree 4
    must not occur)."""
    for i in range(a.shape[0]):
        if a[i] == 0:
            continue
        for j in range(b.shape[0]):
            if b[j] != 0:
                out[MUL[i, j]] += a[i] * b[j]


# Action-matrix templates: the Macaulay rows kept, the monomials eliminated (E) and the
# normal set (B) they reduce onto. Five-point: the 10 cubics, E the 10 cubic monomials,
# B every monomial of degree ≤ 2. Quadrics: each of the 3 times each monomial of degree
# ≤ 2 (30 rows), less 3 rows the Koszul syzygies fᵢfⱼ = fⱼfᵢ make dependent (x²f₂, x²f₃,
# y²f₃: their 3 × 3 block of the syzygies has det a₁(a₁b₂ − a₂b₁), a, b the x², y²
# coefficients, nonzero for generic quadrics); B = {1, x, y, z, xz, yz, z², z³}, the
# grevlex standard monomials of three generic quadrics, E the other 27.
def _template(basis, n_mon):
    pos_b = np.full(35, -1, np.int64)
    pos_e = np.full(35, -1, np.int64)
    e = 0
    for i in range(n_mon):
        if i in basis:
            pos_b[i] = basis.index(i)
        else:
            pos_e[i] = e
            e += 1
    return np.array(basis, np.int64), pos_b, pos_e


_M = _INDEX
B5, POS_B5, POS_E5 = _template(list(range(10)), 20)
BQ, POS_BQ, POS_EQ = _template(
    [_M[(0, 0, 0)], _M[(1, 0, 0)], _M[(0, 1, 0)], _M[(0, 0, 1)], _M[(1, 0, 1)],
     _M[(0, 1, 1)], _M[(0, 0, 2)], _M[(0, 0, 3)]], 35)
QUADRIC_ROWS = np.array([10 * f + k for f in range(3) for k in range(10)
                         if (f, k) not in ((1, _M[(2, 0, 0)]), (2, _M[(2, 0, 0)]),
                                           (2, _M[(0, 2, 0)]))], np.int64)


@nb.njit(cache=True)
def _action_matrix(T, basis, pos_b, pos_e):
    """(M, ok): the multiplication by SHIFT · (x, y, z) on the normal set basis, for the
    template rows T (n_E, n_mon) that eliminate the E monomials (dtype of T), so that
    M v(p) = ℓ(p) v(p) for v(p) the basis monomials at a solution p; ok False when the
    elimination block is singular (a degenerate instance) or M not finite."""
    n_b = basis.shape[0]
    n_e = T.shape[0]
    TE = np.zeros((n_e, n_e), T.dtype)
    TB = np.zeros((n_e, n_b), T.dtype)
    for c in range(pos_b.shape[0]):
        if pos_e[c] >= 0:
            TE[:, pos_e[c]] = T[:, c]
        elif pos_b[c] >= 0:
            TB[:, pos_b[c]] = T[:, c]
    M = np.zeros((n_b, n_b), T.dtype)
    try:
        red = np.linalg.solve(TE, TB)  # e ≡ −red[e] · basis (mod the ideal)
    except Exception:
        return M, False
    for j in range(n_b):
        for k in range(3):
            m = MUL[basis[j], 1 + k]
            if pos_b[m] >= 0:
                M[j, pos_b[m]] += SHIFT[k]
            else:
                for i in range(n_b):
                    M[j, i] -= SHIFT[k] * red[pos_e[m], i]
    return M, bool(np.all(np.isfinite(M)))


@nb.njit(cache=True)
def _homogeneous(v, pos_b):
    """The solution (w, x, y, z) of unit norm read off an eigenvector v of the basis
    monomials (their entries at 1, x, y, z), and whether it is defined."""
    h = np.array([v[pos_b[I_ONE]], v[pos_b[I_X]], v[pos_b[I_Y]], v[pos_b[I_Z]]])
    nh = np.sqrt(np.sum(np.abs(h) ** 2))
    if not nh > 1e-12 * np.sqrt(np.sum(np.abs(v) ** 2)):
        return h, False
    return h / nh, True


@nb.njit(cache=True)
def _action_solve(T, basis, pos_b, pos_e):
    """Solutions (n, 4) complex, homogeneous (w, x, y, z) of unit norm, and a (n,)
    bool of defined ones, of the system whose template rows T (n_E, n_mon, complex)
    eliminate the E monomials onto the normal set basis: the eigenvectors of the
    action matrix are the basis monomials' values, and their entries at 1, x, y, z are
    the solution up to scale (no division by the entry at 1, which is tiny for
    solutions far out in the chart: their homogeneous form stays accurate)."""
    n_b = basis.shape[0]
    sols = np.zeros((n_b, 4), np.complex128)
    ok = np.zeros(n_b, np.bool_)
    M, good = _action_matrix(T, basis, pos_b, pos_e)
    if not good:
        return sols, ok
    _, V = np.linalg.eig(M)
    for s in range(n_b):
        sols[s], ok[s] = _homogeneous(np.ascontiguousarray(V[:, s]), pos_b)
    return sols, ok


@nb.njit(cache=True)
def _newton_polish(P, h, iters):
    """Gauss–Newton on the polynomials P (m, n_mon) over MONOMIALS from the homogeneous
    solution h = (w, x, y, z) (complex), in the chart w = 1; returns h (unit norm) and
    the final max |P(x)| relative to the coefficients. Solutions with |w| tiny (far out
    in the chart) are returned as they are."""
    nh = np.sqrt(np.sum(np.abs(h) ** 2))
    if abs(h[0]) < 1e-6 * nh:
        return h, np.inf
    x = np.empty(3, np.complex128)
    x[0], x[1], x[2] = h[1] / h[0], h[2] / h[0], h[3] / h[0]
    m, n_mon = P.shape
    scale = np.abs(P).max()
    mon = np.zeros(35, np.complex128)
    F = np.zeros(m, np.complex128)
    J = np.zeros((m, 3), np.complex128)
    res = np.inf
    for it in range(iters + 1):
        for k in range(n_mon):
            e = MONOMIALS_ARR[k]
            mon[k] = x[0] ** e[0] * x[1] ** e[1] * x[2] ** e[2]
        big = 0.0
        for k in range(n_mon):
            big = max(big, abs(mon[k]))
        for i in range(m):
            F[i] = 0
            for k in range(n_mon):
                F[i] += P[i, k] * mon[k]
        res = np.abs(F).max() / (scale * big)
        if it == iters or res < 1e-15:
            break
        J[:] = 0
        for i in range(m):
            for k in range(n_mon):
                for v in range(3):
                    if DERIV_COEF[k, v] != 0:
                        J[i, v] += P[i, k] * DERIV_COEF[k, v] * mon[DERIV_IDX[k, v]]
        JH = J.conj().T
        try:
            dx = np.linalg.solve(JH @ J, -(JH @ F))
        except Exception:
            break
        x += dx
    out = np.empty(4, np.complex128)
    out[0], out[1], out[2], out[3] = 1.0, x[0], x[1], x[2]
    return out / np.sqrt(np.sum(np.abs(out) ** 2)), res


@nb.njit(cache=True)
def _real_eig(M):
    """(wr, wi, V, info) of the real square M: eigenvalues wr + i wi; row j of V is
    the eigenvector of eigenvalue j where wi[j] == 0 (LAPACK's exact zero for real ones)."""
    n = M.shape[0]
    a = M.T.copy()  # Fortran order
    wr = np.empty(n)
    wi = np.empty(n)
    vl = np.empty((n, 1))
    vr = np.empty((n, n))
    info = _RGEEV(ord("d"), ord("N"), ord("V"), n, a.ctypes, n, wr.ctypes, wi.ctypes,
                  vl.ctypes, 1, vr.ctypes, n)
    return wr, wi, vr, info


@nb.njit(cache=True)
def _action_solve_real(T, basis, pos_b, pos_e):
    """_action_solve for real T, real solutions only: (n, 4) and ok (n,)."""
    n_b = basis.shape[0]
    sols = np.zeros((n_b, 4))
    ok = np.zeros(n_b, np.bool_)
    M, good = _action_matrix(T, basis, pos_b, pos_e)
    if not good:
        return sols, ok
    _, wi, V, info = _real_eig(M)
    if info != 0:
        return sols, ok
    for s in range(n_b):
        if wi[s] == 0.0:  # LAPACK's exact zero for a real eigenvalue
            sols[s], ok[s] = _homogeneous(V[s], pos_b)
    return sols, ok


@nb.njit(cache=True)
def essential_matrices(x1, x2, real_only=False):
    """The five-point problem: x1, x2 (5, 3) calibrated points of views A and B, real
    or complex. Returns (E (10, 3, 3) complex, ok (10,)): every E with x2ᵀ E x1 = 0 and
    the essential constraints, scaled to tr(E Eᵀ) = 2 (bilinear: t·t = 1 for E = [t]× R);
    real_only: only the real ones (real eigenvalues of the action matrix)."""
    Q = np.zeros((5, 9), x1.dtype)
    for i in range(5):
        for a in range(3):
            for b in range(3):
                Q[i, 3 * a + b] = x2[i, a] * x1[i, b]
    _, _, Vh = np.linalg.svd(Q)
    Vh = Vh.conj()  # its last 4 rows, conjugated, span the null space (complex data)
    # E = x E1 + y E2 + z E3 + E4: entries as polynomials of degree 1
    Ep = np.zeros((3, 3, 4), x1.dtype)
    for a in range(3):
        for b in range(3):
            Ep[a, b, I_X] = Vh[5, 3 * a + b]
            Ep[a, b, I_Y] = Vh[6, 3 * a + b]
            Ep[a, b, I_Z] = Vh[7, 3 * a + b]
            Ep[a, b, I_ONE] = Vh[8, 3 * a + b]
    EEt = np.zeros((3, 3, 35), x1.dtype)
    for a in range(3):
        for b in range(3):
            for k in range(3):
                _pmul(Ep[a, k], Ep[b, k], EEt[a, b])
    tr = EEt[0, 0, :10] + EEt[1, 1, :10] + EEt[2, 2, :10]
    C = np.zeros((10, 35), x1.dtype)
    for a in range(3):  # 2 E Eᵀ E − tr(E Eᵀ) E = 0
        for b in range(3):
            row = C[3 * a + b]
            for k in range(3):
                _pmul(2.0 * EEt[a, k, :10], Ep[k, b], row)
            _pmul(-tr, Ep[a, b], row)
    m = np.zeros(35, x1.dtype)
    for (i, j, k, sg) in ((0, 1, 2, 1.0), (1, 2, 0, 1.0), (2, 0, 1, 1.0),
                          (0, 2, 1, -1.0), (1, 0, 2, -1.0), (2, 1, 0, -1.0)):
        m[:] = 0  # det E = 0
        _pmul(Ep[0, i], Ep[1, j], m)
        _pmul(sg * m[:10], Ep[2, k], C[9])
    if real_only:
        xr, ok = _action_solve_real(np.ascontiguousarray(C[:, :20].real), B5, POS_B5, POS_E5)
        xyz = xr.astype(np.complex128)
    else:
        Cc = np.ascontiguousarray(C[:, :20].astype(np.complex128))
        xyz, ok = _action_solve(Cc, B5, POS_B5, POS_E5)
        for s in range(N_E):  # eigenvectors of nearby eigenvalues mix: sharpen each
            if ok[s]:
                xyz[s], _ = _newton_polish(Cc, xyz[s], POLISH_STEPS)
    Es = np.zeros((N_E, 3, 3), np.complex128)
    for s in range(N_E):
        if not ok[s]:
            continue
        for a in range(3):
            for b in range(3):
                Es[s, a, b] = (xyz[s, 1] * Vh[5, 3 * a + b] + xyz[s, 2] * Vh[6, 3 * a + b]
                               + xyz[s, 3] * Vh[7, 3 * a + b] + xyz[s, 0] * Vh[8, 3 * a + b])
        n2 = np.sum(Es[s] * Es[s]) / 2.0
        if abs(n2) < 1e-300:
            ok[s] = False
            continue
        Es[s] /= np.sqrt(n2)
    return Es, ok


@nb.njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


@nb.njit(cache=True)
def _skew(t):
    S = np.zeros((3, 3), t.dtype)
    S[0, 1], S[0, 2], S[1, 2] = -t[2], t[1], -t[0]
    S[1, 0], S[2, 0], S[2, 1] = t[2], -t[1], t[0]
    return S


@nb.njit(cache=True)
def poses_of_essential(E):
    """(R (2, 3, 3), t (3,)) with E = [t]× R for both rotations of the twisted pair
    (t up to sign), for E scaled to tr(E Eᵀ) = 2. With t·t = 1, cof(E) = t tᵀ R and
    [t]× E = (t tᵀ − I) R, so R = cof(E) − [t]× E, and −t gives the other rotation:
    algebraic, valid for complex E; real E in, real R and t out."""
    best = _cross(E[:, 0], E[:, 1])  # t ⟂ E's columns: the largest cross of two
    bn = np.sum(np.abs(best) ** 2)
    for (i, j) in ((1, 2), (2, 0)):
        c = _cross(E[:, i], E[:, j])
        n = np.sum(np.abs(c) ** 2)
        if n > bn:
            bn, best = n, c
    t = best / np.sqrt(np.sum(best * best))
    cof = np.zeros((3, 3), E.dtype)
    cof[0] = _cross(E[1], E[2])
    cof[1] = _cross(E[2], E[0])
    cof[2] = _cross(E[0], E[1])
    tE = _skew(t) @ E
    R = np.zeros((2, 3, 3), E.dtype)
    R[0] = cof - tE
    R[1] = cof + tE
    return R, t


def _quat_rotation_polys():
    """R(q) for q = (1, x, y, z), unnormalised (|q|² R), as (3, 3, 10) coefficients."""
    P = np.zeros((3, 3, 10))
    xx, yy, zz = MUL[I_X, I_X], MUL[I_Y, I_Y], MUL[I_Z, I_Z]
    xy, xz, yz = MUL[I_X, I_Y], MUL[I_X, I_Z], MUL[I_Y, I_Z]
    P[0, 0, I_ONE], P[0, 0, xx], P[0, 0, yy], P[0, 0, zz] = 1, 1, -1, -1
    P[1, 1, I_ONE], P[1, 1, xx], P[1, 1, yy], P[1, 1, zz] = 1, -1, 1, -1
    P[2, 2, I_ONE], P[2, 2, xx], P[2, 2, yy], P[2, 2, zz] = 1, -1, -1, 1
    P[0, 1, xy], P[0, 1, I_Z] = 2, -2
    P[1, 0, xy], P[1, 0, I_Z] = 2, 2
    P[0, 2, xz], P[0, 2, I_Y] = 2, 2
    P[2, 0, xz], P[2, 0, I_Y] = 2, -2
    P[1, 2, yz], P[1, 2, I_X] = 2, -2
    P[2, 1, yz], P[2, 1, I_X] = 2, 2
    return P


ROTATION_POLYS = _quat_rotation_polys()  # a constant of the kernels (built once here)


@nb.njit(cache=True)
def _two_lines_through(p):
    """Two independent unit lines (3-vectors) through the homogeneous point p."""
    k = np.argmin(np.abs(p))
    e = np.zeros(3, p.dtype)
    e[k] = 1.0
    u = _cross(p, e)
    u = u / np.sqrt(np.sum(np.abs(u) ** 2))
    v = _cross(p, u.conj())
    v = v / np.sqrt(np.sum(np.abs(v) ** 2))
    return u, v


@nb.njit(cache=True)
def cameras_c(X, A, pinvA, Nl, real_only=False):
    """Every C = [R₃|t₃] with Aᵢᵀ(R₃Xᵢ + t₃) = 0 for the six (Aᵢ, Xᵢ): X (6, 3)
    points (real or complex), A (6, 3) real lines, pinvA (3, 6) its pseudo-inverse, Nl
    (3, 6) a basis of its left null space. Returns (q (8, 4), R₃ (8, 3, 3), t₃ (8, 3),
    (q·q) t₃ (8, 3), ok (8,)), complex, q homogeneous (w, x, y, z) of unit norm;
    real_only (X real): only real q."""
    RP = ROTATION_POLYS
    F = np.zeros((3, 10), X.dtype)  # complex whenever A is (complete mode)
    for m in range(3):
        for i in range(6):
            for j in range(3):
                for k in range(3):
                    w = Nl[m, i] * A[i, j] * X[i, k]
                    for c in range(10):
                        F[m, c] += w * RP[j, k, c]
    T = np.zeros((QUADRIC_ROWS.shape[0], 35), X.dtype)
    for r in range(QUADRIC_ROWS.shape[0]):
        m, k = QUADRIC_ROWS[r] // 10, QUADRIC_ROWS[r] % 10
        for i in range(10):
            T[r, MUL[i, k]] += F[m, i]
    if real_only:
        qr, ok = _action_solve_real(np.ascontiguousarray(T.real), BQ, POS_BQ, POS_EQ)
        q = qr.astype(np.complex128)
    else:
        q, ok = _action_solve(T, BQ, POS_BQ, POS_EQ)
        Fc = np.ascontiguousarray(F.astype(np.complex128))
        for s in range(N_C):
            if ok[s]:
                q[s], _ = _newton_polish(Fc, q[s], POLISH_STEPS)
    R3 = np.zeros((N_C, 3, 3), np.complex128)
    t3 = np.zeros((N_C, 3), np.complex128)
    tq = np.zeros((N_C, 3), np.complex128)
    for s in range(N_C):
        if not ok[s]:
            continue
        a, b, c, d = q[s, 0], q[s, 1], q[s, 2], q[s, 3]
        nq = a * a + b * b + c * c + d * d  # bilinear: R(q) = (q·q) R
        if nq == 0:  # an isotropic quaternion: no rotation
            ok[s] = False
            continue
        R = R3[s]
        rotation_into(a, b, c, d, R)
        # t for the unnormalised R(q) first: near an isotropic q (complex solutions
        # with q·q ≈ 0) R(q)/(q·q) is huge and (q, (q·q) t) is the accurate form
        for i in range(6):
            bi = 0j
            for j in range(3):
                for k in range(3):
                    bi += A[i, j] * R[j, k] * X[i, k]
            for j in range(3):
                tq[s, j] -= pinvA[j, i] * bi
        R /= nq
        t3[s] = tq[s] / nq
    return q, R3, t3, tq, ok




@nb.njit(cache=True)
def _depth(R, t, x1, x2):
    """λ with B = [R|t] mapping λ x1 onto x2 (bilinear least squares of the depth,
    exact for consistent data)."""
    a = _cross(x2, R @ x1)
    c = _cross(x2, t)
    return -np.sum(a * c) / np.sum(a * a)


@nb.njit(cache=True)
def _lines_of_c(xc, lc):
    """A (6, 3) for 1PPP+4PPL: two lines through track 0's point in C, then the 4
    lines; with its pseudo-inverse and left null space (_with_inverse)."""
    u, v = _two_lines_through(xc)
    A = np.zeros((6, 3), xc.dtype)
    A[0], A[1] = u, v
    for i in range(4):
        A[2 + i] = lc[i]
    return _with_inverse(A)


@nb.njit(cache=True)
def _with_inverse(A):
    """(A with unit rows, a left inverse, a basis (3, 6) of the left null space)."""
    A = A.copy()
    for i in range(A.shape[0]):
        A[i] = A[i] / np.sqrt(np.sum(np.abs(A[i]) ** 2))
    # a left inverse (exact data: any one gives the t₃ that solves all six)
    pinvA = np.linalg.inv(A.T @ A) @ A.T
    _, _, Vh = np.linalg.svd(A.T.copy())  # Aᵀ (3, 6): its null space is A's left one
    return A, pinvA, np.ascontiguousarray(Vh[3:].conj())


# which point each of the six C rows constrains (solve_kernel's layouts): 1PPP+4PPL's
# two rows of the PPP point, then the four PPL points; 5PPL+1PLL's five PPL points, then
# the PLL point (index 5: on A's ray and B's line)
ROW_POINTS_1PPP_4PPL = np.array([0, 0, 1, 2, 3, 4], np.int64)
ROW_POINTS_5PPL_1PLL = np.array([0, 1, 2, 3, 4, 5], np.int64)


@nb.njit(cache=True)
def solve_kernel(x1, x2, A, row_points, xp, lp, out_R2, out_t2, out_R3, out_t3, out_q3,
                 out_tq3):
    """Every complex solution of one instance of a decomposable problem: x1, x2 (5, 3)
    the five points of A and B, A (6, 3) C's six constraint lines (rows aᵢ with
    aᵢᵀ(R₃Xᵢ + t₃) = 0), row_points (6,) the point each row constrains (ROW_POINTS_*;
    index 5: the point on A's ray through xp and on B's line lp, 5PPL+1PLL's PLL).
    Writes up to 160 (R2, t2, R3, t3) into the out arrays, and C's quaternion and
    (q·q) t3 (cameras_c); returns the count (160 unless an elimination step was
    singular)."""
    Es, okE = essential_matrices(x1, x2)
    A, pinvA, Nl = _with_inverse(A)
    n = 0
    P = np.zeros((6, 3), np.complex128)
    X = np.zeros((6, 3), np.complex128)
    for e in range(N_E):
        if not okE[e]:
            continue
        Rs, t = poses_of_essential(Es[e])
        for r in range(2):
            for i in range(5):
                P[i] = _depth(Rs[r], t, x1[i], x2[i]) * x1[i]
            # B's plane of lp through the ray λ xp: lpᵀ(R λ xp + t) = 0
            den = np.sum(lp * (Rs[r] @ xp))
            P[5] = (-np.sum(lp * t) / den) * xp if den != 0 else xp * np.inf
            for i in range(6):
                X[i] = P[row_points[i]]
            q, R3, t3, tq, okC = cameras_c(X, A, pinvA, Nl)
            for s in range(N_C):
                if okC[s]:
                    out_R2[n], out_t2[n] = Rs[r], t
                    out_R3[n], out_t3[n] = R3[s], t3[s]
                    out_q3[n], out_tq3[n] = q[s], tq[s]
                    n += 1
    return n


@nb.njit(cache=True)
def _is_real(v, tol):
    return np.abs(v.imag).max() <= tol * max(1.0, np.abs(v.real).max())


@nb.njit(cache=True)
def physical_kernel(x1, x2, xc, lc, pc, out_cams, out_gap, kinds, polish_tol):
    """The real solutions of one instance with all five points in front of A and B
    and of C (their depths > 0), as cameras B, C (n, 2, 3, 4) with |t_B| = 1: the
    twisted pair and the sign of t are decided by the points before C is solved, and
    only real E and real quaternions are followed. pc (4, 3): where known, C's points
    of tracks 1..4 (z = 1; NaN where not): out_gap gets each solution's largest
    distance between them and the reprojections (calibrated units; 0 without pc).
    Returns the count (≤ 10 × 8)."""
    Es, okE = essential_matrices(x1, x2, True)
    A, pinvA, Nl = _lines_of_c(xc, lc)
    n = 0
    lam1 = np.zeros(5)
    lam2 = np.zeros(5)
    data = np.zeros((5, 3, 3))  # the canonical rows: (x1, x2, xc) then (x1, x2, l)
    for i in range(5):
        data[i, 0], data[i, 1] = x1[i], x2[i]
        data[i, 2] = xc if i == 0 else lc[i - 1]
    cams24 = np.zeros(24)
    for e in range(N_E):
        if not okE[e] or not _is_real(Es[e], 1e-9):
            continue
        Rs, t = poses_of_essential(Es[e].real.copy())
        for r in range(2):
            R = np.ascontiguousarray(Rs[r])
            for i in range(5):
                lam1[i] = _depth(R, t, x1[i], x2[i])
                lam2[i] = (R @ (lam1[i] * x1[i]) + t)[2]
            if np.all(lam1 > 0) and np.all(lam2 > 0):
                sg = 1.0
            elif np.all(lam1 < 0) and np.all(lam2 < 0):
                sg = -1.0
            else:
                continue
            X = np.zeros((6, 3))
            X[0] = sg * lam1[0] * x1[0]
            X[1] = X[0]
            for i in range(1, 5):
                X[i + 1] = sg * lam1[i] * x1[i]
            _, R3, t3, _, okC = cameras_c(X, A, pinvA, Nl, True)
            for s in range(N_C):
                if not okC[s] or not _is_real(R3[s], 1e-9) or not _is_real(t3[s], 1e-9):
                    continue
                cams24[0:9] = R.ravel()
                cams24[9:12] = sg * t
                cams24[12:21] = R3[s].real.ravel()
                cams24[21:24] = t3[s].real
                if polish_tol > 0 and polish_configuration(kinds, data, cams24, 4) > polish_tol:
                    continue
                Rb = cams24[0:9].reshape((3, 3)).copy()
                tb = cams24[9:12].copy()
                nb_ = np.sqrt(np.sum(tb * tb))
                Rc = cams24[12:21].reshape((3, 3)).copy()
                tc = cams24[21:24] / nb_
                tb = tb / nb_
                front = True
                for i in range(1, 6):
                    if (Rc @ X[i] + tc)[2] <= 0:
                        front = False
                if not front:
                    continue
                out_cams[n, 0, :, :3] = Rb
                out_cams[n, 0, :, 3] = tb
                out_cams[n, 1, :, :3] = Rc
                out_cams[n, 1, :, 3] = tc
                gap = 0.0
                for i in range(4):
                    if np.isfinite(pc[i, 0]):
                        y = Rc @ X[i + 2] + tc
                        gap = max(gap, np.hypot(y[0] / y[2] - pc[i, 0], y[1] / y[2] - pc[i, 1]))
                out_gap[n] = gap
                n += 1
    return n


@nb.njit(cache=True)
def physical_many(x1, x2, xc, lc, pc, out_cams, out_owner, out_gap, kinds, polish_tol):
    """physical_kernel of S samples (x1, x2 (S, 5, 3), xc (S, 3), lc, pc (S, 4, 3)):
    the cameras of all of them in out_cams (≥ 80 S, 2, 3, 4), each one's sample in
    out_owner, its gap in out_gap. Returns the total count."""
    n = 0
    buf = np.zeros((N_E * N_C, 2, 3, 4))
    gap = np.zeros(N_E * N_C)
    for s in range(x1.shape[0]):
        k = physical_kernel(np.ascontiguousarray(x1[s]), np.ascontiguousarray(x2[s]),
                            xc[s], np.ascontiguousarray(lc[s]), pc[s], buf, gap, kinds,
                            polish_tol)
        for j in range(k):
            out_cams[n] = buf[j]
            out_owner[n] = s
            out_gap[n] = gap[j]
            n += 1
    return n


def _solve_all(x1, x2, A, row_points, xp=None, lp=None):
    """solve_kernel's outputs, trimmed: (R2, t2, R3, t3, q3, (q3·q3) t3)."""
    out = [np.zeros((MAX_SOLUTIONS, 3, 3), np.complex128), np.zeros((MAX_SOLUTIONS, 3),
           np.complex128), np.zeros((MAX_SOLUTIONS, 3, 3), np.complex128),
           np.zeros((MAX_SOLUTIONS, 3), np.complex128),
           np.zeros((MAX_SOLUTIONS, 4), np.complex128),
           np.zeros((MAX_SOLUTIONS, 3), np.complex128)]
    xp = np.ones(3) if xp is None else xp
    lp = np.ones(3) if lp is None else lp
    c = [np.ascontiguousarray(a, np.complex128) for a in (x1, x2, A, xp, lp)]
    n = solve_kernel(c[0], c[1], c[2], row_points, c[3], c[4], *out)
    return tuple(a[:n] for a in out)


def _c_lines_1ppp_4ppl(xc, lc):
    """C's six constraint lines of 1PPP+4PPL: two through the PPP point, the 4 lines."""
    u, v = _two_lines_through(np.ascontiguousarray(xc, np.complex128))
    return np.vstack([u, v, np.asarray(lc, np.complex128)])


def solve_1ppp_4ppl(x1, x2, xc, lc):
    """(R2, t2, R3, t3) complex of every solution (160 for a generic instance): x1, x2
    (5, 3) calibrated points (real or complex data) of A and B (track 0 the PPP one),
    xc (3,) C's point of track 0, lc (4, 3) C's lines of tracks 1..4. The scale is the
    algebraic t·t = 1."""
    return _solve_all(x1, x2, _c_lines_1ppp_4ppl(xc, lc), ROW_POINTS_1PPP_4PPL)[:4]


def solve_5ppl_1pll(x1, x2, lc, xp, lp, lq):
    """(R2, t2, R3, t3) complex of every solution of 5PPL+1PLL (160 for a generic
    instance): x1, x2 (5, 3) the PPL tracks' points in A and B, lc (5, 3) their lines
    in C; the PLL track's point xp in A and lines lp in B, lq in C."""
    A = np.vstack([np.asarray(lc, np.complex128), np.asarray(lq, np.complex128)[None]])
    return _solve_all(x1, x2, A, ROW_POINTS_5PPL_1PLL, xp, lp)[:4]


def physical_solutions(x1, x2, xc, lc, pc=None, polish=True):
    """Cameras (H, 3, 3, 4) (A = [I|0], |t_B| = 1), owners (H,) and gaps (H,) of the
    real, physical solutions of S samples: x1, x2 (S, 5, 3), xc (S, 3), lc (S, 4, 3);
    pc (S, 4, 3) the third view's points of tracks 1..4 where the data have them
    (physical_kernel's gap). polish=False: the eigenvectors' solutions as they are
    (RANSAC scores them anyway; an ill-conditioned one can be ~1e-7 off)."""
    S = len(x1)
    if pc is None:
        pc = np.full((S, 4, 3), np.nan)
    cams = np.zeros((N_E * N_C * S, 2, 3, 4))
    owner = np.zeros(N_E * N_C * S, np.int64)
    gap = np.zeros(N_E * N_C * S)
    n = physical_many(*(np.ascontiguousarray(a, float) for a in (x1, x2, xc, lc, pc)),
                      cams, owner, gap, _KINDS, POLISH_TOL if polish else 0.0)
    out = np.zeros((n, 3, 3, 4))
    out[:, 0, :, :3] = np.eye(3)
    out[:, 1:] = cams[:n]
    return out, owner[:n], gap[:n]


def physical_correspondences_many(corrs):
    """physical_solutions of N instances of 1PPP+4PPL given as canonical, canonically
    ordered, real correspondences (the PPP first, then the four PPL): per instance the
    list of (R2, t2, R3, t3) of its physical solutions, polished (the anchor method's
    answer for this problem: solve._solve_anchor_many)."""
    if not corrs:
        return []
    x1 = np.array([[vs[0] for _, vs in c] for c in corrs], float)
    x2 = np.array([[vs[1] for _, vs in c] for c in corrs], float)
    xc = np.array([c[0][1][2] for c in corrs], float)
    lc = np.array([[vs[2] for _, vs in c[1:]] for c in corrs], float)
    cams, owner, _ = physical_solutions(x1, x2, xc, lc, polish=True)
    out = [[] for _ in corrs]
    for h, n in enumerate(owner):
        out[n].append((cams[h, 1, :, :3], cams[h, 1, :, 3], cams[h, 2, :, :3],
                       cams[h, 2, :, 3]))
    return out


# ----------------------------------------------------------------------------------
# the "elimination" method: the closed form's solutions as endpoints for the filters

CLOSED_FORM_PROBLEMS = CLOSED_FORM  # the registry's list
# fixed generic patches and square system for the filters and the condition estimate
# (no random draw: the ladder's generator and its later draws stay as they were)
_PATCH_RNG_SEED = 20261224
# endpoints whose relative residual on the stacked rows exceeds this get up to
# ROUGH_POLISH_ITERS Gauss–Newton steps before the filters
ROUGH_RESIDUAL = 1e-9
ROUGH_POLISH_ITERS = 30  # from far out GN converges slowly: 6 left 1 of 160 scenes short


def _quaternions_of(R):
    """q (N, 4) with R(q)/(q·q) = R for (complex) rotations R (N, 3, 3): q qᵀ is
    linear in R (q·q = 1); its column of largest diagonal entry is q up to scale.
    geometry.rotation_to_quaternion's Shepperd rule, batched and without its square
    root (the patch fixes the scale): one matrix at a time cost 4 ms per solve."""
    N = len(R)
    S = np.empty((N, 4, 4), np.complex128)
    r00, r11, r22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    S[:, 0, 0] = 1 + r00 + r11 + r22
    S[:, 1, 1] = 1 + r00 - r11 - r22
    S[:, 2, 2] = 1 - r00 + r11 - r22
    S[:, 3, 3] = 1 - r00 - r11 + r22
    for (i, j, v) in ((0, 1, R[:, 2, 1] - R[:, 1, 2]), (0, 2, R[:, 0, 2] - R[:, 2, 0]),
                      (0, 3, R[:, 1, 0] - R[:, 0, 1]), (1, 2, R[:, 0, 1] + R[:, 1, 0]),
                      (1, 3, R[:, 0, 2] + R[:, 2, 0]), (2, 3, R[:, 1, 2] + R[:, 2, 1])):
        S[:, i, j] = S[:, j, i] = v
    k = np.argmax(np.abs(np.diagonal(S, axis1=1, axis2=2)), axis=1)
    return S[np.arange(N), :, k]


@nb.njit(cache=True)
def _conditions(kind, E, red, pivot_of, fold_coef, L, X, out):
    """tracker.solution_condition at each row of X for the square system L."""
    d = red.shape[0]
    n = X.shape[1]
    nf = L.shape[1]
    phi = np.zeros(nf, np.complex128)
    F = np.zeros(d, np.complex128)
    Jx = np.zeros((d, n), np.complex128)
    Ju = np.zeros((d, d), np.complex128)
    LU = np.zeros((d, d), np.complex128)
    piv = np.zeros(d, np.int64)
    col = np.zeros(d, np.complex128)
    tmp = np.zeros(d, np.complex128)
    work = np.zeros(27 * 14 + 200 + nf * n, np.complex128)
    for p in range(X.shape[0]):
        residual_and_jacobian(kind, E, L, X[p], phi, F, Jx, work)
        fold_jacobian(Jx, red, pivot_of, fold_coef, Ju)
        xnorm = np.abs(X[p]).max()
        out[p] = solution_condition(Ju, L, phi, xnorm, LU, piv, col, tmp)


@functools.lru_cache(maxsize=None)
def _fixed_chart(n_rows):
    """(system, α, β, γ, G): the trifocal system on the fixed generic patches and the
    generic (d, n_rows) combination of stacked rows for the condition estimate; the same
    for every instance, built once per process."""
    rng = np.random.default_rng(_PATCH_RNG_SEED)
    cplx = lambda *s: rng.normal(size=s) + 1j * rng.normal(size=s)  # noqa: E731
    alpha, beta, gamma = cplx(4), cplx(4), cplx(6)
    system = trifocal_system(alpha, beta, gamma)
    return system, alpha, beta, gamma, cplx(system.d, n_rows)


def closed_form_endpoints(problem_name, corr, rows):
    """The closed form's solutions of canonical data corr (real or complex) of a
    CLOSED_FORM_PROBLEMS problem
    as endpoints of a trifocal system on fixed generic patches: (system, TrackResult),
    the form filter_endpoints takes tracked endpoints in (every endpoint SUCCESS, with
    its condition for the square system of generic combinations of the stacked rows),
    so that the same filters (stacked rows, Gauss–Newton polish, physical, tight,
    distinct) decide what is a solution."""
    if problem_name not in CLOSED_FORM_PROBLEMS:
        raise ValueError(f"no closed form for {problem_name}")
    t0 = time.perf_counter()
    if problem_name == "1PPP+4PPL":
        x1 = np.array([vs[0] for _, vs in corr])
        x2 = np.array([vs[1] for _, vs in corr])
        A = _c_lines_1ppp_4ppl(corr[0][1][2], [vs[2] for _, vs in corr[1:]])
        R2, t2, _, _, q3, tq3 = _solve_all(x1, x2, A, ROW_POINTS_1PPP_4PPL)
    else:  # 5PPL+1PLL: the PLL correspondence last (canonical order)
        ppl, (_, (xp, lp, lq)) = corr[:5], corr[5]
        x1 = np.array([vs[0] for _, vs in ppl])
        x2 = np.array([vs[1] for _, vs in ppl])
        A = np.array([vs[2] for _, vs in ppl] + [lq])
        R2, t2, _, _, q3, tq3 = _solve_all(x1, x2, A, ROW_POINTS_5PPL_1PLL, xp, lp)
    system, alpha, beta, gamma, G = _fixed_chart(len(rows))
    # the system's t is (q·q) times the camera's (normal_forms divides it out); C's
    # quaternion and (q·q) t3 come from the kernel (accurate near isotropic q)
    q2 = _quaternions_of(R2)
    q2 = q2 / (q2 @ alpha)[:, None]
    s3 = q3 @ beta
    q3 = q3 / s3[:, None]
    t = np.concatenate([np.sum(q2 * q2, axis=1)[:, None] * t2, tq3 / (s3 * s3)[:, None]],
                       axis=1)
    X = np.ascontiguousarray(np.concatenate([q2, q3, t / (t @ gamma)[:, None]], axis=1))
    # an eigenvector of an ill-conditioned solution can be 1e-5 off (without this, 2-5
    # of 160 were lost on 3 of 40 held-out scenes): polished on the stacked rows before
    # the filters, whose first check (every row ≤ L_SPECIAL_TOL) would drop it before
    # their own polish
    rows_c = np.asarray(rows, np.complex128)
    _, res = refine_on_rows(system, rows_c, X, iters=0)
    rough = np.flatnonzero(~(res <= ROUGH_RESIDUAL))
    if len(rough):
        X[rough], _ = refine_on_rows(system, rows_c, X[rough], iters=ROUGH_POLISH_ITERS)
    L = np.ascontiguousarray(G @ rows_c)
    cond = np.zeros(len(X))
    ch = system.chart
    if len(X):
        _conditions(system.kind, system.exponents, ch.red_index, ch.pivot_of, ch.fold_coef,
                    L, X, cond)
    n = len(X)
    r = TrackResult(x=X, codes=np.full(n, int(Code.SUCCESS)), steps=np.zeros(n, np.int64),
                    rejected=np.zeros(n, np.int64), s_reached=np.ones(n),
                    residual=np.zeros(n), condition=cond,
                    seconds=time.perf_counter() - t0)
    return system, r

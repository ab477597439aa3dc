"""Real path tracker for 3PPP+1PPL in depth coordinates (the formulation of Hruby et al.'s
4p3v solver): the anchor solvers' fast path for four point tracks.

Why not the tensor rows of real_tracker: a system that is linear in T has solutions
that are not configurations (the randomised rows add thousands; the stacked rows keep
those where Prop. 13's rows vanish but Theorem 8's conditions fail), and real ones cross
the genuine path: about half of the failed paths measured on held-out scenes stopped at
such a crossing while the genuine solution went on. Here the only real solutions that
are not configurations are mirror images (an improper congruence), which meet proper
ones only where the four points are coplanar.

Unknowns (12), in the normalised frames of solver_core.anchors (unit rays x_iv, point
i = 0..3 in view v = A, B, C; the fourth point's third view is a line l):
  z[0:3]  = λ_10, λ_20, λ_30     depths in A (λ_00 = 1 fixes the scale)
  z[3:7]  = λ_01 .. λ_31          depths in B
  z[7:10] = λ_02, λ_12, λ_22      depths in C
  z[10:12] = α, β                 point 3 in C: α·(l × e_y) + β·(e_z × l), on the line
With Y_iv the points in camera v's frame, the 12 equations say the four points are
congruent in the three frames: |Y_iv − Y_kv|² = |Y_iA − Y_kA|² for the six pairs and
v = B, C. The data move along the straight line x(s) = (1 − s)·a + s·b, l(s) likewise;
the equations are quadratic in z and in s. Cameras come from the points by Procrustes:
a proper rotation with an exact fit is a configuration; an improper one is a mirror.
"""

import numpy as np
from numba import njit

from .real_tracker import (
    CODE_ACCURACY_LIMIT,
    CODE_AT_INFINITY,
    CODE_MAX_STEPS,
    CODE_SINGULAR_START,
    CODE_STEP_SIZE_TOO_SMALL,
    CODE_SUCCESS,
    CODE_TRACKING,
    CORR_ITERS,
    H_INIT,
    H_MIN,
    MAX_CONTR,
    MAX_FACTOR,
    MAX_STEPS,
    NEWTON_TOL,
    PIVOT_MIN,
    POLISH_ITERS,
    POLISH_TOL,
    PREDICTOR,
    PREDICTOR_EULER,
    PREDICTOR_MIDPOINT,
    REJECT_FACTOR,
    START_PIVOT_MIN,
    X_MAX,
    RealTrackerOptions,
    axpy,
    polish_configuration,
    tight_within,
)

NZ = 12
# the loose tracker's options (Hruby et al.'s trainParam.txt: initial step 0.05, smallest
# 1e-4, corrector tolerance 4e-2 with up to 9 updates, ×3 / ÷3 steps), polished at s = 1
# max_contraction: a corrector update larger than this × the last one fails the step
# (2.0: 27 % less time per path for 7 % fewer connections, measured on 140 scenes).
# predictor: Euler (one tangent a step) instead of the reference's RK4 (four): the
# corrector accepts 4e-2·|z| anyway. On 1000 held-out scenes a family (seed 4242, the
# anchor set labelled with RK4) success moved by −0.011 to −0.002 (object, forward,
# sideways; 0 and 1 px: within 1.5 standard errors) at 0.61-0.66× the time per sample
# (midpoint: −0.005 to +0.001 at 0.74-0.78×); per correct solution Euler is fastest
LOOSE = RealTrackerOptions(h_init=0.05, h_min=1e-4, newton_tol=4e-2, corrector_iters=9,
                           max_contraction=2.0, max_steps=500, max_step_factor=3.0,
                           reject_factor=1 / 3, polish_iters=6, polish_tol=1e-12,
                           predictor="euler")
PAIRS = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)], np.int64)
FIT_TOL = 1e-9  # Procrustes fit residual (relative) of a configuration (~1e-15 exact)

CHECK_OK = 0
CHECK_MIRROR = 1  # an improper congruence: the mirror image, no configuration
CHECK_FIT = 2  # the points do not fit one rigid motion (a non-converged endpoint)
CHECK_CHEIRALITY = 4  # a depth ≤ 0
CHECK_TIGHT = 3  # real_tracker.CHECK_TIGHT: the tight residual of the polished answer


@njit(cache=True, nogil=True, inline="always")
def _line_at(a, b, s, l, dl):
    """l ← the fourth point's third-view line at s, dl ← dl/ds (b's sign matched to a's:
    l and −l are one line, but the straight line from l to −l passes through 0)."""
    dot = a[3, 2, 0] * b[3, 2, 0] + a[3, 2, 1] * b[3, 2, 1] + a[3, 2, 2] * b[3, 2, 2]
    sg = -1.0 if dot < 0 else 1.0
    for c in range(3):
        dl[c] = sg * b[3, 2, c] - a[3, 2, c]
        l[c] = a[3, 2, c] + s * dl[c]


@njit(cache=True, nogil=True, inline="always")
def _plane_point(l, alpha, beta, out):
    """out ← α·(l × e_y) + β·(e_z × l): a point of the plane through C's centre and the
    line l (linear in l; for the layouts' line x = u, (1, 0, −u): α·(u, 0, 1) + β·(0, 1, 0))."""
    out[0] = -alpha * l[2] - beta * l[1]
    out[1] = beta * l[0]
    out[2] = alpha * l[0]


@njit(cache=True, nogil=True)
def _points(a, b, s, z, Y, dY):
    """Y[v, i] ← the points in camera v's frame at s, dY ← ∂Y/∂s."""
    for v in range(3):
        for i in range(4):
            if v == 2 and i == 3:
                l = np.empty(3)
                dl = np.empty(3)
                _line_at(a, b, s, l, dl)
                _plane_point(l, z[10], z[11], Y[v, i])
                _plane_point(dl, z[10], z[11], dY[v, i])
                continue
            if v == 0:
                lam = 1.0 if i == 0 else z[i - 1]
            elif v == 1:
                lam = z[3 + i]
            else:
                lam = z[7 + i]
            for c in range(3):
                x = a[i, v, c] + s * (b[i, v, c] - a[i, v, c])
                Y[v, i, c] = lam * x
                dY[v, i, c] = lam * (b[i, v, c] - a[i, v, c])


@njit(cache=True, nogil=True, inline="always")
def _var(i, v):
    """Index in z of point i's unknown in view v (−1: λ_00 = 1; point 3 in C: α, β)."""
    if v == 0:
        return i - 1
    if v == 1:
        return 3 + i
    return 7 + i if i < 3 else 10


# The Jacobian in two blocks (the equations of B, those of C): view B's six rows involve
# only λ_A (z0..2) and λ_B (z3..6), view C's only λ_A and (λ_C, α, β) (z7..11). Columns:
# JB (6, 7) = [λ_B of points 0..3 | λ_A of points 1..3], JC (6, 8) = [λ_C of points 0..2,
# α, β | λ_A]. Gaussian elimination with partial pivoting of the 12 × 12 Jacobian with its
# columns in the order (z3..6, z7..11, z0..2) never mixes the blocks until the last three
# columns (each block's own columns are zero in the other's rows), so it is done per
# block and on the 3 × 3 that remains (eliminate_neg): the same pivots, under half
# the arithmetic of the dense LU (0.25 instead of 0.71 µs with the solve, measured).
NB = 7
NC = 8
# the blocks are stored with one more column: the right-hand side of the one solve each
# factorisation serves (eliminate_neg), so no pivots or multipliers are kept


@njit(cache=True, nogil=True)
def path_data(a, b, xa, xd):
    """xa ← a, xd ← b − a (point i in view v at [i, v]; the line's b sign-matched to a's,
    see _line_at): the data at s are xa + s·xd."""
    for i in range(4):
        for v in range(3):
            for c in range(3):
                xa[i, v, c] = a[i, v, c]
                xd[i, v, c] = b[i, v, c] - a[i, v, c]
    dot = a[3, 2, 0] * b[3, 2, 0] + a[3, 2, 1] * b[3, 2, 1] + a[3, 2, 2] * b[3, 2, 2]
    sg = -1.0 if dot < 0 else 1.0
    for c in range(3):
        xd[3, 2, c] = sg * b[3, 2, c] - a[3, 2, c]


@njit(cache=True, nogil=True)
def evaluate_blocks(xa, xd, s, z, F, Hs, JB, JC, X, Y, dY):
    """F ← H(z, s), Hs ← H_s, JB, JC ← the blocks of H_z (above) on path_data's xa, xd.
    JB (6, NB + 1), JC (6, NC + 1): their last columns are left alone. X, Y, dY (3, 4, 3):
    work (the data, the points and ∂Y/∂s at s, [view, point])."""
    for v in range(3):
        for i in range(4):
            for c in range(3):
                X[v, i, c] = xa[i, v, c] + s * xd[i, v, c]
    for v in range(3):
        for i in range(4):
            if v == 2 and i == 3:  # α·(l × e_y) + β·(e_z × l), l = X[2, 3]
                al = z[10]
                be = z[11]
                l0 = X[2, 3, 0]
                l1 = X[2, 3, 1]
                l2 = X[2, 3, 2]
                Y[2, 3, 0] = -al * l2 - be * l1
                Y[2, 3, 1] = be * l0
                Y[2, 3, 2] = al * l0
                dY[2, 3, 0] = -al * xd[3, 2, 2] - be * xd[3, 2, 1]
                dY[2, 3, 1] = be * xd[3, 2, 0]
                dY[2, 3, 2] = al * xd[3, 2, 0]
                continue
            if v == 0:
                lam = 1.0 if i == 0 else z[i - 1]
            elif v == 1:
                lam = z[3 + i]
            else:
                lam = z[7 + i]
            for c in range(3):
                Y[v, i, c] = lam * X[v, i, c]
                dY[v, i, c] = lam * xd[i, v, c]
    JB[:, :NB] = 0.0
    JC[:, :NC] = 0.0
    for vv in range(2):
        v = vv + 1
        J = JB if vv == 0 else JC
        na = 4 if vv == 0 else 5  # the first λ_A column of the block
        for p in range(6):
            i, k = PAIRS[p, 0], PAIRS[p, 1]
            e = 6 * vv + p
            f = 0.0
            g = 0.0
            ji = 0.0
            jk = 0.0
            ai = 0.0
            ak = 0.0
            for c in range(3):
                dv = Y[v, i, c] - Y[v, k, c]
                d0 = Y[0, i, c] - Y[0, k, c]
                f += dv * dv - d0 * d0
                g += dv * (dY[v, i, c] - dY[v, k, c]) - d0 * (dY[0, i, c] - dY[0, k, c])
                ji += dv * X[v, i, c]
                jk += dv * X[v, k, c]
                ai += d0 * X[0, i, c]
                ak += d0 * X[0, k, c]
            F[e] = f
            Hs[e] = 2.0 * g
            J[p, i] = 2.0 * ji  # λ_iv (point i < 3 in C too: columns 0..2)
            if v == 2 and k == 3:  # ∂/∂α, ∂/∂β of −|.|² through Y_23
                d0 = Y[2, i, 0] - Y[2, 3, 0]
                d1 = Y[2, i, 1] - Y[2, 3, 1]
                d2 = Y[2, i, 2] - Y[2, 3, 2]
                l0 = X[2, 3, 0]
                l1 = X[2, 3, 1]
                l2 = X[2, 3, 2]
                J[p, 3] = -2.0 * (-d0 * l2 + d2 * l0)
                J[p, 4] = -2.0 * (-d0 * l1 + d1 * l0)
            else:
                J[p, k] = -2.0 * jk
            if i > 0:
                J[p, na + i - 1] = -2.0 * ai
            J[p, na + k - 1] = 2.0 * ak


@njit(cache=True, nogil=True)
def evaluate_depths(a, b, s, z, F, J, Hs, Y, dY):
    """F ← H(z, s), J ← H_z (12 × 12, the columns of z), Hs ← H_s (evaluate_blocks'
    numbers)."""
    xa = np.empty((4, 3, 3))
    xd = np.empty((4, 3, 3))
    path_data(a, b, xa, xd)
    X = np.empty((3, 4, 3))
    JB = np.empty((6, NB + 1))
    JC = np.empty((6, NC + 1))
    evaluate_blocks(xa, xd, s, z, F, Hs, JB, JC, X, Y, dY)
    J[:, :] = 0.0
    for p in range(6):
        for c in range(4):
            J[p, 3 + c] = JB[p, c]
        for c in range(5):
            J[6 + p, 7 + c] = JC[p, c]
        for c in range(3):
            J[p, c] = JB[p, 4 + c]
            J[6 + p, c] = JC[p, 5 + c]


@njit(cache=True, nogil=True, inline="always")
def eliminate_block(A, rows, n, w, umin, umax):
    """Gaussian elimination with partial pivoting of A's first n columns in place (its
    first `rows` rows, the updates over its w columns): (min, max) of the pivots' sizes
    and umin, umax; min 0 if a pivot is 0 or NaN."""
    for k in range(n):
        p = k
        best = abs(A[k, k])
        for r in range(k + 1, rows):
            t = abs(A[r, k])
            if t > best:
                best = t
                p = r
        if not best > 0.0:  # 0, or NaN: singular (a NaN pivot divided by zero below)
            return 0.0, umax
        if p != k:
            for c in range(k, w):
                t = A[k, c]
                A[k, c] = A[p, c]
                A[p, c] = t
        umin = min(umin, best)
        umax = max(umax, best)
        inv = 1.0 / A[k, k]
        for r in range(k + 1, rows):
            f = A[r, k] * inv
            if f != 0.0:
                for c in range(k + 1, w):
                    A[r, c] -= f * A[k, c]
    return umin, umax


@njit(cache=True, nogil=True)
def eliminate_neg(JB, JC, S, rhs, out):
    """out ← −H_z⁻¹ rhs (z's order) for the blocks of evaluate_blocks (destroyed), by
    partial pivoting per block and on the 3 × 3 S (4 columns: work) that remains, B's
    last two rows and C's last on λ_A. Returns min|u_ii| / max|u_ii| over the twelve
    pivots, as tracker.lu_factor's of the matrix with its columns ordered (z3..11,
    z0..2); 0 (and out unset) where a pivot is 0."""
    for r in range(6):
        JB[r, NB] = rhs[r]
        JC[r, NC] = rhs[6 + r]
    umin, umax = eliminate_block(JB, 6, 4, NB + 1, np.inf, 0.0)
    if umin == 0.0:
        return 0.0
    umin, umax = eliminate_block(JC, 6, 5, NC + 1, umin, umax)
    if umin == 0.0:
        return 0.0
    for c in range(3):
        S[0, c] = JB[4, 4 + c]
        S[1, c] = JB[5, 4 + c]
        S[2, c] = JC[5, 5 + c]
    S[0, 3] = JB[4, NB]
    S[1, 3] = JB[5, NB]
    S[2, 3] = JC[5, NC]
    for k in range(3):
        p = k
        best = abs(S[k, k])
        for r in range(k + 1, 3):
            t = abs(S[r, k])
            if t > best:
                best = t
                p = r
        if not best > 0.0:  # 0, or NaN: singular (a NaN pivot divided by zero below)
            return 0.0
        if p != k:
            for c in range(k, 4):
                t = S[k, c]
                S[k, c] = S[p, c]
                S[p, c] = t
        umin = min(umin, best)
        umax = max(umax, best)
        inv = 1.0 / S[k, k]
        for r in range(k + 1, 3):
            f = S[r, k] * inv
            for c in range(k + 1, 4):
                S[r, c] -= f * S[k, c]
    for k in range(2, -1, -1):  # λ_A: out[0..2] = −x
        t = S[k, 3]
        for c in range(k + 1, 3):
            t += S[k, c] * out[c]
        out[k] = -t / S[k, k]
    for k in range(4, -1, -1):  # λ_C, α, β
        t = JC[k, NC]
        for c in range(k + 1, 5):
            t += JC[k, c] * out[7 + c]
        for c in range(3):
            t += JC[k, 5 + c] * out[c]
        out[7 + k] = -t / JC[k, k]
    for k in range(3, -1, -1):  # λ_B
        t = JB[k, NB]
        for c in range(k + 1, 4):
            t += JB[k, c] * out[3 + c]
        for c in range(3):
            t += JB[k, 4 + c] * out[c]
        out[3 + k] = -t / JB[k, k]
    return umin / umax


POLAR_DET_MIN = 1e-6  # |det H| / |H|_F³ below this: H is left to the SVD


@njit(cache=True, nogil=True)
def polar_factor(H, R):
    """R ← the orthogonal polar factor of the 3 × 3 H (= U Vᵀ of its SVD, the Procrustes
    rotation; improper where det H < 0) by scaled Newton, X ← (γX + X⁻ᵀ/γ)/2; False
    (R unset) where H is too close to singular or it has not converged."""
    X = np.empty((3, 3))
    C = np.empty((3, 3))
    f2 = 0.0
    for r in range(3):
        for c in range(3):
            X[r, c] = H[r, c]
            f2 += H[r, c] * H[r, c]
    det = (H[0, 0] * (H[1, 1] * H[2, 2] - H[1, 2] * H[2, 1])
           - H[0, 1] * (H[1, 0] * H[2, 2] - H[1, 2] * H[2, 0])
           + H[0, 2] * (H[1, 0] * H[2, 1] - H[1, 1] * H[2, 0]))
    if not abs(det) > POLAR_DET_MIN * f2 * np.sqrt(f2):
        return False
    last = False
    for _ in range(30):
        # C ← X⁻ᵀ = cofactors / det
        C[0, 0] = X[1, 1] * X[2, 2] - X[1, 2] * X[2, 1]
        C[0, 1] = X[1, 2] * X[2, 0] - X[1, 0] * X[2, 2]
        C[0, 2] = X[1, 0] * X[2, 1] - X[1, 1] * X[2, 0]
        C[1, 0] = X[0, 2] * X[2, 1] - X[0, 1] * X[2, 2]
        C[1, 1] = X[0, 0] * X[2, 2] - X[0, 2] * X[2, 0]
        C[1, 2] = X[0, 1] * X[2, 0] - X[0, 0] * X[2, 1]
        C[2, 0] = X[0, 1] * X[1, 2] - X[0, 2] * X[1, 1]
        C[2, 1] = X[0, 2] * X[1, 0] - X[0, 0] * X[1, 2]
        C[2, 2] = X[0, 0] * X[1, 1] - X[0, 1] * X[1, 0]
        d = X[0, 0] * C[0, 0] + X[0, 1] * C[0, 1] + X[0, 2] * C[0, 2]
        if d == 0.0:
            return False
        nx = 0.0
        ni = 0.0
        for r in range(3):
            for c in range(3):
                C[r, c] /= d
                nx += X[r, c] * X[r, c]
                ni += C[r, c] * C[r, c]
        g = 1.0 if last else np.sqrt(np.sqrt(ni / nx))
        diff = 0.0
        for r in range(3):
            for c in range(3):
                v = 0.5 * (g * X[r, c] + C[r, c] / g)
                diff += (v - X[r, c]) ** 2
                X[r, c] = v
        if last:
            R[:, :] = X
            return True
        if diff <= 1e-18:  # |ΔX|_F ≤ 1e-9: one more (unscaled) step is at rounding
            last = True
    return False


@njit(cache=True, nogil=True)
def procrustes(P, Q):
    """(R, t, det sign, fit residual): Q ≈ R P + t over the rows, R orthogonal (U Vᵀ of
    the SVD of the cross-covariance H: its polar factor, by polar_factor where H is well
    conditioned)."""
    cp = np.zeros(3)
    cq = np.zeros(3)
    n = P.shape[0]
    for i in range(n):
        cp += P[i]
        cq += Q[i]
    cp /= n
    cq /= n
    H = np.zeros((3, 3))
    for i in range(n):
        for r in range(3):
            for c in range(3):
                H[r, c] += (Q[i, r] - cq[r]) * (P[i, c] - cp[c])
    R = np.empty((3, 3))
    if not polar_factor(H, R):
        U, _, Vt = np.linalg.svd(H)
        R = U @ Vt
    det = (R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
           - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
           + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0]))
    t = cq - R @ cp
    res = 0.0
    size = 0.0
    for i in range(n):
        for c in range(3):
            d = Q[i, c] - (R[c, 0] * P[i, 0] + R[c, 1] * P[i, 1] + R[c, 2] * P[i, 2] + t[c])
            res = max(res, abs(d))
            size = max(size, abs(Q[i, c]))
    return R, t, det, res / max(size, 1e-300)


@njit(cache=True, nogil=True)
def cameras_of_depths(b, z, cams):
    """cams (24,) ← R2, t2, R3, t3 (|t| = 1) of an endpoint on data b; returns a
    CHECK_* code."""
    Y = np.empty((3, 4, 3))
    dY = np.empty((3, 4, 3))
    _points(b, b, 0.0, z, Y, dY)
    for vv in range(3):
        for i in range(4):
            if Y[vv, i, 2] <= 0.0:
                return CHECK_CHEIRALITY
    R2, t2, d2, r2 = procrustes(Y[0], Y[1])
    R3, t3, d3, r3 = procrustes(Y[0], Y[2])
    if d2 < 0 or d3 < 0:
        return CHECK_MIRROR
    if max(r2, r3) > FIT_TOL:
        return CHECK_FIT
    nt = np.sqrt(np.sum(t2 ** 2) + np.sum(t3 ** 2))
    cams[0:9] = R2.ravel()
    cams[9:12] = t2 / nt
    cams[12:21] = R3.ravel()
    cams[21:24] = t3 / nt
    return CHECK_OK


def start_depths(data, R2, t2, R3, t3):
    """The depths z (12,) of a configuration on normalised data (4, 3, 3) (triangulated
    by two-view least squares from A and B; the fourth point's C coordinates from C)."""
    cams = [np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R2, t2[:, None]]),
            np.hstack([R3, t3[:, None]])]
    X = []
    for i in range(4):
        rows = []
        for v in (0, 1, 2) if i < 3 else (0, 1):
            x = data[i, v]
            P = cams[v]
            rows.append(x[0] * P[2] - x[2] * P[0])
            rows.append(x[1] * P[2] - x[2] * P[1])
        Xh = np.linalg.svd(np.array(rows))[2][-1]
        X.append(Xh[:3] / Xh[3])
    X = np.array(X)
    Yc = [X @ P[:, :3].T + P[:, 3] for P in cams]
    lam = [[float(Yc[v][i] @ data[i, v] / (data[i, v] @ data[i, v])) for i in range(4)]
           for v in range(3)]
    s = lam[0][0]
    l = data[3, 2]
    basis = np.array([[-l[2], 0.0, l[0]], [-l[1], l[0], 0.0]]).T  # l × e_y, e_z × l
    ab = np.linalg.lstsq(basis, Yc[2][3], rcond=None)[0]
    z = np.array([lam[0][1], lam[0][2], lam[0][3], *lam[1], lam[2][0], lam[2][1], lam[2][2],
                  ab[0], ab[1]]) / s
    return z


POLISH_STEPS = 3  # Gauss–Newton steps of a returned configuration on all rows
POLISH_STOP = 1e-10  # ... the last once a step moves x by no more than this (converged)
SUCCESSES_BEFORE_INCREASE = 4  # the loose tracker's step rule (Hruby et al.'s setting)
END_ZONE = 0.05  # steps stop short of 1 − END_ZONE until inside it (theirs)


@njit(cache=True, nogil=True, inline="always")
def _tangent(xa, xd, s, z, F, Hs, JB, JC, S, X, Y, dY, out):
    """out ← dz/ds at (z, s); False where the Jacobian is singular."""
    evaluate_blocks(xa, xd, s, z, F, Hs, JB, JC, X, Y, dY)
    return eliminate_neg(JB, JC, S, Hs, out) >= PIVOT_MIN


@njit(cache=True, nogil=True)
def track_depths_loose(a, b, z0, opts, z, info):
    """The loose tracker of Hruby et al.'s solvers, in these coordinates: RK4 predictor
    (or midpoint, or Euler: opts[PREDICTOR]; LOOSE uses Euler),
    Newton corrector accepted once an update is below newton_tol·|z| (2-norms; 4e-2
    there), the step ×(1/reject_factor)... ×max_step_factor after four successes in a
    row and ×reject_factor on a failure, stopped below h_min. A loose corrector goes on
    through near-singular stretches that a strict one stops at (it connects about twice
    as many anchor–target pairs, measured); the endpoint is then polished by Newton at
    s = 1 and must pass the same checks. Returns a Code; info: [steps, rejected,
    s reached, relative residual].

    The Jacobian is eliminated in blocks (eliminate_neg); a rejected step keeps its first
    stage (the same point, the same tangent)."""
    xa = np.empty((4, 3, 3))
    xd = np.empty((4, 3, 3))
    path_data(a, b, xa, xd)
    F = np.empty(NZ)
    Hs = np.empty(NZ)
    JB = np.empty((6, NB + 1))
    JC = np.empty((6, NC + 1))
    S = np.empty((3, 4))
    X = np.empty((3, 4, 3))
    Y = np.empty((3, 4, 3))
    dY = np.empty((3, 4, 3))
    k = np.empty((4, NZ))
    k1 = k[0]
    k2 = k[1]
    k3 = k[2]
    k4 = k[3]
    zt = np.empty(NZ)
    zp = np.empty(NZ)
    dz = np.empty(NZ)
    z[:] = z0
    info[:] = 0.0
    evaluate_blocks(xa, xd, 0.0, z, F, Hs, JB, JC, X, Y, dY)
    if eliminate_neg(JB, JC, S, Hs, dz) < START_PIVOT_MIN:
        return CODE_SINGULAR_START
    s = 0.0
    h = opts[H_INIT]
    steps = 0
    rejected = 0
    successes = 0
    tol2 = opts[NEWTON_TOL] ** 2
    max_contr2 = opts[MAX_CONTR] ** 2
    corr_iters = int(opts[CORR_ITERS])
    pred = int(opts[PREDICTOR])
    have_k1 = False  # k1 is the tangent at (s, z): kept over a rejected step
    code = CODE_TRACKING
    while code == CODE_TRACKING:
        if 1.0 - s <= 1e-14:
            code = CODE_SUCCESS
            break
        if steps >= opts[MAX_STEPS]:
            code = CODE_MAX_STEPS
            break
        hh = h
        if 1.0 - s <= END_ZONE + 1e-14:
            hh = min(hh, 1.0 - s)
        elif hh > 1.0 - END_ZONE - s:
            hh = 1.0 - END_ZONE - s
        steps += 1
        ok = have_k1
        if not ok:
            ok = _tangent(xa, xd, s, z, F, Hs, JB, JC, S, X, Y, dY, k1)
            have_k1 = ok
        if ok and pred == PREDICTOR_EULER:
            axpy(zp, z, hh, k1)
        elif ok and pred == PREDICTOR_MIDPOINT:
            axpy(zt, z, 0.5 * hh, k1)
            ok = _tangent(xa, xd, s + 0.5 * hh, zt, F, Hs, JB, JC, S, X, Y, dY, k2)
            if ok:
                axpy(zp, z, hh, k2)
        elif ok:  # RK4
            axpy(zt, z, 0.5 * hh, k1)
            ok = _tangent(xa, xd, s + 0.5 * hh, zt, F, Hs, JB, JC, S, X, Y, dY, k2)
            if ok:
                axpy(zt, z, 0.5 * hh, k2)
                ok = _tangent(xa, xd, s + 0.5 * hh, zt, F, Hs, JB, JC, S, X, Y, dY, k3)
            if ok:
                axpy(zt, z, hh, k3)
                ok = _tangent(xa, xd, s + hh, zt, F, Hs, JB, JC, S, X, Y, dY, k4)
            if ok:
                for i in range(NZ):
                    zp[i] = z[i] + (hh / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        accepted = False
        if ok:
            d2_prev = np.inf
            for _ in range(corr_iters):
                evaluate_blocks(xa, xd, s + hh, zp, F, Hs, JB, JC, X, Y, dY)
                if eliminate_neg(JB, JC, S, F, dz) < PIVOT_MIN:
                    break
                d2 = 0.0
                z2 = 0.0
                for i in range(NZ):
                    zp[i] += dz[i]
                    d2 += dz[i] * dz[i]
                    z2 += zp[i] * zp[i]
                if d2 < tol2 * z2:
                    accepted = True
                    break
                if d2 > max_contr2 * d2_prev:  # moving away: fail the step now
                    break
                d2_prev = d2
        if accepted:
            for i in range(NZ):
                z[i] = zp[i]
            s = s + hh
            have_k1 = False
            successes += 1
            if successes >= SUCCESSES_BEFORE_INCREASE:
                successes = 0
                h *= opts[MAX_FACTOR]
        else:
            rejected += 1
            successes = 0
            h *= opts[REJECT_FACTOR]
            if h < opts[H_MIN]:
                code = CODE_STEP_SIZE_TOO_SMALL
        z2 = 0.0
        for i in range(NZ):
            z2 += z[i] * z[i]
        if z2 > opts[X_MAX] ** 2:
            code = CODE_AT_INFINITY
    info[0] = steps
    info[1] = rejected
    info[2] = s
    if code != CODE_SUCCESS:
        return code
    return _polish(xa, xd, z, opts, F, Hs, JB, JC, S, X, Y, dY, dz, info)


POLISH_DONE = 1e-14  # the depth polish stops once the relative residual is this small


@njit(cache=True, nogil=True)
def _polish(xa, xd, z, opts, F, Hs, JB, JC, S, X, Y, dY, dz, info):
    """Newton at s = 1 (at most polish_iters updates, none once the relative residual
    is ≤ POLISH_DONE: converged to rounding); SUCCESS when it reaches polish_tol."""
    iters = int(opts[POLISH_ITERS])
    it = 0
    while True:
        evaluate_blocks(xa, xd, 1.0, z, F, Hs, JB, JC, X, Y, dY)
        size = 0.0
        for vv in range(3):
            for i in range(4):
                for c in range(3):
                    size = max(size, abs(Y[vv, i, c]))
        res = np.max(np.abs(F)) / max(size * size, 1e-300)
        if res <= POLISH_DONE or it >= iters:
            break
        it += 1
        if eliminate_neg(JB, JC, S, F, dz) == 0.0:
            break
        z += dz
    info[3] = res
    return CODE_SUCCESS if res <= opts[POLISH_TOL] else CODE_ACCURACY_LIMIT


@njit(cache=True, nogil=True)
def solve_samples_depths(kinds, targets, anchor_data, anchor_z, order, opts, tight_tol,
                         out_cams, info):
    """As real_tracker.solve_samples for 3PPP+1PPL in depths: the first anchor of
    order[n] whose endpoint is a configuration (proper, exact fit, positive depths).
    out_cams[n] ← (R2, t2, R3, t3) in the normalised frames; info[n] ← [tries, anchor,
    last code, last check, steps, residual]."""
    z = np.empty(NZ)
    pinfo = np.empty(4)
    cams = np.empty(24)
    for n in range(targets.shape[0]):
        info[n, :] = 0.0
        info[n, 1] = -1
        steps = 0.0
        for j in range(order.shape[1]):
            ai = order[n, j]
            if ai < 0:
                break
            info[n, 0] += 1
            code = track_depths_loose(anchor_data[ai], targets[n], anchor_z[ai], opts, z,
                                      pinfo)
            steps += pinfo[0]
            info[n, 2] = code
            info[n, 5] = pinfo[3]
            if code != CODE_SUCCESS:
                continue
            chk = cameras_of_depths(targets[n], z, cams)
            info[n, 3] = chk
            if chk != CHECK_OK:
                continue
            # the answer on every row of the data, as the complete solvers' (a depth
            # endpoint of an ill-conditioned sample is only ~1e-8 accurate)
            info[n, 5] = polish_configuration(kinds, targets[n], cams, POLISH_STEPS,
                                              POLISH_STOP)
            if not tight_within(kinds, targets[n], cams, tight_tol):
                info[n, 3] = CHECK_TIGHT
                continue
            info[n, 1] = ai
            out_cams[n] = cams
            break
        info[n, 4] = steps


@njit(cache=True, nogil=True)
def track_pairs_depths(targets, anchor_data, anchor_z, pairs, opts, out_cams, codes):
    """One path per (anchor, target) pair; out_cams[p] ← its configuration and codes[p]
    ← the path Code, or −1 − check when the endpoint is no configuration."""
    z = np.empty(NZ)
    pinfo = np.empty(4)
    for p in range(pairs.shape[0]):
        ai = pairs[p, 0]
        ti = pairs[p, 1]
        code = track_depths_loose(anchor_data[ai], targets[ti], anchor_z[ai], opts, z, pinfo)
        if code == CODE_SUCCESS:
            chk = cameras_of_depths(targets[ti], z, out_cams[p])
            if chk != CHECK_OK:
                code = -1 - chk
        codes[p] = code

"""Real path tracker for 3PPP+1LLL in depth coordinates: the three point tracks' depths
in the three views, and the line through two points on A's rays. The anchor solvers'
fast path for three points and a line (10 unknowns, against pose_tracker's 16).

Why: the pose rows of 3PPP+1LLL (rotations, translations, depths: 16 × 16) cost ~2.2 µs
a step; 3PPP+1PPL's depth formulation (depth_tracker) connects as many anchor–target
pairs as its pose rows at 1/3.7 of the time a path (solver_core.anchors, FORMULATIONS).
Three congruent triangles fix the rigid motions, so the line needs no rotation unknowns.

Unknowns z (10), in the normalised frames of solver_core.anchors (unit rays x_iv of the
points i = 0..2 in views v = A, B, C; unit normals l_v of the line track; the target's
signs matched to the anchor's):
  z[0:2]  = λ_1A, λ_2A          depths in A (λ_0A = 1 fixes the scale and the sign)
  z[2:4]  = μ_P, μ_Q            the line's points P = μ_P·p₁, Q = μ_Q·p₂ in A (p₁,₂ =
                                pose_tracker.line_points(l_A): f ± w·d on A's line)
  z[4:7]  = λ_0B, λ_1B, λ_2B    depths in B
  z[7:10] = λ_0C, λ_1C, λ_2C    depths in C
With Y_iv = λ_iv·x_iv and the triangle's frame M_v = [u_v, w_v, u_v × w_v] (u = Y_1 −
Y_0, w = Y_2 − Y_0), a point X of A's frame is Y_0v + M_v M_A⁻¹ (X − Y_0A) in view v's:
for congruent triangles M_v M_A⁻¹ is the proper rotation of the configuration (the
cross product keeps the orientation, so there are no mirror images). The rows (10):
  congruence  |Y_iv − Y_kv|² − |Y_iA − Y_kA|² = 0   pairs (0,1), (0,2), (1,2); v = B, C
  incidence   l_v · (Y_0v + M_v h_X) = 0, h_X = M_A⁻¹ (X − Y_0A)   X = P, Q; v = B, C
Row order: B's three congruences, B's two incidences, then C's. The data move along the
straight line from the anchor's to the sample's; the rows are smooth in z and s where
the triangle is not degenerate (M_A invertible).
"""

from dataclasses import replace

import numpy as np
from numba import njit

from .depth_tracker import (
    END_ZONE,
    POLISH_DONE,
    POLISH_STEPS,
    POLISH_STOP,
    SUCCESSES_BEFORE_INCREASE,
    eliminate_block,
    polar_factor,
)
from .depth_tracker import LOOSE as DEPTH_LOOSE
from .pose_tracker import line_points
from .real_tracker import (
    CHECK_TIGHT,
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
    REJECT_FACTOR,
    REUSE_JACOBIAN,
    START_PIVOT_MIN,
    X_MAX,
    aligned,
    axpy,
    polish_configuration,
    tight_within,
)

NZ = 10
# pose_tracker's loose options (depth_tracker's, the next tangent from the accepted
# corrector's last factorisation); Euler only: that reuse needs one tangent a step
LOOSE = replace(DEPTH_LOOSE, reuse_jacobian=1)
PAIRS = np.array([(0, 1), (0, 2), (1, 2)], np.int64)
ORTHO_TOL = 1e-6  # |RᵀR − I|max of an endpoint's M_v M_A⁻¹ (converged: ~1e-14)

CHECK_OK = 0
CHECK_FIT = 2  # M_v M_A⁻¹ is no rotation (a non-converged endpoint)
CHECK_CHEIRALITY = 4  # a point depth ≤ 0
CHECK_DEGENERATE = 6  # the triangle in A is degenerate (M_A singular)


def euler_only(options):
    """options.vector() of RealTrackerOptions whose predictor is Euler (the only one this
    tracker has: the reused factorisation gives one tangent a step); ValueError
    otherwise, rather than tracking with another predictor than the one asked for."""
    if options.predictor != "euler":
        raise ValueError(f"predictor: {options.predictor!r}; the triangle formulation "
                         "tracks with 'euler' only")
    return options.vector()


@njit(cache=True, nogil=True, inline="always")
def _lam(z, i, v):
    if v == 0:
        return 1.0 if i == 0 else z[i - 1]
    return z[1 + 3 * v + i]


@njit(cache=True, nogil=True, inline="always")
def _col(i, v):
    """The column of λ_iv in z (−1: λ_0A)."""
    if v == 0:
        return i - 1
    return 1 + 3 * v + i


@njit(cache=True, nogil=True, inline="always")
def _cross(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, nogil=True, inline="always")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, nogil=True, inline="always")
def _inverse3(M, out):
    """out ← M⁻¹ (columns of M: M[:, j]); returns det M (out unset where 0)."""
    c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    c01 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    c02 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    det = M[0, 0] * c00 + M[0, 1] * c01 + M[0, 2] * c02
    if not abs(det) > 0.0:  # 0 or NaN
        return 0.0
    inv = 1.0 / det
    out[0, 0] = c00 * inv
    out[1, 0] = c01 * inv
    out[2, 0] = c02 * inv
    out[0, 1] = (M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]) * inv
    out[1, 1] = (M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]) * inv
    out[2, 1] = (M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]) * inv
    out[0, 2] = (M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]) * inv
    out[1, 2] = (M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]) * inv
    out[2, 2] = (M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]) * inv
    return det


@njit(cache=True, nogil=True)
def evaluate(a, b, s, z, F, J, Hs, W3, W2, W1):
    """F ← the rows at (z, s), J ← ∂F/∂z (10 × 10), Hs ← ∂F/∂s, on the straight line from
    data a (s = 0) to b (s = 1, signs matched to a's). Returns the rows' scale (max |Y|)
    or 0 where M_A is singular (F, J, Hs unset). W3, W2, W1: work_arrays()."""
    X = W3[0]  # rays [v, i]
    dX = W3[1]
    Y = W3[2]  # points [v, i]
    dY = W3[3]
    M = W3[4]  # frames [v] (columns u, w, n)
    Minv = W2[0]
    L = W2[1]  # lines [v]
    dL = W2[2]
    g = W2[3]  # g_v = M_vᵀ l_v
    k = W2[4]  # k_v = M_A⁻ᵀ g_v
    p = W1[0]  # A's line points p₁, p₂
    dp = W1[1]
    h = W1[2]  # h_P, h_Q
    rA = W1[3]  # dP − dY_0A − dM_A h (the s-derivative, A side)
    r1 = W1[4]  # ∂M_A h / ∂λ_1A
    r2 = W1[5]  # ∂M_A h / ∂λ_2A
    u = W1[6, 0]
    w = W1[6, 1]
    n = W1[7, 0]
    du = W1[7, 1]
    dw = W1[8, 0]
    dn = W1[8, 1]
    t1 = W1[9, 0]
    t2 = W1[9, 1]
    x1w = W1[10, 0]
    ux2 = W1[10, 1]
    size = 0.0
    for v in range(3):
        for c in range(3):
            L[v, c] = a[3, v, c] + s * (b[3, v, c] - a[3, v, c])
            dL[v, c] = b[3, v, c] - a[3, v, c]
        for i in range(3):
            lam = _lam(z, i, v)
            for c in range(3):
                dX[v, i, c] = b[i, v, c] - a[i, v, c]
                X[v, i, c] = a[i, v, c] + s * dX[v, i, c]
                Y[v, i, c] = lam * X[v, i, c]
                dY[v, i, c] = lam * dX[v, i, c]
                size = max(size, abs(Y[v, i, c]))
        for c in range(3):
            M[v, c, 0] = Y[v, 1, c] - Y[v, 0, c]
            M[v, c, 1] = Y[v, 2, c] - Y[v, 0, c]
        u[0], u[1], u[2] = M[v, 0, 0], M[v, 1, 0], M[v, 2, 0]
        w[0], w[1], w[2] = M[v, 0, 1], M[v, 1, 1], M[v, 2, 1]
        _cross(u, w, n)
        for c in range(3):
            M[v, c, 2] = n[c]
    if _inverse3(M[0], Minv) == 0.0:
        return 0.0
    line_points(L[0], dL[0], p, dp)
    # h_X = M_A⁻¹ (X − Y_0A); g_v = M_vᵀ l_v; k_v = M_A⁻ᵀ g_v
    for q in range(2):
        mu = z[2 + q]
        for c in range(3):
            t1[c] = mu * p[q, c] - Y[0, 0, c]
        for r in range(3):
            h[q, r] = Minv[r, 0] * t1[0] + Minv[r, 1] * t1[1] + Minv[r, 2] * t1[2]
        size = max(size, abs(mu * p[q, 0]), abs(mu * p[q, 1]), abs(mu * p[q, 2]))
    for v in range(1, 3):
        for j in range(3):
            g[v, j] = L[v, 0] * M[v, 0, j] + L[v, 1] * M[v, 1, j] + L[v, 2] * M[v, 2, j]
        for j in range(3):
            k[v, j] = Minv[0, j] * g[v, 0] + Minv[1, j] * g[v, 1] + Minv[2, j] * g[v, 2]
    J[:, :] = 0.0
    # A's frame derivatives: ∂M_A h / ∂λ_1A = h0 x_1A + h2 (x_1A × w_A),
    # ∂/∂λ_2A = h1 x_2A + h2 (u_A × x_2A); d/ds: h0 du + h1 dw + h2 dn
    for c in range(3):
        u[c] = M[0, c, 0]
        w[c] = M[0, c, 1]
        du[c] = dY[0, 1, c] - dY[0, 0, c]
        dw[c] = dY[0, 2, c] - dY[0, 0, c]
    _cross(du, w, t1)
    _cross(u, dw, t2)
    for c in range(3):
        dn[c] = t1[c] + t2[c]
    _cross(X[0, 1], w, x1w)
    _cross(u, X[0, 2], ux2)
    # per point q: the A-side vectors whose k_v-products are its rows' A columns and s
    for q in range(2):
        mu = z[2 + q]
        for c in range(3):
            rA[q, c] = (mu * dp[q, c] - dY[0, 0, c]
                        - (h[q, 0] * du[c] + h[q, 1] * dw[c] + h[q, 2] * dn[c]))
            r1[q, c] = h[q, 0] * X[0, 1, c] + h[q, 2] * x1w[c]
            r2[q, c] = h[q, 1] * X[0, 2, c] + h[q, 2] * ux2[c]
    for v in range(1, 3):
        e0 = 5 * (v - 1)
        # congruences
        for pp in range(3):
            i, j = PAIRS[pp, 0], PAIRS[pp, 1]
            e = e0 + pp
            f = 0.0
            gs = 0.0
            ji = 0.0
            jj = 0.0
            ai = 0.0
            aj = 0.0
            for c in range(3):
                dv = Y[v, i, c] - Y[v, j, c]
                d0 = Y[0, i, c] - Y[0, j, c]
                f += dv * dv - d0 * d0
                gs += dv * (dY[v, i, c] - dY[v, j, c]) - d0 * (dY[0, i, c] - dY[0, j, c])
                ji += dv * X[v, i, c]
                jj += dv * X[v, j, c]
                ai += d0 * X[0, i, c]
                aj += d0 * X[0, j, c]
            F[e] = f
            Hs[e] = 2.0 * gs
            J[e, _col(i, v)] = 2.0 * ji
            J[e, _col(j, v)] = -2.0 * jj
            if i > 0:
                J[e, _col(i, 0)] = -2.0 * ai
            J[e, _col(j, 0)] = 2.0 * aj
        # incidences
        for c in range(3):
            u[c] = M[v, c, 0]
            w[c] = M[v, c, 1]
            n[c] = M[v, c, 2]
            du[c] = dY[v, 1, c] - dY[v, 0, c]
            dw[c] = dY[v, 2, c] - dY[v, 0, c]
        _cross(du, w, t1)
        _cross(u, dw, t2)
        for c in range(3):
            dn[c] = t1[c] + t2[c]
        lv = L[v]
        x0 = X[v, 0]
        x1 = X[v, 1]
        x2 = X[v, 2]
        lx0 = _dot(lv, x0)
        lx1 = _dot(lv, x1)
        lx2 = _dot(lv, x2)
        for c in range(3):
            t1[c] = u[c] - w[c]
        _cross(x0, t1, t2)
        l_x0uw = _dot(lv, t2)  # l·(x_0 × (u − w))
        _cross(x1, w, t2)
        l_x1w = _dot(lv, t2)
        _cross(u, x2, t2)
        l_ux2 = _dot(lv, t2)
        for q in range(2):
            e = e0 + 3 + q
            hq = h[q]
            Pv0 = Y[v, 0, 0] + u[0] * hq[0] + w[0] * hq[1] + n[0] * hq[2]
            Pv1 = Y[v, 0, 1] + u[1] * hq[0] + w[1] * hq[1] + n[1] * hq[2]
            Pv2 = Y[v, 0, 2] + u[2] * hq[0] + w[2] * hq[1] + n[2] * hq[2]
            F[e] = lv[0] * Pv0 + lv[1] * Pv1 + lv[2] * Pv2
            ds = dL[v, 0] * Pv0 + dL[v, 1] * Pv1 + dL[v, 2] * Pv2
            for c in range(3):
                ds += lv[c] * (dY[v, 0, c] + hq[0] * du[c] + hq[1] * dw[c] + hq[2] * dn[c])
                ds += k[v, c] * rA[q, c]
            Hs[e] = ds
            J[e, _col(0, v)] = lx0 - (hq[0] + hq[1]) * lx0 + hq[2] * l_x0uw
            J[e, _col(1, v)] = hq[0] * lx1 + hq[2] * l_x1w
            J[e, _col(2, v)] = hq[1] * lx2 + hq[2] * l_ux2
            J[e, 0] = -_dot(k[v], r1[q])
            J[e, 1] = -_dot(k[v], r2[q])
            J[e, 2 + q] = _dot(k[v], p[q])
    return size


@njit(cache=True, nogil=True)
def work_arrays():
    """evaluate's work arrays (W3, W2, W1), shaped: views of them cost nothing where a
    reshaped slice of one flat workspace cost ~40 ns each (0.5 µs an evaluation)."""
    return np.empty((5, 3, 3, 3)), np.empty((5, 3, 3)), np.empty((11, 2, 3))


# The Jacobian's blocks: B's five rows involve only the shared columns 0..3 (λ_1A, λ_2A,
# μ_P, μ_Q) and B's own 4..6, C's the shared and 7..9. Partial pivoting with the columns
# ordered (B's, C's, shared) never mixes the blocks before the shared columns, so each
# block is eliminated on its own rows and the 4 × 4 that remains is solved last: the
# pivots of the dense LU in that column order, at less than half its arithmetic.
NOWN = 3
NSH = 4
NW = NOWN + NSH + 2  # a block's columns: own, shared, two right-hand sides


@njit(cache=True, nogil=True)
def solve_blocks(J, r1, r2, A, S, o1, o2):
    """o1 ← −J⁻¹ r1 and o2 ← −J⁻¹ r2 by the block elimination above (A (2, 5, NW), S
    (4, NSH + 2): work). Returns min|u_ii| / max|u_ii| over the ten pivots, 0 (o1, o2
    unset) where one is 0."""
    umin = np.inf
    umax = 0.0
    for bk in range(2):
        r0 = 5 * bk
        c0 = 4 + 3 * bk
        Ab = A[bk]
        for r in range(5):
            for c in range(NOWN):
                Ab[r, c] = J[r0 + r, c0 + c]
            for c in range(NSH):
                Ab[r, NOWN + c] = J[r0 + r, c]
            Ab[r, NW - 2] = r1[r0 + r]
            Ab[r, NW - 1] = r2[r0 + r]
        umin, umax = eliminate_block(Ab, 5, NOWN, NW, umin, umax)
        if umin == 0.0:
            return 0.0
        for r in range(2):
            for c in range(NSH + 2):
                S[2 * bk + r, c] = Ab[NOWN + r, NOWN + c]
    umin, umax = eliminate_block(S, NSH, NSH, NSH + 2, umin, umax)
    if umin == 0.0:
        return 0.0
    for q in range(2):
        o = o1 if q == 0 else o2
        rc = NSH + q
        for kk in range(NSH - 1, -1, -1):  # the shared unknowns: o[0..3] = −x
            t = S[kk, rc]
            for c in range(kk + 1, NSH):
                t += S[kk, c] * o[c]
            o[kk] = -t / S[kk, kk]
        for bk in range(2):
            Ab = A[bk]
            c0 = 4 + 3 * bk
            for kk in range(NOWN - 1, -1, -1):
                t = Ab[kk, NW - 2 + q]
                for c in range(kk + 1, NOWN):
                    t += Ab[kk, c] * o[c0 + c]
                for c in range(NSH):
                    t += Ab[kk, NOWN + c] * o[c]
                o[c0 + kk] = -t / Ab[kk, kk]
    return umin / umax


@njit(cache=True, nogil=True, inline="always")
def _tangent(a, b, s, z, F, J, Hs, W3, W2, W1, A, S, out, spare):
    """out ← dz/ds at (z, s); False where the Jacobian is singular."""
    if evaluate(a, b, s, z, F, J, Hs, W3, W2, W1) == 0.0:
        return False
    return solve_blocks(J, Hs, Hs, A, S, out, spare) >= PIVOT_MIN


@njit(cache=True, nogil=True)
def track_triangle_loose(a, b, z0, opts, z, info):
    """The loose tracker (as depth_tracker.track_depths_loose: Euler predictor only, the
    step rule, end zone and polish of Hruby et al.'s solvers) from z0 on data a (s = 0)
    to b (s = 1, signs matched to a's), then Newton at s = 1. With opts[REUSE_JACOBIAN]
    an accepted step's last corrector factorisation gives the next tangent. Returns a
    Code; info ← [steps, rejected, s reached, final relative residual]."""
    F = np.empty(NZ)
    Hs = np.empty(NZ)
    J = np.empty((NZ, NZ))
    W3, W2, W1 = work_arrays()
    A = np.empty((2, 5, NW))
    S = np.empty((NSH, NSH + 2))
    k1 = np.empty(NZ)
    kn = np.empty(NZ)
    zp = np.empty(NZ)
    dz = np.empty(NZ)
    for i in range(NZ):
        z[i] = z0[i]
    info[:] = 0.0
    if (evaluate(a, b, 0.0, z, F, J, Hs, W3, W2, W1) == 0.0
            or solve_blocks(J, Hs, Hs, A, S, k1, kn) < START_PIVOT_MIN):
        return CODE_SINGULAR_START
    have_k1 = True
    s = 0.0
    h = opts[H_INIT]
    steps = 0
    rejected = 0
    successes = 0
    tol2 = opts[NEWTON_TOL] ** 2
    max_contr2 = opts[MAX_CONTR] ** 2
    corr_iters = int(opts[CORR_ITERS])
    reuse = opts[REUSE_JACOBIAN] != 0.0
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
            ok = _tangent(a, b, s, z, F, J, Hs, W3, W2, W1, A, S, k1, kn)
            have_k1 = ok
        accepted = False
        if ok:
            axpy(zp, z, hh, k1)
            d2_prev = np.inf
            for _ in range(corr_iters):
                if evaluate(a, b, s + hh, zp, F, J, Hs, W3, W2, W1) == 0.0:
                    break
                # dz and the tangent there (the next one, if this update is accepted)
                if solve_blocks(J, F, Hs, A, S, dz, kn) < PIVOT_MIN:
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
            if reuse:  # the tangent at the last corrector update's point
                for i in range(NZ):
                    k1[i] = kn[i]
                have_k1 = True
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
    # Newton at s = 1
    it = 0
    iters = int(opts[POLISH_ITERS])
    while True:
        size = evaluate(a, b, 1.0, z, F, J, Hs, W3, W2, W1)
        if size == 0.0:
            info[3] = np.inf
            return CODE_ACCURACY_LIMIT
        res = np.max(np.abs(F)) / (size * size)
        if res <= POLISH_DONE or it >= iters:
            break
        it += 1
        if solve_blocks(J, F, F, A, S, dz, kn) == 0.0:
            break
        for i in range(NZ):
            z[i] += dz[i]
    info[3] = res
    return CODE_SUCCESS if res <= opts[POLISH_TOL] else CODE_ACCURACY_LIMIT


@njit(cache=True, nogil=True)
def cameras_of_triangle(b, z, cams):
    """cams (24,) ← R2, t2, R3, t3 (|t| = 1) of an endpoint on data b: R_v = M_v M_A⁻¹
    (orthogonalised), t_v = Y_0v − R_v Y_0A. Returns a CHECK_* code."""
    for v in range(3):
        for i in range(3):
            if _lam(z, i, v) <= 0.0:
                return CHECK_CHEIRALITY
    Y = np.empty((3, 3, 3))
    M = np.empty((3, 3, 3))
    n = np.empty(3)
    for v in range(3):
        for i in range(3):
            lam = _lam(z, i, v)
            for c in range(3):
                Y[v, i, c] = lam * b[i, v, c]
        for c in range(3):
            M[v, c, 0] = Y[v, 1, c] - Y[v, 0, c]
            M[v, c, 1] = Y[v, 2, c] - Y[v, 0, c]
        _cross(M[v, :, 0].copy(), M[v, :, 1].copy(), n)
        for c in range(3):
            M[v, c, 2] = n[c]
    Minv = np.empty((3, 3))
    if _inverse3(M[0], Minv) == 0.0:
        return CHECK_DEGENERATE
    t = np.empty((2, 3))
    Rs = np.empty((2, 3, 3))
    for v in range(1, 3):
        R = M[v] @ Minv
        err = 0.0
        for r in range(3):
            for c in range(3):
                d = R[0, r] * R[0, c] + R[1, r] * R[1, c] + R[2, r] * R[2, c]
                if r == c:
                    d -= 1.0
                err = max(err, abs(d))
        if not err <= ORTHO_TOL:
            return CHECK_FIT
        Ro = np.empty((3, 3))
        if not polar_factor(R, Ro):
            return CHECK_FIT
        Rs[v - 1] = Ro
        for c in range(3):
            t[v - 1, c] = Y[v, 0, c] - (Ro[c, 0] * Y[0, 0, 0] + Ro[c, 1] * Y[0, 0, 1]
                                        + Ro[c, 2] * Y[0, 0, 2])
    nt = np.sqrt(np.sum(t * t))
    for v in range(2):
        o = 12 * v
        for i in range(3):
            for j in range(3):
                cams[o + 3 * i + j] = Rs[v, i, j]
            cams[o + 9 + i] = t[v, i] / nt
    return CHECK_OK


@njit(cache=True, nogil=True)
def solve_samples_triangle(kinds, targets, anchor_data, anchor_z, order, opts, tight_tol,
                           out_cams, info):
    """As depth_tracker.solve_samples_depths for 3PPP+1LLL: per target, the first anchor
    of order[n] (−1 ends it) whose endpoint is a configuration (positive depths, a
    rotation, the tight residual after a polish on every row). out_cams[n] ← (R2, t2,
    R3, t3) in the normalised frames; info[n] ← [tries, anchor, last code, last check,
    steps, residual]."""
    z = np.empty(NZ)
    b = np.empty((4, 3, 3))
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
            aligned(anchor_data[ai], targets[n], b)
            code = track_triangle_loose(anchor_data[ai], b, anchor_z[ai], opts, z, pinfo)
            steps += pinfo[0]
            info[n, 2] = code
            info[n, 5] = pinfo[3]
            if code != CODE_SUCCESS:
                continue
            chk = cameras_of_triangle(b, z, cams)
            info[n, 3] = chk
            if chk != CHECK_OK:
                continue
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
def track_pairs_triangle(targets, anchor_data, anchor_z, pairs, opts, out_cams, codes):
    """One path per (anchor, target) pair; out_cams[p] ← its configuration and codes[p]
    ← the path Code, or −1 − check when the endpoint is no configuration."""
    z = np.empty(NZ)
    b = np.empty((4, 3, 3))
    pinfo = np.empty(4)
    for p in range(pairs.shape[0]):
        ai = pairs[p, 0]
        ti = pairs[p, 1]
        aligned(anchor_data[ai], targets[ti], b)
        code = track_triangle_loose(anchor_data[ai], b, anchor_z[ai], opts, z, pinfo)
        if code == CODE_SUCCESS:
            chk = cameras_of_triangle(b, z, out_cams[p])
            if chk != CHECK_OK:
                code = -1 - chk
        codes[p] = code


def start_triangle(data, R2, t2, R3, t3):
    """z (10,) of a configuration on its normalised data (4, 3, 3): the three points
    triangulated from the three views (least squares), their depths, and the line's two
    points μ·p₁,₂ on A's rays by least squares on B's and C's planes; everything scaled
    so that λ_0A = 1."""
    cams = [np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R2, t2[:, None]]),
            np.hstack([R3, t3[:, None]])]
    lam = np.zeros((3, 3))
    for i in range(3):
        rows = []
        for v in range(3):
            x = data[i, v]
            P = cams[v]
            rows.append(x[0] * P[2] - x[2] * P[0])
            rows.append(x[1] * P[2] - x[2] * P[1])
        Xh = np.linalg.svd(np.array(rows))[2][-1]
        X = Xh[:3] / Xh[3]
        for v in range(3):
            Yv = cams[v][:, :3] @ X + cams[v][:, 3]
            lam[v, i] = Yv @ data[i, v] / (data[i, v] @ data[i, v])
    p = np.empty((2, 3))
    dp = np.empty((2, 3))
    line_points(np.ascontiguousarray(data[3, 0]), np.zeros(3), p, dp)
    mus = []
    for q in range(2):
        num = den = 0.0
        for v in (1, 2):
            l = data[3, v]
            nrm = cams[v][:, :3].T @ l
            off = l @ cams[v][:, 3]
            num += (nrm @ p[q]) * off
            den += (nrm @ p[q]) ** 2
        mus.append(-num / den)
    sc = lam[0, 0]
    z = np.array([lam[0, 1], lam[0, 2], mus[0], mus[1], *lam[1], *lam[2]]) / sc
    return z


def residual_of(data, z):
    """Relative residual of z on data (s = 0 of the homotopy from data to itself)."""
    F, Hs, J = np.empty(NZ), np.empty(NZ), np.empty((NZ, NZ))
    size = evaluate(data, data, 0.0, z, F, J, Hs, *work_arrays())
    return float(np.max(np.abs(F)) / max(size * size, 1e-300))

"""Real path tracker in pose coordinates: the anchor solvers' formulation for 1PPP+4PPL
and the problems with lines (1PPP+4LLL and 5LLL+1PLL on detours; 3PPP+1LLL's set before
the triangle formulation, solver_core.triangle_tracker; any layout of PPP, PPL, PLP, PLL
and LLL tracks).

Why not the tensor rows of real_tracker: a system linear in T has real solutions that
are not configurations, and about half of the failed paths measured stopped where one
crossed the genuine path. Here every real solution with finite coordinates is a
configuration (a proper rotation by construction) up to cheirality, as in the depth
formulation of 3PPP+1PPL (depth_tracker), but lines need no congruence of points.

Unknowns z, in the normalised frames of solver_core.anchors (data: unit rays of points,
unit normals of lines, the target's signs matched to the anchor's):
  z[0:3], z[3:6]   c_B, c_C   Cayley parameters, R = ((1 − |c|²) I + 2[c]× + 2ccᵀ)/(1 + |c|²)
                              (real for every rotation but the half turns, which no scene
                              of the families comes near)
  z[6:9], z[9:12]  t_B, t_C   translations
  then per track, in order: a point in A (PPP, PPL, PLP, PLL): its depth λ (X = λ·x_A;
  the first such track has λ = 1, which fixes the scale and excludes the negated
  configuration); LLL: α, β (the line through P = α·p₁ and Q = β·p₂, p₁,₂ = f ± w·d on
  A's line: its foot f nearest the optical axis and unit direction d).
Equations (as many as unknowns): each 3D point Y = R_v X + t_v of a track in view
v = B, C lies on the track's ray there (x_z Y_x − x_x Y_z = 0 and x_z Y_y − x_y Y_z = 0:
the rays stay near the axis after normalisation) or on its line (l·Y = 0). PPP gives 4,
PPL and PLP 3, PLL 2, LLL 4 rows. The data move along the straight line from the anchor's
to the sample's; the rows are linear in the data (A's line points through f and d).
"""

from dataclasses import replace
from functools import lru_cache

import numpy as np
from numba import njit

from .depth_tracker import (
    END_ZONE,
    POLISH_DONE,
    POLISH_STEPS,
    POLISH_STOP,
    SUCCESSES_BEFORE_INCREASE,
)
from .depth_tracker import LOOSE as DEPTH_LOOSE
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
    KIND_CODES,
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
    REUSE_JACOBIAN,
    START_PIVOT_MIN,
    X_MAX,
    aligned,
    axpy,
    polish_configuration,
    tight_within,
)
from .tracker import lu_factor, lu_solve

NPOSE = 12  # c_B, c_C, t_B, t_C
LINE_HALF_WIDTH = 0.5  # w: A's line points f ± w·d (normalised image units, ±27°)

KIND_PPP, KIND_PPL, KIND_PLP, KIND_LLL, KIND_PLL = (KIND_CODES[k] for k in
                                                    ("PPP", "PPL", "PLP", "LLL", "PLL"))
CHECK_OK = 0
CHECK_CHEIRALITY = 4  # a point of a point view is not in front of its camera
CHECK_NOT_REAL = 5  # a detour's endpoint is a complex solution
# the detour (track_pose_detour): the imaginary offset of its midpoint, relative to the
# rms of b − a. Measured on 1500 same-family pairs of 120 scenes with a Python copy of
# this loop (the same loose options; two runs: κ = 0.01 gave 5.8 % in the other):
# 3PPP+1LLL reaches the target's truth on 5.5 / 6.2 / 6.4 / 5.0 / 4.1 % of paths at
# κ = 0.001 / 0.003 / 0.01 / 0.03 / 0.1 (real paths: 2.3 %), 5LLL+1PLL 0.7 / 1.4 / 1.3 %
# at 0.003 / 0.01 / 0.03 (real: 0.07 %)
DETOUR_KAPPA = 0.01
DETOUR_SEED = 20261225  # the direction r of the imaginary offset: a fixed normal draw
DETOUR_REAL_TOL = 1e-8  # an endpoint with max |Im z| / max(1, |z|) above this is complex
# the loose tracker (options, step rule, end zone, polish) is depth_tracker's, with the
# next tangent solved from the accepted corrector's last factorisation (reuse_jacobian:
# 2.3 corrector updates a step measured, so 3.3 → 2.3 factorisations). On 1000 held-out
# scenes a family (seed 8128, 1 try, sets labelled without it): 3PPP+1LLL 17.9 / 16.1 /
# 12.5 % → 16.2 / 15.6 / 13.5 % (object / forward / sideways; 3 tries 26.7 / 27.0 / 23.0 →
# 25.2 / 26.9 / 23.4 %), 1PPP+4PPL object 23.2 → 23.9 %, at 0.82-0.84× the time a sample.
# Tried and not adopted: a chord corrector (one factorisation a step: 3PPP+1LLL success
# 21 → 13 % on 300 scenes), an Adams–Bashforth-2 predictor from the last tangent (≤ 4 %
# faster), h_min 1e-3 (1PPP+4PPL 13-18 % faster at equal success, 3PPP+1LLL 21 → 18 %)
LOOSE = replace(DEPTH_LOOSE, reuse_jacobian=1)


@njit(cache=True, nogil=True)
def unknown_offsets(kinds, offs):
    """offs[c] ← the index in z of track c's first unknown (−1: the fixed λ = 1);
    returns the number of unknowns."""
    o = NPOSE
    first = True
    for c in range(kinds.shape[0]):
        if kinds[c] == KIND_LLL:
            offs[c] = o
            o += 2
        elif first:
            offs[c] = -1
            first = False
        else:
            offs[c] = o
            o += 1
    return o


@njit(cache=True, nogil=True, inline="always")
def _is_point(kind, v):
    """Whether track kind shows a point (not a line) in view v."""
    if kind == KIND_PPP:
        return True
    if kind == KIND_PPL:
        return v < 2
    if kind == KIND_PLP:
        return v != 1
    if kind == KIND_PLL:
        return v == 0
    return False


@njit(cache=True, nogil=True)
def cayley(c, R, dR):
    """R ← the Cayley rotation of c, dR[k] ← ∂R/∂c_k."""
    n2 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
    den = 1.0 + n2
    for i in range(3):
        for j in range(3):
            R[i, j] = 2.0 * c[i] * c[j]
        R[i, i] += 1.0 - n2
    R[0, 1] -= 2.0 * c[2]
    R[1, 0] += 2.0 * c[2]
    R[0, 2] += 2.0 * c[1]
    R[2, 0] -= 2.0 * c[1]
    R[1, 2] -= 2.0 * c[0]
    R[2, 1] += 2.0 * c[0]
    for i in range(3):
        for j in range(3):
            R[i, j] /= den
    for k in range(3):
        for i in range(3):
            for j in range(3):
                d = 0.0
                if i == k:
                    d += 2.0 * c[j]
                if j == k:
                    d += 2.0 * c[i]
                if i == j:
                    d -= 2.0 * c[k]
                dR[k, i, j] = d
        # + 2[e_k]×
        if k == 0:
            dR[0, 1, 2] -= 2.0
            dR[0, 2, 1] += 2.0
        elif k == 1:
            dR[1, 0, 2] += 2.0
            dR[1, 2, 0] -= 2.0
        else:
            dR[2, 0, 1] -= 2.0
            dR[2, 1, 0] += 2.0
        for i in range(3):
            for j in range(3):
                dR[k, i, j] = (dR[k, i, j] - 2.0 * c[k] * R[i, j]) / den


@njit(cache=True, nogil=True)
def line_points(l, dl, p, dp):
    """p[0], p[1] ← f ± w·d on the line l (f: its point nearest the axis, on z = 1; d:
    its unit direction), dp ← their derivatives along dl."""
    n2 = l[0] * l[0] + l[1] * l[1]
    n = np.sqrt(n2)
    dn2 = 2.0 * (l[0] * dl[0] + l[1] * dl[1])
    dn = dn2 / (2.0 * n)
    f0 = -l[0] * l[2] / n2
    f1 = -l[1] * l[2] / n2
    df0 = -(dl[0] * l[2] + l[0] * dl[2]) / n2 + l[0] * l[2] * dn2 / (n2 * n2)
    df1 = -(dl[1] * l[2] + l[1] * dl[2]) / n2 + l[1] * l[2] * dn2 / (n2 * n2)
    d0 = -l[1] / n
    d1 = l[0] / n
    dd0 = -dl[1] / n + l[1] * dn / n2
    dd1 = dl[0] / n - l[0] * dn / n2
    w = LINE_HALF_WIDTH
    for k in range(2):
        sg = w if k == 0 else -w
        p[k, 0] = f0 + sg * d0
        p[k, 1] = f1 + sg * d1
        p[k, 2] = 1.0
        dp[k, 0] = df0 + sg * dd0
        dp[k, 1] = df1 + sg * dd1
        dp[k, 2] = 0.0


@njit(cache=True, nogil=True)
def evaluate(kinds, offs, a, b, s, z, F, J, Hs, ws):
    """F ← the rows at (z, s), J ← ∂F/∂z (nz × nz), Hs ← ∂F/∂s; returns max |Y| (the
    rows' scale). ws: eval_work()'s arrays."""
    nz = F.shape[0]
    R, dR, X, dXs, dXo, p, dp, xv, dxv, Y, dYs, dYo, dYc = ws
    own0 = 0
    own1 = 0
    for v in range(2):
        cayley(z[3 * v:3 * v + 3], R[v], dR[v])
    for r in range(nz):
        F[r] = 0.0
        Hs[r] = 0.0
        for k in range(nz):
            J[r, k] = 0.0
    size = 0.0
    r = 0
    for c in range(kinds.shape[0]):
        kind = kinds[c]
        if kind == KIND_LLL:
            for i in range(3):
                xv[i] = a[c, 0, i]
                dxv[i] = b[c, 0, i] - a[c, 0, i]
                xv[i] += s * dxv[i]
            line_points(xv, dxv, p, dp)
            npts = 2
            own0 = offs[c]
            own1 = offs[c] + 1
            for k in range(2):
                lam = z[offs[c] + k]
                for i in range(3):
                    X[k, i] = lam * p[k, i]
                    dXs[k, i] = lam * dp[k, i]
                    dXo[k, i] = p[k, i]
        else:
            npts = 1
            lam = 1.0 if offs[c] < 0 else z[offs[c]]
            own0 = offs[c]
            for i in range(3):
                d = b[c, 0, i] - a[c, 0, i]
                X[0, i] = lam * (a[c, 0, i] + s * d)
                dXs[0, i] = lam * d
                dXo[0, i] = a[c, 0, i] + s * d
        for k in range(3):
            size = max(size, abs(X[0, k]))
        for v in range(2):
            for i in range(3):
                dxv[i] = b[c, v + 1, i] - a[c, v + 1, i]
                xv[i] = a[c, v + 1, i] + s * dxv[i]
            point_view = _is_point(kind, v + 1)
            ct = 6 + 3 * v  # columns of t_v
            cc = 3 * v  # columns of c_v
            for k in range(npts):
                ok_ = own0 if k == 0 else own1
                for i in range(3):
                    Y[i] = z[ct + i]
                    dYs[i] = 0.0
                    dYo[i] = 0.0
                    for j in range(3):
                        Y[i] += R[v, i, j] * X[k, j]
                        dYs[i] += R[v, i, j] * dXs[k, j]
                        dYo[i] += R[v, i, j] * dXo[k, j]
                    size = max(size, abs(Y[i]))
                for q in range(3):
                    for i in range(3):
                        acc = 0.0
                        for j in range(3):
                            acc += dR[v, q, i, j] * X[k, j]
                        dYc[q, i] = acc
                if point_view:
                    for e in range(2):  # x_z Y_e − x_e Y_z
                        F[r] = xv[2] * Y[e] - xv[e] * Y[2]
                        Hs[r] = (dxv[2] * Y[e] - dxv[e] * Y[2] + xv[2] * dYs[e]
                                 - xv[e] * dYs[2])
                        for q in range(3):
                            J[r, cc + q] = xv[2] * dYc[q, e] - xv[e] * dYc[q, 2]
                        J[r, ct + e] += xv[2]
                        J[r, ct + 2] -= xv[e]
                        if ok_ >= 0:
                            J[r, ok_] = xv[2] * dYo[e] - xv[e] * dYo[2]
                        r += 1
                else:  # l·Y
                    acc = 0.0
                    accs = 0.0
                    acco = 0.0
                    for i in range(3):
                        acc += xv[i] * Y[i]
                        accs += dxv[i] * Y[i] + xv[i] * dYs[i]
                        acco += xv[i] * dYo[i]
                        J[r, ct + i] = xv[i]
                    F[r] = acc
                    Hs[r] = accs
                    for q in range(3):
                        J[r, cc + q] = (xv[0] * dYc[q, 0] + xv[1] * dYc[q, 1]
                                        + xv[2] * dYc[q, 2])
                    if ok_ >= 0:
                        J[r, ok_] = acco
                    r += 1
    return size


@njit(cache=True, nogil=True, inline="always")
def lu_solve_neg(A, piv, rhs, out):
    """out ← −A⁻¹ rhs with A factored by tracker.lu_factor (the complete solvers' LU:
    the same partial pivoting, generic over real and complex)."""
    lu_solve(A, piv, rhs, out)
    for i in range(out.shape[0]):
        out[i] = -out[i]


@njit(cache=True, nogil=True, inline="always")
def _abs2(x):
    """|x|² of a real or complex number (|x|·|x|: exactly x·x for a real x)."""
    m = abs(x)
    return m * m


@njit(cache=True, nogil=True, inline="always")
def _tangent(kinds, offs, a, b, s, z, F, J, Hs, piv, ws, out):
    """out ← dz/ds at (z, s); False where the Jacobian is singular."""
    evaluate(kinds, offs, a, b, s, z, F, J, Hs, ws)
    if lu_factor(J, piv) < PIVOT_MIN:
        return False
    lu_solve_neg(J, piv, Hs, out)
    return True


@njit(cache=True, nogil=True)
def eval_work(like):
    """evaluate's work arrays in like's dtype: R, dR (the Cayley rotations and their
    derivatives), a track's points X, ∂X/∂s, ∂X/∂own, A's line points p, dp, and the
    view's vectors. Shaped arrays: their views cost nothing, where reshaped slices of one
    flat workspace cost ~40 ns each (measured: 0.4-0.5 µs of an evaluation)."""
    dt = like.dtype
    return (np.empty((2, 3, 3), dt), np.empty((2, 3, 3, 3), dt), np.empty((2, 3), dt),
            np.empty((2, 3), dt), np.empty((2, 3), dt), np.empty((2, 3), dt),
            np.empty((2, 3), dt), np.empty(3, dt), np.empty(3, dt), np.empty(3, dt),
            np.empty(3, dt), np.empty(3, dt), np.empty((3, 3), dt))


@njit(cache=True, nogil=True)
def _work_arrays(like, nz):
    """A path's work arrays in like's dtype (real, or complex on a detour): F, Hs, J,
    evaluate's workspace, the predictor's stages k1-k4, zp, zt and the Newton step dz."""
    dt = like.dtype
    return (np.empty(nz, dt), np.empty(nz, dt), np.empty((nz, nz), dt), eval_work(like),
            np.empty(nz, dt), np.empty(nz, dt), np.empty(nz, dt), np.empty(nz, dt),
            np.empty(nz, dt), np.empty(nz, dt), np.empty(nz, dt))


@njit(cache=True, nogil=True, inline="always")
def _regular_start(kinds, offs, a, b, z, F, J, Hs, piv, ws):
    """Whether z is a regular start on a (s = 0 of the path to b): the LU's pivot ratio
    is at least START_PIVOT_MIN."""
    evaluate(kinds, offs, a, b, 0.0, z, F, J, Hs, ws)
    return lu_factor(J, piv) >= START_PIVOT_MIN


@njit(cache=True, nogil=True)
def _loose_segment(kinds, offs, a, b, z, opts, F, J, Hs, piv, ws, k1, k2, k3, k4, zp, zt,
                   dz, info):
    """The loose tracker's steps (as depth_tracker.track_depths_loose) from z on data a
    (s = 0) to b (s = 1): real, or complex on a detour, every array of one dtype.
    With opts[REUSE_JACOBIAN] (Euler only) an accepted step leaves J factored at its last
    corrector point, and the next tangent is solved from it.
    Returns a Code (SUCCESS: s = 1 reached, before any Newton there); info[0], info[1]
    += steps, rejected; info[2] ← s reached."""
    nz = z.shape[0]
    s = 0.0
    h = opts[H_INIT]
    steps = 0
    rejected = 0
    successes = 0
    tol2 = opts[NEWTON_TOL] ** 2
    max_contr2 = opts[MAX_CONTR] ** 2
    corr_iters = int(opts[CORR_ITERS])
    pred = int(opts[PREDICTOR])
    reuse = opts[REUSE_JACOBIAN] != 0.0 and pred == PREDICTOR_EULER
    have_k1 = False  # k1 is the tangent at (s, z): kept over a rejected step
    code = CODE_TRACKING
    while code == CODE_TRACKING:
        if 1.0 - s <= 1e-14:
            code = CODE_SUCCESS
            break
        if info[0] + steps >= opts[MAX_STEPS]:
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
            ok = _tangent(kinds, offs, a, b, s, z, F, J, Hs, piv, ws, k1)
            have_k1 = ok
        if ok and pred == PREDICTOR_EULER:
            axpy(zp, z, hh, k1)
        elif ok and pred == PREDICTOR_MIDPOINT:
            axpy(zt, z, 0.5 * hh, k1)
            ok = _tangent(kinds, offs, a, b, s + 0.5 * hh, zt, F, J, Hs, piv, ws, k2)
            if ok:
                axpy(zp, z, hh, k2)
        elif ok:  # RK4
            axpy(zt, z, 0.5 * hh, k1)
            ok = _tangent(kinds, offs, a, b, s + 0.5 * hh, zt, F, J, Hs, piv, ws, k2)
            if ok:
                axpy(zt, z, 0.5 * hh, k2)
                ok = _tangent(kinds, offs, a, b, s + 0.5 * hh, zt, F, J, Hs, piv, ws, k3)
            if ok:
                axpy(zt, z, hh, k3)
                ok = _tangent(kinds, offs, a, b, s + hh, zt, F, J, Hs, piv, ws, k4)
            if ok:
                for i in range(nz):
                    zp[i] = z[i] + (hh / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        accepted = False
        if ok:
            d2_prev = np.inf
            for _ in range(corr_iters):
                evaluate(kinds, offs, a, b, s + hh, zp, F, J, Hs, ws)
                if lu_factor(J, piv) < PIVOT_MIN:
                    break
                lu_solve_neg(J, piv, F, dz)
                d2 = 0.0
                z2 = 0.0
                for i in range(nz):
                    zp[i] += dz[i]
                    d2 += _abs2(dz[i])
                    z2 += _abs2(zp[i])
                if d2 < tol2 * z2:
                    accepted = True
                    break
                if d2 > max_contr2 * d2_prev:  # moving away: fail the step now
                    break
                d2_prev = d2
        if accepted:
            for i in range(nz):
                z[i] = zp[i]
            s = s + hh
            have_k1 = False
            if reuse:  # J holds the LU of the last corrector update's Jacobian
                lu_solve_neg(J, piv, Hs, k1)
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
        for i in range(nz):
            z2 += _abs2(z[i])
        if z2 > opts[X_MAX] ** 2:
            code = CODE_AT_INFINITY
    info[0] += steps
    info[1] += rejected
    info[2] = s
    return code


@njit(cache=True, nogil=True)
def _newton_end(kinds, offs, a, b, z, iters, F, J, Hs, piv, ws, dz):
    """Newton at s = 1 until the relative residual is POLISH_DONE or iters steps; returns
    that residual."""
    it = 0
    while True:
        size = evaluate(kinds, offs, a, b, 1.0, z, F, J, Hs, ws)
        res = np.max(np.abs(F)) / max(size, 1e-300)
        if res <= POLISH_DONE or it >= iters:
            return res
        it += 1
        if lu_factor(J, piv) == 0.0:
            return res
        lu_solve_neg(J, piv, F, dz)
        for i in range(z.shape[0]):
            z[i] += dz[i]


@njit(cache=True, nogil=True)
def track_pose_loose(kinds, a, b, z0, opts, z, info):
    """The loose tracker (as depth_tracker.track_depths_loose) from z0 on data a (s = 0)
    to b (s = 1, signs matched to a's), then Newton at s = 1. Returns a Code; info ←
    [steps, rejected, s reached, final relative residual, 0]."""
    nc = kinds.shape[0]
    offs = np.empty(nc, np.int64)
    nz = unknown_offsets(kinds, offs)
    piv = np.empty(nz, np.int64)
    F, Hs, J, ws, k1, k2, k3, k4, zp, zt, dz = _work_arrays(z, nz)
    for i in range(nz):
        z[i] = z0[i]
    info[:] = 0.0
    if not _regular_start(kinds, offs, a, b, z, F, J, Hs, piv, ws):
        return CODE_SINGULAR_START
    code = _loose_segment(kinds, offs, a, b, z, opts, F, J, Hs, piv, ws, k1, k2, k3, k4,
                          zp, zt, dz, info)
    if code != CODE_SUCCESS:
        return code
    res = _newton_end(kinds, offs, a, b, z, int(opts[POLISH_ITERS]), F, J, Hs, piv, ws, dz)
    info[3] = res
    return CODE_SUCCESS if res <= opts[POLISH_TOL] else CODE_ACCURACY_LIMIT


@njit(cache=True, nogil=True)
def track_pose_detour(kinds, a, b, z0, opts, kappa, r, z, info):
    """A complex path around the real folds: the loose tracker from z0 on a (s = 0) to
    the complex data m = (a + b)/2 + i·κ·rms(b − a)·r, then from m to b, then Newton
    at s = 1 (complex, then real on the real part). Returns a Code; z ← the real part
    of the endpoint; info ← [steps, rejected, s reached on the leg it stopped on, final
    relative residual, the endpoint's max |Im z| / max(1, max |z|)]: not a real solution
    (no configuration) above DETOUR_REAL_TOL."""
    nc = kinds.shape[0]
    offs = np.empty(nc, np.int64)
    nz = unknown_offsets(kinds, offs)
    piv = np.empty(nz, np.int64)
    zc = np.empty(nz, np.complex128)
    F, Hs, J, ws, k1, k2, k3, k4, zp, zt, dz = _work_arrays(zc, nz)
    ac = np.empty(a.shape, np.complex128)
    bc = np.empty(a.shape, np.complex128)
    mc = np.empty(a.shape, np.complex128)
    rms = 0.0
    for c in range(a.shape[0]):
        for v in range(3):
            for i in range(3):
                d = b[c, v, i] - a[c, v, i]
                rms += d * d
    rms = np.sqrt(rms / a.size)
    for c in range(a.shape[0]):
        for v in range(3):
            for i in range(3):
                ac[c, v, i] = a[c, v, i]
                bc[c, v, i] = b[c, v, i]
                mc[c, v, i] = complex(0.5 * (a[c, v, i] + b[c, v, i]),
                                      kappa * rms * r[c, v, i])
    for i in range(nz):
        zc[i] = z0[i]
        z[i] = z0[i]
    info[:] = 0.0
    if not _regular_start(kinds, offs, ac, mc, zc, F, J, Hs, piv, ws):
        return CODE_SINGULAR_START
    code = _loose_segment(kinds, offs, ac, mc, zc, opts, F, J, Hs, piv, ws, k1, k2, k3, k4,
                          zp, zt, dz, info)
    if code == CODE_SUCCESS:
        _newton_end(kinds, offs, ac, mc, zc, 2, F, J, Hs, piv, ws, dz)
        code = _loose_segment(kinds, offs, mc, bc, zc, opts, F, J, Hs, piv, ws, k1, k2, k3,
                              k4, zp, zt, dz, info)
    if code != CODE_SUCCESS:
        return code
    res = _newton_end(kinds, offs, mc, bc, zc, int(opts[POLISH_ITERS]), F, J, Hs, piv, ws,
                      dz)
    im = 0.0
    mag = 1.0
    for i in range(nz):
        im = max(im, abs(zc[i].imag))
        mag = max(mag, abs(zc[i]))
        z[i] = zc[i].real
    info[4] = im / mag
    if res > opts[POLISH_TOL]:
        info[3] = res
        return CODE_ACCURACY_LIMIT
    rF, rHs, rJ, rws, _, _, _, _, _, _, rdz = _work_arrays(z, nz)
    info[3] = _newton_end(kinds, offs, b, b, z, 2, rF, rJ, rHs, piv, rws, rdz)
    return CODE_SUCCESS if info[3] <= opts[POLISH_TOL] else CODE_ACCURACY_LIMIT


@njit(cache=True, nogil=True)
def track_anchor_path(kinds, a, b, z0, opts, kappa, r, z, info):
    """One anchor path in pose coordinates: real (κ = 0, track_pose_loose) or around
    the folds (κ > 0, track_pose_detour). Returns a Code; info as track_pose_detour's
    (info[4] = 0 on the real path)."""
    if kappa > 0.0:
        return track_pose_detour(kinds, a, b, z0, opts, kappa, r, z, info)
    return track_pose_loose(kinds, a, b, z0, opts, z, info)


@njit(cache=True, nogil=True)
def cameras_of_pose(kinds, b, z, cams):
    """cams (24,) ← R2, t2, R3, t3 (|t| = 1) of an endpoint on data b; returns CHECK_OK
    or CHECK_CHEIRALITY (a point of a point view at depth ≤ 0)."""
    nc = kinds.shape[0]
    offs = np.empty(nc, np.int64)
    unknown_offsets(kinds, offs)
    R = np.empty((2, 3, 3))
    dR = np.empty((2, 3, 3, 3))
    for v in range(2):
        cayley(z[3 * v:3 * v + 3], R[v], dR[v])
    for c in range(nc):
        if kinds[c] == KIND_LLL:
            continue
        lam = 1.0 if offs[c] < 0 else z[offs[c]]
        if lam * b[c, 0, 2] <= 0.0:
            return CHECK_CHEIRALITY
        for v in range(2):
            if not _is_point(kinds[c], v + 1):
                continue
            depth = z[6 + 3 * v + 2]
            for j in range(3):
                depth += R[v, 2, j] * lam * b[c, 0, j]
            if depth <= 0.0:
                return CHECK_CHEIRALITY
    nt = 0.0
    for i in range(6):
        nt += z[6 + i] * z[6 + i]
    nt = np.sqrt(nt)
    for v in range(2):
        o = 12 * v
        for i in range(3):
            for j in range(3):
                cams[o + 3 * i + j] = R[v, i, j]
            cams[o + 9 + i] = z[6 + 3 * v + i] / nt
    return CHECK_OK


@njit(cache=True, nogil=True)
def solve_samples_pose(kinds, targets, anchor_data, anchor_z, order, opts, kappa, r,
                       tight_tol, out_cams, info):
    """As depth_tracker.solve_samples_depths in pose coordinates: per target, the first
    anchor of order[n] (−1 ends it) whose endpoint is a configuration (real, cheirality
    of the point views, the tight residual after a polish on every stacked row); paths
    as track_anchor_path (κ, r: the set's detour, κ = 0 for none).
    info[n] ← [tries, anchor, last code, last check, steps, residual]."""
    nc = kinds.shape[0]
    offs = np.empty(nc, np.int64)
    nz = unknown_offsets(kinds, offs)
    z = np.empty(nz)
    b = np.empty((nc, 3, 3))
    pinfo = np.empty(5)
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
            code = track_anchor_path(kinds, anchor_data[ai], b, anchor_z[ai], opts, kappa, r,
                                     z, pinfo)
            steps += pinfo[0]
            info[n, 2] = code
            info[n, 5] = pinfo[3]
            if code != CODE_SUCCESS:
                continue
            if pinfo[4] > DETOUR_REAL_TOL:
                info[n, 3] = CHECK_NOT_REAL
                continue
            chk = cameras_of_pose(kinds, b, z, cams)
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
def track_pairs_pose(kinds, targets, anchor_data, anchor_z, pairs, opts, kappa, r, out_cams,
                     codes):
    """One path per (anchor, target) pair (track_anchor_path); out_cams[p] ← its
    configuration and codes[p] ← the path Code, or −1 − check when the endpoint is no
    configuration."""
    nc = kinds.shape[0]
    offs = np.empty(nc, np.int64)
    nz = unknown_offsets(kinds, offs)
    z = np.empty(nz)
    b = np.empty((nc, 3, 3))
    pinfo = np.empty(5)
    for p in range(pairs.shape[0]):
        ai = pairs[p, 0]
        ti = pairs[p, 1]
        aligned(anchor_data[ai], targets[ti], b)
        code = track_anchor_path(kinds, anchor_data[ai], b, anchor_z[ai], opts, kappa, r, z,
                                 pinfo)
        if code == CODE_SUCCESS:
            chk = CHECK_NOT_REAL if pinfo[4] > DETOUR_REAL_TOL else cameras_of_pose(
                kinds, b, z, out_cams[p])
            if chk != CHECK_OK:
                code = -1 - chk
        codes[p] = code


@lru_cache(maxsize=None)
def detour_direction(n_corr):
    """r of track_pose_detour for n_corr tracks: seeded, the same for every path (drawn
    once per process; read-only)."""
    r = np.random.default_rng(DETOUR_SEED).normal(size=(n_corr, 3, 3))
    r.flags.writeable = False
    return r


def cayley_of(R):
    """The Cayley parameters c of a rotation R (not a half turn): c = v/w of its unit
    quaternion (w, v)."""
    from .geometry import rotation_to_quaternion

    q = rotation_to_quaternion(R)
    return q[1:] / q[0]


def start_pose(kinds, data, R2, t2, R3, t3):
    """z of a configuration on its normalised data (n_corr, 3, 3): the Cayley parameters,
    t scaled so that the first point track's depth in A is 1, and every track's own
    unknowns by least squares on its rows (exact for noise-free data)."""
    kinds = np.asarray(kinds, np.int64)
    offs = np.empty(len(kinds), np.int64)
    nz = unknown_offsets(kinds, offs)
    Rs = (np.asarray(R2, float), np.asarray(R3, float))
    ts = [np.asarray(t2, float), np.asarray(t3, float)]

    def rows_of(c, X, t):  # coefficients (a, r): rows a·μ + r of a point μ·X of track c
        A, r = [], []
        for v in range(2):
            Y, Y0 = Rs[v] @ X, t[v]
            x = data[c, v + 1]
            if _is_point(int(kinds[c]), v + 1):
                for e in range(2):
                    A.append(x[2] * Y[e] - x[e] * Y[2])
                    r.append(x[2] * Y0[e] - x[e] * Y0[2])
            else:
                A.append(x @ Y)
                r.append(x @ Y0)
        return np.array(A), np.array(r)

    def depth(c, X, t):
        A, r = rows_of(c, X, t)
        return -float(A @ r) / float(A @ A)

    first = next(c for c in range(len(kinds)) if kinds[c] != KIND_LLL)
    scale = depth(first, data[first, 0], ts)
    ts = [t / scale for t in ts]
    z = np.zeros(nz)
    z[0:3], z[3:6] = cayley_of(Rs[0]), cayley_of(Rs[1])
    z[6:9], z[9:12] = ts
    p = np.empty((2, 3))
    dp = np.empty((2, 3))
    for c in range(len(kinds)):
        if offs[c] < 0:
            continue
        if kinds[c] == KIND_LLL:
            line_points(data[c, 0], np.zeros(3), p, dp)
            z[offs[c]] = depth(c, p[0], ts)
            z[offs[c] + 1] = depth(c, p[1], ts)
        else:
            z[offs[c]] = depth(c, data[c, 0], ts)
    return z


def residual_of(kinds, data, z):
    """Relative residual of z on data (s = 0 of the homotopy from data to itself)."""
    kinds = np.asarray(kinds, np.int64)
    offs = np.empty(len(kinds), np.int64)
    nz = unknown_offsets(kinds, offs)
    F, Hs, J = np.empty(nz), np.empty(nz), np.empty((nz, nz))
    size = evaluate(kinds, offs, data, data, 0.0, z, F, J, Hs, eval_work(z))
    return float(np.max(np.abs(F)) / size)

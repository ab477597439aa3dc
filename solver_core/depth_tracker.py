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
    REJECT_FACTOR,
    START_PIVOT_MIN,
    X_MAX,
    RealTrackerOptions,
    lu_solve_neg,
    polish_configuration,
    tight_within,
)
from .tracker import lu_factor

NZ = 12
# the loose tracker's options (Hruby et al.'s trainParam.txt: initial step 0.05, smallest
# 1e-4, corrector tolerance 4e-2 with up to 9 updates, ×3 / ÷3 steps), polished at s = 1
# max_contraction: a corrector update larger than this × the last one fails the step
# (2.0: 27 % less time per path for 7 % fewer connections, measured on 140 scenes)
LOOSE = RealTrackerOptions(h_init=0.05, h_min=1e-4, newton_tol=4e-2, corrector_iters=9,
                           max_contraction=2.0, max_steps=500, max_step_factor=3.0,
                           reject_factor=1 / 3, polish_iters=6, polish_tol=1e-12)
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


@njit(cache=True, nogil=True)
def evaluate_depths(a, b, s, z, F, J, Hs, Y, dY):
    """F ← H(z, s), J ← H_z (12 × 12), Hs ← H_s."""
    _points(a, b, s, z, Y, dY)
    J[:] = 0.0
    l = np.empty(3)
    dl = np.empty(3)
    _line_at(a, b, s, l, dl)
    for vv in range(2):
        v = vv + 1
        for p in range(6):
            i, k = PAIRS[p, 0], PAIRS[p, 1]
            e = 6 * vv + p
            f = 0.0
            g = 0.0
            for c in range(3):
                dv = Y[v, i, c] - Y[v, k, c]
                d0 = Y[0, i, c] - Y[0, k, c]
                f += dv * dv - d0 * d0
                g += 2.0 * dv * (dY[v, i, c] - dY[v, k, c]) - 2.0 * d0 * (dY[0, i, c]
                                                                       - dY[0, k, c])
            F[e] = f
            Hs[e] = g
            # ∂E = Σ over the four (view w, point pt) items of 2c (Y_wi − Y_wk)·∂Y_w,pt,
            # c = (+1 for view v, −1 for A) × (+1 for point i, −1 for point k)
            for item in range(4):
                w = v if item < 2 else 0
                pt = i if item % 2 == 0 else k
                coef = 2.0 * (1.0 if item < 2 else -1.0) * (1.0 if item % 2 == 0 else -1.0)
                d0 = Y[w, i, 0] - Y[w, k, 0]
                d1 = Y[w, i, 1] - Y[w, k, 1]
                d2 = Y[w, i, 2] - Y[w, k, 2]
                if w == 2 and pt == 3:  # ∂Y/∂α = l × e_y, ∂Y/∂β = e_z × l
                    J[e, 10] += coef * (-d0 * l[2] + d2 * l[0])
                    J[e, 11] += coef * (-d0 * l[1] + d1 * l[0])
                    continue
                var = _var(pt, w)
                if var < 0:
                    continue
                x0 = a[pt, w, 0] + s * (b[pt, w, 0] - a[pt, w, 0])
                x1 = a[pt, w, 1] + s * (b[pt, w, 1] - a[pt, w, 1])
                x2 = a[pt, w, 2] + s * (b[pt, w, 2] - a[pt, w, 2])
                J[e, var] += coef * (d0 * x0 + d1 * x1 + d2 * x2)


@njit(cache=True, nogil=True)
def procrustes(P, Q):
    """(R, t, det sign, fit residual): Q ≈ R P + t over the rows, R orthogonal."""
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
    U, _, Vt = np.linalg.svd(H)
    R = U @ Vt
    det = np.linalg.det(R)
    t = cq - R @ cp
    res = 0.0
    size = 0.0
    for i in range(n):
        d = Q[i] - (R @ P[i] + t)
        res = max(res, np.max(np.abs(d)))
        size = max(size, np.max(np.abs(Q[i])))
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
SUCCESSES_BEFORE_INCREASE = 4  # the loose tracker's step rule (Hruby et al.'s setting)
END_ZONE = 0.05  # steps stop short of 1 − END_ZONE until inside it (theirs)


@njit(cache=True, nogil=True, inline="always")
def _tangent(a, b, s, z, F, J, Hs, Y, dY, piv, out):
    """out ← dz/ds at (z, s); False where the Jacobian is singular."""
    evaluate_depths(a, b, s, z, F, J, Hs, Y, dY)
    if lu_factor(J, piv) < PIVOT_MIN:
        return False
    lu_solve_neg(J, piv, Hs, out)
    return True


@njit(cache=True, nogil=True)
def track_depths_loose(a, b, z0, opts, z, info):
    """The loose tracker of Hruby et al.'s solvers, in these coordinates: RK4 predictor,
    Newton corrector accepted once an update is below newton_tol·|z| (2-norms; 4e-2
    there), the step ×(1/reject_factor)... ×max_step_factor after four successes in a
    row and ×reject_factor on a failure, stopped below h_min. A loose corrector goes on
    through near-singular stretches that a strict one stops at (it connects about twice
    as many anchor–target pairs, measured); the endpoint is then polished by Newton at
    s = 1 and must pass the same checks. Returns a Code; info: [steps, rejected,
    s reached, relative residual]."""
    F = np.empty(NZ)
    J = np.empty((NZ, NZ))
    Hs = np.empty(NZ)
    Y = np.empty((3, 4, 3))
    dY = np.empty((3, 4, 3))
    piv = np.empty(NZ, np.int64)
    k1 = np.empty(NZ)
    k2 = np.empty(NZ)
    k3 = np.empty(NZ)
    k4 = np.empty(NZ)
    zt = np.empty(NZ)
    zp = np.empty(NZ)
    dz = np.empty(NZ)
    z[:] = z0
    info[:] = 0.0
    evaluate_depths(a, b, 0.0, z, F, J, Hs, Y, dY)
    if lu_factor(J, piv) < START_PIVOT_MIN:
        return CODE_SINGULAR_START
    s = 0.0
    h = opts[H_INIT]
    steps = 0
    rejected = 0
    successes = 0
    tol2 = opts[NEWTON_TOL] ** 2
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
        ok = _tangent(a, b, s, z, F, J, Hs, Y, dY, piv, k1)
        if ok:
            for i in range(NZ):
                zt[i] = z[i] + 0.5 * hh * k1[i]
            ok = _tangent(a, b, s + 0.5 * hh, zt, F, J, Hs, Y, dY, piv, k2)
        if ok:
            for i in range(NZ):
                zt[i] = z[i] + 0.5 * hh * k2[i]
            ok = _tangent(a, b, s + 0.5 * hh, zt, F, J, Hs, Y, dY, piv, k3)
        if ok:
            for i in range(NZ):
                zt[i] = z[i] + hh * k3[i]
            ok = _tangent(a, b, s + hh, zt, F, J, Hs, Y, dY, piv, k4)
        accepted = False
        if ok:
            for i in range(NZ):
                zp[i] = z[i] + (hh / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            d2_prev = np.inf
            for _ in range(int(opts[CORR_ITERS])):
                evaluate_depths(a, b, s + hh, zp, F, J, Hs, Y, dY)
                if lu_factor(J, piv) < PIVOT_MIN:
                    break
                lu_solve_neg(J, piv, F, dz)
                d2 = 0.0
                z2 = 0.0
                for i in range(NZ):
                    zp[i] += dz[i]
                    d2 += dz[i] * dz[i]
                    z2 += zp[i] * zp[i]
                if d2 < tol2 * z2:
                    accepted = True
                    break
                if d2 > opts[MAX_CONTR] ** 2 * d2_prev:  # moving away: fail the step now
                    break
                d2_prev = d2
        if accepted:
            for i in range(NZ):
                z[i] = zp[i]
            s = s + hh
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
    return _polish(a, b, z, opts, F, J, Hs, Y, dY, piv, dz, info)


@njit(cache=True, nogil=True)
def _polish(a, b, z, opts, F, J, Hs, Y, dY, piv, dz, info):
    """Newton at s = 1; SUCCESS when the relative residual reaches polish_tol."""
    for _ in range(int(opts[POLISH_ITERS])):
        evaluate_depths(a, b, 1.0, z, F, J, Hs, Y, dY)
        if lu_factor(J, piv) == 0.0:
            break
        lu_solve_neg(J, piv, F, dz)
        z += dz
    evaluate_depths(a, b, 1.0, z, F, J, Hs, Y, dY)
    size = 0.0
    for vv in range(3):
        for i in range(4):
            for c in range(3):
                size = max(size, abs(Y[vv, i, c]))
    res = np.max(np.abs(F)) / max(size * size, 1e-300)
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
            info[n, 5] = polish_configuration(kinds, targets[n], cams, POLISH_STEPS)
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

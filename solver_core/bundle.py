"""Robust bundle adjustment of three calibrated cameras over point and line tracks, in
numba: the estimator's local optimisation.

The same problem as solver_core.refine (A = [I|0] fixed, 11 camera parameters:
rotation vectors of B and C about their current rotations, t_B on the unit sphere, t_C;
pixel residuals, 2 per view and track: a point's reprojection error, a line's two
observed endpoints' signed distances to its image; Cauchy's loss applied to each
residual with scale s, as scipy's least_squares does), solved by Levenberg–Marquardt
with the structure as variables (a point: 3; a line: 4, refine's chart of a point and
a direction) and eliminated by the Schur complement of its small blocks (the standard
sparse bundle adjustment; Triggs et al., "Bundle adjustment — a modern synthesis",
§4 and §6), with iteratively reweighted normal equations:
- each residual rᵢ gets the weight wᵢ = 1 / (1 + rᵢ²/s²) (Cauchy's ρ′), so the normal
  equations are Jᵀ W J δ = −Jᵀ W r;
- the camera step solves the reduced 11 × 11 system (S + λ diag S) δc = −b; each
  feature's step follows from its own block;
- a step is taken only if it lowers the robust cost ½ Σ s² log(1 + rᵢ²/s²) (λ ÷ 3),
  else λ × 4 and the step is tried again; it stops when the cost falls by less than
  COST_RTOL relative or after max_iters steps.
Jacobians: analytic for points; for lines central differences (the line's 4 chart
coordinates as refine.line_jacobian, the 11 camera parameters through perturbed
pixel cameras). The cameras are re-linearised at every step (rotations R ← R exp([ω]×),
t_B ← normalise(t_B + a e₁ + b e₂) with e₁, e₂ ⊥ t_B), so no parameter drifts far
from 0. A point behind a camera makes the cost infinite (the step is refused).

solver_core.refine eliminates the structure by variable projection with finite-
difference camera Jacobians through scipy: ~15 ms a local optimisation of ~150 points,
~30 ms with 50 lines; this kernel does the same descent in ~1-3 ms. The estimator's
final refinement stays refine's (its documented cost guarantee and report).
"""

import numpy as np
from numba import njit

from .refine import (
    cholesky_into,
    cholesky_solve,
    line_jacobian,
    line_residuals,
    line_view_residuals,
    moved_line,
    orthonormal_basis,
    rotate_by,
)
from .scoring import pixel_cams_into

COST_RTOL = 1e-10
LAMBDA0 = 1e-3
MAX_REJECTS = 10
FD_STEP = 1e-7  # central differences of the lines' residuals in the camera parameters
RESTARTS = 2  # refine_bundle: again from the cameras' own structure

__all__ = ["bundle_adjust", "refine_bundle"]


@njit(cache=True, nogil=True)
def _cost(cams, K, px, X, seg, P, D, s2):
    """½ Σ s² log(1 + r²/s²) over every residual (a point behind a camera: +inf)."""
    c = 0.0
    y = np.empty(3)
    for n in range(X.shape[0]):
        for v in range(3):
            for i in range(3):
                y[i] = (cams[v, i, 3] + cams[v, i, 0] * X[n, 0] + cams[v, i, 1] * X[n, 1]
                        + cams[v, i, 2] * X[n, 2])
            if not y[2] > 0.0:
                return np.inf
            p0 = K[v, 0, 0] * y[0] + K[v, 0, 1] * y[1] + K[v, 0, 2] * y[2]
            p1 = K[v, 1, 0] * y[0] + K[v, 1, 1] * y[1] + K[v, 1, 2] * y[2]
            p2 = K[v, 2, 0] * y[0] + K[v, 2, 1] * y[1] + K[v, 2, 2] * y[2]
            ru = p0 / p2 - px[n, v, 0]
            rv = p1 / p2 - px[n, v, 1]
            c += np.log1p(ru * ru / s2) + np.log1p(rv * rv / s2)
    if P.shape[0]:
        KP = np.empty((3, 3, 4))
        pixel_cams_into(K, cams, KP)
        r = np.empty(6)
        for m in range(P.shape[0]):
            line_residuals(KP, P[m], D[m], seg[m], r)
            for i in range(6):
                if not np.isfinite(r[i]):
                    return np.inf
                c += np.log1p(r[i] * r[i] / s2)
    return 0.5 * s2 * c


@njit(cache=True, nogil=True)
def _solve_spd(A, b, out):
    """out = A⁻¹ b for a symmetric positive definite A (n ≤ 11) by Cholesky; False if
    not positive definite."""
    L = np.zeros(A.shape)
    if not cholesky_into(A, L):
        return False
    cholesky_solve(L, b, out)
    return True


@njit(cache=True, nogil=True, inline="always")
def _inv_spd(A, out, L, e, col):
    """out = A⁻¹ for a small symmetric positive definite A (n ≤ 4) by Cholesky, with L
    (n, n), e and col (n,) as work; False if A is not positive definite."""
    n = A.shape[0]
    if not cholesky_into(A, L):
        return False
    for j in range(n):
        e[:] = 0.0
        e[j] = 1.0
        cholesky_solve(L, e, col)
        for i in range(n):
            out[i, j] = col[i]
    return True


@njit(cache=True, nogil=True)
def _step_cams(cams, dc, out):
    """out ← cams moved by the camera step dc (11: ω_B, t_B's two, ω_C, t_C)."""
    out[:, :, :] = cams
    B = np.empty((2, 3))
    R = np.empty((3, 3))
    for v in (1, 2):
        off = 0 if v == 1 else 5
        R[:, :] = cams[v, :, :3]
        rotate_by(R, dc[off:off + 3], out[v, :, :3])
    tB = cams[1, :, 3].copy()
    tB /= np.sqrt(tB[0] * tB[0] + tB[1] * tB[1] + tB[2] * tB[2])
    orthonormal_basis(tB, B)
    t = tB + dc[3] * B[0] + dc[4] * B[1]
    t /= np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    for i in range(3):
        out[1, i, 3] = t[i]
        out[2, i, 3] = cams[2, i, 3] + dc[8 + i]


@njit(cache=True, nogil=True, inline="always")
def _accumulate(Jc, Jf, r, nf, s2, Hcc, bc, Hcf, Hff, bf):
    """Add rows (Jc (k, 11), Jf (k, nf), residuals r (k,)) with Cauchy weights to the
    camera block and one feature's blocks (Hcf (11, nf), Hff (nf, nf), bf (nf,))."""
    for a in range(Jc.shape[0]):
        wt = 1.0 / (1.0 + r[a] * r[a] / s2)
        for i in range(11):
            if Jc[a, i] == 0.0:
                continue
            bc[i] += wt * Jc[a, i] * r[a]
            for j in range(i + 1):
                Hcc[i, j] += wt * Jc[a, i] * Jc[a, j]
            for k in range(nf):
                Hcf[i, k] += wt * Jc[a, i] * Jf[a, k]
        for k in range(nf):
            bf[k] += wt * Jf[a, k] * r[a]
            for q in range(nf):
                Hff[k, q] += wt * Jf[a, k] * Jf[a, q]


@njit(cache=True, nogil=True)
def _points_normal_equations(cams, K, px, X, s2, Hcc, bc, Hcp, Hpp, bp):
    """The points' share of the normal equations (added to Hcc's lower triangle, bc)."""
    Jc = np.zeros((2, 11))
    Jp = np.zeros((2, 3))
    dY = np.zeros((2, 3))
    B = np.empty((2, 3))
    tB = cams[1, :, 3].copy()
    tB /= np.sqrt(tB[0] * tB[0] + tB[1] * tB[1] + tB[2] * tB[2])
    orthonormal_basis(tB, B)
    for n in range(X.shape[0]):
        Hcp[n, :, :] = 0.0
        Hpp[n, :, :] = 0.0
        bp[n, :] = 0.0
        x0, x1, x2 = X[n, 0], X[n, 1], X[n, 2]
        for v in range(3):
            R = cams[v, :, :3]
            y0 = cams[v, 0, 3] + R[0, 0] * x0 + R[0, 1] * x1 + R[0, 2] * x2
            y1 = cams[v, 1, 3] + R[1, 0] * x0 + R[1, 1] * x1 + R[1, 2] * x2
            y2 = cams[v, 2, 3] + R[2, 0] * x0 + R[2, 1] * x1 + R[2, 2] * x2
            p0 = K[v, 0, 0] * y0 + K[v, 0, 1] * y1 + K[v, 0, 2] * y2
            p1 = K[v, 1, 0] * y0 + K[v, 1, 1] * y1 + K[v, 1, 2] * y2
            p2 = K[v, 2, 0] * y0 + K[v, 2, 1] * y1 + K[v, 2, 2] * y2
            u, w = p0 / p2, p1 / p2
            r2 = (u - px[n, v, 0], w - px[n, v, 1])  # a tuple: kept in registers
            for k in range(3):  # d(u, w)/dY
                dY[0, k] = (K[v, 0, k] - u * K[v, 2, k]) / p2
                dY[1, k] = (K[v, 1, k] - w * K[v, 2, k]) / p2
            for a in range(2):  # d/dX = dY · R
                for k in range(3):
                    Jp[a, k] = dY[a, 0] * R[0, k] + dY[a, 1] * R[1, k] + dY[a, 2] * R[2, k]
            Jc[:, :] = 0.0
            if v > 0:
                # rotation: Y = R exp([ω]×) X + t ≈ R (X + ω × X) + t, so column k of
                # dY/dω is R (e_k × X)
                off = 0 if v == 1 else 5
                for k in range(3):
                    c0 = (x2 if k == 1 else 0.0) - (x1 if k == 2 else 0.0)
                    c1 = (x0 if k == 2 else 0.0) - (x2 if k == 0 else 0.0)
                    c2 = (x1 if k == 0 else 0.0) - (x0 if k == 1 else 0.0)
                    g0 = R[0, 0] * c0 + R[0, 1] * c1 + R[0, 2] * c2
                    g1 = R[1, 0] * c0 + R[1, 1] * c1 + R[1, 2] * c2
                    g2 = R[2, 0] * c0 + R[2, 1] * c1 + R[2, 2] * c2
                    for a in range(2):
                        Jc[a, off + k] = dY[a, 0] * g0 + dY[a, 1] * g1 + dY[a, 2] * g2
                if v == 1:  # t_B on the sphere: dY/d(a, b) = (e₁, e₂) (|t_B| = 1)
                    for k in range(2):
                        for a in range(2):
                            Jc[a, 3 + k] = (dY[a, 0] * B[k, 0] + dY[a, 1] * B[k, 1]
                                            + dY[a, 2] * B[k, 2])
                else:  # t_C
                    for k in range(3):
                        for a in range(2):
                            Jc[a, 8 + k] = dY[a, k]
            for a in range(2):  # _accumulate, written out for the 3 × 3 blocks
                wt = 1.0 / (1.0 + r2[a] * r2[a] / s2)
                for i in range(11):
                    if Jc[a, i] == 0.0:
                        continue
                    bc[i] += wt * Jc[a, i] * r2[a]
                    for j in range(i + 1):
                        Hcc[i, j] += wt * Jc[a, i] * Jc[a, j]
                    for k in range(3):
                        Hcp[n, i, k] += wt * Jc[a, i] * Jp[a, k]
                for k in range(3):
                    bp[n, k] += wt * Jp[a, k] * r2[a]
                    for q in range(3):
                        Hpp[n, k, q] += wt * Jp[a, k] * Jp[a, q]


@njit(cache=True, nogil=True)
def _lines_normal_equations(cams, K, seg, P, D, s2, Hcc, bc, Hcl, Hll, bl):
    """The lines' share of the normal equations (added to Hcc's lower triangle, bc):
    central differences; the camera columns through perturbed pixel cameras."""
    M = P.shape[0]
    if M:
        KP = np.empty((3, 3, 4))
        pixel_cams_into(K, cams, KP)
        KPp = np.empty((11, 2, 3, 3, 4))  # (parameter, ±, view, 3, 4)
        moved = np.empty((3, 3, 4))
        dc = np.zeros(11)
        h = np.empty(11)
        for k in range(11):
            h[k] = FD_STEP
            for sgn in range(2):
                dc[:] = 0.0
                dc[k] = h[k] if sgn == 0 else -h[k]
                _step_cams(cams, dc, moved)
                pixel_cams_into(K, moved, KPp[k, sgn])
        r = np.empty(6)
        rp = np.empty(6)
        rm = np.empty(6)
        Jl = np.empty((6, 4))
        Jcl = np.zeros((6, 11))  # view A's rows and the other view's columns stay 0
        for m in range(M):
            Hcl[m, :, :] = 0.0
            Hll[m, :, :] = 0.0
            bl[m, :] = 0.0
            line_residuals(KP, P[m], D[m], seg[m], r)
            line_jacobian(KP, P[m], D[m], seg[m], Jl)
            for k in range(11):  # a camera parameter moves its own view's rows only
                v = 1 if k < 5 else 2
                line_view_residuals(KPp[k, 0, v], P[m], D[m], seg[m, v], rp, 0)
                line_view_residuals(KPp[k, 1, v], P[m], D[m], seg[m, v], rm, 0)
                for i in range(2):
                    Jcl[2 * v + i, k] = (rp[i] - rm[i]) / (2.0 * h[k])
            _accumulate(Jcl, Jl, r, 4, s2, Hcc, bc, Hcl[m], Hll[m], bl[m])


@njit(cache=True, nogil=True)
def _normal_equations(cams, K, px, X, seg, P, D, s2, Hcc, bc, Hcp, Hpp, bp, Hcl, Hll, bl):
    """The reweighted normal equations at (cams, structure): camera block Hcc (11, 11),
    bc (11,); per point Hcp (N, 11, 3), Hpp (N, 3, 3), bp (N, 3); per line Hcl (M, 11,
    4), Hll (M, 4, 4), bl (M, 4) (b = Jᵀ W r). Points and lines in separate kernels:
    together in one, the points' loop ran at half the speed."""
    Hcc[:, :] = 0.0
    bc[:] = 0.0
    _points_normal_equations(cams, K, px, X, s2, Hcc, bc, Hcp, Hpp, bp)
    _lines_normal_equations(cams, K, seg, P, D, s2, Hcc, bc, Hcl, Hll, bl)
    for i in range(11):
        for j in range(i + 1, 11):
            Hcc[i, j] = Hcc[j, i]


@njit(cache=True, nogil=True)
def _schur(lam, Hcf, Hff, bf, Finv, S, rhs):
    """S −= Hcf (Hff + λ diag)⁻¹ Hcfᵀ and rhs += Hcf (...)⁻¹ bf over one kind of
    feature (blocks of size Hff.shape[1]); Finv ← the damped blocks' inverses. False if
    a block is singular."""
    nf = Hff.shape[1]
    A = np.empty((nf, nf))
    L = np.empty((nf, nf))
    q = np.empty(nf)
    e = np.empty(nf)
    col = np.empty(nf)
    for n in range(Hff.shape[0]):
        for a in range(nf):
            for b in range(nf):
                A[a, b] = Hff[n, a, b]
            A[a, a] += lam * max(Hff[n, a, a], 1e-12)
        if not _inv_spd(A, Finv[n], L, e, col):
            return False
        H = Hcf[n]
        Fi = Finv[n]
        for i in range(11):
            for k in range(nf):
                t = 0.0
                for a in range(nf):
                    t += H[i, a] * Fi[a, k]
                q[k] = t
            for k in range(nf):
                rhs[i] += q[k] * bf[n, k]
            for j in range(i + 1):
                t = 0.0
                for k in range(nf):
                    t += q[k] * H[j, k]
                S[i, j] -= t
    return True


@njit(cache=True, nogil=True)
def _inv3(A, out):
    a, b, c = A[0, 0], A[0, 1], A[0, 2]
    d, e, f = A[1, 0], A[1, 1], A[1, 2]
    g, h, i = A[2, 0], A[2, 1], A[2, 2]
    c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c01 + c * c02
    if not abs(det) > 1e-300:
        return False
    out[0, 0], out[1, 0], out[2, 0] = c00 / det, c01 / det, c02 / det
    out[0, 1] = (c * h - b * i) / det
    out[1, 1] = (a * i - c * g) / det
    out[2, 1] = (b * g - a * h) / det
    out[0, 2] = (b * f - c * e) / det
    out[1, 2] = (c * d - a * f) / det
    out[2, 2] = (a * e - b * d) / det
    return True


@njit(cache=True, nogil=True)
def _schur_points(lam, Hcp, Hpp, bp, Pinv, S, rhs):
    """_schur for the points' 3 × 3 blocks, written out (the general loops cost ~3×)."""
    A3 = np.empty((3, 3))
    for n in range(Hpp.shape[0]):
        for a in range(3):
            for b in range(3):
                A3[a, b] = Hpp[n, a, b]
            A3[a, a] += lam * max(Hpp[n, a, a], 1e-12)
        if not _inv3(A3, Pinv[n]):
            return False
        H = Hcp[n]
        Q = Pinv[n]
        for i in range(11):
            q0 = H[i, 0] * Q[0, 0] + H[i, 1] * Q[1, 0] + H[i, 2] * Q[2, 0]
            q1 = H[i, 0] * Q[0, 1] + H[i, 1] * Q[1, 1] + H[i, 2] * Q[2, 1]
            q2 = H[i, 0] * Q[0, 2] + H[i, 1] * Q[1, 2] + H[i, 2] * Q[2, 2]
            rhs[i] += q0 * bp[n, 0] + q1 * bp[n, 1] + q2 * bp[n, 2]
            for j in range(i + 1):
                S[i, j] -= q0 * H[j, 0] + q1 * H[j, 1] + q2 * H[j, 2]
    return True


@njit(cache=True, nogil=True)
def _feature_steps(Hcf, bf, Finv, dc, out):
    """out[n] = −Finv[n] (bf[n] + Hcf[n]ᵀ dc): each feature's step given the cameras'."""
    nf = bf.shape[1]
    g = np.empty(nf)
    for n in range(bf.shape[0]):
        for a in range(nf):
            t = -bf[n, a]
            for i in range(11):
                t -= Hcf[n, i, a] * dc[i]
            g[a] = t
        for a in range(nf):
            t = 0.0
            for b in range(nf):
                t += Finv[n, a, b] * g[b]
            out[n, a] = t


@njit(cache=True, nogil=True)
def bundle_adjust(cams, K, px, X, seg, P, D, scale, max_iters, out_cams, out_X, out_P,
                  out_D):
    """Levenberg–Marquardt of cams (3, 3, 4; A = [I|0], |t_B| = 1), points X (N, 3) and
    lines (P, D) (M, 3 each: a point, a unit direction) over pixel tracks px (N, 3, 2)
    and segments seg (M, 3, 2, 2) (intrinsics K (3, 3, 3)), Cauchy loss with scale
    `scale`: out_* ← the result (never of higher cost than the start). Returns (initial
    cost, final cost, steps taken)."""
    N = X.shape[0]
    M = P.shape[0]
    s2 = scale * scale
    cur_c = cams.copy()
    cur_X = X.copy()
    cur_P = P.copy()
    cur_D = D.copy()
    new_c = np.empty((3, 3, 4))
    new_X = np.empty((N, 3))
    new_P = np.empty((M, 3))
    new_D = np.empty((M, 3))
    cost0 = _cost(cur_c, K, px, cur_X, seg, cur_P, cur_D, s2)
    cost = cost0
    Hcc = np.empty((11, 11))
    bc = np.empty(11)
    Hcp = np.empty((N, 11, 3))
    Hpp = np.empty((N, 3, 3))
    bp = np.empty((N, 3))
    Pinv = np.empty((N, 3, 3))
    Hcl = np.empty((M, 11, 4))
    Hll = np.empty((M, 4, 4))
    bl = np.empty((M, 4))
    Linv = np.empty((M, 4, 4))
    S = np.empty((11, 11))
    rhs = np.empty(11)
    dc = np.zeros(11)
    dX = np.empty((N, 3))
    dq = np.empty((M, 4))
    Bl = np.empty((2, 3))
    lam = LAMBDA0
    steps = 0
    c_new = cost
    if np.isfinite(cost):
        while steps < max_iters:
            _normal_equations(cur_c, K, px, cur_X, seg, cur_P, cur_D, s2, Hcc, bc, Hcp,
                              Hpp, bp, Hcl, Hll, bl)
            improved = False
            for _ in range(MAX_REJECTS):
                S[:, :] = Hcc
                for i in range(11):
                    S[i, i] += lam * max(Hcc[i, i], 1e-12)
                    rhs[i] = -bc[i]
                if not (_schur_points(lam, Hcp, Hpp, bp, Pinv, S, rhs)
                        and _schur(lam, Hcl, Hll, bl, Linv, S, rhs)):
                    lam *= 4.0
                    continue
                for i in range(11):
                    for j in range(i + 1, 11):
                        S[i, j] = S[j, i]
                if not _solve_spd(S, rhs, dc):
                    lam *= 4.0
                    continue
                _feature_steps(Hcp, bp, Pinv, dc, dX)
                _feature_steps(Hcl, bl, Linv, dc, dq)
                _step_cams(cur_c, dc, new_c)
                for n in range(N):
                    for k in range(3):
                        new_X[n, k] = cur_X[n, k] + dX[n, k]
                for m in range(M):
                    orthonormal_basis(cur_D[m], Bl)
                    moved_line(cur_P[m], cur_D[m], Bl, dq[m], new_P[m], new_D[m])
                c_new = _cost(new_c, K, px, new_X, seg, new_P, new_D, s2)
                if c_new < cost:
                    improved = True
                    break
                lam *= 4.0
            if not improved:
                break
            steps += 1
            drop = cost - c_new
            cur_c[:, :, :] = new_c
            cur_X[:, :] = new_X
            cur_P[:, :] = new_P
            cur_D[:, :] = new_D
            cost = c_new
            lam = max(lam / 3.0, 1e-12)
            if drop <= COST_RTOL * cost:
                break
    out_cams[:, :, :] = cur_c
    out_X[:, :] = cur_X
    out_P[:, :] = cur_P
    out_D[:, :] = cur_D
    return cost0, cost, steps


def refine_bundle(cams, tracks, scale, max_steps):
    """bundle_adjust from the linear structure of tracks (refine.Tracks) under cams,
    over the points that structure puts in front of all three cameras (a point behind
    one would make every cost infinite) and the lines it can triangulate; then, up to
    RESTARTS times (max_steps each), again from the structure that
    refine.optimal_structure gives for the cameras reached, while that structure costs
    less than the one reached (a line whose linear start was far off under the start's
    cameras can settle in a wrong minimum of its own and hold the cameras off:
    measured, a noiseless scene 0.04° off at cost 26, exact after one restart).
    Returns (cams in normal form, initial cost, final cost, steps, tracks used)."""
    from .refine import linear_structure, normal_form, optimal_structure

    cams = normal_form(cams)
    X, P, D, ok_p, ok_l = linear_structure(cams, tracks)
    depth = np.einsum("vij,nj->nvi", cams[:, :, :3], X)[..., 2] + cams[None, :, 2, 3]
    ok_p &= np.all(depth > 0, axis=1)
    sub = tracks.subset(ok_p, ok_l)
    K = np.ascontiguousarray(sub.K)
    px, seg = np.ascontiguousarray(sub.px), np.ascontiguousarray(sub.seg)
    X, P, D = (np.ascontiguousarray(a) for a in (X[ok_p], P[ok_l], D[ok_l]))
    out_c = np.empty((3, 3, 4))
    out_X, out_P, out_D = np.empty_like(X), np.empty_like(P), np.empty_like(D)
    c0, c1, steps = bundle_adjust(cams, K, px, X, seg, P, D, float(scale), int(max_steps),
                                  out_c, out_X, out_P, out_D)
    s2 = float(scale) ** 2
    for _ in range(RESTARTS):
        if not np.isfinite(c1):
            break
        X, P, D = (np.ascontiguousarray(a) for a in optimal_structure(out_c, sub))
        if not _cost(out_c, K, px, X, seg, P, D, s2) < c1 * (1 - 1e-9):
            break
        start = out_c.copy()
        _, c1, more = bundle_adjust(start, K, px, X, seg, P, D, float(scale),
                                    int(max_steps), out_c, out_X, out_P, out_D)
        steps += more
    return normal_form(out_c), c0, c1, steps, int(ok_p.sum() + ok_l.sum())

"""Robust bundle adjustment of three calibrated cameras over point tracks, in numba: the
estimator's local optimisation when the tracks it refines on are all points.

The same problem as solver_core.refine (A = [I|0] fixed, 11 camera parameters:
rotation vectors of B and C about their current rotations, t_B on the unit sphere, t_C;
pixel reprojection residuals, 2 per view; Cauchy's loss applied to each residual with
scale s, as scipy's least_squares does), solved by Levenberg–Marquardt with the points
as variables and eliminated by the Schur complement of their 3×3 blocks (the standard
sparse bundle adjustment), with analytic Jacobians and iteratively reweighted normal
equations (Triggs et al., "Bundle adjustment — a modern synthesis", §4 and §6):
- each residual rᵢ gets the weight wᵢ = 1 / (1 + rᵢ²/s²) (Cauchy's ρ′), so the normal
  equations are Jᵀ W J δ = −Jᵀ W r;
- the camera step solves the reduced 11 × 11 system (S + λ diag S) δc = −b; each point's
  step follows from its own block;
- a step is taken only if it lowers the robust cost ½ Σ s² log(1 + rᵢ²/s²) (λ ÷ 3),
  else λ × 4 and the step is tried again; it stops when the cost falls by less than
  COST_RTOL relative or after max_iters steps.
The cameras are re-linearised at every step (rotations R ← R exp([ω]×), t_B ←
normalise(t_B + a e₁ + b e₂) with e₁, e₂ ⊥ t_B), so no parameter drifts far from 0.

solver_core.refine eliminates the structure by variable projection with finite-
difference camera Jacobians through scipy: ~15 ms a local optimisation of ~150
points; this kernel does the same descent in ~1 ms. The estimator's final refinement
stays refine's (its documented cost guarantee and report).
"""

import numpy as np
from numba import njit

COST_RTOL = 1e-10
LAMBDA0 = 1e-3
MAX_REJECTS = 10

__all__ = ["bundle_points", "refine_points", "robust_cost_points"]


@njit(cache=True, nogil=True)
def _rodrigues_into(w, out):
    th = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    if th < 1e-12:
        a, b = 1.0, 0.5
    else:
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / (th * th)
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 2] = -w[2], w[1], -w[0]
    K[1, 0], K[2, 0], K[2, 1] = w[2], -w[1], w[0]
    for i in range(3):
        for j in range(3):
            kk = K[i, 0] * K[0, j] + K[i, 1] * K[1, j] + K[i, 2] * K[2, j]
            out[i, j] = (1.0 if i == j else 0.0) + a * K[i, j] + b * kk


@njit(cache=True, nogil=True)
def _tangent_basis(t, B):
    """B (2, 3): unit vectors orthogonal to unit t and to each other."""
    if abs(t[0]) < 0.9:
        h0, h1, h2 = 1.0, 0.0, 0.0
    else:
        h0, h1, h2 = 0.0, 1.0, 0.0
    e0 = t[1] * h2 - t[2] * h1
    e1 = t[2] * h0 - t[0] * h2
    e2 = t[0] * h1 - t[1] * h0
    n = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    B[0, 0], B[0, 1], B[0, 2] = e0 / n, e1 / n, e2 / n
    B[1, 0] = t[1] * B[0, 2] - t[2] * B[0, 1]
    B[1, 1] = t[2] * B[0, 0] - t[0] * B[0, 2]
    B[1, 2] = t[0] * B[0, 1] - t[1] * B[0, 0]


@njit(cache=True, nogil=True)
def _cost(cams, K, px, X, s2):
    """½ Σ s² log(1 + r²/s²) over every residual (a point behind a camera or at its
    centre: +inf)."""
    c = 0.0
    y = np.empty(3)
    for n in range(X.shape[0]):
        for v in range(3):
            for i in range(3):
                y[i] = (cams[v, i, 3] + cams[v, i, 0] * X[n, 0] + cams[v, i, 1] * X[n, 1]
                        + cams[v, i, 2] * X[n, 2])
            y0, y1, y2 = y[0], y[1], y[2]
            if not y2 > 0.0:
                return np.inf
            p0 = K[v, 0, 0] * y0 + K[v, 0, 1] * y1 + K[v, 0, 2] * y2
            p1 = K[v, 1, 0] * y0 + K[v, 1, 1] * y1 + K[v, 1, 2] * y2
            p2 = K[v, 2, 0] * y0 + K[v, 2, 1] * y1 + K[v, 2, 2] * y2
            ru = p0 / p2 - px[n, v, 0]
            rv = p1 / p2 - px[n, v, 1]
            c += np.log1p(ru * ru / s2) + np.log1p(rv * rv / s2)
    return 0.5 * s2 * c


@njit(cache=True, nogil=True)
def robust_cost_points(cams, K, px, X, scale):
    """The robust cost ½ Σ s² log(1 + r²/s²) of points X (N, 3) under cams (3, 3, 4)."""
    return _cost(cams, K, px, X, scale * scale)


@njit(cache=True, nogil=True)
def _solve_spd(A, b, out):
    """out = A⁻¹ b for a symmetric positive definite A (n ≤ 11) by Cholesky; False if
    not positive definite."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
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
def _normal_equations(cams, K, px, X, s2, Hcc, bc, Hcp, Hpp, bp):
    """The reweighted normal equations at (cams, X): camera block Hcc (11, 11), bc (11,),
    per point Hcp (N, 11, 3), Hpp (N, 3, 3), bp (N, 3) (b = Jᵀ W r)."""
    Hcc[:, :] = 0.0
    bc[:] = 0.0
    Jc = np.zeros((2, 11))
    Jp = np.zeros((2, 3))
    dY = np.zeros((2, 3))
    B = np.empty((2, 3))
    tB = cams[1, :, 3].copy()
    tB /= np.sqrt(tB[0] * tB[0] + tB[1] * tB[1] + tB[2] * tB[2])
    _tangent_basis(tB, B)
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
            r = (u - px[n, v, 0], w - px[n, v, 1])
            # d(u, w)/dY
            for k in range(3):
                dY[0, k] = (K[v, 0, k] - u * K[v, 2, k]) / p2
                dY[1, k] = (K[v, 1, k] - w * K[v, 2, k]) / p2
            # d/dX = dY · R
            for a in range(2):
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
            for a in range(2):
                wt = 1.0 / (1.0 + r[a] * r[a] / s2)
                for i in range(11):
                    if Jc[a, i] == 0.0:
                        continue
                    bc[i] += wt * Jc[a, i] * r[a]
                    for j in range(i + 1):
                        Hcc[i, j] += wt * Jc[a, i] * Jc[a, j]
                    for k in range(3):
                        Hcp[n, i, k] += wt * Jc[a, i] * Jp[a, k]
                for k in range(3):
                    bp[n, k] += wt * Jp[a, k] * r[a]
                    for m in range(3):
                        Hpp[n, k, m] += wt * Jp[a, k] * Jp[a, m]
    for i in range(11):
        for j in range(i + 1, 11):
            Hcc[i, j] = Hcc[j, i]


@njit(cache=True, nogil=True)
def _apply(cams, X, dc, dX, out_cams, out_X):
    """The stepped cameras and points (the re-linearised parametrisation)."""
    out_cams[:, :, :] = cams
    E = np.empty((3, 3))
    B = np.empty((2, 3))
    for v in (1, 2):
        off = 0 if v == 1 else 5
        _rodrigues_into(dc[off:off + 3], E)
        for i in range(3):
            for j in range(3):
                out_cams[v, i, j] = (cams[v, i, 0] * E[0, j] + cams[v, i, 1] * E[1, j]
                                     + cams[v, i, 2] * E[2, j])
    tB = cams[1, :, 3].copy()
    tB /= np.sqrt(tB[0] * tB[0] + tB[1] * tB[1] + tB[2] * tB[2])
    _tangent_basis(tB, B)
    t = tB + dc[3] * B[0] + dc[4] * B[1]
    t /= np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    for i in range(3):
        out_cams[1, i, 3] = t[i]
        out_cams[2, i, 3] = cams[2, i, 3] + dc[8 + i]
    for n in range(X.shape[0]):
        for k in range(3):
            out_X[n, k] = X[n, k] + dX[n, k]


@njit(cache=True, nogil=True)
def bundle_points(cams, K, px, X, scale, max_iters, out_cams, out_X):
    """Levenberg–Marquardt of cams (3, 3, 4; A = [I|0], |t_B| = 1) and points X (N, 3)
    over pixel tracks px (N, 3, 2) (intrinsics K (3, 3, 3)), robust loss Cauchy with
    scale `scale`: out_cams, out_X ← the result (never of higher cost than the start).
    Returns (initial cost, final cost, steps taken)."""
    N = X.shape[0]
    s2 = scale * scale
    cur_c = cams.copy()
    cur_X = X.copy()
    new_c = np.empty((3, 3, 4))
    new_X = np.empty((N, 3))
    cost0 = _cost(cur_c, K, px, cur_X, s2)
    cost = cost0
    Hcc = np.empty((11, 11))
    bc = np.empty(11)
    Hcp = np.empty((N, 11, 3))
    Hpp = np.empty((N, 3, 3))
    bp = np.empty((N, 3))
    Pinv = np.empty((N, 3, 3))
    S = np.empty((11, 11))
    rhs = np.empty(11)
    dc = np.zeros(11)
    dX = np.empty((N, 3))
    A3 = np.empty((3, 3))
    lam = LAMBDA0
    steps = 0
    if np.isfinite(cost):
        while steps < max_iters:
            _normal_equations(cur_c, K, px, cur_X, s2, Hcc, bc, Hcp, Hpp, bp)
            improved = False
            for _ in range(MAX_REJECTS):
                # Schur complement of the damped point blocks
                S[:, :] = Hcc
                for i in range(11):
                    S[i, i] += lam * max(Hcc[i, i], 1e-12)
                    rhs[i] = -bc[i]
                ok = True
                for n in range(N):
                    for a in range(3):
                        for b in range(3):
                            A3[a, b] = Hpp[n, a, b]
                        A3[a, a] += lam * max(Hpp[n, a, a], 1e-12)
                    if not _inv3(A3, Pinv[n]):
                        ok = False
                        break
                    # S -= Hcp P⁻¹ Hcpᵀ, rhs += Hcp P⁻¹ bp
                    H = Hcp[n]
                    P = Pinv[n]
                    for i in range(11):
                        q0 = H[i, 0] * P[0, 0] + H[i, 1] * P[1, 0] + H[i, 2] * P[2, 0]
                        q1 = H[i, 0] * P[0, 1] + H[i, 1] * P[1, 1] + H[i, 2] * P[2, 1]
                        q2 = H[i, 0] * P[0, 2] + H[i, 1] * P[1, 2] + H[i, 2] * P[2, 2]
                        rhs[i] += q0 * bp[n, 0] + q1 * bp[n, 1] + q2 * bp[n, 2]
                        for j in range(i + 1):
                            S[i, j] -= q0 * H[j, 0] + q1 * H[j, 1] + q2 * H[j, 2]
                if not ok:
                    lam *= 4.0
                    continue
                for i in range(11):
                    for j in range(i + 1, 11):
                        S[i, j] = S[j, i]
                if not _solve_spd(S, rhs, dc):
                    lam *= 4.0
                    continue
                for n in range(N):
                    for a in range(3):
                        g = -bp[n, a]
                        for i in range(11):
                            g -= Hcp[n, i, a] * dc[i]
                        dX[n, a] = g
                    g0, g1, g2 = dX[n, 0], dX[n, 1], dX[n, 2]
                    for a in range(3):
                        dX[n, a] = Pinv[n, a, 0] * g0 + Pinv[n, a, 1] * g1 + Pinv[n, a, 2] * g2
                _apply(cur_c, cur_X, dc, dX, new_c, new_X)
                c_new = _cost(new_c, K, px, new_X, s2)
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
            cost = c_new
            lam = max(lam / 3.0, 1e-12)
            if drop <= COST_RTOL * cost:
                break
    out_cams[:, :, :] = cur_c
    out_X[:, :] = cur_X
    return cost0, cost, steps


def refine_points(cams, tracks, scale, max_steps):
    """bundle_points from the linear structure of tracks (refine.Tracks, points only)
    under cams, over the points that structure puts in front of all three cameras (a
    point behind one would make every cost infinite): (cams in normal form, initial
    cost, final cost, steps, points used)."""
    from .refine import linear_structure, normal_form

    cams = normal_form(cams)
    X, _, _, ok, _ = linear_structure(cams, tracks)
    depth = np.einsum("vij,nj->nvi", cams[:, :, :3], X)[..., 2] + cams[None, :, 2, 3]
    ok &= np.all(depth > 0, axis=1)
    px = np.ascontiguousarray(tracks.px[ok])
    X = np.ascontiguousarray(X[ok])
    out_c, out_X = np.empty((3, 3, 4)), np.empty_like(X)
    c0, c1, steps = bundle_points(cams, np.ascontiguousarray(tracks.K), px, X, float(scale),
                                  int(max_steps), out_c, out_X)
    return normal_form(out_c), c0, c1, steps, int(ok.sum())

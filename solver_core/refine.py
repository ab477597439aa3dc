"""Robust refinement of three calibrated cameras over inlier point and line tracks
(scipy.optimize.least_squares, robust loss), with the structure eliminated.

Camera parameters, minimal (11 = dim of the calibrated trifocal variety):
- A = [I | 0] fixed (gauge: A's frame);
- R_B = R_B⁰ exp([ω_B]×), R_C = R_C⁰ exp([ω_C]×): 3 + 3 (rotation vectors about the
  start: no singularity near it);
- t_B on the unit sphere (gauge: the scale |t_B| = 1): t_B⁰ + a e₁ + b e₂, normalised,
  e₁, e₂ ⊥ t_B⁰: 2;
- t_C: 3.

Structure: eliminated by variable projection (Golub–Pereyra; Kaufman's Jacobian), the
standard separable form of bundle adjustment. For given cameras every track's 3D
feature is its own small least-squares problem, solved exactly (Gauss–Newton to
convergence from a linear start):
- a point X (3 parameters) minimising its pixel reprojection errors, 2 per view;
- a line (4 parameters: a point moving in the plane normal to the direction and the
  direction on the sphere, a chart about the start) minimising the signed pixel
  distances of each view's two observed endpoints to its image, 2 per view (an
  infinite line contributes the two synthetic endpoints of estimation_input).
The residuals the outer problem sees are those of the optimal structure; their
Jacobian with respect to the 11 camera parameters is J_θ − J_s (J_sᵀ J_s)⁻¹ J_sᵀ J_θ per
track (J_θ by finite differences at the fixed structure, J_s analytic for points, by
finite differences for lines): dense, 6 rows per track by 11 columns, so the trust
region solves it exactly. Measured on 200 points (1 px noise), keeping the structure
as 611 variables with jac_sparsity instead needed > 200 evaluations and 1.2 s without
converging (trf's LSMR subproblems), where this form converges in ~10 iterations.

Loss: Cauchy by default (f_scale = the inlier threshold), Huber and soft-L1 too. The
result never has a higher cost than the start: a step that would raise it is not
taken by the trust region, and if the final cost is higher anyway the start is kept.
"""

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import least_squares

from .scoring import line_by_planes, triangulate_point

N_CAMERA_PARAMS = 11
STRUCTURE_ITERATIONS = 6  # Gauss–Newton steps per feature (converges in 2-4 here)
# ... fewer once a step moves the feature by at most this, relative (the next would
# move it by rounding: the structure is its exact optimum for the cameras)
STRUCTURE_STEP_DONE = 1e-12
_FD_STEP = 1e-7


def rodrigues(w):
    """Rotation matrices (..., 3, 3) of rotation vectors w (..., 3)."""
    w = np.asarray(w, float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1 - np.cos(ths)) / (ths * ths))
    return np.eye(3) + a * K + b * (K @ K)


@njit(cache=True)
def rotate_by(R0, w, out):
    """out (3, 3) = R0 @ rodrigues(w) for one rotation vector w (3,): rodrigues' formula
    in scalars (the numpy version took ~44 µs a call on 3-vectors under cProfile, and
    the outer problem's finite differences need 44 per Jacobian)."""
    th = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    if th < 1e-8:
        a, b = 1.0, 0.5
    else:
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / (th * th)
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2], K[1, 2] = -w[2], w[1], -w[0]
    K[1, 0], K[2, 0], K[2, 1] = w[2], -w[1], w[0]
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            kk = K[i, 0] * K[0, j] + K[i, 1] * K[1, j] + K[i, 2] * K[2, j]
            E[i, j] = (1.0 if i == j else 0.0) + a * K[i, j] + b * kk
    for i in range(3):
        for j in range(3):
            out[i, j] = R0[i, 0] * E[0, j] + R0[i, 1] * E[1, j] + R0[i, 2] * E[2, j]


@njit(cache=True)
def _model_pixel_cams(K, RB0, RC0, tB0, tB_basis, tC0, p, cams, KP):
    """The outer problem's cameras at parameters p (_Model.cams) into cams (3, 3, 4) and
    K @ cams into KP (pixel_cams), in one call."""
    cams[:] = 0.0
    for i in range(3):
        cams[0, i, i] = 1.0
    rotate_by(RB0, p[0:3], cams[1, :, :3])
    rotate_by(RC0, p[3:6], cams[2, :, :3])
    tB = tB0 + p[6] * tB_basis[0] + p[7] * tB_basis[1]
    tB = tB / np.sqrt(tB[0] * tB[0] + tB[1] * tB[1] + tB[2] * tB[2])
    for i in range(3):
        cams[1, i, 3] = tB[i]
        cams[2, i, 3] = tC0[i] + p[8 + i]
    for v in range(3):
        for i in range(3):
            for j in range(4):
                KP[v, i, j] = (K[v, i, 0] * cams[v, 0, j] + K[v, i, 1] * cams[v, 1, j]
                               + K[v, i, 2] * cams[v, 2, j])


def _perp_basis(v):
    """Two unit vectors (..., 2, 3) orthogonal to unit v (..., 3) and to each other."""
    v = np.asarray(v, float)
    helper = np.where(np.abs(v[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    e1 = np.cross(v, helper)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(v, e1)
    return np.stack([e1, e2], axis=-2)


@dataclass
class Tracks:
    """Tracks to refine: pixels, intrinsics and the calibrated features."""

    K: np.ndarray  # (3, 3, 3)
    px: np.ndarray  # (N, 3, 2)
    x: np.ndarray  # (N, 3, 3) calibrated
    seg: np.ndarray  # (M, 3, 2, 2) pixel endpoints
    l: np.ndarray  # (M, 3, 3) calibrated lines

    def subset(self, points, lines):
        return Tracks(self.K, self.px[points], self.x[points], self.seg[lines], self.l[lines])

    def __len__(self):
        return len(self.px) + len(self.seg)


@dataclass
class Refinement:
    cams: np.ndarray  # (3, 3, 4), A = [I|0], |t_B| = 1
    initial_cost: float
    final_cost: float
    iterations: int  # least_squares' function evaluations
    status: int  # least_squares' status (0: evaluation budget spent)
    message: str

    def to_dict(self):
        return {"initial_cost": float(self.initial_cost), "final_cost": float(self.final_cost),
                "iterations": int(self.iterations), "status": int(self.status),
                "message": self.message}


def normal_form(cams):
    """Cameras (3, 3, 4) moved to A = [I|0] and scaled to |t_B| = 1 (|t_C| = 1 when
    t_B = 0)."""
    cams = np.asarray(cams, float)
    RA, tA = cams[0, :, :3], cams[0, :, 3]
    H = np.eye(4)
    H[:3, :3] = RA.T
    H[:3, 3] = -RA.T @ tA
    out = np.einsum("vij,jk->vik", cams, H)
    s = np.linalg.norm(out[1, :, 3])
    if s < 1e-12:
        s = np.linalg.norm(out[2, :, 3]) or 1.0
    out[:, :, 3] /= s
    return out


# ----------------------------------------------------------------------------------
# structure for fixed cameras (numba kernels: arrays in, arrays out)


def pixel_cams(K, cams):
    return np.ascontiguousarray(np.einsum("vij,vjk->vik", K, cams))


@njit(cache=True)
def _point_res(KP, X, px, r):
    """r (6,): reprojection residuals (x, y per view) of the point X (3,)."""
    for v in range(3):
        p0 = KP[v, 0, 3] + KP[v, 0, 0] * X[0] + KP[v, 0, 1] * X[1] + KP[v, 0, 2] * X[2]
        p1 = KP[v, 1, 3] + KP[v, 1, 0] * X[0] + KP[v, 1, 1] * X[1] + KP[v, 1, 2] * X[2]
        p2 = KP[v, 2, 3] + KP[v, 2, 0] * X[0] + KP[v, 2, 1] * X[1] + KP[v, 2, 2] * X[2]
        r[2 * v] = p0 / p2 - px[v, 0]
        r[2 * v + 1] = p1 / p2 - px[v, 1]


@njit(cache=True)
def _point_jac(KP, X, J):
    """J (6, 3) = ∂ residuals / ∂ X."""
    for v in range(3):
        p0 = KP[v, 0, 3] + KP[v, 0, 0] * X[0] + KP[v, 0, 1] * X[1] + KP[v, 0, 2] * X[2]
        p1 = KP[v, 1, 3] + KP[v, 1, 0] * X[0] + KP[v, 1, 1] * X[1] + KP[v, 1, 2] * X[2]
        p2 = KP[v, 2, 3] + KP[v, 2, 0] * X[0] + KP[v, 2, 1] * X[1] + KP[v, 2, 2] * X[2]
        u, w = p0 / p2, p1 / p2
        for k in range(3):
            J[2 * v, k] = (KP[v, 0, k] - u * KP[v, 2, k]) / p2
            J[2 * v + 1, k] = (KP[v, 1, k] - w * KP[v, 2, k]) / p2


@njit(cache=True)
def orthonormal_basis(d, B):
    """B (2, 3): unit vectors orthogonal to unit d and to each other."""
    if abs(d[0]) < 0.9:
        h0, h1, h2 = 1.0, 0.0, 0.0
    else:
        h0, h1, h2 = 0.0, 1.0, 0.0
    e0 = d[1] * h2 - d[2] * h1
    e1 = d[2] * h0 - d[0] * h2
    e2 = d[0] * h1 - d[1] * h0
    n = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    B[0, 0], B[0, 1], B[0, 2] = e0 / n, e1 / n, e2 / n
    B[1, 0] = d[1] * B[0, 2] - d[2] * B[0, 1]
    B[1, 1] = d[2] * B[0, 0] - d[0] * B[0, 2]
    B[1, 2] = d[0] * B[0, 1] - d[1] * B[0, 0]


@njit(cache=True, inline="always")
def line_view_residuals(KPv, P, D, segv, r, at):
    """r[at], r[at + 1]: signed pixel distances of one view's endpoints segv (2, 2) to
    the image of the 3D line (P, D) under that view's pixel camera KPv (3, 4)."""
    a0 = KPv[0, 3] + KPv[0, 0] * P[0] + KPv[0, 1] * P[1] + KPv[0, 2] * P[2]
    a1 = KPv[1, 3] + KPv[1, 0] * P[0] + KPv[1, 1] * P[1] + KPv[1, 2] * P[2]
    a2 = KPv[2, 3] + KPv[2, 0] * P[0] + KPv[2, 1] * P[1] + KPv[2, 2] * P[2]
    b0 = KPv[0, 0] * D[0] + KPv[0, 1] * D[1] + KPv[0, 2] * D[2]
    b1 = KPv[1, 0] * D[0] + KPv[1, 1] * D[1] + KPv[1, 2] * D[2]
    b2 = KPv[2, 0] * D[0] + KPv[2, 1] * D[1] + KPv[2, 2] * D[2]
    l0 = a1 * b2 - a2 * b1
    l1 = a2 * b0 - a0 * b2
    l2 = a0 * b1 - a1 * b0
    n = np.sqrt(l0 * l0 + l1 * l1)
    for k in range(2):
        r[at + k] = (l0 * segv[k, 0] + l1 * segv[k, 1] + l2) / n


@njit(cache=True)
def line_residuals(KP, P, D, seg, r):
    """r (6,): signed pixel distances of seg's endpoints (3, 2, 2) to the images of the
    3D line (P, D)."""
    for v in range(3):
        line_view_residuals(KP[v], P, D, seg[v], r, 2 * v)


@njit(cache=True)
def moved_line(P, D, B, q, Pq, Dq):
    for i in range(3):
        Pq[i] = P[i] + q[0] * B[0, i] + q[1] * B[1, i]
        Dq[i] = D[i] + q[2] * B[0, i] + q[3] * B[1, i]
    n = np.sqrt(Dq[0] * Dq[0] + Dq[1] * Dq[1] + Dq[2] * Dq[2])
    for i in range(3):
        Dq[i] /= n


@njit(cache=True)
def line_jacobian(KP, P, D, seg, J):
    """J (6, 4) = ∂ residuals / ∂ chart coordinates at 0 (central differences)."""
    B = np.empty((2, 3))
    orthonormal_basis(D, B)
    q = np.zeros(4)
    Pq = np.empty(3)
    Dq = np.empty(3)
    rp = np.empty(6)
    rm = np.empty(6)
    size = 1.0 + np.sqrt(P[0] * P[0] + P[1] * P[1] + P[2] * P[2])
    for k in range(4):
        h = 1e-6 * (size if k < 2 else 1.0)
        q[:] = 0.0
        q[k] = h
        moved_line(P, D, B, q, Pq, Dq)
        line_residuals(KP, Pq, Dq, seg, rp)
        q[k] = -h
        moved_line(P, D, B, q, Pq, Dq)
        line_residuals(KP, Pq, Dq, seg, rm)
        for i in range(6):
            J[i, k] = (rp[i] - rm[i]) / (2 * h)


@njit(cache=True)
def _gn(J, r, step):
    """step = −(JᵀJ)⁻¹ Jᵀ r by Cholesky (n ≤ 4); False when singular or not finite."""
    n = J.shape[1]
    A = np.zeros((n, n))
    g = np.zeros(n)
    for i in range(n):
        for k in range(6):
            g[i] += J[k, i] * r[k]
        for j in range(i + 1):
            s = 0.0
            for k in range(6):
                s += J[k, i] * J[k, j]
            A[i, j] = s
    tr = 0.0
    for i in range(n):
        tr += A[i, i]
    if not (tr > 0.0 and np.isfinite(tr)):
        return False
    for i in range(n):
        A[i, i] += 1e-12 * tr
        g[i] = -g[i]
    L = np.zeros((n, n))
    if not cholesky_into(A, L):
        return False
    cholesky_solve(L, g, step)
    return np.all(np.isfinite(step))


@njit(cache=True, nogil=True, inline="always")
def cholesky_into(A, L):
    """L (n, n) ← the lower Cholesky factor of the symmetric A (its lower triangle
    read); False if A is not positive definite."""
    n = A.shape[0]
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
    return True


@njit(cache=True, nogil=True, inline="always")
def cholesky_solve(L, b, out):
    """out ← (L Lᵀ)⁻¹ b (out may not be b)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit(cache=True)
def solve_structure(KP, px, seg, X, P, D, iterations):
    """Gauss–Newton, in place, for every point X (N, 3) and line (P, D) (M, 3) from
    their current values, for the fixed pixel cameras KP (3, 3, 4): at most iterations
    steps, none after a step below STRUCTURE_STEP_DONE."""
    r = np.empty(6)
    Jp = np.empty((6, 3))
    Jl = np.empty((6, 4))
    step3 = np.empty(3)
    step4 = np.empty(4)
    B = np.empty((2, 3))
    Pq = np.empty(3)
    Dq = np.empty(3)
    for n in range(X.shape[0]):
        for _ in range(iterations):
            _point_res(KP, X[n], px[n], r)
            _point_jac(KP, X[n], Jp)
            if not _gn(Jp, r, step3):
                break
            big = 0.0
            size = 1.0
            for i in range(3):
                X[n, i] += step3[i]
                big = max(big, abs(step3[i]))
                size = max(size, abs(X[n, i]))
            if big <= STRUCTURE_STEP_DONE * size:
                break
    for m in range(P.shape[0]):
        for _ in range(iterations):
            line_residuals(KP, P[m], D[m], seg[m], r)
            line_jacobian(KP, P[m], D[m], seg[m], Jl)
            if not _gn(Jl, r, step4):
                break
            orthonormal_basis(D[m], B)
            moved_line(P[m], D[m], B, step4, Pq, Dq)
            P[m, :] = Pq
            D[m, :] = Dq
            big = 0.0
            size = 1.0
            for i in range(3):
                size = max(size, abs(Pq[i]))
            for i in range(4):  # the point's move relative to its size, the direction's
                big = max(big, abs(step4[i]) / size if i < 2 else abs(step4[i]))
            if big <= STRUCTURE_STEP_DONE:
                break


@njit(cache=True)
def residuals_kernel(KP, px, seg, X, P, D, out):
    """out (6 N + 6 M,): point then line residuals at fixed structure; non-finite
    entries become 1e6 px (a feature at a camera centre)."""
    r = np.empty(6)
    N = X.shape[0]
    for n in range(N):
        _point_res(KP, X[n], px[n], r)
        for i in range(6):
            out[6 * n + i] = r[i] if np.isfinite(r[i]) else 1e6
    for m in range(P.shape[0]):
        line_residuals(KP, P[m], D[m], seg[m], r)
        for i in range(6):
            out[6 * (N + m) + i] = r[i] if np.isfinite(r[i]) else 1e6


@njit(cache=True)
def project_out_structure(KP, px, seg, X, P, D, Jt):
    """Jt (6 N + 6 M, 11) ← (I − J_s (J_sᵀ J_s)⁻¹ J_sᵀ) Jt per track (Kaufman's
    variable-projection Jacobian); rows of a singular track are zeroed."""
    N = X.shape[0]
    Jp = np.empty((6, 3))
    Jl = np.empty((6, 4))
    for t in range(N + P.shape[0]):
        if t < N:
            _point_jac(KP, X[t], Jp)
            Js = Jp
        else:
            line_jacobian(KP, P[t - N], D[t - N], seg[t - N], Jl)
            Js = Jl
        k = Js.shape[1]
        # orthonormal basis of J_s's columns (modified Gram–Schmidt), then project
        Qm = np.empty((6, k))
        ok = True
        for j in range(k):
            for i in range(6):
                Qm[i, j] = Js[i, j]
            for c in range(j):
                s = 0.0
                for i in range(6):
                    s += Qm[i, c] * Qm[i, j]
                for i in range(6):
                    Qm[i, j] -= s * Qm[i, c]
            nrm = 0.0
            for i in range(6):
                nrm += Qm[i, j] * Qm[i, j]
            nrm = np.sqrt(nrm)
            if not (nrm > 1e-300 and np.isfinite(nrm)):
                ok = False
                break
            for i in range(6):
                Qm[i, j] /= nrm
        row = 6 * t
        if not ok:
            Jt[row:row + 6, :] = 0.0
            continue
        for col in range(Jt.shape[1]):
            for j in range(k):
                s = 0.0
                for i in range(6):
                    s += Qm[i, j] * Jt[row + i, col]
                for i in range(6):
                    Jt[row + i, col] -= s * Qm[i, j]


def linear_structure(cams, tracks):
    """A linear start: points by algebraic triangulation, lines by the three-plane
    line of scoring.line_by_planes (as a point nearest the origin and a unit
    direction); ok masks (False: not triangulable, e.g. a line at infinity)."""
    X = np.zeros((len(tracks.x), 3))
    ok_p = np.ones(len(X), bool)
    cams = np.ascontiguousarray(cams, float)
    for n in range(len(X)):
        ok_p[n] = triangulate_point(cams, tracks.x[n], X[n])
    P0 = np.zeros((len(tracks.l), 3))
    D = np.tile([1.0, 0.0, 0.0], (len(tracks.l), 1))
    ok_l = np.ones(len(P0), bool)
    A, B = np.empty(4), np.empty(4)
    for m in range(len(P0)):
        if not line_by_planes(cams, tracks.l[m], A, B):
            ok_l[m] = False
            continue
        d = A[3] * B[:3] - B[3] * A[:3]  # Plücker: direction and moment
        mo = np.cross(A[:3], B[:3])
        dd = d @ d
        if not dd > 1e-24 * (A @ A) * (B @ B):
            ok_l[m] = False
            continue
        P0[m] = np.cross(d, mo) / dd
        D[m] = d / np.sqrt(dd)
    return X, P0, D, ok_p, ok_l


def optimal_structure(cams, tracks, start=None, iterations=STRUCTURE_ITERATIONS):
    """For fixed cams: the 3D points (N, 3) and lines (P0, D) minimising each track's
    squared pixel residuals (Gauss–Newton from the linear start or from start)."""
    KP = pixel_cams(tracks.K, cams)
    if start is None:
        X, P0, D, _, _ = linear_structure(cams, tracks)
    else:
        X, P0, D = (np.array(a, float) for a in start)
    solve_structure(KP, tracks.px, tracks.seg, X, P0, D, iterations)
    return X, P0, D


def residuals_of(cams, tracks, X, P0, D):
    """Pixel residuals: per point (x, y) of each view, then per line the two endpoint
    distances of each view; (6 N + 6 M,)."""
    out = np.empty(6 * (len(X) + len(P0)))
    residuals_kernel(pixel_cams(tracks.K, cams), tracks.px, tracks.seg, X, P0, D, out)
    return out


# ----------------------------------------------------------------------------------
# the outer problem over the 11 camera parameters


class _Model:
    def __init__(self, cams, tracks, start):
        self.tracks = tracks
        self.RB0 = np.ascontiguousarray(cams[1, :, :3])
        self.RC0 = np.ascontiguousarray(cams[2, :, :3])
        tB = cams[1, :, 3]
        self.tB0 = tB / np.linalg.norm(tB)
        self.tB_basis = _perp_basis(self.tB0)
        self.tC0 = cams[2, :, 3].copy()
        self.K = np.ascontiguousarray(tracks.K, dtype=float)
        self._cache = None
        self.start = start

    def pixel_cams(self, p):
        """(cams, K @ cams) at parameters p."""
        cams, KP = np.empty((3, 3, 4)), np.empty((3, 3, 4))
        _model_pixel_cams(self.K, self.RB0, self.RC0, self.tB0, self.tB_basis, self.tC0,
                          np.ascontiguousarray(p, dtype=float), cams, KP)
        return cams, KP

    def cams(self, p):
        return self.pixel_cams(p)[0]

    def structure(self, p):
        key = p.tobytes()
        if self._cache is None or self._cache[0] != key:
            s = optimal_structure(self.cams(p), self.tracks, self.start)
            self._cache = (key, s)
        return self._cache[1]

    def residuals(self, p):
        return residuals_of(self.cams(p), self.tracks, *self.structure(p))

    def jacobian(self, p):
        X, P0, D = self.structure(p)
        tr = self.tracks
        R = 6 * (len(X) + len(P0))
        Jt = np.empty((R, N_CAMERA_PARAMS))
        rp, rm = np.empty(R), np.empty(R)
        for k in range(N_CAMERA_PARAMS):
            h = _FD_STEP * (1.0 + abs(p[k]))
            q = p.copy()
            q[k] += h
            residuals_kernel(self.pixel_cams(q)[1], tr.px, tr.seg, X, P0, D, rp)
            q[k] -= 2 * h
            residuals_kernel(self.pixel_cams(q)[1], tr.px, tr.seg, X, P0, D, rm)
            Jt[:, k] = (rp - rm) / (2 * h)
        project_out_structure(self.pixel_cams(p)[1], tr.px, tr.seg, X, P0, D, Jt)
        return np.where(np.isfinite(Jt), Jt, 0.0)


def robust_cost(r, loss, scale):
    """least_squares' cost 0.5 Σ ρ(r²) for residuals r (the same loss and f_scale)."""
    z = (r / scale) ** 2
    if loss == "linear":
        rho = z
    elif loss == "huber":
        rho = np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
    elif loss == "soft_l1":
        rho = 2 * (np.sqrt(1 + z) - 1)
    elif loss == "cauchy":
        rho = np.log1p(z)
    else:
        raise ValueError(f"unknown loss {loss!r}")
    return 0.5 * scale * scale * float(np.sum(rho))


def refine(cams, tracks, loss="cauchy", scale=2.0, max_nfev=50):
    """Refine cams (3, 3, 4) over tracks; Refinement (cams in normal form)."""
    cams = normal_form(cams)
    X, P0, D, ok_p, ok_l = linear_structure(cams, tracks)
    if not (ok_p.all() and ok_l.all()):
        tracks = tracks.subset(ok_p, ok_l)
        X, P0, D = X[ok_p], P0[ok_l], D[ok_l]
    # every evaluation solves the structure from this start (deterministic: the same
    # camera parameters give the same residuals, as finite differences need)
    model = _Model(cams, tracks, optimal_structure(cams, tracks, (X, P0, D)))
    p0 = np.zeros(N_CAMERA_PARAMS)
    r0 = model.residuals(p0)
    c0 = robust_cost(r0, loss, scale)
    if len(r0) < 2 * N_CAMERA_PARAMS:
        return Refinement(cams, c0, c0, 0, 0, "too few tracks to refine")
    sol = least_squares(model.residuals, p0, jac=model.jacobian, method="trf",
                        tr_solver="exact", loss=loss, f_scale=scale, x_scale="jac",
                        max_nfev=max_nfev, xtol=1e-10, ftol=1e-10, gtol=1e-10)
    c1 = robust_cost(model.residuals(sol.x), loss, scale)
    if not c1 <= c0:  # never worse than the start (module doc)
        return Refinement(cams, c0, c0, int(sol.nfev), int(sol.status),
                          "kept the start: the refined cost was not lower")
    return Refinement(model.cams(sol.x), c0, c1, int(sol.nfev), int(sol.status),
                      str(sol.message))

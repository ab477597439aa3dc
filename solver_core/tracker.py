"""Path tracker for parameter homotopies H(x, s) = L(s)·Φ(x), s: 0 → 1, with
L(s) = P + s·Q (slices) or a polynomial Σ_i s^i C_i of degree ≤ 3 (data homotopies).

Predictor: third-order Taylor series of the path, computed from Taylor arithmetic on Φ
with one LU per step (every order reuses it). Step control: a trust region from the
ratios of Taylor coefficients (an estimate of the distance to the nearest branch point,
where paths meet) and an error target on the first Newton correction. Corrector: two
Newton updates on one LU; a step is accepted only if the first update is small and the
second contracts strongly, which rejects predictions that landed near another path.
Endpoint: Newton polish to a relative residual ≤ polish_tol, and a condition number.

Budgets (steps, wall-clock deadline) are enforced inside the kernel because a signal
cannot interrupt numba. Paths are independent, so results do not depend on how they
are split across threads; the kernels release the GIL and threads (not OpenMP, which
aborts in forked children such as RQ work-horses) run them in parallel.
"""

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from enum import IntEnum

import numpy as np
from numba import njit

from .clock import deadline_after, monotonic
from .system import (
    SERIES_WORK,
    features,
    features_series,
    fold_jacobian,
    residual_and_jacobian,
    snap_to_chart,
    unfold_step,
)


class Code(IntEnum):
    """Why a path stopped. Only SUCCESS endpoints are regular solutions at s = 1."""

    SUCCESS = 0
    AT_INFINITY = 1  # |x| exceeded x_max: the path diverges
    STEP_SIZE_TOO_SMALL = 2  # step size below h_min before the end zone
    MAX_STEPS = 3
    SINGULAR_ENDPOINT = 4  # reached (or stalled next to) s = 1 with a singular Jacobian
    ACCURACY_LIMIT = 5  # at s = 1 but Newton cannot reach polish_tol
    TIME_LIMIT = 6  # the wall-clock deadline passed while tracking
    NOT_STARTED = 7  # the deadline passed before this path started
    SINGULAR_START = 8  # the start point is not a regular solution at s = 0


# plain ints for the kernels (numba does not unify IntEnum members with int)
_SUCCESS = 0
_AT_INFINITY = 1
_STEP_SIZE_TOO_SMALL = 2
_MAX_STEPS = 3
_SINGULAR_ENDPOINT = 4
_ACCURACY_LIMIT = 5
_TIME_LIMIT = 6
_NOT_STARTED = 7
_SINGULAR_START = 8

# option vector layout (kernels take arrays, not objects)
_FIELDS = (
    "h_init", "h_min", "h_max", "trust_fraction", "predictor_tol", "max_first_update",
    "max_contraction", "newton_tol", "max_steps", "x_max", "cond_max", "polish_tol",
    "polish_iters", "end_zone", "order", "pade",
)
(H_INIT, H_MIN, H_MAX, TRUST, PRED_TOL, MAX_UPD1, MAX_CONTR, NEWTON_TOL, MAX_STEPS,
 X_MAX, COND_MAX, POLISH_TOL, POLISH_ITERS, END_ZONE, ORDER, PADE) = range(len(_FIELDS))
MAX_ORDER = 7
_DEADLINE = len(_FIELDS)  # appended by track()


@dataclass(frozen=True)
class TrackerOptions:
    """Tracker parameters. Use the presets DEFAULT / FAST / CONSERVATIVE or replace()."""

    h_init: float = 0.05
    h_min: float = 1e-12
    h_max: float = 0.5
    trust_fraction: float = 0.7  # step ≤ this × estimated distance to a branch point
    predictor_tol: float = 1e-2  # target size of the first Newton update (relative)
    max_first_update: float = 0.1  # larger first update: reject (possible path jump)
    max_contraction: float = 0.1  # |Δ2|/|Δ1| above this: not in the quadratic basin (jumps)
    newton_tol: float = 1e-5  # |Δ2| must be below this (relative) to accept a step
    max_steps: int = 2000
    x_max: float = 1e8
    cond_max: float = 1e8
    polish_tol: float = 1e-12
    polish_iters: int = 6
    end_zone: float = 1e-3  # stalls with 1 − s below this count as singular endpoints
    order: int = 3  # Taylor predictor order (2..7); every order reuses the step's LU
    pade: bool = False  # predict with the Padé [order−1/1] approximant instead

    def __post_init__(self):
        if not 2 <= self.order <= MAX_ORDER:
            raise ValueError(f"order must be in 2..{MAX_ORDER}")

    def to_array(self, deadline=math.inf):
        a = np.empty(len(_FIELDS) + 1, np.float64)
        for i, f in enumerate(_FIELDS):
            a[i] = float(getattr(self, f))
        a[_DEADLINE] = deadline
        return a

    def to_dict(self):
        return asdict(self)


DEFAULT = TrackerOptions()
FAST = replace(DEFAULT, predictor_tol=3e-2, trust_fraction=1.0, newton_tol=1e-4,
               max_contraction=0.3)
CONSERVATIVE = replace(DEFAULT, predictor_tol=1e-5, max_first_update=1e-2,
                       trust_fraction=0.3, max_contraction=0.1, newton_tol=1e-7,
                       h_init=0.01, max_steps=20000)
# data homotopies (optimal solvers) move special slices: every intermediate slice has
# singular solution sets (non-physical, T ≡ 0) that attract paths; smaller predictor
# errors there cost ~8% more steps and removed the jumps seen with DEFAULT
DATA = replace(DEFAULT, predictor_tol=3e-3, max_first_update=0.02)
PRESETS = {"default": DEFAULT, "fast": FAST, "conservative": CONSERVATIVE, "data": DATA}


# ----------------------------------------------------------------------------------
# small dense complex linear algebra (d ≤ ~16: hand-written beats LAPACK call overhead)


@njit(cache=True, nogil=True, inline="always")
def _cabs1(z):
    """|Re z| + |Im z|: within √2 of |z| and no square root (pivoting, step norms)."""
    return abs(z.real) + abs(z.imag)


@njit(cache=True, nogil=True)
def lu_factor(A, piv):
    """In-place LU with partial pivoting. Returns min|u_ii| / max|u_ii| (0: singular)."""
    d = A.shape[0]
    umin = np.inf
    umax = 0.0
    for k in range(d):
        p = k
        best = _cabs1(A[k, k])
        for r in range(k + 1, d):
            v = _cabs1(A[r, k])
            if v > best:
                best = v
                p = r
        piv[k] = p
        if p != k:
            for c in range(d):
                t = A[k, c]
                A[k, c] = A[p, c]
                A[p, c] = t
        if best == 0.0:
            return 0.0
        umin = min(umin, best)
        umax = max(umax, best)
        inv = 1.0 / A[k, k]
        for r in range(k + 1, d):
            f = A[r, k] * inv
            A[r, k] = f
            if f != 0:
                for c in range(k + 1, d):
                    A[r, c] -= f * A[k, c]
    return umin / umax


@njit(cache=True, nogil=True)
def lu_solve(A, piv, b, out):
    """out ← A⁻¹ b for an lu_factor()ed A (b is left unchanged)."""
    d = A.shape[0]
    for i in range(d):
        out[i] = b[i]
    for k in range(d):
        p = piv[k]
        if p != k:
            t = out[k]
            out[k] = out[p]
            out[p] = t
    for i in range(d):
        v = out[i]
        for j in range(i):
            v -= A[i, j] * out[j]
        out[i] = v
    for i in range(d - 1, -1, -1):
        v = out[i]
        for j in range(i + 1, d):
            v -= A[i, j] * out[j]
        out[i] = v / A[i, i]


@njit(cache=True, nogil=True, inline="always")
def _norm(v):
    r = 0.0
    for i in range(v.shape[0]):
        a = _cabs1(v[i])
        if a > r:
            r = a
    return r


@njit(cache=True, nogil=True)
def _matvec(A, x, out):
    for a in range(A.shape[0]):
        v = 0j
        for e in range(A.shape[1]):
            v += A[a, e] * x[e]
        out[a] = v


@njit(cache=True, nogil=True)
def _relative_residual(L, phi, F):
    """max_a |F_a| / Σ_e |L_ae Φ_e|: a backward error, independent of scaling."""
    r = 0.0
    for a in range(L.shape[0]):
        den = 0.0
        for e in range(L.shape[1]):
            den += abs(L[a, e] * phi[e])
        if den == 0.0:
            return np.inf
        r = max(r, abs(F[a]) / den)
    return r


@njit(cache=True, nogil=True)
def _condition(Ju, L, phi, xnorm, LU, piv, col, tmp):
    """Condition of the solution: ‖(D⁻¹J)⁻¹‖_∞ / max(1, |x|), D_a = Σ_e |L_ae Φ_e|.

    The relative change of x per relative perturbation of the equations: O(1)..O(1e6)
    at regular solutions, infinite at singular ones (even when d = 1, unlike the plain
    matrix condition number).
    """
    d = Ju.shape[0]
    for a in range(d):
        w = 0.0
        for e in range(L.shape[1]):
            w += abs(L[a, e] * phi[e])
        if w == 0.0:
            return np.inf
        for c in range(d):
            LU[a, c] = Ju[a, c] / w
    if lu_factor(LU, piv) == 0.0:
        return np.inf
    rows = np.zeros(d)
    for c in range(d):
        for r in range(d):
            tmp[r] = 0j
        tmp[c] = 1.0
        lu_solve(LU, piv, tmp, col)
        for r in range(d):
            rows[r] += abs(col[r])
    return rows.max() / max(1.0, xnorm)


MAX_L_DEGREE = 3  # L(s) up to cubic in s: data homotopies move trilinear rows


@njit(cache=True, nogil=True)
def _eval_L(C, s, out):
    """out ← L(s) = Σ_i s^i C_i (Horner)."""
    D = C.shape[0] - 1
    for a in range(C.shape[1]):
        for e in range(C.shape[2]):
            v = C[D, a, e]
            for i in range(D - 1, -1, -1):
                v = C[i, a, e] + s * v
            out[a, e] = v


@njit(cache=True, nogil=True)
def _lam_combine(CV, D, s, j, out):
    """out ← Λ_j·v from CV[i] = C_i·v, where L(s + h) = Σ_j Λ_j h^j, i.e.
    Λ_j = Σ_{i≥j} binom(i, j) s^(i−j) C_i (the matrices Λ_j are never formed)."""
    for a in range(out.shape[0]):
        out[a] = 0j
    w = 1.0
    for i in range(j, D + 1):
        c = _binom(i, j) * w
        for a in range(out.shape[0]):
            out[a] += c * CV[i, a]
        w *= s


@njit(cache=True, nogil=True, inline="always")
def _binom(i, j):
    r = 1.0
    for t in range(j):
        r = r * (i - t) / (t + 1)
    return r


# ----------------------------------------------------------------------------------
# the kernel


@njit(cache=True, nogil=True)
def _track_one(kind, E, red, pivot_of, fold_coef, pivots, offset, C, x0, opts, x, info,
               ws, wi):
    """Track one path from x0 at s = 0 to s = 1. Writes x and info; returns a Code.

    info: [steps, rejected, s_reached, relative_residual, condition, |x|_∞].
    ws/wi: complex/int workspace (see _workspace_sizes).
    """
    n = x0.shape[0]
    d = red.shape[0]
    D = C.shape[0] - 1  # degree of L(s) = Σ_i s^i C_i
    m, nf = C.shape[1], C.shape[2]
    K = int(opts[ORDER])
    pade = opts[PADE] != 0.0
    KM = MAX_ORDER
    # carve the workspace
    o = 0
    phi = ws[o : o + nf]; o += nf
    F = ws[o : o + m]; o += m
    rhs = ws[o : o + m]; o += m
    tmp = ws[o : o + m]; o += m
    du = ws[o : o + d]; o += d
    dx = ws[o : o + n]; o += n
    xp = ws[o : o + n]; o += n
    xt = ws[o : o + n]; o += n
    xs = ws[o : o + (KM + 1) * n].reshape((KM + 1, n)); o += (KM + 1) * n
    ser = ws[o : o + (KM + 1) * nf].reshape((KM + 1, nf)); o += (KM + 1) * nf
    serwork = ws[o : o + SERIES_WORK]; o += SERIES_WORK
    Jx = ws[o : o + m * n].reshape((m, n)); o += m * n
    LUa = ws[o : o + d * d].reshape((d, d)); o += d * d
    LUb = ws[o : o + d * d].reshape((d, d)); o += d * d
    Ls = ws[o : o + m * nf].reshape((m, nf)); o += m * nf  # L(s)
    Ls1 = ws[o : o + m * nf].reshape((m, nf)); o += m * nf  # L(s + h) of a trial step
    # CS[l, i] = C_i · ser[l]: every Λ_j · ser[l] of the Taylor recursion is a scalar
    # combination of these (11 matrix-vector products per step at order 3, cubic L)
    CS = ws[o : o + (KM + 1) * (MAX_L_DEGREE + 1) * m].reshape((KM + 1, MAX_L_DEGREE + 1, m))
    o += (KM + 1) * (MAX_L_DEGREE + 1) * m
    scratch = ws[o:]
    piva = wi[0:d]
    pivb = wi[d : 2 * d]

    h_min = opts[H_MIN]
    h_max = opts[H_MAX]
    trust = opts[TRUST]
    pred_tol = opts[PRED_TOL]
    max_upd1 = opts[MAX_UPD1]
    max_contr = opts[MAX_CONTR]
    newton_tol = opts[NEWTON_TOL]
    max_steps = int(opts[MAX_STEPS])
    x_max = opts[X_MAX]
    deadline = opts[_DEADLINE]

    for i in range(n):
        x[i] = x0[i]
    for i in range(info.shape[0]):
        info[i] = 0.0
    s = 0.0
    h = opts[H_INIT]
    _eval_L(C, s, Ls)
    residual_and_jacobian(kind, E, Ls, x, phi, F, Jx, scratch)
    fold_jacobian(Jx, red, pivot_of, fold_coef, LUa)
    if lu_factor(LUa, piva) < 1e-14:
        info[2] = s
        return _SINGULAR_START
    phi_norm = _norm(phi)
    phi_drop = 0.5
    steps = 0
    rejected = 0
    code = -1
    while code < 0:
        if s >= 1.0:
            break
        if steps + rejected >= max_steps:
            code = _MAX_STEPS
            break
        if monotonic() > deadline:
            code = _TIME_LIMIT
            break
        # --- Taylor coefficients of the path at (x, s), one LU for all orders
        for i in range(1, D + 1):
            _matvec(C[i], phi, CS[0, i])
        _lam_combine(CS[0], D, s, 1, tmp)
        for a in range(m):
            rhs[a] = -tmp[a]
        lu_solve(LUa, piva, rhs, du)
        for i in range(n):
            xs[0, i] = x[i]
        unfold_step(du, red, pivot_of, fold_coef, xs[1])
        for k in range(2, K + 1):
            for i in range(n):
                xs[k, i] = 0j
            # orders k − 1 (now with x_{k−1}) and k (with x_k = 0 so far)
            features_series(kind, E, xs, k - 1 if k > 2 else 0, k, ser, serwork)
            for i in range(1, D + 1):  # ser[k − 1] is final now
                _matvec(C[i], ser[k - 1], CS[k - 1, i])
            # order k of Σ_j Λ_j h^j · Φ(x(h)) = 0 with x_k unknown (term J x_k)
            _matvec(Ls, ser[k], rhs)
            for j in range(1, min(k, D) + 1):
                _lam_combine(CS[k - j], D, s, j, tmp)
                for a in range(m):
                    rhs[a] += tmp[a]
            for a in range(m):
                rhs[a] = -rhs[a]
            lu_solve(LUa, piva, rhs, du)
            unfold_step(du, red, pivot_of, fold_coef, xs[k])
        # distance to the nearest singularity of the path (where paths meet), from
        # the decay of the Taylor coefficients; coefficients at rounding level carry no
        # information (a stationary path has only noise there)
        n1 = _norm(xs[1])
        xnorm = _norm(x)
        scale = max(1.0, xnorm)
        noise = 1e-12 * scale
        rho = np.inf
        for k in range(K, 1, -1):
            nk = _norm(xs[k])
            if nk > noise:
                rho = (n1 / nk) ** (1.0 / (k - 1))
                break
        h_trust = trust * rho
        # --- predict / correct, shrinking h until the corrector accepts
        while True:
            hh = min(h, h_trust, h_max)
            if hh < h_min:
                code = _SINGULAR_ENDPOINT if 1.0 - s < opts[END_ZONE] else _STEP_SIZE_TOO_SMALL
                break
            s1 = s + hh
            if s1 > 1.0 - 1e-14:
                s1 = 1.0
                hh = 1.0 - s
            if pade:
                # Padé [K−1/1] per coordinate: models the nearest pole of the path
                for i in range(n):
                    v = xs[K - 1, i]
                    for k in range(K - 2, -1, -1):
                        v = xs[k, i] + hh * v
                    num = xs[K - 1, i]
                    b = 0j
                    if _cabs1(num) > noise:
                        b = xs[K, i] / num
                    hk = hh ** (K - 1)
                    den = 1.0 - b * hh
                    if _cabs1(den) > 0.25:
                        xp[i] = v + hk * (num / den - num)
                    else:
                        xp[i] = v + hk * hh * xs[K, i]
            else:
                for i in range(n):
                    v = xs[K, i]
                    for k in range(K - 1, -1, -1):
                        v = xs[k, i] + hh * v
                    xp[i] = v
            _eval_L(C, s1, Ls1)
            residual_and_jacobian(kind, E, Ls1, xp, phi, F, Jx, scratch)
            fold_jacobian(Jx, red, pivot_of, fold_coef, LUb)
            ok = lu_factor(LUb, pivb) > 1e-15
            upd1 = np.inf
            if ok:
                for a in range(m):
                    rhs[a] = -F[a]
                lu_solve(LUb, pivb, rhs, du)
                unfold_step(du, red, pivot_of, fold_coef, dx)
                upd1 = _norm(dx)
                ok = upd1 <= max_upd1 * scale
            if ok:
                # chord updates on the same LU until accurate enough; each must contract
                # strongly (quadratic basin), else the prediction may sit near another
                # path. The path only has to be followed closely; s = 1 gets a polish.
                for i in range(n):
                    xt[i] = xp[i] + dx[i]
                prev = upd1
                for _ in range(3):
                    features(kind, E, xt, phi)
                    _matvec(Ls1, phi, F)
                    for a in range(m):
                        rhs[a] = -F[a]
                    lu_solve(LUb, pivb, rhs, du)
                    unfold_step(du, red, pivot_of, fold_coef, dx)
                    upd = _norm(dx)
                    ok = upd <= max_contr * prev or upd <= 1e-14 * scale
                    if not ok or upd <= newton_tol * scale:
                        break
                    for i in range(n):
                        xt[i] += dx[i]
                    prev = upd
                ok = ok and upd <= newton_tol * scale
                # a jump onto a family where Φ ≡ 0 (for the trifocal system: T ≡ 0, both
                # quaternions isotropic) solves every L; Φ cannot collapse in one step
                ok = ok and _norm(phi) >= phi_drop * phi_norm
            if ok:
                for i in range(n):
                    x[i] = xt[i] + dx[i]
                snap_to_chart(x, red, pivot_of, fold_coef, pivots, offset)
                features(kind, E, x, phi)
                phi_norm = _norm(phi)
                s = s1
                steps += 1
                # swap LU buffers: the corrector's LU serves the next predictor
                LUa, LUb = LUb, LUa
                piva, pivb = pivb, piva
                Ls, Ls1 = Ls1, Ls  # L(s1) is L at the new s
                if upd1 > 0.0:
                    fac = 0.9 * (pred_tol * scale / upd1) ** (1.0 / (K + 1))
                    fac = min(2.0, max(0.5, fac))
                else:
                    fac = 2.0
                h = hh * fac
                if _norm(x) > x_max:
                    code = _AT_INFINITY
                break
            rejected += 1
            h = hh * 0.5
            if steps + rejected >= max_steps:
                code = _MAX_STEPS
                break
    info[0] = steps
    info[1] = rejected
    info[2] = s
    info[5] = _norm(x)
    if code >= 0 and code != _SINGULAR_ENDPOINT:
        return code
    # --- endpoint: polish with fresh Jacobians at s = 1, then classify
    _eval_L(C, 1.0, Ls1)
    # at least two Newton updates: a small residual alone does not mean an accurate
    # root (at a double root the residual is the square of the error); linear
    # convergence of the updates (ratio ≈ 1/2) marks a singular endpoint
    res = np.inf
    prev = np.inf
    linear = False
    polish_iters = max(2, int(opts[POLISH_ITERS]))
    for it in range(polish_iters + 1):
        residual_and_jacobian(kind, E, Ls1, x, phi, F, Jx, scratch)
        res = _relative_residual(Ls1, phi, F)
        if (it >= 2 and res <= opts[POLISH_TOL] * 1e-2) or it == polish_iters:
            break
        fold_jacobian(Jx, red, pivot_of, fold_coef, LUb)
        if lu_factor(LUb, pivb) == 0.0:
            linear = True
            break
        for a in range(m):
            rhs[a] = -F[a]
        lu_solve(LUb, pivb, rhs, du)
        unfold_step(du, red, pivot_of, fold_coef, dx)
        upd = _norm(dx)
        xsc = max(1.0, _norm(x))
        linear = it >= 1 and upd > 1e-10 * xsc and upd > 0.2 * prev
        prev = upd
        for i in range(n):
            x[i] += dx[i]
        snap_to_chart(x, red, pivot_of, fold_coef, pivots, offset)
        if upd <= 1e-16 * xsc:
            residual_and_jacobian(kind, E, Ls1, x, phi, F, Jx, scratch)
            res = _relative_residual(Ls1, phi, F)
            break
    fold_jacobian(Jx, red, pivot_of, fold_coef, LUa)
    cond = _condition(LUa, Ls1, phi, _norm(x), LUb, pivb, du, rhs[:d])
    info[3] = res
    info[4] = cond
    info[5] = _norm(x)
    if code == _SINGULAR_ENDPOINT or cond > opts[COND_MAX] or linear:
        return _SINGULAR_ENDPOINT
    if res > opts[POLISH_TOL]:
        return _ACCURACY_LIMIT
    if info[5] > x_max:
        return _AT_INFINITY
    return _SUCCESS


N_INFO = 6


def _workspace_sizes(n, d, m, nf):
    K = MAX_ORDER
    nc = (nf + 3 * m + d + 3 * n + (K + 1) * n + (K + 1) * nf + SERIES_WORK + m * n
          + 2 * d * d + 2 * m * nf + (K + 1) * (MAX_L_DEGREE + 1) * m
          + max(27 * 14 + 200, nf * n + 8))
    return nc, 2 * d


@njit(cache=True, nogil=True)
def _track_range(kind, E, red, pivot_of, fold_coef, pivots, offset, C, X0, opts,
                 start, stop, X, codes, info, ws, wi):
    deadline = opts[_DEADLINE]
    for p in range(start, stop):
        if monotonic() > deadline:
            for r in range(p, stop):
                codes[r] = _NOT_STARTED
                for i in range(X0.shape[1]):
                    X[r, i] = X0[r, i]
            return
        codes[p] = _track_one(kind, E, red, pivot_of, fold_coef, pivots, offset, C, X0[p],
                              opts, X[p], info[p], ws, wi)


# ----------------------------------------------------------------------------------
# Python driver


@dataclass
class TrackResult:
    """Endpoints and diagnostics of a batch of paths (row p ↔ start point p)."""

    x: np.ndarray  # (npaths, n) endpoints (full coordinates)
    codes: np.ndarray  # (npaths,) Code values
    steps: np.ndarray
    rejected: np.ndarray
    s_reached: np.ndarray
    residual: np.ndarray  # relative residual at s = 1 (inf if not reached)
    condition: np.ndarray
    seconds: float
    retried: int = 0  # paths tracked a second time (conservative options)
    rechart: int = 0  # of those, paths rescued in another affine chart

    @property
    def success(self):
        return self.codes == Code.SUCCESS

    def counts(self):
        """{code name: number of paths} for the codes that occurred."""
        names, counts = np.unique(self.codes, return_counts=True)
        return {Code(int(c)).name.lower(): int(k) for c, k in zip(names, counts)}


def default_threads():
    """Threads for tracking: TRIFOCAL_THREADS, else the CPUs this process may use."""
    env = os.environ.get("TRIFOCAL_THREADS")
    if env:
        return max(1, int(env))
    return max(1, len(os.sched_getaffinity(0)))


def track(system, P, Q, X0, options=DEFAULT, threads=1, time_limit=None, deadline=None,
          retry=True):
    """Track every row of X0 (solutions at s = 0) along (P + sQ)·Φ(x) = 0 to s = 1.

    threads > 1 splits the paths into contiguous chunks run in parallel; the result is
    identical for any number of threads. time_limit (seconds) or an absolute deadline
    (time.monotonic()) bound the call: late paths end TIME_LIMIT / NOT_STARTED.
    retry: lost paths are tracked again on the same homotopy (see _retry_failed).
    """
    C = np.stack([np.asarray(P, np.complex128), np.asarray(Q, np.complex128)])
    return track_polynomial(system, C, X0, options, threads, time_limit, deadline, retry)


def track_polynomial(system, C, X0, options=DEFAULT, threads=1, time_limit=None,
                     deadline=None, retry=True):
    """track() for L(s) = Σ_i s^i C[i] (degree ≤ MAX_L_DEGREE): data homotopies."""
    import time

    C = np.ascontiguousarray(C, np.complex128)
    X0 = np.ascontiguousarray(np.atleast_2d(X0), np.complex128)
    npaths, n = X0.shape
    assert n == system.n and C.shape[1:] == (system.d, system.n_features)
    assert 2 <= C.shape[0] <= MAX_L_DEGREE + 1
    if deadline is None:
        deadline = deadline_after(time_limit)
    opts = options.to_array(deadline)
    X = np.empty_like(X0)
    codes = np.full(npaths, Code.NOT_STARTED, np.int64)
    info = np.zeros((npaths, N_INFO))
    info[:, 3] = np.inf
    nc, ni = _workspace_sizes(n, system.d, system.d, system.n_features)
    ch = system.chart
    args = (system.kind, system.exponents, ch.red_index, ch.pivot_of, ch.fold_coef,
            ch.pivots, ch.pivot_offset, C, X0, opts)
    t0 = time.perf_counter()
    threads = max(1, min(int(threads), npaths))
    bounds = np.linspace(0, npaths, threads + 1).astype(int)

    def run(c):
        ws = np.zeros(nc, np.complex128)
        wi = np.zeros(ni, np.int64)
        _track_range(*args, bounds[c], bounds[c + 1], X, codes, info, ws, wi)

    if threads == 1:
        run(0)
    elif npaths:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(run, range(threads)))
    result = TrackResult(X, codes, info[:, 0].astype(int), info[:, 1].astype(int),
                         info[:, 2], info[:, 3], info[:, 4], time.perf_counter() - t0)
    if retry:
        _retry_failed(system, C, X0, result, deadline, threads)
    result.seconds = time.perf_counter() - t0
    return result


# codes worth a second attempt (the path itself is fine, the tracker lost it)
_RETRYABLE = (Code.STEP_SIZE_TOO_SMALL, Code.MAX_STEPS, Code.AT_INFINITY)


def _retry_failed(system, C, X0, result, deadline, threads):
    """Re-track lost paths on the same homotopy (same γ: endpoints keep their starts).

    First with CONSERVATIVE options, then (trifocal) in another affine chart of the
    same projective system, for paths that ran off to the chart's infinity.
    """
    from .system import KIND_TRIFOCAL, alternative_trifocal_system, convert_chart

    bad = np.flatnonzero(np.isin(result.codes, _RETRYABLE))
    if len(bad) == 0:
        return
    r = track_polynomial(system, C, X0[bad], CONSERVATIVE, threads=threads,
                         deadline=deadline, retry=False)
    _merge(result, bad, r, r.x)
    result.retried += len(bad)
    if system.kind != KIND_TRIFOCAL:
        return
    for k in (1, 2):
        bad = np.flatnonzero(np.isin(result.codes, _RETRYABLE))
        if len(bad) == 0:
            return
        alt = alternative_trifocal_system(system, k)
        r = track_polynomial(alt, C, convert_chart(X0[bad], alt), DEFAULT, threads=threads,
                             deadline=deadline, retry=False)
        back = np.where(r.codes[:, None] == Code.SUCCESS, convert_chart(r.x, system), r.x)
        _merge(result, bad, r, back)
        result.rechart += int(np.sum(r.codes == Code.SUCCESS))


def _merge(result, idx, r, x):
    """Take the retry's outcome for paths idx where it did better (success)."""
    for j, p in enumerate(idx):
        if r.codes[j] == Code.SUCCESS or result.codes[p] != Code.SUCCESS:
            result.x[p] = x[j]
            result.codes[p] = r.codes[j]
            result.steps[p] += r.steps[j]
            result.rejected[p] += r.rejected[j]
            result.s_reached[p] = r.s_reached[j]
            result.residual[p] = r.residual[j]
            result.condition[p] = r.condition[j]


def gamma_homotopy(L0, L1, gamma):
    """(P, Q) for L(s) = (1 − s)·γ·L0 + s·L1 (the gamma trick)."""
    L0 = np.asarray(L0, np.complex128)
    L1 = np.asarray(L1, np.complex128)
    return gamma * L0, L1 - gamma * L0


def random_gamma(rng):
    """A random unit complex number (the gamma trick's generic constant)."""
    return np.exp(2j * np.pi * rng.random())


# ----------------------------------------------------------------------------------
# overdetermined refinement (all stacked rows, not only the randomised 11)


@njit(cache=True, nogil=True)
def _refine_kernel(kind, E, red, pivot_of, fold_coef, pivots, offset, Rows, X, iters, res):
    """Gauss–Newton on Rows·Φ(x) = 0 (k ≥ d rows) for each row of X, in place.

    Normal equations JᴴJ δ = −Jᴴ F on the chart; res[p] ← the final relative residual.
    Isolated exact solutions converge quadratically to ~1e-16; near-solutions do not.
    """
    k = Rows.shape[0]
    n = X.shape[1]
    d = red.shape[0]
    nf = Rows.shape[1]
    phi = np.zeros(nf, np.complex128)
    F = np.zeros(k, np.complex128)
    Jx = np.zeros((k, n), np.complex128)
    Ju = np.zeros((k, d), np.complex128)
    N = np.zeros((d, d), np.complex128)
    g = np.zeros(d, np.complex128)
    du = np.zeros(d, np.complex128)
    dx = np.zeros(n, np.complex128)
    piv = np.zeros(d, np.int64)
    work = np.zeros(27 * 14 + 200 + nf * n, np.complex128)
    for p in range(X.shape[0]):
        x = X[p]
        for it in range(iters + 1):
            residual_and_jacobian(kind, E, Rows, x, phi, F, Jx, work)
            res[p] = _relative_residual(Rows, phi, F)
            if it == iters:
                break
            fold_jacobian(Jx, red, pivot_of, fold_coef, Ju)
            for a in range(d):
                v = 0j
                for r in range(k):
                    v += Ju[r, a].conjugate() * F[r]
                g[a] = -v
                for b in range(d):
                    v = 0j
                    for r in range(k):
                        v += Ju[r, a].conjugate() * Ju[r, b]
                    N[a, b] = v
            if lu_factor(N, piv) == 0.0:
                break
            lu_solve(N, piv, g, du)
            unfold_step(du, red, pivot_of, fold_coef, dx)
            for i in range(n):
                x[i] += dx[i]
            snap_to_chart(x, red, pivot_of, fold_coef, pivots, offset)


def refine(system, rows, X, iters=3):
    """Refine points X against all rows (Gauss–Newton); returns (X, relative residual)."""
    X = np.array(np.atleast_2d(X), np.complex128)
    res = np.full(len(X), np.inf)
    ch = system.chart
    if len(X):
        _refine_kernel(system.kind, system.exponents, ch.red_index, ch.pivot_of,
                       ch.fold_coef, ch.pivots, ch.pivot_offset,
                       np.ascontiguousarray(rows, np.complex128), X, iters, res)
    return X, res



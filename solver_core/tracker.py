"""Path tracker for parameter homotopies H(x, s) = L(s)·Φ(x), s: 0 → 1, with
L(s) = P + s·Q (slices) or a polynomial Σ_i s^i C_i of degree ≤ 3 (data homotopies).

The kernel is a loop `while is_tracking(code)` over step attempts, built from stages
that each take arrays (a workspace carved once per thread) and return values or status
codes:
- path_series: third-order Taylor series of the path, from Taylor arithmetic on Φ with
  one LU per step (every order reuses it), and trust_radius: an estimate of the distance
  to the nearest branch point (where paths meet) from the ratios of the coefficients;
- predict: the Taylor polynomial at the trial step;
- correct: Newton updates on one LU; a step is accepted only if the first update is
  small and the next ones contract strongly, which rejects predictions that landed
  near another path;
- step_control: the next step size, from an error target on the first Newton update;
- termination: the one place that decides when and why a path stops;
- polish_endpoint / classify_endpoint: Newton polish at s = 1 to a relative residual
  ≤ polish_tol, a condition number and the final Code.

Budgets (steps, wall-clock deadline) are enforced inside the kernel because a signal
cannot interrupt numba. Paths are independent, so results do not depend on how they
are split across threads; the kernels release the GIL and threads (not OpenMP, which
aborts in forked children such as RQ work-horses) run them in parallel.
"""

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from enum import IntEnum

import numba
import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.core.extending import intrinsic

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
# states of the tracking loop (never returned)
_TRACKING = -1  # still on the way to s = 1
_AT_END = -2  # reached s = 1: polish and classify

# corrector status codes (only CORRECTED accepts the step; the others say why not)
CORRECTED = 0
SINGULAR_JACOBIAN = 1  # the Jacobian at the prediction is (numerically) singular
LARGE_FIRST_UPDATE = 2  # the prediction is too far from the path (possible jump)
NO_CONTRACTION = 3  # a chord update did not contract: not in the quadratic basin
NOT_CONVERGED = 4  # chord_iters updates did not reach newton_tol
FEATURE_COLLAPSE = 5  # Φ dropped below phi_drop × its previous size

PREDICTOR_ORDER = 3  # Taylor order of the predictor (orders 4–6 and Padé saved no steps)

# numerical thresholds (rounding levels and test margins, not tuning knobs)
START_PIVOT_MIN = 1e-14  # LU pivot ratio below this at s = 0: the start is singular
CORRECTOR_PIVOT_MIN = 1e-15  # LU pivot ratio at or below this at a prediction: reject
END_SNAP = 1e-14  # a step ending within this of s = 1 ends at s = 1 exactly
TAYLOR_NOISE = 1e-12  # Taylor coefficients below this × max(1, |x|) are rounding noise
CONTRACTION_FLOOR = 1e-14  # chord updates below this × max(1, |x|) count as contracting
MIN_POLISH_ITERS = 2  # a small residual alone is no accurate root (double roots)
POLISH_MARGIN = 1e-2  # the polish stops early at a residual ≤ polish_tol × this
LINEAR_FLOOR = 1e-10  # polish updates above this × max(1, |x|) and above LINEAR_RATIO
LINEAR_RATIO = 0.2  # × the previous one converge linearly (≈ 1/2): a singular endpoint
UPDATE_FLOOR = 1e-16  # polish update at rounding level × max(1, |x|): converged

# option vector layout (kernels take arrays, not objects)
_FIELDS = (
    "h_init", "h_min", "h_max", "trust_fraction", "predictor_tol", "max_first_update",
    "max_contraction", "newton_tol", "max_steps", "x_max", "cond_max", "polish_tol",
    "polish_iters", "end_zone", "chord_iters", "phi_drop", "step_safety",
    "min_step_factor", "max_step_factor", "reject_factor",
)
(H_INIT, H_MIN, H_MAX, TRUST, PRED_TOL, MAX_UPD1, MAX_CONTR, NEWTON_TOL, MAX_STEPS,
 X_MAX, COND_MAX, POLISH_TOL, POLISH_ITERS, END_ZONE, CHORD_ITERS, PHI_DROP, STEP_SAFETY,
 MIN_STEP_FACTOR, MAX_STEP_FACTOR, REJECT_FACTOR) = range(len(_FIELDS))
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
    chord_iters: int = 3  # chord updates after the first Newton update (same LU)
    # a jump onto a family where Φ ≡ 0 (for the trifocal system: T ≡ 0, both quaternions
    # isotropic) solves every L; Φ cannot collapse in one step: reject if |Φ| falls
    # below this fraction of its value at the previous point
    phi_drop: float = 0.5
    step_safety: float = 0.9  # next h = safety × (predictor_tol / |Δ1|)^(1/4) × h ...
    min_step_factor: float = 0.5  # ... clamped to [min, max] × h
    max_step_factor: float = 2.0
    reject_factor: float = 0.5  # a rejected step retries with h × this

    def __post_init__(self):
        if self.chord_iters < 1:
            raise ValueError("chord_iters must be at least 1")
        if not 0.0 < self.reject_factor < 1.0:
            raise ValueError("reject_factor must be in (0, 1)")
        if not 0.0 < self.min_step_factor <= self.max_step_factor:
            raise ValueError("need 0 < min_step_factor <= max_step_factor")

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
        if not best > 0.0:  # 0, or NaN: singular (a NaN pivot divided by zero below)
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
def solution_condition(Ju, L, phi, xnorm, LU, piv, col, tmp):
    """Condition of the solution: ‖(D⁻¹J)⁻¹‖_∞ / max(1, |x|), D_a = Σ_e |L_ae Φ_e|.

    The relative change of x per relative perturbation of the equations: O(1)..O(1e6)
    at regular solutions, infinite at singular ones (even when d = 1, unlike the plain
    matrix condition number). Ju: the (d, d) Jacobian on the chart (left unchanged),
    L: the (d, nf) linear forms, phi = Φ(x); LU, piv, col, tmp: (d, d), (d,) scratch.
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


@intrinsic
def borrowed(typingctx, arr):
    """arr as a borrowed reference (null meminfo: views and copies of it are not
    reference counted). Only for arrays that outlive the kernel call using it.

    numba increfs and decrefs (atomically) an array at every copy, view and argument
    of an inlined function: for the workspace and inputs of the tracking loop, dozens
    of atomic operations per step attempt (measured: ~9% of the tracking time with the
    inlined stages) and, on arrays that threads share, cache-line traffic between them.
    """
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, value=args[0])
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()

    return arr(arr), codegen


if numba.config.DISABLE_JIT:  # intrinsics do not run as Python (debugging the kernels)
    def borrowed(arr):  # noqa: F811
        return arr


# ----------------------------------------------------------------------------------
# the kernel: stages, inlined into _track_one; they work in its workspace arrays


@njit(cache=True, nogil=True, inline="always")
def is_tracking(code):
    """Whether a path with this loop state goes on (see termination)."""
    return code == _TRACKING


@njit(cache=True, nogil=True, inline="always")
def termination(s, hh, xnorm, steps, rejected, opts):
    """Why the path stops in this state, or _TRACKING: the only place that decides it.

    s, xnorm: the current point; hh: the next step size before clipping at s = 1
    (min(h, trust radius, h_max)); steps, rejected: attempts so far. Called at the start
    and after every step attempt.
    """
    if xnorm > opts[X_MAX]:
        return _AT_INFINITY
    if s >= 1.0:
        return _AT_END
    if steps + rejected >= int(opts[MAX_STEPS]):
        return _MAX_STEPS
    if monotonic() > opts[_DEADLINE]:
        return _TIME_LIMIT
    if hh < opts[H_MIN]:
        # a stall next to s = 1 is a singular endpoint, not a lost path
        return _SINGULAR_ENDPOINT if 1.0 - s < opts[END_ZONE] else _STEP_SIZE_TOO_SMALL
    return _TRACKING


@njit(cache=True, nogil=True, inline="always")
def path_series(kind, E, red, pivot_of, fold_coef, C, Ls, s, x, phi, LU, piv, xs, ser,
                serwork, CS, rhs, tmp, du):
    """xs[k] ← the Taylor coefficients of the path x(s + h) = Σ_k xs[k] h^k, k ≤ ORDER.

    At the point (x, s) with phi = Φ(x), Ls = L(s) and LU/piv the factored Jacobian
    there (one LU serves every order). CS[l, i] = C_i · ser[l]: every Λ_j · ser[l] of
    the recursion is a scalar combination of these (11 matrix-vector products at order
    3, cubic L); ser, serwork, rhs, tmp, du are scratch.
    """
    n = x.shape[0]
    m = C.shape[1]
    D = C.shape[0] - 1  # degree of L(s) = Σ_i s^i C_i
    for i in range(1, D + 1):
        _matvec(C[i], phi, CS[0, i])
    _lam_combine(CS[0], D, s, 1, tmp)
    for a in range(m):
        rhs[a] = -tmp[a]
    lu_solve(LU, piv, rhs, du)
    for i in range(n):
        xs[0, i] = x[i]
    unfold_step(du, red, pivot_of, fold_coef, xs[1])
    for k in range(2, PREDICTOR_ORDER + 1):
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
        lu_solve(LU, piv, rhs, du)
        unfold_step(du, red, pivot_of, fold_coef, xs[k])


@njit(cache=True, nogil=True, inline="always")
def trust_radius(xs, scale, trust):
    """trust × the distance to the nearest singularity of the path (where paths meet),
    from the decay of the Taylor coefficients xs; coefficients at rounding level carry
    no information (a stationary path has only noise there). scale = max(1, |x|)."""
    n1 = _norm(xs[1])
    noise = TAYLOR_NOISE * scale
    rho = np.inf
    for k in range(PREDICTOR_ORDER, 1, -1):
        nk = _norm(xs[k])
        if nk > noise:
            rho = (n1 / nk) ** (1.0 / (k - 1))
            break
    return trust * rho


@njit(cache=True, nogil=True, inline="always")
def clip_to_end(s, hh):
    """(s1, hh) of a trial step of size hh from s, ending at s = 1 exactly near the end."""
    s1 = s + hh
    if s1 > 1.0 - END_SNAP:
        s1 = 1.0
        hh = 1.0 - s
    return s1, hh


@njit(cache=True, nogil=True, inline="always")
def predict(xs, hh, xp):
    """xp ← Σ_k xs[k] hh^k (Horner)."""
    K = xs.shape[0] - 1
    for i in range(xp.shape[0]):
        v = xs[K, i]
        for k in range(K - 1, -1, -1):
            v = xs[k, i] + hh * v
        xp[i] = v


@njit(cache=True, nogil=True, inline="always")
def correct(kind, E, red, pivot_of, fold_coef, L1, xp, scale, phi_norm, opts, phi, F, Jx,
            LU, piv, rhs, du, dx, xt, scratch):
    """Newton from the prediction xp on L1·Φ(x) = 0 (L1 = L(s1)). Returns (status, |Δ1|).

    One Newton update on a fresh LU (LU/piv: the factored Jacobian at xp afterwards),
    then chord updates on the same LU until accurate enough; each must contract strongly
    (quadratic basin), else the prediction may sit near another path. The path only has
    to be followed closely; s = 1 gets a polish. CORRECTED: xt is the corrected point.
    """
    m = F.shape[0]
    n = xp.shape[0]
    residual_and_jacobian(kind, E, L1, xp, phi, F, Jx, scratch)
    fold_jacobian(Jx, red, pivot_of, fold_coef, LU)
    if not lu_factor(LU, piv) > CORRECTOR_PIVOT_MIN:
        return SINGULAR_JACOBIAN, np.inf
    for a in range(m):
        rhs[a] = -F[a]
    lu_solve(LU, piv, rhs, du)
    unfold_step(du, red, pivot_of, fold_coef, dx)
    upd1 = _norm(dx)
    if not upd1 <= opts[MAX_UPD1] * scale:
        return LARGE_FIRST_UPDATE, upd1
    max_contr = opts[MAX_CONTR]
    newton_tol = opts[NEWTON_TOL]
    for i in range(n):
        xt[i] = xp[i] + dx[i]
    prev = upd1
    upd = np.inf
    for _ in range(int(opts[CHORD_ITERS])):
        features(kind, E, xt, phi)
        _matvec(L1, phi, F)
        for a in range(m):
            rhs[a] = -F[a]
        lu_solve(LU, piv, rhs, du)
        unfold_step(du, red, pivot_of, fold_coef, dx)
        upd = _norm(dx)
        if not (upd <= max_contr * prev or upd <= CONTRACTION_FLOOR * scale):
            return NO_CONTRACTION, upd1
        if upd <= newton_tol * scale:
            break
        for i in range(n):
            xt[i] += dx[i]
        prev = upd
    if not upd <= newton_tol * scale:
        return NOT_CONVERGED, upd1
    if not _norm(phi) >= opts[PHI_DROP] * phi_norm:
        return FEATURE_COLLAPSE, upd1
    for i in range(n):
        xt[i] = xt[i] + dx[i]
    return CORRECTED, upd1


@njit(cache=True, nogil=True, inline="always")
def step_control(status, hh, upd1, scale, opts):
    """The next step size after an attempt of size hh: shrink on rejection; after an
    accepted step aim the first Newton update at predictor_tol (it scales as
    h^(ORDER + 1)), within [min_step_factor, max_step_factor] × hh."""
    if status != CORRECTED:
        return hh * opts[REJECT_FACTOR]
    if upd1 > 0.0:
        fac = opts[STEP_SAFETY] * (opts[PRED_TOL] * scale / upd1) ** (
            1.0 / (PREDICTOR_ORDER + 1))
        fac = min(opts[MAX_STEP_FACTOR], max(opts[MIN_STEP_FACTOR], fac))
    else:
        fac = opts[MAX_STEP_FACTOR]
    return hh * fac


@njit(cache=True, nogil=True, inline="always")
def polish_endpoint(kind, E, red, pivot_of, fold_coef, pivots, offset, L1, x, opts, phi,
                    F, Jx, LU, piv, rhs, du, dx, scratch):
    """Newton polish of x on L1·Φ(x) = 0 (L1 = L(1)) with fresh Jacobians, in place.

    Returns (relative residual, linear): at least MIN_POLISH_ITERS updates, since a
    small residual alone does not mean an accurate root (at a double root the residual
    is the square of the error); linear convergence of the updates (ratio ≈ 1/2) marks
    a singular endpoint. Leaves phi = Φ(x) and Jx = the Jacobian at the final x.
    """
    m = F.shape[0]
    n = x.shape[0]
    res = np.inf
    prev = np.inf
    linear = False
    polish_iters = max(MIN_POLISH_ITERS, int(opts[POLISH_ITERS]))
    for it in range(polish_iters + 1):
        residual_and_jacobian(kind, E, L1, x, phi, F, Jx, scratch)
        res = _relative_residual(L1, phi, F)
        if ((it >= MIN_POLISH_ITERS and res <= opts[POLISH_TOL] * POLISH_MARGIN)
                or it == polish_iters):
            break
        fold_jacobian(Jx, red, pivot_of, fold_coef, LU)
        if lu_factor(LU, piv) == 0.0:
            linear = True
            break
        for a in range(m):
            rhs[a] = -F[a]
        lu_solve(LU, piv, rhs, du)
        unfold_step(du, red, pivot_of, fold_coef, dx)
        upd = _norm(dx)
        xsc = max(1.0, _norm(x))
        linear = it >= 1 and upd > LINEAR_FLOOR * xsc and upd > LINEAR_RATIO * prev
        prev = upd
        for i in range(n):
            x[i] += dx[i]
        snap_to_chart(x, red, pivot_of, fold_coef, pivots, offset)
        if upd <= UPDATE_FLOOR * xsc:
            residual_and_jacobian(kind, E, L1, x, phi, F, Jx, scratch)
            res = _relative_residual(L1, phi, F)
            break
    return res, linear


@njit(cache=True, nogil=True, inline="always")
def classify_endpoint(stalled, res, cond, linear, xnorm, opts):
    """The Code of a polished endpoint (stalled: the path stopped next to s = 1)."""
    if stalled or cond > opts[COND_MAX] or linear:
        return _SINGULAR_ENDPOINT
    if res > opts[POLISH_TOL]:
        return _ACCURACY_LIMIT
    if xnorm > opts[X_MAX]:
        return _AT_INFINITY
    return _SUCCESS


@njit(cache=True, nogil=True)
def _track_one(kind, E, red, pivot_of, fold_coef, pivots, offset, C, x0, opts, x, info,
               ws, wi):
    """Track one path from x0 at s = 0 to s = 1. Writes x and info; returns a Code.

    info: [steps, rejected, s_reached, relative_residual, condition, |x|_∞].
    ws/wi: complex/int workspace (see _workspace_sizes).
    """
    n = x0.shape[0]
    d = red.shape[0]
    m, nf = C.shape[1], C.shape[2]
    K = PREDICTOR_ORDER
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
    xs = ws[o : o + (K + 1) * n].reshape((K + 1, n)); o += (K + 1) * n
    ser = ws[o : o + (K + 1) * nf].reshape((K + 1, nf)); o += (K + 1) * nf
    serwork = ws[o : o + SERIES_WORK]; o += SERIES_WORK
    Jx = ws[o : o + m * n].reshape((m, n)); o += m * n
    LUa = ws[o : o + d * d].reshape((d, d)); o += d * d  # Jacobian at the current point
    LUb = ws[o : o + d * d].reshape((d, d)); o += d * d  # ... at a trial point
    Ls = ws[o : o + m * nf].reshape((m, nf)); o += m * nf  # L(s)
    Ls1 = ws[o : o + m * nf].reshape((m, nf)); o += m * nf  # L(s + h) of a trial step
    CS = ws[o : o + K * (MAX_L_DEGREE + 1) * m].reshape((K, MAX_L_DEGREE + 1, m))
    o += K * (MAX_L_DEGREE + 1) * m
    scratch = ws[o:]
    piva = wi[0:d]
    pivb = wi[d : 2 * d]

    h_max = opts[H_MAX]
    trust = opts[TRUST]

    for i in range(n):
        x[i] = x0[i]
    for i in range(info.shape[0]):
        info[i] = 0.0
    s = 0.0
    h = opts[H_INIT]
    _eval_L(C, s, Ls)
    residual_and_jacobian(kind, E, Ls, x, phi, F, Jx, scratch)
    fold_jacobian(Jx, red, pivot_of, fold_coef, LUa)
    if lu_factor(LUa, piva) < START_PIVOT_MIN:
        info[2] = s
        return _SINGULAR_START
    phi_norm = _norm(phi)
    xnorm = _norm(x)
    scale = max(1.0, xnorm)
    steps = 0
    rejected = 0
    path_series(kind, E, red, pivot_of, fold_coef, C, Ls, s, x, phi, LUa, piva, xs, ser,
                serwork, CS, rhs, tmp, du)
    h_trust = trust_radius(xs, scale, trust)
    hh = min(h, h_trust, h_max)
    code = termination(s, hh, xnorm, steps, rejected, opts)
    while is_tracking(code):
        s1, hh = clip_to_end(s, hh)
        predict(xs, hh, xp)
        _eval_L(C, s1, Ls1)
        status, upd1 = correct(kind, E, red, pivot_of, fold_coef, Ls1, xp, scale, phi_norm,
                               opts, phi, F, Jx, LUb, pivb, rhs, du, dx, xt, scratch)
        h = step_control(status, hh, upd1, scale, opts)
        if status == CORRECTED:
            for i in range(n):
                x[i] = xt[i]
            snap_to_chart(x, red, pivot_of, fold_coef, pivots, offset)
            features(kind, E, x, phi)
            phi_norm = _norm(phi)
            xnorm = _norm(x)
            scale = max(1.0, xnorm)
            s = s1
            steps += 1
            # swap buffers: the corrector's LU serves the next predictor, L(s1) is L(s)
            LUa, LUb = LUb, LUa
            piva, pivb = pivb, piva
            Ls, Ls1 = Ls1, Ls
            if s < 1.0:
                path_series(kind, E, red, pivot_of, fold_coef, C, Ls, s, x, phi, LUa, piva,
                            xs, ser, serwork, CS, rhs, tmp, du)
                h_trust = trust_radius(xs, scale, trust)
        else:
            rejected += 1
        hh = min(h, h_trust, h_max)
        code = termination(s, hh, xnorm, steps, rejected, opts)
    info[0] = steps
    info[1] = rejected
    info[2] = s
    info[5] = xnorm
    if code != _AT_END and code != _SINGULAR_ENDPOINT:
        return code
    # endpoint: polish with fresh Jacobians at s = 1, then classify
    _eval_L(C, 1.0, Ls1)
    res, linear = polish_endpoint(kind, E, red, pivot_of, fold_coef, pivots, offset, Ls1,
                                  x, opts, phi, F, Jx, LUb, pivb, rhs, du, dx, scratch)
    fold_jacobian(Jx, red, pivot_of, fold_coef, LUa)
    xnorm = _norm(x)
    cond = solution_condition(LUa, Ls1, phi, xnorm, LUb, pivb, du, rhs[:d])
    info[3] = res
    info[4] = cond
    info[5] = xnorm
    return classify_endpoint(code == _SINGULAR_ENDPOINT, res, cond, linear, xnorm, opts)


N_INFO = 6


def _workspace_sizes(n, d, m, nf):
    K = PREDICTOR_ORDER
    nc = (nf + 3 * m + d + 3 * n + (K + 1) * n + (K + 1) * nf + SERIES_WORK + m * n
          + 2 * d * d + 2 * m * nf + K * (MAX_L_DEGREE + 1) * m
          + max(27 * 14 + 200, nf * n + 8))
    return nc, 2 * d


@njit(cache=True, nogil=True)
def _track_range(kind, E, red, pivot_of, fold_coef, pivots, offset, C, X0, opts,
                 start, stop, X, codes, info, ws, wi):
    # every array here outlives this call (the Python caller holds them)
    (E, red, pivot_of, fold_coef, pivots, offset, C, X0, opts, X, info, ws, wi) = (
        borrowed(E), borrowed(red), borrowed(pivot_of), borrowed(fold_coef),
        borrowed(pivots), borrowed(offset), borrowed(C), borrowed(X0), borrowed(opts),
        borrowed(X), borrowed(info), borrowed(ws), borrowed(wi))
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


def track(system, P, Q, X0, options=DEFAULT, threads=1, time_limit=None, deadline=None,
          retry=True, progress=None):
    """Track every row of X0 (solutions at s = 0) along (P + sQ)·Φ(x) = 0 to s = 1.

    threads > 1 splits the paths into contiguous chunks run in parallel; the result is
    identical for any number of threads. time_limit (seconds) or an absolute deadline
    (time.monotonic()) bound the call: late paths end TIME_LIMIT / NOT_STARTED.
    retry: lost paths are tracked again on the same homotopy (see _retry_failed).
    progress: called with the number of paths just finished, after every PROGRESS_CHUNK
    paths of a thread (from that thread; retries are not counted).
    """
    C = np.stack([np.asarray(P, np.complex128), np.asarray(Q, np.complex128)])
    return track_polynomial(system, C, X0, options, threads, time_limit, deadline, retry,
                            progress)


# paths per kernel call when progress is reported (a call costs ~µs; a path ~0.1-1 ms)
PROGRESS_CHUNK = 128


def track_polynomial(system, C, X0, options=DEFAULT, threads=1, time_limit=None,
                     deadline=None, retry=True, progress=None):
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
        if progress is None:
            _track_range(*args, bounds[c], bounds[c + 1], X, codes, info, ws, wi)
            return
        for a in range(bounds[c], bounds[c + 1], PROGRESS_CHUNK):
            b = min(a + PROGRESS_CHUNK, bounds[c + 1])
            _track_range(*args, a, b, X, codes, info, ws, wi)
            progress(b - a)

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

    First with CONSERVATIVE options, then with DEFAULT in each of the system's
    alternative charts (System.alternative_charts: the trifocal system has two), for
    paths that ran off to the chart's infinity.
    """
    bad = np.flatnonzero(np.isin(result.codes, _RETRYABLE))
    if len(bad) == 0:
        return
    r = track_polynomial(system, C, X0[bad], CONSERVATIVE, threads=threads,
                         deadline=deadline, retry=False)
    _merge(result, bad, r, r.x)
    result.retried += len(bad)
    if not np.any(np.isin(result.codes, _RETRYABLE)):
        return
    for alt in system.alternative_charts():
        bad = np.flatnonzero(np.isin(result.codes, _RETRYABLE))
        if len(bad) == 0:
            return
        r = track_polynomial(alt, C, system.convert_points(X0[bad], alt), DEFAULT,
                             threads=threads, deadline=deadline, retry=False)
        back = np.where(r.codes[:, None] == Code.SUCCESS, alt.convert_points(r.x, system),
                        r.x)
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


# _refine_kernel stops a point once a step has left its relative residual at most
# REFINE_DONE, or (from the second step) above REFINE_STALL × the one before: Gauss–Newton
# stalled at rounding. Measured on closed-form and tracked endpoints of 1PPP+4PPL and
# 3PPP+1PPL: after one step 76-84 % were ≤ 1e-15 (median 5e-16), and steps 2-4 moved
# the residual only within rounding. Stored start points (rounded) gain little from
# their first step and reach ~1e-15 in the second.
REFINE_DONE = 1e-15
REFINE_STALL = 0.5


@njit(cache=True, nogil=True)
def _refine_kernel(kind, E, red, pivot_of, fold_coef, pivots, offset, Rows, X, iters, res):
    """Gauss–Newton on Rows·Φ(x) = 0 (k ≥ d rows) for each row of X, in place.

    Normal equations JᴴJ δ = −Jᴴ F on the chart; res[p] ← the final relative residual.
    Isolated exact solutions converge quadratically to ~1e-16; near-solutions do not.
    At most iters steps; fewer once converged (REFINE_DONE, REFINE_STALL).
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
        prev = np.inf
        for it in range(iters + 1):
            residual_and_jacobian(kind, E, Rows, x, phi, F, Jx, work)
            r = _relative_residual(Rows, phi, F)
            res[p] = r
            # converged: at rounding after a step (REFINE_DONE), or no longer contracting
            # after two (the first step from a point off its chart can gain little)
            if it == iters or (it >= 1 and r <= REFINE_DONE) or (
                    it >= 2 and r > REFINE_STALL * prev):
                break
            prev = r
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



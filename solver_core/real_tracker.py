"""Real path tracker of the anchor solvers: one path, float64, along the straight-line
data homotopy from an anchor instance (data a, a known real solution) to the user's
instance (data b), with no γ (Hruby, Duff, Leykin, Pajdla, CVPR 2022).

Every data vector moves as v(s) = (1 − s)·a + s·b; the Prop. 13 rows are trilinear in
the three views, so L(s) = randomiser · rows(v(s)) is a cubic Σ s^k C_k whose
coefficients data_polynomial builds from a and b. The randomiser is real, the anchor's
solution is real and the patches are real, so a regular path stays real: float64 is
exact arithmetic for it, at a fraction of the complex kernel's cost (bench/anchor.py
measures the ratio).

Patches are per anchor: α = q2/|q2|², β = q3/|q3|², γ = t/|t|² of the anchor's own
solution (normalised to |q| = |t| = 1), so α·q2 = 1 holds at the start and stays
finite for every rotation within 180° (in quaternion angle) of the anchor's and every
translation not orthogonal to it: the real physical solutions near the anchor.

Stages, as in solver_core.tracker: evaluate (H, H_x, H_s), predict (Euler for the first
step, then cubic Hermite extrapolation from the last two points: no extra Jacobian),
correct (Newton; a step is accepted only if the first update is small and the next ones
contract), step_control, and termination deciding in one place why a path stops, with
tracker.Code's codes. A failing path (a fold where two real solutions meet, a jump)
stops early: short budgets are the point, another anchor is cheaper than a long path.
"""

from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from .system import rotation_into, rotation_partials
from .tracker import Code, lu_factor, lu_solve

CODE_SUCCESS = int(Code.SUCCESS)
CODE_AT_INFINITY = int(Code.AT_INFINITY)
CODE_STEP_SIZE_TOO_SMALL = int(Code.STEP_SIZE_TOO_SMALL)
CODE_MAX_STEPS = int(Code.MAX_STEPS)
CODE_ACCURACY_LIMIT = int(Code.ACCURACY_LIMIT)
CODE_SINGULAR_START = int(Code.SINGULAR_START)
CODE_TRACKING = -1

# codes of the endpoint checks of solve_samples (after a SUCCESS path)
CHECK_OK = 0
CHECK_ROWS = 1  # the stacked (unrandomised) rows do not vanish: not a solution
CHECK_CHEIRALITY = 2  # some triangulated point is behind a camera for both signs of t

KIND_CODES = {"PPP": 0, "PPL": 1, "PLP": 2, "LLL": 3, "PLL": 4}
ROWS_OF_CODE = np.array([9, 3, 3, 3, 1], np.int64)

N = 14  # unknowns (q2, q3, t2, t3)
D = 11  # unknowns on the chart
NF = 27  # entries of T

START_PIVOT_MIN = 1e-12  # LU pivot ratio at s = 0 below this: the anchor start is singular
PIVOT_MIN = 1e-14  # ... at a trial point: reject the step
# the leap's corrector: a prediction leap_h ahead along a secant is off by ~leap_h²
LEAP_MAX_FIRST_UPDATE = 0.3
LEAP_MAX_CONTRACTION = 0.5
LEAP_ITERS = 8


@dataclass(frozen=True)
class RealTrackerOptions:
    """Parameters of the real tracker (one path per anchor, short budgets)."""

    h_init: float = 0.2  # the first step (an anchor is chosen to be near)
    h_min: float = 1e-3  # a step below this: give up the path (a fold)
    max_steps: int = 40  # accepted + rejected steps
    predictor_tol: float = 2e-3  # target size of the first Newton update (relative)
    max_first_update: float = 5e-2  # larger first update: reject (possible jump)
    max_contraction: float = 0.2  # |Δ2|/|Δ1| above this: not in the quadratic basin
    newton_tol: float = 1e-7  # accept a step when the last update is below this
    corrector_iters: int = 3
    x_max: float = 1e6  # |x| beyond this: the path left the chart (AT_INFINITY)
    polish_iters: int = 3
    polish_tol: float = 1e-12  # relative residual the endpoint must reach
    max_step_factor: float = 3.0
    min_step_factor: float = 0.3
    reject_factor: float = 0.5
    # a step size below h_min is where the genuine path meets another solution branch:
    # a fold (the real solution ends) or a crossing with a branch that is a solution
    # of the tracked rows only (it goes on). A leap predicts leap_h ahead along the
    # secant from a point about leap_h behind, corrects, and goes on only if every
    # stacked row vanishes there (relative residual ≤ genuine_tol): on the genuine path
    max_leaps: int = 2
    leap_h: float = 0.02
    genuine_tol: float = 1e-9
    loose: int = 0  # 1: the drivers track with track_real_loose
    # the loose trackers' predictor: "rk4" (the reference's), "midpoint" (2 tangents) or
    # "euler" (1 tangent). Their corrector accepts updates up to newton_tol = 4e-2·|x|, so
    # the predictor's order buys little: see the measurements at LOOSE_REAL and
    # depth_tracker.LOOSE
    predictor: str = "rk4"
    # 1: the pose tracker's loose loop (pose_tracker._loose_segment, Euler only) takes
    # the next step's tangent from the accepted corrector's last Jacobian and ∂/∂s
    # (evaluated and factored there already): one evaluation and factorisation fewer per
    # step, the tangent taken within newton_tol of the new point. The depth and tensor
    # trackers do not read it (their block solve factors and solves in one pass)
    reuse_jacobian: int = 0

    def vector(self):
        """The options as the kernels read them (a new array each call)."""
        return _options_vector(self).copy()


@lru_cache(maxsize=64)
def _options_vector(o):
    """RealTrackerOptions.vector's array, built once per options value (asdict cost
    0.14 ms, a twentieth of one anchor-method solve())."""
    d = asdict(o)
    if d["predictor"] not in PREDICTORS:
        raise ValueError(f"predictor: {d['predictor']!r}; expected one of "
                         f"{', '.join(PREDICTORS)}")
    d["predictor"] = PREDICTORS[d["predictor"]]
    return np.array(list(d.values()), np.float64)


# the loose trackers' predictors: tangent evaluations per step 4, 2, 1
PREDICTOR_RK4, PREDICTOR_MIDPOINT, PREDICTOR_EULER = 0, 1, 2
PREDICTORS = {"rk4": PREDICTOR_RK4, "midpoint": PREDICTOR_MIDPOINT, "euler": PREDICTOR_EULER}


@njit(cache=True, nogil=True, inline="always")
def axpy(out, x, a, k):
    """out = x + a·k (a predictor's stage point), in place; out's length decides."""
    for i in range(out.shape[0]):
        out[i] = x[i] + a * k[i]


DEFAULT_REAL = RealTrackerOptions()
(H_INIT, H_MIN, MAX_STEPS, PRED_TOL, MAX_UPD1, MAX_CONTR, NEWTON_TOL, CORR_ITERS, X_MAX,
 POLISH_ITERS, POLISH_TOL, MAX_FACTOR, MIN_FACTOR, REJECT_FACTOR, MAX_LEAPS, LEAP_H,
 GENUINE_TOL, LOOSE_MODE, PREDICTOR, REUSE_JACOBIAN) = range(20)


# ----------------------------------------------------------------------------------
# rows and the data polynomial


@njit(cache=True, nogil=True, inline="always")
def _cross(v, X):
    X[0, 0] = 0.0; X[0, 1] = -v[2]; X[0, 2] = v[1]  # noqa: E702
    X[1, 0] = v[2]; X[1, 1] = 0.0; X[1, 2] = -v[0]  # noqa: E702
    X[2, 0] = -v[1]; X[2, 1] = v[0]; X[2, 2] = 0.0  # noqa: E702


@njit(cache=True, nogil=True)
def add_rows(kind, u, v, w, out, r0, Xa, Xb):
    """out[r0 : r0 + rows] += the Prop. 13 rows of one correspondence (geometry.
    constraint_rows, the same index conventions). Xa, Xb: 3×3 scratch."""
    if kind == 0:  # PPP: [v]x T(u,-,-) [w]x, row 3a+b
        _cross(v, Xa)
        _cross(w, Xb)
        for a in range(3):
            for b in range(3):
                r = r0 + 3 * a + b
                for i in range(3):
                    for j in range(3):
                        f = u[i] * Xa[a, j]
                        for k in range(3):
                            out[r, 9 * i + 3 * j + k] += f * Xb[k, b]
    elif kind == 1:  # PPL: [v]x T(u,-,w)
        _cross(v, Xa)
        for a in range(3):
            for i in range(3):
                for j in range(3):
                    f = u[i] * Xa[a, j]
                    for k in range(3):
                        out[r0 + a, 9 * i + 3 * j + k] += f * w[k]
    elif kind == 2:  # PLP: [w]x T(u,v,-)
        _cross(w, Xa)
        for a in range(3):
            for i in range(3):
                for j in range(3):
                    f = u[i] * v[j]
                    for k in range(3):
                        out[r0 + a, 9 * i + 3 * j + k] += f * Xa[a, k]
    elif kind == 3:  # LLL: [u]x T(-,v,w)
        _cross(u, Xa)
        for a in range(3):
            for i in range(3):
                for j in range(3):
                    f = Xa[a, i] * v[j]
                    for k in range(3):
                        out[r0 + a, 9 * i + 3 * j + k] += f * w[k]
    else:  # PLL: T(u,v,w)
        for i in range(3):
            for j in range(3):
                f = u[i] * v[j]
                for k in range(3):
                    out[r0, 9 * i + 3 * j + k] += f * w[k]


@njit(cache=True, nogil=True)
def stacked_rows_into(kinds, data, out):
    """out (k, 27) ← all rows of the correspondences (canonical order)."""
    out[:] = 0.0
    Xa = np.empty((3, 3))
    Xb = np.empty((3, 3))
    r = 0
    for c in range(kinds.shape[0]):
        add_rows(kinds[c], data[c, 0], data[c, 1], data[c, 2], out, r, Xa, Xb)
        r += ROWS_OF_CODE[kinds[c]]


@njit(cache=True, nogil=True)
def data_polynomial(R, kinds, a, b, rows_poly, C):
    """C (4, 11, 27) of L(s) = R · rows((1 − s)·a + s·b) = Σ s^k C_k.

    rows are trilinear: with v = a + s·d (d = b − a) the coefficient of s^k sums the
    rows with d in k of the three slots. rows_poly: (4, k, 27) scratch.
    """
    rows_poly[:] = 0.0
    Xa = np.empty((3, 3))
    Xb = np.empty((3, 3))
    d = np.empty((3, 3))
    slot = np.empty((3, 3))
    r = 0
    for c in range(kinds.shape[0]):
        for v in range(3):
            for i in range(3):
                d[v, i] = b[c, v, i] - a[c, v, i]
        for S in range(8):  # subset of the slots that carry d
            k = 0
            for v in range(3):
                if (S >> v) & 1:
                    k += 1
                    for i in range(3):
                        slot[v, i] = d[v, i]
                else:
                    for i in range(3):
                        slot[v, i] = a[c, v, i]
            add_rows(kinds[c], slot[0], slot[1], slot[2], rows_poly[k], r, Xa, Xb)
        r += ROWS_OF_CODE[kinds[c]]
    for k in range(4):
        C[k] = np.dot(R, rows_poly[k])


# ----------------------------------------------------------------------------------
# evaluation: H, H_x (on the chart) and H_s


@njit(cache=True, nogil=True)
def tensor_of(x, phi, R2, R3):
    """phi ← vec(T(x)), T[i,j,k] = R2[j,i] t3[k] − t2[j] R3[k,i] (unnormalised R)."""
    rotation_into(x[0], x[1], x[2], x[3], R2)
    rotation_into(x[4], x[5], x[6], x[7], R3)
    for i in range(3):
        for j in range(3):
            for k in range(3):
                phi[9 * i + 3 * j + k] = R2[j, i] * x[11 + k] - x[8 + j] * R3[k, i]


@njit(cache=True, nogil=True, inline="always")
def form_L(C, s, Ls):
    """Ls ← L(s) = Σ_k s^k C_k."""
    s2 = s * s
    s3 = s2 * s
    for a in range(C.shape[1]):
        for e in range(NF):
            Ls[a, e] = C[0, a, e] + s * C[1, a, e] + s2 * C[2, a, e] + s3 * C[3, a, e]


@njit(cache=True, nogil=True, inline="always")
def form_Hs(C, s, phi, Hs):
    """Hs ← H_s = L'(s)·Φ."""
    for a in range(C.shape[1]):
        hs = 0.0
        for e in range(NF):
            hs += (C[1, a, e] + 2.0 * s * C[2, a, e] + 3.0 * s * s * C[3, a, e]) * phi[e]
        Hs[a] = hs


@njit(cache=True, nogil=True, inline="always")
def residual(Ls, x, phi, F, sc):
    """F ← L·Φ(x) (phi ← Φ(x)): the chord iterations' evaluation."""
    tensor_of(x, phi, sc[0:9].reshape((3, 3)), sc[9:18].reshape((3, 3)))
    for a in range(Ls.shape[0]):
        f = 0.0
        for e in range(NF):
            f += Ls[a, e] * phi[e]
        F[a] = f


@njit(cache=True, nogil=True)
def evaluate(Ls, x, chart, phi, F, Jx, Ju, sc):
    """F ← H(x, s) = L(s)·Φ(x) for Ls = L(s), Ju ← H_x on the chart (m × 11).

    chart: (3, 11) rows red_index, pivot_of, fold_coef (as system.Chart). sc: scratch.
    The Jacobian uses the bilinear structure of T, as system.residual_and_jacobian.
    """
    M = Ls.shape[0]
    R2 = sc[0:9].reshape((3, 3))
    R3 = sc[9:18].reshape((3, 3))
    dR2 = sc[18:54].reshape((4, 3, 3))
    dR3 = sc[54:90].reshape((4, 3, 3))
    M3 = sc[90:99].reshape((3, 3))
    M2 = sc[99:108].reshape((3, 3))
    tensor_of(x, phi, R2, R3)
    rotation_partials(x[0], x[1], x[2], x[3], dR2)
    rotation_partials(x[4], x[5], x[6], x[7], dR3)
    for a in range(M):
        for i in range(3):
            for j in range(3):
                M3[i, j] = 0.0
                M2[i, j] = 0.0
        for k in range(3):
            Jx[a, 11 + k] = 0.0
            Jx[a, 8 + k] = 0.0
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    l = Ls[a, 9 * i + 3 * j + k]
                    M3[i, j] += l * x[11 + k]
                    M2[i, k] += l * x[8 + j]
                    Jx[a, 11 + k] += l * R2[j, i]
                    Jx[a, 8 + j] -= l * R3[k, i]
        f = 0.0
        for k in range(3):
            f += Jx[a, 11 + k] * x[11 + k] + Jx[a, 8 + k] * x[8 + k]
        F[a] = f  # T is linear in (t2, t3) jointly
        for p in range(4):
            g2 = 0.0
            g3 = 0.0
            for i in range(3):
                for j in range(3):
                    g2 += M3[i, j] * dR2[p, j, i]
                    g3 += M2[i, j] * dR3[p, j, i]
            Jx[a, p] = g2
            Jx[a, 4 + p] = -g3
    for c in range(D):
        v = int(chart[0, c])
        p = int(chart[1, c])
        if p >= 0:
            fc = chart[2, c]
            for a in range(M):
                Ju[a, c] = Jx[a, v] + fc * Jx[a, p]
        else:
            for a in range(M):
                Ju[a, c] = Jx[a, v]


@njit(cache=True, nogil=True)
def qr_factor(A, tau):
    """In-place Householder QR of A (m × d, m ≥ d): R above the diagonal, the
    reflectors below, their scales in tau. Returns min|r_ii| / max|r_ii| (0: rank
    deficient)."""
    m, d = A.shape
    rmin = np.inf
    rmax = 0.0
    for k in range(d):
        nrm = 0.0
        for i in range(k, m):
            nrm += A[i, k] * A[i, k]
        nrm = np.sqrt(nrm)
        if nrm == 0.0:
            tau[k] = 0.0
            return 0.0
        alpha = -nrm if A[k, k] > 0 else nrm
        v0 = A[k, k] - alpha
        # v = (1, A[k+1:, k] / v0), tau = −v0 / alpha
        for i in range(k + 1, m):
            A[i, k] /= v0
        tau[k] = -v0 / alpha
        A[k, k] = alpha
        for c in range(k + 1, d):
            dot = A[k, c]
            for i in range(k + 1, m):
                dot += A[i, k] * A[i, c]
            dot *= tau[k]
            A[k, c] -= dot
            for i in range(k + 1, m):
                A[i, c] -= dot * A[i, k]
        rmin = min(rmin, abs(alpha))
        rmax = max(rmax, abs(alpha))
    return rmin / rmax


@njit(cache=True, nogil=True)
def qr_solve_neg(A, tau, b, work, out):
    """out ← −argmin_u |A u − b|... that is the least-squares u with A u ≈ −b, for a
    qr_factor()ed A (for m = d: −A⁻¹ b). work: m scratch."""
    m, d = A.shape
    for i in range(m):
        work[i] = -b[i]
    for k in range(d):
        dot = work[k]
        for i in range(k + 1, m):
            dot += A[i, k] * work[i]
        dot *= tau[k]
        work[k] -= dot
        for i in range(k + 1, m):
            work[i] -= dot * A[i, k]
    for i in range(d - 1, -1, -1):
        v = work[i]
        for j in range(i + 1, d):
            v -= A[i, j] * out[j]
        out[i] = v / A[i, i]


@njit(cache=True, nogil=True)
def lu_solve_neg(A, piv, b, out):
    """out ← −A⁻¹ b for a lu_factor()ed A (tracker's LU, which numba also compiles for
    float64 arrays)."""
    lu_solve(A, piv, b, out)
    for i in range(out.shape[0]):
        out[i] = -out[i]


@njit(cache=True, nogil=True, inline="always")
def factor(Ju, tau, piv):
    """Factor the chart Jacobian: LU when square, Householder QR (least squares) when
    there are more rows. Returns the pivot ratio (0: singular)."""
    if Ju.shape[0] == Ju.shape[1]:
        return lu_factor(Ju, piv)
    return qr_factor(Ju, tau)


@njit(cache=True, nogil=True, inline="always")
def solve_neg(Ju, tau, piv, b, qw, out):
    """out ← −J⁺ b for a factor()ed Ju."""
    if Ju.shape[0] == Ju.shape[1]:
        lu_solve_neg(Ju, piv, b, out)
    else:
        qr_solve_neg(Ju, tau, b, qw, out)


@njit(cache=True, nogil=True, inline="always")
def _unfold(du, chart, dx):
    """dx ← the full-coordinate step of a chart step du (stays on the patches)."""
    for i in range(N):
        dx[i] = 0.0
    for c in range(D):
        dx[int(chart[0, c])] += du[c]
        p = int(chart[1, c])
        if p >= 0:
            dx[p] += chart[2, c] * du[c]


@njit(cache=True, nogil=True, inline="always")
def _inf_norm(v):
    r = 0.0
    for i in range(v.shape[0]):
        r = max(r, abs(v[i]))
    return r


@njit(cache=True, nogil=True, inline="always")
def _relative_residual(Ls, phi, F):
    """max_a |F_a| / max_a Σ_e |L_ae Φ_e|: a backward error, independent of scaling
    (relative to the largest row: a row that vanishes identically, as rows of a point
    on the normalised optical axis do, would make a per-row ratio rounding noise)."""
    r = 0.0
    den = 0.0
    for a in range(Ls.shape[0]):
        d = 0.0
        for e in range(NF):
            d += abs(Ls[a, e] * phi[e])
        den = max(den, d)
        r = max(r, abs(F[a]))
    return r / den if den > 0.0 else np.inf


# ----------------------------------------------------------------------------------
# stages


@njit(cache=True, nogil=True, inline="always")
def predict(s, x, v, s_prev, x_prev, v_prev, have_prev, h, xp):
    """Euler on the first step, then the cubic Hermite through the last two points and
    tangents, extrapolated to s + h (error O(h⁴), no extra Jacobian)."""
    if not have_prev:
        for i in range(N):
            xp[i] = x[i] + h * v[i]
        return
    delta = s - s_prev
    tau = 1.0 + h / delta
    t2 = tau * tau
    t3 = t2 * tau
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + tau
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    for i in range(N):
        xp[i] = h00 * x_prev[i] + h10 * delta * v_prev[i] + h01 * x[i] + h11 * delta * v[i]


@njit(cache=True, nogil=True, inline="always")
def correct(C, s1, xp, chart, opts, Ls, phi, F, Hs, Jx, Ju, tau, piv, qw, du, dx, v, sc):
    """Newton at s1 from xp (in place), a fresh Jacobian per update (chord updates on
    the prediction's Jacobian contract too slowly on these systems: condition numbers
    of 1e4–1e5 were measured). Returns (accepted, first update); on acceptance v holds
    the tangent dx/ds at the corrected point (from the last Jacobian)."""
    scale = max(1.0, _inf_norm(xp))
    form_L(C, s1, Ls)
    upd1 = 0.0
    prev = 0.0
    for it in range(int(opts[CORR_ITERS])):
        evaluate(Ls, xp, chart, phi, F, Jx, Ju, sc)
        if factor(Ju, tau, piv) < PIVOT_MIN:
            return False, np.inf
        solve_neg(Ju, tau, piv, F, qw, du)
        _unfold(du, chart, dx)
        upd = _inf_norm(dx) / scale
        for i in range(N):
            xp[i] += dx[i]
        if it == 0:
            upd1 = upd
            if upd > opts[MAX_UPD1]:
                return False, upd1
        elif upd > opts[MAX_CONTR] * prev and upd > 1e-14:
            return False, upd1
        if upd < opts[NEWTON_TOL]:
            form_Hs(C, s1, phi, Hs)  # phi is Φ one (tiny) update before xp
            solve_neg(Ju, tau, piv, Hs, qw, du)
            _unfold(du, chart, v)
            return True, upd1
        prev = upd
    return False, upd1


@njit(cache=True, nogil=True, inline="always")
def step_control(accepted, h, upd1, opts):
    """Next step: from the first Newton update against predictor_tol (a fourth-order
    predictor: h ∝ error^(1/4)), clamped; a rejection shrinks h."""
    if not accepted:
        return h * opts[REJECT_FACTOR]
    f = 0.9 * (opts[PRED_TOL] / max(upd1, 1e-16)) ** 0.25
    return h * min(opts[MAX_FACTOR], max(opts[MIN_FACTOR], f))


@njit(cache=True, nogil=True, inline="always")
def termination(s, h, xnorm, steps, opts):
    """The one place that decides why a path stops (or CODE_TRACKING)."""
    if s >= 1.0:
        return CODE_SUCCESS
    if xnorm > opts[X_MAX]:
        return CODE_AT_INFINITY
    if steps >= opts[MAX_STEPS]:
        return CODE_MAX_STEPS
    if h < opts[H_MIN]:
        return CODE_STEP_SIZE_TOO_SMALL
    return CODE_TRACKING


@njit(cache=True, nogil=True)
def genuine_residual(rows_poly, s, phi):
    """Relative residual of every stacked row at the data of s (rows_poly: the rows'
    coefficients in s, data_polynomial's scratch) for vec(T) = phi."""
    r = 0.0
    den = 0.0
    for a in range(rows_poly.shape[1]):
        f = 0.0
        d = 0.0
        for e in range(NF):
            c = rows_poly[0, a, e] + s * (rows_poly[1, a, e] + s * (rows_poly[2, a, e]
                                                                   + s * rows_poly[3, a, e]))
            f += c * phi[e]
            d += abs(c * phi[e])
        r = max(r, abs(f))
        den = max(den, d)
    return r / den if den > 0.0 else np.inf


@njit(cache=True, nogil=True)
def leap(C, rows_poly, s, s_far, x, x_far, chart, opts, Ls, phi, F, Hs, Jx, Ju, tau, piv,
         qw, du, dx, xp, vt, sc):
    """Past a stall at s: xp ← the secant prediction leap_h ahead, corrected with a
    wider basin; True if it converged onto the genuine path (every stacked row
    vanishes), with vt its tangent."""
    hl = min(opts[LEAP_H], 1.0 - s)
    f = hl / (s - s_far)
    for i in range(N):
        xp[i] = x[i] + f * (x[i] - x_far[i])
    wide = opts.copy()
    wide[MAX_UPD1] = LEAP_MAX_FIRST_UPDATE
    wide[MAX_CONTR] = LEAP_MAX_CONTRACTION
    wide[CORR_ITERS] = LEAP_ITERS
    ok, _ = correct(C, s + hl, xp, chart, wide, Ls, phi, F, Hs, Jx, Ju, tau, piv, qw, du,
                    dx, vt, sc)
    if not ok:
        return False
    tensor_of(xp, phi, sc[0:9].reshape((3, 3)), sc[9:18].reshape((3, 3)))
    return genuine_residual(rows_poly, s + hl, phi) <= opts[GENUINE_TOL]


@njit(cache=True, nogil=True)
def track_real(C, rows_poly, x0, chart, opts, x, info, wf, wi):
    """Track one real path from x0 at s = 0 to s = 1; x ← the polished endpoint.

    Returns a Code. info: [steps, rejected, s reached, relative residual, leaps].
    rows_poly: the stacked rows' coefficients in s (for the leaps' genuineness test).
    C: (4, m, 27) with m ≥ 11 rows: m > 11 is solved in the least-squares sense
    (Gauss–Newton), exact along the path, where every row vanishes.
    wf: float workspace (≥ work_size(m)), wi: int workspace (≥ 11).
    """
    M = C.shape[1]
    o = 0
    Ls = wf[o:o + M * NF].reshape((M, NF)); o += M * NF  # noqa: E702
    Jx = wf[o:o + M * N].reshape((M, N)); o += M * N  # noqa: E702
    Ju = wf[o:o + M * D].reshape((M, D)); o += M * D  # noqa: E702
    tau = wf[o:o + D]; o += D  # noqa: E702
    qw = wf[o:o + M]; o += M  # noqa: E702
    piv = wi[0:D]
    phi = wf[o:o + NF]; o += NF  # noqa: E702
    F = wf[o:o + M]; o += M  # noqa: E702
    Hs = wf[o:o + M]; o += M  # noqa: E702
    du = wf[o:o + D]; o += D  # noqa: E702
    dx = wf[o:o + N]; o += N  # noqa: E702
    v = wf[o:o + N]; o += N  # noqa: E702
    v_prev = wf[o:o + N]; o += N  # noqa: E702
    x_prev = wf[o:o + N]; o += N  # noqa: E702
    xp = wf[o:o + N]; o += N  # noqa: E702
    vt = wf[o:o + N]; o += N  # noqa: E702
    x_far = wf[o:o + N]; o += N  # noqa: E702
    sc = wf[o:o + 120]; o += 120  # noqa: E702

    for i in range(N):
        x[i] = x0[i]
    info[:] = 0.0
    form_L(C, 0.0, Ls)
    evaluate(Ls, x, chart, phi, F, Jx, Ju, sc)
    if factor(Ju, tau, piv) < START_PIVOT_MIN:
        return CODE_SINGULAR_START
    form_Hs(C, 0.0, phi, Hs)
    solve_neg(Ju, tau, piv, Hs, qw, du)
    _unfold(du, chart, v)
    s = 0.0
    s_prev = 0.0
    have_prev = False
    h = opts[H_INIT]
    steps = 0
    rejected = 0
    leaps = 0
    s_far = 0.0  # a point about leap_h behind, for the leaps' secant
    for i in range(N):
        x_far[i] = x[i]
    code = termination(s, h, _inf_norm(x), steps, opts)
    while True:
        while code == CODE_TRACKING:
            hh = min(h, 1.0 - s)
            s1 = 1.0 if 1.0 - (s + hh) < 1e-14 else s + hh
            predict(s, x, v, s_prev, x_prev, v_prev, have_prev, s1 - s, xp)
            accepted, upd1 = correct(C, s1, xp, chart, opts, Ls, phi, F, Hs, Jx, Ju, tau,
                                     piv, qw, du, dx, vt, sc)
            h = step_control(accepted, hh, upd1, opts)
            if accepted:
                if s1 - s_far > 2.0 * opts[LEAP_H]:
                    s_far = s
                    for i in range(N):
                        x_far[i] = x[i]
                for i in range(N):
                    x_prev[i] = x[i]
                    v_prev[i] = v[i]
                    x[i] = xp[i]
                    v[i] = vt[i]
                s_prev = s
                s = s1
                have_prev = True
            else:
                rejected += 1
            steps += 1
            code = termination(s, h, _inf_norm(x), steps, opts)
        if code != CODE_STEP_SIZE_TOO_SMALL or leaps >= opts[MAX_LEAPS] or s <= s_far:
            break
        leaps += 1
        if not leap(C, rows_poly, s, s_far, x, x_far, chart, opts, Ls, phi, F, Hs, Jx, Ju,
                    tau, piv, qw, du, dx, xp, vt, sc):
            break
        for i in range(N):
            x_far[i] = x[i]
            x[i] = xp[i]
            v[i] = vt[i]
        s_far = s
        s = min(1.0, s + opts[LEAP_H])
        have_prev = False
        h = 0.5 * opts[LEAP_H]
        steps += 1
        code = termination(s, h, _inf_norm(x), steps, opts)
    info[4] = leaps
    info[0] = steps
    info[1] = rejected
    info[2] = s
    if code != CODE_SUCCESS:
        return code
    res = np.inf
    form_L(C, 1.0, Ls)
    for _ in range(int(opts[POLISH_ITERS])):
        evaluate(Ls, x, chart, phi, F, Jx, Ju, sc)
        res = _relative_residual(Ls, phi, F)
        if res <= opts[POLISH_TOL] * 1e-2:
            break
        if factor(Ju, tau, piv) == 0.0:
            break
        solve_neg(Ju, tau, piv, F, qw, du)
        _unfold(du, chart, dx)
        for i in range(N):
            x[i] += dx[i]
    residual(Ls, x, phi, F, sc)
    res = _relative_residual(Ls, phi, F)
    info[3] = res
    return CODE_SUCCESS if res <= opts[POLISH_TOL] else CODE_ACCURACY_LIMIT


LOOSE_SUCCESSES = 4  # track_real_loose: steps in a row before the step grows
LOOSE_END_ZONE = 0.05  # ... and it stops short of 1 − this until inside it


@njit(cache=True, nogil=True, inline="always")
def _tangent_at(C, s, x, chart, Ls, phi, F, Hs, Jx, Ju, tau, piv, qw, du, out, sc):
    """out ← dx/ds at (x, s) (full coordinates); False where H_x is singular."""
    form_L(C, s, Ls)
    evaluate(Ls, x, chart, phi, F, Jx, Ju, sc)
    if factor(Ju, tau, piv) < PIVOT_MIN:
        return False
    form_Hs(C, s, phi, Hs)
    solve_neg(Ju, tau, piv, Hs, qw, du)
    _unfold(du, chart, out)
    return True


@njit(cache=True, nogil=True)
def track_real_loose(C, x0, chart, opts, x, info, wf, wi):
    """The loose tracker of Hruby et al.'s solvers on the tensor rows (as
    depth_tracker.track_depths_loose): RK4 (or midpoint, or Euler: opts[PREDICTOR]; LOOSE_REAL
    uses Euler), a Newton corrector accepted once an update
    is below newton_tol·|x| (2-norms), ×max_step_factor after LOOSE_SUCCESSES steps in a
    row, ×reject_factor on a failure, and a strict polish at s = 1. Returns a Code;
    info as track_real."""
    M = C.shape[1]
    o = 0
    Ls = wf[o:o + M * NF].reshape((M, NF)); o += M * NF  # noqa: E702
    Jx = wf[o:o + M * N].reshape((M, N)); o += M * N  # noqa: E702
    Ju = wf[o:o + M * D].reshape((M, D)); o += M * D  # noqa: E702
    tau = wf[o:o + D]; o += D  # noqa: E702
    qw = wf[o:o + M]; o += M  # noqa: E702
    piv = wi[0:D]
    phi = wf[o:o + NF]; o += NF  # noqa: E702
    F = wf[o:o + M]; o += M  # noqa: E702
    Hs = wf[o:o + M]; o += M  # noqa: E702
    du = wf[o:o + D]; o += D  # noqa: E702
    dx = wf[o:o + N]; o += N  # noqa: E702
    k1 = wf[o:o + N]; o += N  # noqa: E702
    k2 = wf[o:o + N]; o += N  # noqa: E702
    k3 = wf[o:o + N]; o += N  # noqa: E702
    xp = wf[o:o + N]; o += N  # noqa: E702
    k4 = wf[o:o + N]; o += N  # noqa: E702
    xt = wf[o:o + N]; o += N  # noqa: E702
    sc = wf[o:o + 120]; o += 120  # noqa: E702
    for i in range(N):
        x[i] = x0[i]
    info[:] = 0.0
    form_L(C, 0.0, Ls)
    evaluate(Ls, x, chart, phi, F, Jx, Ju, sc)
    if factor(Ju, tau, piv) < START_PIVOT_MIN:
        return CODE_SINGULAR_START
    s = 0.0
    h = opts[H_INIT]
    steps = 0
    rejected = 0
    successes = 0
    tol2 = opts[NEWTON_TOL] ** 2
    pred = int(opts[PREDICTOR])
    code = CODE_TRACKING
    while code == CODE_TRACKING:
        if 1.0 - s <= 1e-14:
            code = CODE_SUCCESS
            break
        if steps >= opts[MAX_STEPS]:
            code = CODE_MAX_STEPS
            break
        hh = h
        if 1.0 - s <= LOOSE_END_ZONE + 1e-14:
            hh = min(hh, 1.0 - s)
        elif hh > 1.0 - LOOSE_END_ZONE - s:
            hh = 1.0 - LOOSE_END_ZONE - s
        steps += 1
        ok = _tangent_at(C, s, x, chart, Ls, phi, F, Hs, Jx, Ju, tau, piv, qw, du, k1, sc)
        if ok and pred == PREDICTOR_EULER:
            axpy(xp, x, hh, k1)
        elif ok and pred == PREDICTOR_MIDPOINT:
            axpy(xt, x, 0.5 * hh, k1)
            ok = _tangent_at(C, s + 0.5 * hh, xt, chart, Ls, phi, F, Hs, Jx, Ju, tau, piv,
                             qw, du, k2, sc)
            if ok:
                axpy(xp, x, hh, k2)
        elif ok:  # RK4
            axpy(xt, x, 0.5 * hh, k1)
            ok = _tangent_at(C, s + 0.5 * hh, xt, chart, Ls, phi, F, Hs, Jx, Ju, tau, piv,
                             qw, du, k2, sc)
            if ok:
                axpy(xt, x, 0.5 * hh, k2)
                ok = _tangent_at(C, s + 0.5 * hh, xt, chart, Ls, phi, F, Hs, Jx, Ju, tau,
                                 piv, qw, du, k3, sc)
            if ok:
                axpy(xt, x, hh, k3)
                ok = _tangent_at(C, s + hh, xt, chart, Ls, phi, F, Hs, Jx, Ju, tau, piv, qw,
                                 du, k4, sc)
            if ok:
                for i in range(N):
                    xp[i] = x[i] + (hh / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        accepted = False
        if ok:
            form_L(C, s + hh, Ls)
            d2_prev = np.inf
            for _ in range(int(opts[CORR_ITERS])):
                evaluate(Ls, xp, chart, phi, F, Jx, Ju, sc)
                if factor(Ju, tau, piv) < PIVOT_MIN:
                    break
                solve_neg(Ju, tau, piv, F, qw, du)
                _unfold(du, chart, dx)
                d2 = 0.0
                x2 = 0.0
                for i in range(N):
                    xp[i] += dx[i]
                    d2 += dx[i] * dx[i]
                    x2 += xp[i] * xp[i]
                if d2 < tol2 * x2:
                    accepted = True
                    break
                if d2 > opts[MAX_CONTR] ** 2 * d2_prev:
                    break
                d2_prev = d2
        if accepted:
            for i in range(N):
                x[i] = xp[i]
            s = s + hh
            successes += 1
            if successes >= LOOSE_SUCCESSES:
                successes = 0
                h *= opts[MAX_FACTOR]
        else:
            rejected += 1
            successes = 0
            h *= opts[REJECT_FACTOR]
            if h < opts[H_MIN]:
                code = CODE_STEP_SIZE_TOO_SMALL
        if _inf_norm(x) > opts[X_MAX]:
            code = CODE_AT_INFINITY
    info[0] = steps
    info[1] = rejected
    info[2] = s
    if code != CODE_SUCCESS:
        return code
    form_L(C, 1.0, Ls)
    for _ in range(int(opts[POLISH_ITERS])):
        evaluate(Ls, x, chart, phi, F, Jx, Ju, sc)
        if factor(Ju, tau, piv) == 0.0:
            break
        solve_neg(Ju, tau, piv, F, qw, du)
        _unfold(du, chart, dx)
        for i in range(N):
            x[i] += dx[i]
    residual(Ls, x, phi, F, sc)
    res = _relative_residual(Ls, phi, F)
    info[3] = res
    return CODE_SUCCESS if res <= opts[POLISH_TOL] else CODE_ACCURACY_LIMIT


# the loose tracker's options (Hruby et al.'s trainParam.txt: initial step 0.05, smallest
# 1e-4, corrector tolerance 4e-2 with up to 9 updates, ×3 / ÷3 steps), polished at s = 1;
# max_contraction: an update larger than this × the last one fails the step;
# loose = 1 selects track_real_loose in the drivers; predictor Euler instead of RK4 (1
# tangent a step instead of 4): on 600 held-out scenes a family (seed 4242, object /
# forward / sideways, 0 and 1 px, the sets labelled with RK4) 0.52-0.64× the time per
# sample; success 1PPP+4PPL −0.005 to +0.013, 3PPP+1LLL −0.013 to +0.001 (of 0.02-0.07:
# lower in 5 of 6 cells, by up to 1.5 standard errors), 1PPP+4LLL and 5LLL+1PLL ≤ 0.008
# either way; time per correct solution lower in every cell that had one
LOOSE_REAL = RealTrackerOptions(h_init=0.05, h_min=1e-4, newton_tol=4e-2, corrector_iters=9,
                                max_contraction=2.0, max_steps=500, max_step_factor=3.0,
                                reject_factor=1 / 3, polish_iters=6, polish_tol=1e-12,
                                loose=1, predictor="euler")


@njit(cache=True, nogil=True)
def work_size(m):
    """Float workspace of track_real for m rows."""
    return m * NF + m * N + m * D + D + m + NF + 2 * m + D + 8 * N + 120
N_INFO = 5


def chart_of(x):
    """Per-anchor real patches (module docstring) and their elimination arrays (3, 11):
    rows red_index, pivot_of, fold_coef as in system.Chart.patches."""
    from .system import Chart

    blocks = []
    for start, stop in ((0, 4), (4, 8), (8, 14)):
        b = np.asarray(x[start:stop], float)
        blocks.append((start, stop, b / (b @ b)))
    ch = Chart.patches(N, blocks)
    return np.vstack([ch.red_index.astype(float), ch.pivot_of.astype(float),
                      ch.fold_coef.real])


# ----------------------------------------------------------------------------------
# endpoint checks and the batch driver


@njit(cache=True, nogil=True)
def cameras_of(x, R2, R3, t2, t3):
    """Normal form of a real endpoint (DESIGN §8): R = R(q)/(q·q), t/(q·q), then
    (t2, t3) scaled to unit norm (its sign is chosen by cheirality)."""
    rotation_into(x[0], x[1], x[2], x[3], R2)
    rotation_into(x[4], x[5], x[6], x[7], R3)
    n2 = x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2
    n3 = x[4] ** 2 + x[5] ** 2 + x[6] ** 2 + x[7] ** 2
    for i in range(3):
        for j in range(3):
            R2[i, j] /= n2
            R3[i, j] /= n3
        t2[i] = x[8 + i] / n2
        t3[i] = x[11 + i] / n3
    nt = np.sqrt(np.sum(t2 ** 2) + np.sum(t3 ** 2))
    t2 /= nt
    t3 /= nt


@njit(cache=True, nogil=True)
def rows_residual(rows, x, phi, R2, R3):
    """max_r |rows_r · vec(T)| / (|rows_r| |vec(T)|) over all stacked rows."""
    tensor_of(x, phi, R2, R3)
    nt = np.sqrt(np.sum(phi ** 2))
    worst = 0.0
    for r in range(rows.shape[0]):
        f = 0.0
        nr = 0.0
        for e in range(NF):
            f += rows[r, e] * phi[e]
            nr += rows[r, e] ** 2
        if nr > 0.0:
            worst = max(worst, abs(f) / (np.sqrt(nr) * nt))
    return worst


@njit(cache=True, nogil=True)
def cheirality_sign(kinds, data, R2, t2, R3, t3):
    """+1 if every triangulated point (correspondences with ≥ 2 point views) is in
    front of all three cameras, −1 if that holds with t negated, 0 if neither; +1
    when no correspondence has two point views (not applicable)."""
    P = np.zeros((3, 3, 4))
    for i in range(3):
        P[0, i, i] = 1.0
        for j in range(3):
            P[1, i, j] = R2[i, j]
            P[2, i, j] = R3[i, j]
        P[1, i, 3] = t2[i]
        P[2, i, 3] = t3[i]
    A = np.empty((6, 4))
    front = 0
    back = 0
    total = 0
    for c in range(kinds.shape[0]):
        k = kinds[c]
        if k == 0:
            views = (0, 1, 2)
        elif k == 1:
            views = (0, 1, -1)
        elif k == 2:
            views = (0, 2, -1)
        else:
            continue
        nrow = 0
        for v in views:
            if v < 0:
                continue
            xv = data[c, v]
            for col in range(4):
                A[nrow, col] = xv[0] * P[v, 2, col] - xv[2] * P[v, 0, col]
                A[nrow + 1, col] = xv[1] * P[v, 2, col] - xv[2] * P[v, 1, col]
            nrow += 2
        _, _, Vt = np.linalg.svd(A[:nrow])
        X = Vt[3]
        if abs(X[3]) < 1e-12 * np.max(np.abs(X)):
            continue
        total += 1
        f = True
        b = True
        for v in range(3):
            z = (P[v, 2, 0] * X[0] + P[v, 2, 1] * X[1] + P[v, 2, 2] * X[2]) / X[3]
            depth = z + P[v, 2, 3]
            # with t negated the same images come from (X, −w): every depth negated
            f = f and depth > 0
            b = b and depth < 0
        front += f
        back += b
    if total == 0:
        return 1
    if front == total:
        return 1
    if back == total:
        return -1
    return 0


N_SAMPLE_INFO = 6  # solve_samples' info: tries, anchor, last code, check, steps, rows res


@njit(cache=True, nogil=True)
def aligned(a, b, out):
    """out ← b with each data vector's sign matched to a's (v and −v are the same
    feature, but the straight line from a to −b passes near 0)."""
    for c in range(b.shape[0]):
        for v in range(3):
            d = a[c, v, 0] * b[c, v, 0] + a[c, v, 1] * b[c, v, 1] + a[c, v, 2] * b[c, v, 2]
            sg = -1.0 if d < 0 else 1.0
            for i in range(3):
                out[c, v, i] = sg * b[c, v, i]


@njit(cache=True, nogil=True)
def solve_samples(R, kinds, targets, anchor_data, anchor_x, anchor_chart, order, opts,
                  row_tol, tight_tol, out_cams, info):
    """For each target (normalised unit data, canonical order), track from the anchors
    order[n, :] (−1 ends the list) until an endpoint passes the checks: tracker SUCCESS,
    every stacked row vanishes (relative residual ≤ row_tol), cheirality (the sign of
    t is then fixed) and the complete solvers' tight residual ≤ tight_tol (after a
    polish on every row). out_cams[n] ← that configuration (R2, t2, R3, t3, the sign of
    t by cheirality, polished); info[n] ← [tries, anchor (−1: none), last code, last
    check, steps, rows res]."""
    nc = kinds.shape[0]
    k_rows = R.shape[1]
    rows = np.empty((k_rows, NF))
    rows_poly = np.empty((4, k_rows, NF))
    C = np.empty((4, R.shape[0], NF))
    b = np.empty((nc, 3, 3))
    wf = np.empty(work_size(R.shape[0]))
    wi = np.empty(D, np.int64)
    pinfo = np.empty(N_INFO)
    x = np.empty(N)
    phi = np.empty(NF)
    R2 = np.empty((3, 3))
    R3 = np.empty((3, 3))
    t2 = np.empty(3)
    t3 = np.empty(3)
    cams = np.empty(24)
    for n in range(targets.shape[0]):
        stacked_rows_into(kinds, targets[n], rows)
        info[n, :] = 0.0
        info[n, 1] = -1
        steps = 0.0
        for j in range(order.shape[1]):
            ai = order[n, j]
            if ai < 0:
                break
            info[n, 0] += 1
            aligned(anchor_data[ai], targets[n], b)
            data_polynomial(R, kinds, anchor_data[ai], b, rows_poly, C)
            if opts[LOOSE_MODE] > 0:
                code = track_real_loose(C, anchor_x[ai], anchor_chart[ai], opts, x, pinfo, wf,
                                        wi)
            else:
                code = track_real(C, rows_poly, anchor_x[ai], anchor_chart[ai], opts, x,
                                  pinfo, wf, wi)
            steps += pinfo[0]
            info[n, 2] = code
            if code != CODE_SUCCESS:
                continue
            res = rows_residual(rows, x, phi, R2, R3)
            info[n, 5] = res
            if not res <= row_tol:  # NaN too: the SVDs of the checks below would raise
                info[n, 3] = CHECK_ROWS
                continue
            cameras_of(x, R2, R3, t2, t3)
            sign = cheirality_sign(kinds, targets[n], R2, t2, R3, t3)
            if sign == 0:
                info[n, 3] = CHECK_CHEIRALITY
                continue
            if tight_of_endpoint(kinds, targets[n], x, sign, cams) > tight_tol:
                info[n, 3] = CHECK_TIGHT
                continue
            info[n, 3] = CHECK_OK
            info[n, 1] = ai
            for i in range(24):
                out_cams[n, i] = cams[i]
            break
        info[n, 4] = steps


@njit(cache=True, nogil=True)
def track_pairs(R, kinds, targets, anchor_data, anchor_x, anchor_chart, pairs, opts,
                out_x, codes):
    """One path per (anchor, target) pair (connectivity and labels of the builder):
    out_x[p] ← the polished endpoint, codes[p] ← its Code."""
    nc = kinds.shape[0]
    k_rows = R.shape[1]
    rows_poly = np.empty((4, k_rows, NF))
    C = np.empty((4, R.shape[0], NF))
    b = np.empty((nc, 3, 3))
    wf = np.empty(work_size(R.shape[0]))
    wi = np.empty(D, np.int64)
    pinfo = np.empty(N_INFO)
    for p in range(pairs.shape[0]):
        ai = pairs[p, 0]
        ti = pairs[p, 1]
        aligned(anchor_data[ai], targets[ti], b)
        data_polynomial(R, kinds, anchor_data[ai], b, rows_poly, C)
        if opts[LOOSE_MODE] > 0:
            codes[p] = track_real_loose(C, anchor_x[ai], anchor_chart[ai], opts, out_x[p],
                                        pinfo, wf, wi)
        else:
            codes[p] = track_real(C, rows_poly, anchor_x[ai], anchor_chart[ai], opts,
                                  out_x[p], pinfo, wf, wi)


# ----------------------------------------------------------------------------------
# the final polish of a configuration on all stacked rows


@njit(cache=True, nogil=True)
def quaternion_of(R, x, o):
    """x[o:o+4] ← a unit quaternion of the rotation R (Shepperd: the largest of the four
    diagonal combinations is square-rooted; as geometry.rotation_to_quaternion)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c0 = 1 + tr
    c1 = 1 + R[0, 0] - R[1, 1] - R[2, 2]
    c2 = 1 - R[0, 0] + R[1, 1] - R[2, 2]
    c3 = 1 - R[0, 0] - R[1, 1] + R[2, 2]
    m = 0
    best = c0
    if c1 > best:
        m, best = 1, c1
    if c2 > best:
        m, best = 2, c2
    if c3 > best:
        m, best = 3, c3
    s = np.sqrt(max(best, 0.0))
    h = 2 * s
    ab4 = R[2, 1] - R[1, 2]
    ac4 = R[0, 2] - R[2, 0]
    ad4 = R[1, 0] - R[0, 1]
    bc4 = R[1, 0] + R[0, 1]
    bd4 = R[0, 2] + R[2, 0]
    cd4 = R[2, 1] + R[1, 2]
    if m == 0:
        x[o], x[o + 1], x[o + 2], x[o + 3] = s / 2, ab4 / h, ac4 / h, ad4 / h
    elif m == 1:
        x[o], x[o + 1], x[o + 2], x[o + 3] = ab4 / h, s / 2, bc4 / h, bd4 / h
    elif m == 2:
        x[o], x[o + 1], x[o + 2], x[o + 3] = ac4 / h, bc4 / h, s / 2, cd4 / h
    else:
        x[o], x[o + 1], x[o + 2], x[o + 3] = ad4 / h, bd4 / h, cd4 / h, s / 2


@njit(cache=True, nogil=True)
def chart_into(x, chart):
    """chart ← the real patches through x (chart_of, in numba)."""
    c = 0
    for blk in range(3):
        start = 0 if blk == 0 else (4 if blk == 1 else 8)
        stop = 4 if blk == 0 else (8 if blk == 1 else 14)
        nrm = 0.0
        for i in range(start, stop):
            nrm += x[i] * x[i]
        p = start
        for i in range(start, stop):
            if abs(x[i]) > abs(x[p]):
                p = i
        for i in range(start, stop):
            if i != p:
                chart[0, c] = i
                chart[1, c] = p
                chart[2, c] = -x[i] / x[p]
                c += 1
    # system.Chart orders the reduced coordinates by index: they are, block by block


@njit(cache=True, nogil=True)
def polish_configuration(kinds, data, cams, iters, stop=0.0):
    """Gauss–Newton of the configuration cams (24: R2, t2, R3, t3) on every stacked row
    of data, in (q, t) on real patches through it; cams ← the polished one. Returns the
    final relative residual of the rows (the answer's accuracy: ~1e-16 when isolated).
    At most iters steps; none after a step of max|Δx| ≤ stop (> 0: converged, the next
    would move ~stop² times the condition)."""
    k = 0
    for c in range(kinds.shape[0]):
        k += ROWS_OF_CODE[kinds[c]]
    rows = np.empty((k, NF))
    stacked_rows_into(kinds, data, rows)
    x = np.empty(N)
    quaternion_of(cams[0:9].reshape((3, 3)), x, 0)
    quaternion_of(cams[12:21].reshape((3, 3)), x, 4)
    for i in range(3):
        x[8 + i] = cams[9 + i]
        x[11 + i] = cams[21 + i]
    chart = np.empty((3, D))
    chart_into(x, chart)
    phi = np.empty(NF)
    F = np.empty(k)
    Jx = np.empty((k, N))
    Ju = np.empty((k, D))
    tau = np.empty(D)
    qw = np.empty(k)
    du = np.empty(D)
    dx = np.empty(N)
    sc = np.empty(120)
    for _ in range(iters):
        evaluate(rows, x, chart, phi, F, Jx, Ju, sc)
        if qr_factor(Ju, tau) == 0.0:
            break
        qr_solve_neg(Ju, tau, F, qw, du)
        _unfold(du, chart, dx)
        big = 0.0
        for i in range(N):
            x[i] += dx[i]
            big = max(big, abs(dx[i]))
        if big <= stop:
            break
    residual(rows, x, phi, F, sc)
    res = _relative_residual(rows, phi, F)
    R2 = np.empty((3, 3))
    R3 = np.empty((3, 3))
    t2 = np.empty(3)
    t3 = np.empty(3)
    cameras_of(x, R2, R3, t2, t3)
    sign = 1.0 if t2[0] * cams[9] + t2[1] * cams[10] + t2[2] * cams[11] + t3[0] * cams[21] \
        + t3[1] * cams[22] + t3[2] * cams[23] >= 0 else -1.0
    for i in range(3):
        for j in range(3):
            cams[3 * i + j] = R2[i, j]
            cams[12 + 3 * i + j] = R3[i, j]
        cams[9 + i] = sign * t2[i]
        cams[21 + i] = sign * t3[i]
    return res


# ----------------------------------------------------------------------------------
# the complete solvers' tight check (cameras.tight_residuals, one configuration)

CHECK_TIGHT = 3  # the Theorem 8 residual exceeds TIGHT_TOL: not a configuration of the data


@njit(cache=True, nogil=True, inline="always")
def _sv_ratio(M, r):
    sv = np.linalg.svd(M)[1]
    return sv[r] / sv[0] if sv[0] > 0 else np.inf


@njit(cache=True, nogil=True)
def _sv_ratio_bound(M, ws):
    """An upper bound of σ_min(M)/σ_max(M) for M (m × n, m ≥ n ≤ 7), no SVD: σ_min ≤
    |Mv|/|v| for every v (here two steps of inverse iteration on MᵀM from a fixed start),
    σ_max ≥ |M|_F/√n. inf where MᵀM is singular to working precision. ws: (n + 2, n) work
    (its rows: MᵀM, v, w) or larger."""
    m, n = M.shape
    G = ws[:n, :n]
    v = ws[n, :n]
    w = ws[n + 1, :n]
    fro2 = 0.0
    for i in range(n):
        for j in range(i, n):
            g = 0.0
            for r in range(m):
                g += M[r, i] * M[r, j]
            G[i, j] = g
            G[j, i] = g
        fro2 += G[i, i]
    piv = np.empty(n, np.int64)
    if not fro2 > 0.0 or lu_factor(G, piv) == 0.0:
        return np.inf
    for i in range(n):
        w[i] = 1.0 + 0.1 * i
    for _ in range(2):
        lu_solve(G, piv, w, v)
        nv = 0.0
        for i in range(n):
            nv += v[i] * v[i]
        nv = np.sqrt(nv)
        if not (nv > 0.0 and nv < np.inf):
            return np.inf
        for i in range(n):
            w[i] = v[i] / nv
    mv = 0.0
    for r in range(m):
        t = 0.0
        for c in range(n):
            t += M[r, c] * w[c]
        mv += t * t
    return np.sqrt(mv) / np.sqrt(fro2 / n)


@njit(cache=True, nogil=True, inline="always")
def _sv_ratio_tol(M, r, tol, ws):
    """σ_r/σ_1 of M when tol < 0; otherwise a number that is ≤ tol exactly when σ_r/σ_1
    is: _sv_ratio_bound where that is ≤ tol/2 (r the smallest, far from tol), else the
    SVD's."""
    if tol >= 0.0 and r == M.shape[1] - 1 and M.shape[0] >= M.shape[1]:
        b = _sv_ratio_bound(M, ws)
        if b <= 0.5 * tol:
            return b
    return _sv_ratio(M, r)


@njit(cache=True, nogil=True)
def tight_residual(kinds, data, cams):
    """cameras.tight_residuals for one configuration cams (24: R2, t2, R3, t3) on
    canonical data: unit data and cameras, σ_{r+1}/σ_1 of the Theorem 8 matrices (PLL:
    the trilinear form over |T|). The same definition, numbers equal to rounding."""
    return _tight(kinds, data, cams, -1.0)


@njit(cache=True, nogil=True)
def tight_within(kinds, data, cams, tol):
    """tight_residual(kinds, data, cams) ≤ tol, the same test at a fraction of the cost:
    a matrix whose SVD-free upper bound (_sv_ratio_bound) is ≤ tol/2 passes without its
    SVD (the genuine ones sit near 1e-14), every other is decided by its SVD, and the
    first failing one stops the test."""
    return _tight(kinds, data, cams, tol) <= tol


@njit(cache=True, nogil=True)
def _tight(kinds, data, cams, tol):
    """tight_residual (tol < 0) or, for tol ≥ 0, a number ≤ tol exactly when it is
    (bounds for the matrices that pass by a margin; returns at the first over tol).
    A configuration with a non-finite entry (a polish that diverged) is no answer: inf
    (the SVD would raise on it, and take the whole batch of samples with it)."""
    for i in range(24):
        if not np.isfinite(cams[i]):
            return np.inf
    P = np.zeros((3, 3, 4))
    for i in range(3):
        P[0, i, i] = 1.0
        for j in range(3):
            P[1, i, j] = cams[3 * i + j]
            P[2, i, j] = cams[12 + 3 * i + j]
        P[1, i, 3] = cams[9 + i]
        P[2, i, 3] = cams[21 + i]
    for v in range(3):
        P[v] /= np.sqrt(np.sum(P[v] ** 2))
    ws = np.empty((9, 7))
    worst = 0.0
    for c in range(kinds.shape[0]):
        k = kinds[c]
        u = data[c, 0] / np.sqrt(np.sum(data[c, 0] ** 2))
        vv = data[c, 1] / np.sqrt(np.sum(data[c, 1] ** 2))
        w = data[c, 2] / np.sqrt(np.sum(data[c, 2] ** 2))
        if k == 0:  # PPP
            M = np.zeros((9, 7))
            M[0:3, :4] = P[0]
            M[0:3, 4] = u
            M[3:6, :4] = P[1]
            M[3:6, 5] = vv
            M[6:9, :4] = P[2]
            M[6:9, 6] = w
            r = _sv_ratio_tol(M, 6, tol, ws)
            # the two-view matrices' rows are M's, so M's near-null unit vector v (in ws
            # when M passed by its bound) restricted to their columns bounds them too
            have_v = 0.0 <= tol and r <= 0.5 * tol
            v = ws[8, :7]
            pts = (u, vv, w)
            for (a, b) in ((0, 1), (0, 2), (1, 2)):
                T6 = np.zeros((6, 6))
                T6[:3, :4] = P[a]
                T6[:3, 4] = pts[a]
                T6[3:, :4] = P[b]
                T6[3:, 5] = pts[b]
                rb = np.inf
                if have_v:
                    tv2 = 0.0
                    for row in range(6):
                        t = T6[row, 4] * v[4 + a] + T6[row, 5] * v[4 + b]
                        for col in range(4):
                            t += T6[row, col] * v[col]
                        tv2 += t * t
                    v2 = v[4 + a] ** 2 + v[4 + b] ** 2
                    for col in range(4):
                        v2 += v[col] ** 2
                    f2 = np.sum(T6 * T6)
                    if v2 > 0.0 and f2 > 0.0:
                        rb = np.sqrt(tv2 / v2) / np.sqrt(f2 / 6.0)
                if rb <= 0.5 * tol:
                    r = max(r, rb)
                else:
                    r = max(r, _sv_ratio_tol(T6, 5, tol, ws))
        elif k == 1 or k == 2:  # PPL (x, x', l'') / PLP (x, l', x'')
            b2, b3 = (1, 2) if k == 1 else (2, 1)
            x2 = vv if k == 1 else w
            l3 = w if k == 1 else vv
            M = np.zeros((7, 6))
            M[0:3, :4] = P[0]
            M[0:3, 4] = u
            M[3:6, :4] = P[b2]
            M[3:6, 5] = x2
            for j in range(4):
                M[6, j] = l3[0] * P[b3, 0, j] + l3[1] * P[b3, 1, j] + l3[2] * P[b3, 2, j]
            r = _sv_ratio_tol(M, 5, tol, ws)
        elif k == 3:  # LLL
            M = np.zeros((4, 3))
            lines = (u, vv, w)
            for v3 in range(3):
                for j in range(4):
                    M[j, v3] = (lines[v3][0] * P[v3, 0, j] + lines[v3][1] * P[v3, 1, j]
                                + lines[v3][2] * P[v3, 2, j])
            r = _sv_ratio_tol(M, 2, tol, ws)
        else:  # PLL
            phi = np.empty(NF)
            nt = 0.0
            val = 0.0
            for i in range(3):
                for j in range(3):
                    for kk in range(3):
                        t = cams[3 * j + i] * cams[21 + kk] - cams[9 + j] * cams[12 + 3 * kk + i]
                        phi[9 * i + 3 * j + kk] = t
                        nt += t * t
                        val += t * u[i] * vv[j] * w[kk]
            r = abs(val) / np.sqrt(nt) if nt > 0 else np.inf
        worst = max(worst, r)
        if 0.0 <= tol < worst:
            return worst
    return worst


@njit(cache=True, nogil=True)
def tight_of_endpoint(kinds, data, x, sign, cams):
    """cams ← the configuration of endpoint x (sign: of t), polished by Gauss–Newton on
    every stacked row; returns its tight residual."""
    R2 = np.empty((3, 3))
    R3 = np.empty((3, 3))
    t2 = np.empty(3)
    t3 = np.empty(3)
    cameras_of(x, R2, R3, t2, t3)
    for i in range(3):
        for j in range(3):
            cams[3 * i + j] = R2[i, j]
            cams[12 + 3 * i + j] = R3[i, j]
        cams[9 + i] = sign * t2[i]
        cams[21 + i] = sign * t3[i]
    polish_configuration(kinds, data, cams, 3)
    return tight_residual(kinds, data, cams)

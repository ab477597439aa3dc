"""The checks of cameras.py on real configurations, as numba kernels: the tight Theorem 8
residuals, cheirality counts, the centres' collinearity ratio and the epipole tests.

The definitions are cameras.py's (tight_residuals, cheirality_many, centre_ratios,
epipole_warnings), evaluated one configuration at a time instead of vectorised over N;
the tight residual is the anchor solvers' own kernel (real_tracker.tight_residual).
numpy's vectorised form pays a fixed cost per array operation whatever N is, and the
anchor method checks one to three configurations: for one configuration of four
correspondences, per call through cameras.py (2-core machine, one run, alternating),
the tight check took 246-273 µs in numpy against 108-110 µs here, the epipole tests
334-404 µs against 25-27 µs; a single anchor-method solve of 3PPP+1PPL went from
5.2-7.6 ms to 2.7 ms (one run each, with this module's first form). cameras.py calls
these for real arrays and keeps numpy for complex ones; tests/unit/test_real_checks.py
checks that both give the same numbers.

Layout: codes (C,) real_tracker.KIND_CODES of the correspondences; data (N, C, 3, 3)
their views' vectors (as given: the kernels normalise where the definition does);
cams (N, 3, 3, 4) the configurations [I|0], [R2|t2], [R3|t3].
"""

import numpy as np
from numba import njit

from .real_tracker import KIND_CODES, tight_residual
from .tolerances import AT_INFINITY_W_TOL, EPIPOLE_TOL

# which views of each kind hold a point (the others a line), by its code
POINT_VIEWS = np.zeros((len(KIND_CODES), 3), np.int64)
for _kind, _code in KIND_CODES.items():
    POINT_VIEWS[_code] = [ch == "P" for ch in _kind]


@njit(cache=True, nogil=True)
def _ratio(M, r):
    """σ_r / σ_0 of M (σ descending)."""
    s = np.linalg.svd(M, full_matrices=False)[1]
    return s[r] / s[0]


@njit(cache=True, nogil=True)
def _unit3(x):
    n = np.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    return x / n


@njit(cache=True, nogil=True)
def _finite(a):
    for v in a.ravel():
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True, nogil=True)
def tight_residuals_into(codes, data, cams, out):
    """out[n] ← cameras.tight_residuals of configuration n (real_tracker.tight_residual;
    inf where a camera or a datum is not finite: no SVD of NaN)."""
    flat = np.empty(24)
    for n in range(data.shape[0]):
        if not (_finite(cams[n]) and _finite(data[n])):
            out[n] = np.inf
            continue
        for b in (1, 2):  # real_tracker's layout: R2, t2, R3, t3
            o = 12 * (b - 1)
            for i in range(3):
                for j in range(3):
                    flat[o + 3 * i + j] = cams[n, b, i, j]
                flat[o + 9 + i] = cams[n, b, i, 3]
        out[n] = tight_residual(codes, data[n], flat)


@njit(cache=True, nogil=True)
def cheirality_counts_into(codes, data, cams, out):
    """out[n] ← (n_in_front, n_behind, n_points) of cameras.cheirality_many: each
    correspondence with ≥ 2 point views triangulated by DLT from them (the data as
    given, not normalised), counted where its point is not at infinity."""
    N, C = data.shape[0], data.shape[1]
    for n in range(N):
        out[n, 0] = out[n, 1] = out[n, 2] = 0
        for c in range(C):
            views = POINT_VIEWS[codes[c]]
            k = views.sum()
            if k < 2:
                continue
            A = np.empty((3 * k, 4))
            r = 0
            for b in range(3):
                if views[b] == 0:
                    continue
                P, u = cams[n, b], data[n, c, b]
                A[r] = u[0] * P[2] - u[2] * P[0]
                A[r + 1] = u[1] * P[2] - u[2] * P[1]
                A[r + 2] = u[0] * P[1] - u[1] * P[0]
                r += 3
            if not _finite(A):
                continue
            X = np.linalg.svd(A, full_matrices=False)[2][-1]
            w = X[3]
            if not abs(w) >= AT_INFINITY_W_TOL * np.abs(X).max():
                continue
            front, back = True, True
            for b in range(3):
                d = (cams[n, b, 2, 0] * X[0] + cams[n, b, 2, 1] * X[1]
                     + cams[n, b, 2, 2] * X[2] + cams[n, b, 2, 3] * X[3]) / w
                front = front and d > 0
                back = back and d < 0
            out[n, 2] += 1
            out[n, 0] += front
            out[n, 1] += back


@njit(cache=True, nogil=True)
def warning_tests_into(codes, data, cams, ratios, close):
    """ratios[n] ← cameras.centre_ratios (σ3/σ1 of the unit centres); close[n, c, v, w]
    ← correspondence c's feature in view v is at (a point) or through (a line) the
    epipole of view w, by EPIPOLE_TOL (cameras.epipole_warnings: cameras and centres
    not normalised, the feature a unit vector)."""
    N, C = data.shape[0], data.shape[1]
    Z = np.zeros((3, 4))
    Zu = np.zeros((3, 4))
    for n in range(N):
        Z[:] = 0.0
        Z[0, 3] = 1.0
        for b in (1, 2):
            for i in range(3):  # the centre −Rᵀt
                Z[b, i] = -(cams[n, b, 0, i] * cams[n, b, 0, 3] + cams[n, b, 1, i]
                            * cams[n, b, 1, 3] + cams[n, b, 2, i] * cams[n, b, 2, 3])
            Z[b, 3] = 1.0
        close[n] = False
        if not _finite(Z):
            ratios[n] = np.nan
            continue
        for b in range(3):
            Zu[b] = Z[b] / np.sqrt(np.sum(Z[b] * Z[b]))
        ratios[n] = _ratio(Zu, 2)
        for v in range(3):
            for w in range(3):
                if w == v:
                    continue
                e = np.zeros(3)
                for i in range(3):
                    for j in range(4):
                        e[i] += cams[n, v, i, j] * Z[w, j]
                ne = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
                if not ne > 0:
                    ne = np.inf
                for c in range(C):
                    f = _unit3(data[n, c, v])
                    if POINT_VIEWS[codes[c], v] == 0:
                        d = abs(e[0] * f[0] + e[1] * f[1] + e[2] * f[2]) / ne
                    else:
                        g = np.cross(e, f)
                        d = np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]) / ne
                    close[n, c, v, w] = d < EPIPOLE_TOL


def kind_codes_of(corr):
    return np.array([KIND_CODES[k] for k, _ in corr], np.int64)


def data_array(corr, N):
    """(N, C, 3, 3) float array of correspondences [(kind, views)] whose views are (3,)
    for all N configurations or (N, 3) (cameras.tight_residuals' form); real parts."""
    out = np.empty((N, len(corr), 3, 3))
    for c, (_, views) in enumerate(corr):
        for v in range(3):
            out[:, c, v] = np.real(views[v])
    return out


def camera_array(R2, t2, R3, t3):
    """(N, 3, 3, 4) cameras [I|0], [R2|t2], [R3|t3] of N configurations."""
    N = len(R2)
    cams = np.zeros((N, 3, 3, 4))
    cams[:, 0, :, :3] = np.eye(3)
    cams[:, 1, :, :3], cams[:, 1, :, 3] = R2, t2
    cams[:, 2, :, :3], cams[:, 2, :, 3] = R3, t3
    return cams


def is_real(*arrays):
    """Whether every array is of a real dtype (the kernels' domain)."""
    return not any(np.iscomplexobj(a) for a in arrays)

"""Configurations of three calibrated cameras, many at once (DESIGN §6, §8): normal
forms of endpoints, tight Theorem 8 residuals, triangulation and cheirality, and the
checks that only warn (epipoles, collinear centres).

The single-configuration definitions are in geometry.py; these are the same
definitions vectorised over N candidate configurations A = [I | 0], B = [R2 | t2],
C = [R3 | t3], as the filters need them for thousands of endpoints.
"""

import numpy as np

from . import real_checks
from .geometry import quaternion_to_rotation
from .tolerances import AT_INFINITY_W_TOL, EPIPOLE_TOL, ISOTROPIC_T_TOL, REAL_TOL


def reference_camera(N=None, dtype=complex):
    """A = [I | 0], or N copies of it (N, 3, 4)."""
    A = np.hstack([np.eye(3), np.zeros((3, 1))]).astype(dtype)
    return A if N is None else np.broadcast_to(A, (N, 3, 4))


def normal_forms(X):
    """(R2, R3, t) of endpoints X = (q2, q3, t2, t3) per row, DESIGN §8: arrays
    R2 (N,3,3), R3 (N,3,3), t (N,6).

    R = R(q)/(q·q) ∈ SO(3, C) whatever the patch, t/(q·q) the matching translation,
    then the 6-vector (t2, t3) scaled to t·t = 1 (bilinear) and its sign fixed so that
    the entry of largest modulus has positive real part.
    """
    q2, q3 = X[:, 0:4], X[:, 4:8]
    n2 = np.einsum("ij,ij->i", q2, q2)
    n3 = np.einsum("ij,ij->i", q3, q3)
    R2 = quaternion_to_rotation(q2) / n2[:, None, None]
    R3 = quaternion_to_rotation(q3) / n3[:, None, None]
    t = np.concatenate([X[:, 8:11] / n2[:, None], X[:, 11:14] / n3[:, None]], axis=1)
    tt = np.einsum("ij,ij->i", t, t)
    herm = np.einsum("ij,ij->i", t, t.conj()).real
    ok = np.abs(tt) > ISOTROPIC_T_TOL * herm  # else only the Hermitian norm is available
    scale = np.where(ok, np.sqrt(np.where(ok, tt, 1.0)), np.sqrt(herm))
    t = t / scale[:, None]
    big = t[np.arange(len(t)), np.argmax(np.abs(t), axis=1)]
    t = np.where((big.real < 0)[:, None], -t, t)
    return R2, R3, t


def is_real(R2, R3, t):
    """Whether a normal form is real: every entry's imaginary part ≤ REAL_TOL."""
    return max(np.abs(R2.imag).max(), np.abs(R3.imag).max(), np.abs(t.imag).max()) <= REAL_TOL


def _unit(v):
    v = np.asarray(v)
    return v / np.linalg.norm(v)


def _unit_rows(v, N):
    """A view's unit data vectors as (N, 3): one per configuration, or (3,) for all."""
    v = np.asarray(v)
    return np.broadcast_to(v / np.linalg.norm(v, axis=-1, keepdims=True), (N, 3))


def tight_residuals(corr, R2, R3, t):
    """geometry.tight_residual_max for N configurations at once (same definition: unit
    data and cameras, σ_{r+1}/σ_1 of the Theorem 8 matrices; PLL: the trilinear form).
    A view's data is one (3,) vector for all N, or (N, 3): one instance per row (the
    anchor method's batches). Real configurations and data are checked in real
    arithmetic (real_checks' kernel, where every array is real)."""
    N = len(R2)
    if real_checks.is_real(R2, R3, t, *(v for _, vs in corr for v in vs)):
        out = np.empty(N)
        real_checks.tight_residuals_into(
            real_checks.kind_codes_of(corr), real_checks.data_array(corr, N),
            real_checks.camera_array(R2, t[:, :3], R3, t[:, 3:]), out)
        return out
    dt = np.result_type(R2, R3, t, *(v for _, vs in corr for v in vs), float)
    A = reference_camera(N, dt)
    B = np.concatenate([R2, t[:, :3, None]], axis=2)
    C = np.concatenate([R3, t[:, 3:, None]], axis=2)
    cams = [P / np.linalg.norm(P, axis=(1, 2), keepdims=True) for P in (A, B, C)]
    worst = np.zeros(N)

    def ratio(M, r):
        sv = np.linalg.svd(M, compute_uv=False)
        return sv[:, r] / sv[:, 0]

    def two_view(P, x, Q, y):
        M = np.zeros((N, 6, 6), dt)
        M[:, :3, :4], M[:, :3, 4] = P, x
        M[:, 3:, :4], M[:, 3:, 5] = Q, y
        return M

    for kind, views in corr:
        u, v, w = (_unit_rows(a, N) for a in views)
        if kind == "PPP":
            M = np.zeros((N, 9, 7), dt)
            for b, (P, x) in enumerate(zip(cams, (u, v, w))):
                M[:, 3 * b:3 * b + 3, :4], M[:, 3 * b:3 * b + 3, 4 + b] = P, x
            r = np.maximum.reduce([ratio(M, 6), ratio(two_view(cams[0], u, cams[1], v), 5),
                                   ratio(two_view(cams[0], u, cams[2], w), 5),
                                   ratio(two_view(cams[1], v, cams[2], w), 5)])
        elif kind in ("PPL", "PLP"):
            P2, x2, P3, l3 = ((cams[1], v, cams[2], w) if kind == "PPL"
                              else (cams[2], w, cams[1], v))
            M = np.zeros((N, 7, 6), dt)
            M[:, 0:3, :4], M[:, 0:3, 4] = cams[0], u
            M[:, 3:6, :4], M[:, 3:6, 5] = P2, x2
            M[:, 6, :4] = np.einsum("ni,nij->nj", l3, P3)
            r = ratio(M, 5)
        elif kind == "LLL":
            M = np.stack([np.einsum("nij,ni->nj", P, l) for P, l in zip(cams, (u, v, w))],
                         axis=2)
            r = ratio(M, 2)
        elif kind == "PLL":
            # closed-form T (= Definition 12 for A = [I|0]); the ratio is scale-free
            T = (np.einsum("nji,nk->nijk", R2, t[:, 3:])
                 - np.einsum("nj,nki->nijk", t[:, :3], R3))
            val = np.einsum("nijk,ni,nj,nk->n", T, u, v, w)
            nT = np.linalg.norm(T.reshape(N, 27), axis=1)
            r = np.where(nT > 0, np.abs(val) / np.where(nT > 0, nT, 1.0), np.inf)
        else:
            raise ValueError(f"unknown canonical kind {kind!r}")
        worst = np.maximum(worst, r)
    return worst


def triangulate(cams, views, kind):
    """DLT point from the views where the correspondence has a point (None if < 2)."""
    rows = []
    for P, v, f in zip(cams, views, kind):
        if f == "P":
            x = np.asarray(v, float)
            rows.append(x[0] * P[2] - x[2] * P[0])
            rows.append(x[1] * P[2] - x[2] * P[1])
            rows.append(x[0] * P[1] - x[1] * P[0])
    if len(rows) < 6:
        return None
    return np.linalg.svd(np.array(rows))[2][-1]


def depths(cams, X):
    """Depth of X in each calibrated camera ([R | t], R ∈ SO(3)): z of R X + t w."""
    w = X[3]
    if abs(w) < AT_INFINITY_W_TOL * np.abs(X).max():
        return None  # point at infinity: no depth
    return [float((P[2] @ X) / w) for P in cams]


def cheirality(cams, correspondences):
    """(n_in_front, n_behind, n_points): triangulated points of correspondences with
    ≥ 2 point views, in front of / behind all three cameras; n_points = 0: not applicable.

    n_behind is n_in_front of the configuration with t negated: it has the same images,
    the same triangulated points with w negated, and every depth negated.
    """
    front, back, total = cheirality_many(*(np.asarray(P)[None] for P in cams),
                                         correspondences)
    return int(front[0]), int(back[0]), int(total[0])


def cheirality_many(A, B, C, correspondences):
    """cheirality for N real configurations (A, B, C: (N, 3, 4)) at once: arrays
    (n_in_front, n_behind, n_points) of shape (N,). A view's data is (3,) for all N or
    (N, 3), as in tight_residuals. Each point is triangulated as triangulate does (DLT
    from its point views; the SVD's sign of X does not change a depth, a ratio). Real
    cameras: real_checks' kernel."""
    N = len(A)
    if real_checks.is_real(A, B, C):
        cams = np.stack([np.broadcast_to(A, (N, 3, 4)), B, C], axis=1).astype(float)
        out = np.zeros((N, 3), np.int64)
        real_checks.cheirality_counts_into(real_checks.kind_codes_of(correspondences),
                                           real_checks.data_array(correspondences, N),
                                           cams, out)
        return out[:, 0], out[:, 1], out[:, 2]
    cams = (A, B, C)
    front, back, total = (np.zeros(N, int) for _ in range(3))
    for kind, views in correspondences:
        pts = [(P, np.broadcast_to(np.asarray(v).real, (N, 3)))
               for P, v, f in zip(cams, views, kind) if f == "P"]
        if len(pts) < 2:
            continue
        rows = []
        for P, x in pts:
            rows += [x[:, 0, None] * P[:, 2] - x[:, 2, None] * P[:, 0],
                     x[:, 1, None] * P[:, 2] - x[:, 2, None] * P[:, 1],
                     x[:, 0, None] * P[:, 1] - x[:, 1, None] * P[:, 0]]
        X = np.linalg.svd(np.stack(rows, axis=1))[2][:, -1]  # (N, 4)
        w = X[:, 3]
        finite = np.abs(w) >= AT_INFINITY_W_TOL * np.abs(X).max(axis=1)
        d = np.stack([np.einsum("nj,nj->n", P[:, 2], X) for P in cams], axis=1)
        d = d / np.where(finite, w, 1.0)[:, None]
        total += finite
        front += finite & np.all(d > 0, axis=1)
        back += finite & np.all(d < 0, axis=1)
    return front, back, total


def centres(R2, R3, t):
    """(N, 3, 4) homogeneous centres (0,0,0,1), (−R2ᵀt2, 1), (−R3ᵀt3, 1)."""
    N = len(R2)
    Z = np.zeros((N, 3, 4), complex)
    Z[:, 0, 3] = 1.0
    Z[:, 1, :3] = -np.einsum("nji,nj->ni", R2, t[:, :3])
    Z[:, 2, :3] = -np.einsum("nji,nj->ni", R3, t[:, 3:])
    Z[:, 1:, 3] = 1.0
    return Z


def centre_ratios(R2, R3, t):
    """σ3/σ1 of the three unit centres: near 0 when they are nearly collinear."""
    if real_checks.is_real(R2, R3, t):
        return real_warning_tests(R2, R3, t, [])[0]
    Z = centres(R2, R3, t)
    Z /= np.linalg.norm(Z, axis=2, keepdims=True)
    sv = np.linalg.svd(Z, compute_uv=False)
    return sv[:, 2] / sv[:, 0]


def epipole_warnings(R2, R3, t, correspondences):
    """Lemma 10's avoidance of epipoles, for N configurations at once: per solution, a
    list of warnings for points at an epipole and lines through one. A view's data is
    (3,) for all N or (N, 3), as in tight_residuals."""
    N = len(R2)
    kinds = [k for k, _ in correspondences]
    if real_checks.is_real(R2, R3, t, *(v for _, vs in correspondences for v in vs)):
        close = real_warning_tests(R2, R3, t, correspondences)[1]
        out = [[] for _ in range(N)]
        # in the order of the correspondences, then views, as the numpy form sorts them
        for n, ci, v, w in zip(*np.nonzero(close)):
            out[n].append(_epipole_warning(kinds, ci, v, w))
        return out
    cams = [reference_camera(N),
            np.concatenate([R2, t[:, :3, None]], axis=2),
            np.concatenate([R3, t[:, 3:, None]], axis=2)]
    Z = centres(R2, R3, t)
    out = [[] for _ in range(N)]
    for v in range(3):
        # every correspondence's feature in view v at once: (N, C, 3) unit vectors
        feats = np.stack([_unit_rows(vs[v], N) for _, vs in correspondences], axis=1)
        is_line = np.array([k[v] == "L" for k in kinds])
        for w in range(3):
            if w == v:
                continue
            e = np.einsum("nij,nj->ni", cams[v], Z[:, w])  # (N, 3) epipole of w in v
            ne = np.linalg.norm(e, axis=1)
            ne = np.where(ne > 0, ne, np.inf)[:, None]
            through = np.abs(np.einsum("nj,ncj->nc", e, feats)) / ne  # lines: |l·e| / |e|
            at = np.linalg.norm(np.cross(e[:, None, :], feats), axis=2) / ne
            close = np.where(is_line[None], through, at) < EPIPOLE_TOL  # (N, C)
            for n, ci in zip(*np.nonzero(close)):
                out[n].append(_epipole_warning(kinds, ci, v, w))
    # in the order of the correspondences, as they are read
    for n in range(N):
        out[n].sort(key=lambda m: int(m.split(" ", 2)[1]))
    return out


def _epipole_warning(kinds, ci, v, w):
    what = "a line through" if kinds[ci][v] == "L" else "a point at"
    return (f"correspondence {ci} ({kinds[ci]}): {what} the epipole of view {w} in view "
            f"{v} (Lemma 10's converse may not apply)")


def real_warning_tests(R2, R3, t, correspondences):
    """(centre ratios (N,), epipole flags (N, C, 3, 3): [n, c, v, w] feature c of view v
    at / through the epipole of view w) of N real configurations (real_checks)."""
    N = len(R2)
    ratios = np.empty(N)
    close = np.zeros((N, len(correspondences), 3, 3), bool)
    real_checks.warning_tests_into(
        real_checks.kind_codes_of(correspondences),
        real_checks.data_array(correspondences, N),
        real_checks.camera_array(R2, t[:, :3], R3, t[:, 3:]), ratios, close)
    return ratios, close

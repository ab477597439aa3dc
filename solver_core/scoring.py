"""Errors of point and line tracks under camera hypotheses, in pixels (RANSAC scoring).

A hypothesis is three calibrated cameras P_v = [R_v | t_v] (H, 3, 3, 4); the pixel
cameras are K_v P_v. Errors are squared pixel distances, one per track: the largest
over the three views, so that a track is an inlier only when all its views agree.

- Point track: triangulated from its three calibrated views by linear least squares
  on the algebraic rows x_v (P_v)_3 − (P_v)_1, y_v (P_v)_3 − (P_v)_2 (inhomogeneous: X
  finite), then reprojected; the squared distance to the observed pixel. A point
  behind a camera (depth ≤ 0) gets +inf: cheirality rejects it whatever the pixels say.
- Line track: the 3D line closest to its three back-projected planes (line_by_planes),
  projected into each view; the mean squared distance of the view's two observed
  endpoints to it. (For lines given as infinite lines, the endpoints are the two
  points that estimation_input synthesises.) A line whose 3D points at view A's
  endpoints are behind a camera gets +inf (line_in_front).

The kernels take arrays and write into an output array; no Python objects.
"""

import numpy as np
from numba import njit

NO_POINT = np.inf


@njit(cache=True)
def pixel_cams_into(K, cams, out):
    """out (3, 3, 4) = K_v @ cams_v."""
    for v in range(3):
        for i in range(3):
            for j in range(4):
                s = 0.0
                for k in range(3):
                    s += K[v, i, k] * cams[v, k, j]
                out[v, i, j] = s


@njit(cache=True)
def triangulate_point(cams, x, X):
    """Linear least-squares point X (3,) of calibrated views x (3, 3); False if the
    normal equations are singular."""
    M = np.zeros((3, 3))
    b = np.zeros(3)
    a = np.zeros(4)
    for v in range(3):
        w = x[v, 2]
        xv, yv = x[v, 0] / w, x[v, 1] / w
        for r in range(2):
            c = xv if r == 0 else yv
            for j in range(4):
                a[j] = c * cams[v, 2, j] - cams[v, r, j]
            for i in range(3):
                b[i] -= a[i] * a[3]
                for j in range(3):
                    M[i, j] += a[i] * a[j]
    c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    c01 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    c02 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    det = M[0, 0] * c00 + M[0, 1] * c01 + M[0, 2] * c02
    scale = M[0, 0] * M[1, 1] * M[2, 2]
    if not (abs(det) > 1e-14 * abs(scale)) or scale == 0.0:
        return False
    inv = np.empty((3, 3))
    inv[0, 0] = c00
    inv[1, 0] = c01
    inv[2, 0] = c02
    inv[0, 1] = M[0, 2] * M[2, 1] - M[0, 1] * M[2, 2]
    inv[1, 1] = M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]
    inv[2, 1] = M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]
    inv[0, 2] = M[0, 1] * M[1, 2] - M[0, 2] * M[1, 1]
    inv[1, 2] = M[0, 2] * M[1, 0] - M[0, 0] * M[1, 2]
    inv[2, 2] = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    for i in range(3):
        X[i] = (inv[i, 0] * b[0] + inv[i, 1] * b[1] + inv[i, 2] * b[2]) / det
    return True


@njit(cache=True)
def point_errors(cams, K, x, px, out):
    """out[h, n]: max over views of the squared pixel reprojection error of point track
    n (calibrated x (N, 3, 3), pixels px (N, 3, 2)) under hypothesis h; +inf behind a
    camera or when the point cannot be triangulated."""
    H = cams.shape[0]
    N = x.shape[0]
    KP = np.empty((3, 3, 4))
    X = np.empty(3)
    for h in range(H):
        pixel_cams_into(K, cams[h], KP)
        for n in range(N):
            if not triangulate_point(cams[h], x[n], X):
                out[h, n] = NO_POINT
                continue
            worst = 0.0
            for v in range(3):
                z = cams[h, v, 2, 3]
                for k in range(3):
                    z += cams[h, v, 2, k] * X[k]
                if not z > 0.0:
                    worst = NO_POINT
                    break
                p0 = KP[v, 0, 3]
                p1 = KP[v, 1, 3]
                p2 = KP[v, 2, 3]
                for k in range(3):
                    p0 += KP[v, 0, k] * X[k]
                    p1 += KP[v, 1, k] * X[k]
                    p2 += KP[v, 2, k] * X[k]
                du = p0 / p2 - px[n, v, 0]
                dv = p1 / p2 - px[n, v, 1]
                e = du * du + dv * dv
                if e > worst:
                    worst = e
            out[h, n] = worst


@njit(cache=True)
def _plane(cam, l, out):
    """out (4,) = cam^T l: the plane back-projected from image line l."""
    for j in range(4):
        out[j] = cam[0, j] * l[0] + cam[1, j] * l[1] + cam[2, j] * l[2]


@njit(cache=True)
def line_image(KP, X0, d, out):
    """out (3,): the pixel line of the 3D line through X0 with direction d under the
    pixel camera KP (3, 4): the join of X0's image and the vanishing point of d."""
    p = np.empty(3)
    q = np.empty(3)
    for i in range(3):
        p[i] = KP[i, 3] + KP[i, 0] * X0[0] + KP[i, 1] * X0[1] + KP[i, 2] * X0[2]
        q[i] = KP[i, 0] * d[0] + KP[i, 1] * d[1] + KP[i, 2] * d[2]
    out[0] = p[1] * q[2] - p[2] * q[1]
    out[1] = p[2] * q[0] - p[0] * q[2]
    out[2] = p[0] * q[1] - p[1] * q[0]


@njit(cache=True)
def line_by_planes(cams, l, X1, X2):
    """The 3D line of a track: spanned by the points X1, X2 (4,) (homogeneous) that
    lie closest to the three back-projected planes cams_v^T l_v (each scaled to a unit
    normal, so that π·X is a distance): the two smallest eigenvectors of Σ π πᵀ. A
    two-view transfer instead is as ill-conditioned as the two planes are close to
    parallel (measured on object scenes with 1 px noise: up to 100 px off where the
    three-plane line is within 2 px)."""
    M = np.zeros((4, 4))
    pi = np.empty(4)
    for v in range(3):
        for j in range(4):
            pi[j] = cams[v, 0, j] * l[v, 0] + cams[v, 1, j] * l[v, 1] + cams[v, 2, j] * l[v, 2]
        n2 = pi[0] * pi[0] + pi[1] * pi[1] + pi[2] * pi[2]
        if not n2 > 0.0:
            return False
        for i in range(4):
            for j in range(4):
                M[i, j] += pi[i] * pi[j] / n2
    w, V = np.linalg.eigh(M)
    for i in range(4):
        X1[i] = V[i, 0]
        X2[i] = V[i, 1]
    return True


@njit(cache=True)
def line_in_front(cams, KP, X1, X2, seg):
    """Cheirality of a line track: the 3D points of the line seen at view A's two
    observed endpoints (the line's point whose image is nearest each) are in front of
    all three cameras. Negating t keeps every line image, so for lines this is what
    tells a configuration from its mirror."""
    p = np.empty(3)
    q = np.empty(3)
    for i in range(3):
        p[i] = KP[0, i, 0] * X1[0] + KP[0, i, 1] * X1[1] + KP[0, i, 2] * X1[2] + KP[0, i, 3] * X1[3]
        q[i] = KP[0, i, 0] * X2[0] + KP[0, i, 1] * X2[1] + KP[0, i, 2] * X2[2] + KP[0, i, 3] * X2[3]
    for k in range(2):
        e0, e1, e2 = seg[0, k, 0], seg[0, k, 1], 1.0
        # (p + s q) × e = c1 + s c2: the s that makes the image nearest e
        c10, c11, c12 = p[1] * e2 - p[2] * e1, p[2] * e0 - p[0] * e2, p[0] * e1 - p[1] * e0
        c20, c21, c22 = q[1] * e2 - q[2] * e1, q[2] * e0 - q[0] * e2, q[0] * e1 - q[1] * e0
        den = c20 * c20 + c21 * c21 + c22 * c22
        if not den > 0.0:
            continue
        sv = -(c10 * c20 + c11 * c21 + c12 * c22) / den
        w = X1[3] + sv * X2[3]
        if w == 0.0:
            continue
        for v in range(3):
            z = 0.0
            for j in range(4):
                z += cams[v, 2, j] * (X1[j] + sv * X2[j])
            if not z / w > 0.0:
                return False
    return True


@njit(cache=True)
def line_errors(cams, K, l, seg, out):
    """out[h, m]: max over views of the mean squared pixel distance of the view's
    observed endpoints seg[m, v] (2, 2) to the image of the track's 3D line
    (line_by_planes of the calibrated lines l (M, 3, 3)) under hypothesis h."""
    H = cams.shape[0]
    M = l.shape[0]
    KP = np.empty((3, 3, 4))
    X1 = np.empty(4)
    X2 = np.empty(4)
    p = np.empty(3)
    q = np.empty(3)
    for h in range(H):
        pixel_cams_into(K, cams[h], KP)
        for m in range(M):
            if not line_by_planes(cams[h], l[m], X1, X2) or not line_in_front(
                    cams[h], KP, X1, X2, seg[m]):
                out[h, m] = NO_POINT
                continue
            worst = 0.0
            for v in range(3):
                for i in range(3):
                    p[i] = (KP[v, i, 0] * X1[0] + KP[v, i, 1] * X1[1] + KP[v, i, 2] * X1[2]
                            + KP[v, i, 3] * X1[3])
                    q[i] = (KP[v, i, 0] * X2[0] + KP[v, i, 1] * X2[1] + KP[v, i, 2] * X2[2]
                            + KP[v, i, 3] * X2[3])
                i0 = p[1] * q[2] - p[2] * q[1]
                i1 = p[2] * q[0] - p[0] * q[2]
                i2 = p[0] * q[1] - p[1] * q[0]
                nrm = np.sqrt(i0 * i0 + i1 * i1)
                if not nrm > 0.0:
                    worst = NO_POINT
                    break
                e = 0.0
                for k in range(2):
                    r = (i0 * seg[m, v, k, 0] + i1 * seg[m, v, k, 1] + i2) / nrm
                    e += 0.5 * r * r
                if e > worst:
                    worst = e
            out[h, m] = worst


def errors(cams, K, x, px, l, seg):
    """(H, N + M) squared pixel errors of every point then line track under the
    hypotheses cams (H, 3, 3, 4)."""
    cams = np.ascontiguousarray(cams, dtype=float)
    H = len(cams)
    out = np.empty((H, len(x) + len(l)))
    if len(x):
        point_errors(cams, K, x, px, out[:, :len(x)])
    if len(l):
        line_errors(cams, K, l, seg, out[:, len(x):])
    return out

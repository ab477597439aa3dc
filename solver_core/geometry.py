"""Camera geometry for three calibrated views (Kileel, "Minimal problems for the
calibrated trifocal variety"; conventions of DESIGN.md sections 2, 3, 6, 8).

Pure numpy. Every algebraic function accepts complex128 as well as real input and
uses bilinear products only (no complex conjugation); Hermitian norms appear only
where a vector or matrix is scaled to unit size, which never changes a zero set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Scene",
    "camera_centre",
    "canonical_order",
    "centres_independent",
    "constraint_rows",
    "cross_matrix",
    "make_correspondence",
    "project_line",
    "project_point",
    "quaternion_to_rotation",
    "random_rotation",
    "rotation_about_axis",
    "rotation_to_quaternion",
    "stacked_rows",
    "synthetic_scene",
    "theorem8_matrices",
    "tight_residual",
    "tight_residual_max",
    "trifocal_tensor",
    "trifocal_tensor_from_cameras",
]

from .kinds import KINDS5
from .tolerances import AT_INFINITY_W_TOL, CENTRES_TOL, RANK_DEFICIENT_CAMERA_TOL


def _hnorm(a) -> float:
    """Hermitian (Frobenius) norm, used for scaling only."""
    return float(np.linalg.norm(np.asarray(a).ravel()))


def _unit(a):
    """a scaled to unit Hermitian norm (a zero array is returned unchanged)."""
    a = np.asarray(a)
    n = _hnorm(a)
    return a / n if n > 0 else a


def _dtype_of(*arrays):
    """complex128 if any input is complex, else float64."""
    return np.result_type(np.float64, *[np.asarray(a).dtype for a in arrays])


# ----------------------------------------------------------------------------------
# Rotations and quaternions
# ----------------------------------------------------------------------------------


def quaternion_to_rotation(q):
    """Formula (4) of the paper: the 3x3 matrix R(a, b, c, d), NOT normalised.

    Equals (q.q) * rotation, where q.q = a^2+b^2+c^2+d^2 is the bilinear square, so for
    complex q one has R R^T = (q.q)^2 I and det R = (q.q)^3. Accepts shape (..., 4).
    """
    q = np.asarray(q)
    a, b, c, d = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
        [2 * (b * c + a * d), a * a + c * c - b * b - d * d, 2 * (c * d - a * b)],
        [2 * (b * d - a * c), 2 * (c * d + a * b), a * a + d * d - b * b - c * c],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rotation_to_quaternion(R):
    """A quaternion q with q.q = 1 and quaternion_to_rotation(q) == R.

    For a real rotation the result is a real unit quaternion (sign: largest component
    positive). Shepperd's method: of the four candidates 4a^2 = 1+tr, 4b^2 = 1+R00-R11-R22,
    ... the largest (in modulus) is square-rooted, so the division is never by a small
    number. Also works for R in SO(3, C) with complex square roots (bilinear q.q = 1).
    """
    R = np.asarray(R)
    real = not np.iscomplexobj(R)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    # 4*q_m^2 for m = a, b, c, d
    cand = np.array([1 + tr,
                     1 + R[0, 0] - R[1, 1] - R[2, 2],
                     1 - R[0, 0] + R[1, 1] - R[2, 2],
                     1 - R[0, 0] - R[1, 1] + R[2, 2]])
    m = int(np.argmax(np.abs(cand)))
    # Off-diagonal combinations: 4ab, 4ac, 4ad, 4bc, 4bd, 4cd.
    ab4 = R[2, 1] - R[1, 2]
    ac4 = R[0, 2] - R[2, 0]
    ad4 = R[1, 0] - R[0, 1]
    bc4 = R[1, 0] + R[0, 1]
    bd4 = R[0, 2] + R[2, 0]
    cd4 = R[2, 1] + R[1, 2]
    # Real input: clip rounding below zero so the root stays real.
    s = np.sqrt(max(cand[m].real, 0.0)) if real else np.sqrt(complex(cand[m]))
    h = 2 * s  # = 4 q_m
    if m == 0:
        q = np.array([s / 2, ab4 / h, ac4 / h, ad4 / h])
    elif m == 1:
        q = np.array([ab4 / h, s / 2, bc4 / h, bd4 / h])
    elif m == 2:
        q = np.array([ac4 / h, bc4 / h, s / 2, cd4 / h])
    else:
        q = np.array([ad4 / h, bd4 / h, cd4 / h, s / 2])
    if real:
        # Canonical sign for real input: largest entry positive.
        q = q * np.sign(q[np.argmax(np.abs(q))])
    return q


def rotation_about_axis(axis, angle):
    """Real rotation by `angle` radians about `axis` (Rodrigues)."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    half = 0.5 * angle
    q = np.concatenate([[np.cos(half)], np.sin(half) * axis])
    return quaternion_to_rotation(q)


def random_rotation(rng, max_angle=None):
    """A random real rotation: Haar-uniform if max_angle is None, else a rotation about
    a uniformly random axis by an angle uniform in [0, max_angle]."""
    if max_angle is None:
        q = rng.standard_normal(4)
        return quaternion_to_rotation(q / np.linalg.norm(q))
    axis = rng.standard_normal(3)
    return rotation_about_axis(axis, rng.uniform(0.0, max_angle))


def cross_matrix(v):
    """[v]x, the matrix with [v]x @ w == v x w (bilinear in v); of each row for v of
    shape (..., 3): (..., 3, 3)."""
    v = np.asarray(v)
    X = np.zeros(v.shape + (3,), v.dtype)
    X[..., 0, 1], X[..., 0, 2] = -v[..., 2], v[..., 1]
    X[..., 1, 0], X[..., 1, 2] = v[..., 2], -v[..., 0]
    X[..., 2, 0], X[..., 2, 1] = -v[..., 1], v[..., 0]
    return X


# ----------------------------------------------------------------------------------
# Trifocal tensor
# ----------------------------------------------------------------------------------


def trifocal_tensor(R2, t2, R3, t3):
    """Closed form of DESIGN §3 for A = [I|0], B = [R2|t2], C = [R3|t3]:
    T[i,j,k] = R2[j,i] t3[k] - t2[j] R3[k,i]. Shape (3,3,3); vec(T) = T.reshape(27).

    Equal entry by entry (no sign or scale) to trifocal_tensor_from_cameras(A, B, C).
    """
    R2, t2, R3, t3 = (np.asarray(a) for a in (R2, t2, R3, t3))
    return np.einsum("ji,k->ijk", R2, t3) - np.einsum("j,ki->ijk", t2, R3)


def trifocal_tensor_from_cameras(A, B, C):
    """Definition 12 of the paper, for any three 3x4 cameras.

    T[i,j,k] = (-1)^i det[ a_p | a_q | b_j | c_k ]  (0-based i; p < q the two indices
    other than i), where a_p, b_j, c_k are columns of A^T, B^T, C^T (rows of A, B, C).
    This natural column order (remaining A columns ascending, then B, then C) is the
    one of the paper's derivation (T_1jk = det(a2|a3|b_j|c_k), T_2jk = -det(a1|a3|...),
    T_3jk = det(a1|a2|...)) and agrees EXACTLY with trifocal_tensor when A = [I|0].
    Transforming all cameras by h (A h, B h, C h) multiplies T by det(h).
    """
    A, B, C = (np.asarray(P) for P in (A, B, C))
    dtype = _dtype_of(A, B, C)
    # M[i, j, k] is the 4x4 matrix with columns a_p, a_q, b_j, c_k.
    M = np.empty((3, 3, 3, 4, 4), dtype=dtype)
    for i in range(3):
        p, q = [m for m in range(3) if m != i]
        M[i, :, :, :, 0] = A[p]
        M[i, :, :, :, 1] = A[q]
        M[i, :, :, :, 2] = B[:, None, :]
        M[i, :, :, :, 3] = C[None, :, :]
    T = np.linalg.det(M)
    sign = np.array([1.0, -1.0, 1.0])
    return sign[:, None, None] * T


def _contract(T, x=None, y=None, z=None):
    """T(x, y, z) with any subset of slots filled (None leaves the slot free)."""
    T = np.asarray(T)
    if x is not None:
        T = np.tensordot(np.asarray(x), T, axes=(0, 0))
    if y is not None:
        T = np.tensordot(np.asarray(y), T, axes=(0, 0 if x is not None else 1))
    if z is not None:
        T = np.tensordot(T, np.asarray(z), axes=(-1, 0))
    return T


def constraint_rows(kind, views):
    """Rows r (shape (k, 27)) of Prop. 13 with r . vec(T) = 0 for data consistent with
    the cameras of T (vec(T) index 9i+3j+k). Bilinear in the data, complex-safe.

    PLL (x,l',l''):  T(x,l',l'')                                  1 row
    LLL (l,l',l''):  [l]x T(-,l',l'')                             3 rows
    PLP (x,l',x''):  [x'']x T(x,l',-)                             3 rows
    PPL (x,x',l''):  [x']x T(x,-,l'')                             3 rows
    PPP (x,x',x''):  [x']x T(x,-,-) [x'']x, T(x,-,-)_jk = sum_i x_i T_ijk,
                     row 3a+b is entry (a, b)                      9 rows
    """
    u, v, w = (np.asarray(a)[None] for a in views)
    return constraint_rows_many(kind, u, v, w)[0]


def constraint_rows_many(kind, u, v, w):
    """constraint_rows of N instances of one kind at once, views u, v, w as (N, 3):
    (N, k, 27), each instance's rows bit for bit those it gets alone."""
    if kind == "PLL":
        r = np.einsum("ni,nj,nk->nijk", u, v, w)[:, None]
    elif kind == "LLL":
        r = np.einsum("nai,nj,nk->naijk", cross_matrix(u), v, w)
    elif kind == "PLP":
        r = np.einsum("ni,nj,nak->naijk", u, v, cross_matrix(w))
    elif kind == "PPL":
        r = np.einsum("ni,naj,nk->naijk", u, cross_matrix(v), w)
    elif kind == "PPP":
        r = np.einsum("ni,naj,nkb->nabijk", u, cross_matrix(v), cross_matrix(w))
    else:
        raise ValueError(f"constraint_rows: kind {kind!r} gives no linear rows on T")
    return r.reshape(len(u), -1, 27)


# ----------------------------------------------------------------------------------
# Tight (Theorem 8) residual
# ----------------------------------------------------------------------------------

# Kinds outside Prop. 13 are the same geometry with the views permuted: (new kind,
# order of the views/cameras handed on).
_RELABEL = {"LPP": ("PPL", (1, 2, 0)), "LPL": ("PLL", (1, 0, 2)), "LLP": ("PLL", (2, 0, 1))}


def theorem8_matrices(kind, views, A, B, C):
    """Theorem 8's matrices of one correspondence as a list of (matrix, allowed rank);
    inputs are used as given (tight_residual does the unit scaling). PLL has none
    (its condition is the trilinear form); LPP, LPL, LLP are handled by relabelling."""
    if kind in _RELABEL:
        new_kind, perm = _RELABEL[kind]
        cams = (A, B, C)
        return theorem8_matrices(new_kind, tuple(views[p] for p in perm),
                                 *(cams[p] for p in perm))
    u, v, w = (np.asarray(a) for a in views)
    A, B, C = (np.asarray(P) for P in (A, B, C))
    dtype = _dtype_of(u, v, w, A, B, C)

    def two_view(P, x, Q, y):
        # [[P, x, 0], [Q, 0, y]] (6x6): singular iff the epipolar condition holds.
        M = np.zeros((6, 6), dtype=dtype)
        M[:3, :4], M[:3, 4] = P, x
        M[3:, :4], M[3:, 5] = Q, y
        return M

    if kind == "PPP":
        M = np.zeros((9, 7), dtype=dtype)
        M[0:3, :4], M[0:3, 4] = A, u
        M[3:6, :4], M[3:6, 5] = B, v
        M[6:9, :4], M[6:9, 6] = C, w
        return [(M, 6), (two_view(A, u, B, v), 5), (two_view(A, u, C, w), 5),
                (two_view(B, v, C, w), 5)]
    if kind in ("PPL", "PLP"):
        # PPL: point in B, line in C; PLP: point in C, line in B.
        P2, x2, P3, l3 = (B, v, C, w) if kind == "PPL" else (C, w, B, v)
        M = np.zeros((7, 6), dtype=dtype)
        M[0:3, :4], M[0:3, 4] = A, u
        M[3:6, :4], M[3:6, 5] = P2, x2
        M[6, :4] = l3 @ P3
        return [(M, 5)]
    if kind == "LLL":
        return [(np.stack([A.T @ u, B.T @ v, C.T @ w], axis=1), 2)]
    if kind == "PLL":
        return []
    raise ValueError(f"unknown correspondence kind {kind!r}")


def tight_residual(kind, views, A, B, C):
    """DESIGN §6 tight residual of one correspondence: scale every data vector and
    camera to unit norm, then sigma_{r+1}/sigma_1 of each Theorem 8 matrix (r = the
    allowed rank); PPP takes the max over its 9x7 matrix and three 6x6 two-view
    matrices. PLL: |T(x,l',l'')| / (|T| |x| |l'| |l''|) with T of Definition 12 (any
    cameras, not only A = [I|0]). ~1e-15 for consistent data; inf if T = 0 (identical
    centres, where the PLL condition says nothing). Also accepts LPP, LPL, LLP."""
    if kind in _RELABEL:
        new_kind, perm = _RELABEL[kind]
        cams = (A, B, C)
        return tight_residual(new_kind, tuple(views[p] for p in perm),
                              *(cams[p] for p in perm))
    views = tuple(_unit(a) for a in views)
    A, B, C = (_unit(P) for P in (A, B, C))
    if kind == "PLL":
        T = trifocal_tensor_from_cameras(A, B, C)
        nT = _hnorm(T)
        if nT == 0.0:
            return np.inf
        return float(abs(_contract(T, *views))) / nT
    worst = 0.0
    for M, r in theorem8_matrices(kind, views, A, B, C):
        s = np.linalg.svd(M, compute_uv=False)
        worst = max(worst, float(s[r] / s[0]))
    return worst


def tight_residual_max(correspondences, A, B, C):
    """Max of tight_residual over a list of (kind, views); 0.0 for an empty list."""
    return max((tight_residual(k, v, A, B, C) for k, v in correspondences), default=0.0)


# ----------------------------------------------------------------------------------
# Centres
# ----------------------------------------------------------------------------------


def camera_centre(P):
    """Homogeneous centre of a 3x4 camera: c with P @ c = 0, unit Hermitian norm.

    Cofactor formula c_m = (-1)^m det(P without column m), polynomial in P and hence
    complex-safe; falls back to an SVD null vector when P has rank < 3 (cofactors 0).
    For P = [R|t] with R a rotation, c is proportional to (-R^T t, 1).
    """
    P = np.asarray(P)
    c = np.array([(-1) ** m * np.linalg.det(np.delete(P, m, axis=1)) for m in range(4)])
    if _hnorm(c) <= RANK_DEFICIENT_CAMERA_TOL * max(_hnorm(P), 1e-300) ** 3:
        # Rank-deficient camera: any null vector will do; conj because P = U S V^H.
        c = np.linalg.svd(P)[2][-1].conj()
    return _unit(c)


def centres_independent(A, B, C, tol=CENTRES_TOL):
    """(sigma3/sigma1 > tol, sigma3/sigma1) for the 3x4 matrix of unit centres: the
    three centres span a plane in P^3 (are not collinear, Prop. 11) iff this is large."""
    Z = np.stack([camera_centre(P) for P in (A, B, C)])
    s = np.linalg.svd(Z, compute_uv=False)
    ratio = float(s[2] / s[0])
    return ratio > tol, ratio


# ----------------------------------------------------------------------------------
# Synthetic scenes
# ----------------------------------------------------------------------------------


def _homog(X):
    X = np.asarray(X)
    return np.append(X, 1.0) if X.shape[0] == 3 else X


def project_point(P, X):
    """Image of a 3D point X (3-vector or homogeneous 4-vector) under the 3x4 camera P,
    scaled to third coordinate 1 (normalised image coordinates) when that is nonzero,
    else to unit norm."""
    x = np.asarray(P) @ _homog(X)
    return x / x[2] if abs(x[2]) > AT_INFINITY_W_TOL * _hnorm(x) else _unit(x)


def project_line(P, X1, X2):
    """Image line (unit-norm l with l . x = 0) through the projections of X1 and X2."""
    P = np.asarray(P)
    return _unit(np.cross(P @ _homog(X1), P @ _homog(X2)))


def _depth(P, X):
    # Depth sign of X in P: third image coordinate, oriented by det of P's left block.
    P = np.asarray(P).real
    return (P @ _homog(X))[2] * np.sign(np.linalg.det(P[:, :3]))


@dataclass
class Scene:
    """A real calibrated three-view scene in normal form A=[I|0], B=[R2|t2], C=[R3|t3]."""

    R2: np.ndarray
    t2: np.ndarray
    R3: np.ndarray
    t3: np.ndarray
    depth_range: tuple = (3.0, 8.0)
    half_fov: float = 0.5  # |x/z|, |y/z| <= half_fov in A

    @property
    def A(self):
        return np.hstack([np.eye(3), np.zeros((3, 1))])

    @property
    def B(self):
        return np.hstack([self.R2, self.t2[:, None]])

    @property
    def C(self):
        return np.hstack([self.R3, self.t3[:, None]])

    @property
    def cams(self):
        return (self.A, self.B, self.C)

    def tensor(self):
        """The true trifocal tensor (closed form)."""
        return trifocal_tensor(self.R2, self.t2, self.R3, self.t3)

    def sample_point(self, rng):
        """A 3D point (inhomogeneous) of the cloud: depth in A uniform in depth_range,
        inside A's field of view; in front of all three cameras by construction."""
        z = rng.uniform(*self.depth_range)
        return np.array([*(z * rng.uniform(-self.half_fov, self.half_fov, 2)), z])

    def correspondence(self, kind, rng):
        """make_correspondence with this scene's cameras and point cloud."""
        return make_correspondence(kind, self.cams, rng, sampler=self.sample_point)


def synthetic_scene(rng, max_angle=0.3, t_range=(0.5, 1.0), depth_range=(3.0, 8.0),
                    half_fov=0.5):
    """Random real scene: rotations about random axes by angles <= max_angle, translation
    norms in t_range. With the defaults every point of the cloud (depth 3..8 in A, |x/z|,
    |y/z| <= 0.5) has depth > 0.8 in B and C: its direction is within 35 deg of A's axis,
    so within 52 deg of B's, giving (R X)_z >= 3 cos 52deg > 1.8 > |t|."""
    def motion():
        t = _unit(rng.standard_normal(3)) * rng.uniform(*t_range)
        return random_rotation(rng, max_angle), t

    R2, t2 = motion()
    R3, t3 = motion()
    return Scene(R2, t2, R3, t3, depth_range=tuple(depth_range), half_fov=half_fov)


def _default_sampler(cams, rng):
    """3D points for make_correspondence: real cameras -> points of the depth-3..8 cloud
    of the first camera that lie in front of all three; complex -> random complex."""
    if any(np.iscomplexobj(P) for P in cams):
        return lambda r: r.standard_normal(4) + 1j * r.standard_normal(4)
    A = np.asarray(cams[0], dtype=float)

    def sample(r):
        for _ in range(1000):
            z = r.uniform(3.0, 8.0)
            d = np.array([*(z * r.uniform(-0.5, 0.5, 2)), z])
            # The point A images at d (exactly d itself when A = [I|0]).
            X = np.linalg.solve(A[:, :3], d - A[:, 3])
            if all(_depth(P, X) > 0 for P in cams):
                return X
        raise RuntimeError("no 3D point in front of all three cameras")

    return sample


def make_correspondence(kind, cams, rng, sampler=None):
    """A correspondence (kind, views) consistent with cams = (A, B, C), any of the eight
    kinds. LLL: one 3D line seen in all three views. Otherwise one 3D point X: views
    marked P are its images, views marked L are lines through its image and the image of
    a fresh random 3D point (a different one per view). Real cameras use points in front
    of all cameras; complex cameras use random complex points."""
    if len(kind) != 3 or set(kind) - {"P", "L"}:
        raise ValueError(f"unknown correspondence kind {kind!r}")
    sample = sampler if sampler is not None else _default_sampler(cams, rng)
    if kind == "LLL":
        X1, X2 = sample(rng), sample(rng)
        return kind, tuple(project_line(P, X1, X2) for P in cams)
    X = sample(rng)
    views = tuple(project_point(P, X) if f == "P" else project_line(P, X, sample(rng))
                  for f, P in zip(kind, cams))
    return kind, views


def canonical_order(correspondences):
    """Correspondences (kind, views) sorted by canonical kind (KINDS5), the user's order
    within a kind: the row order a problem's randomiser expects."""
    rank = {k: i for i, k in enumerate(KINDS5)}
    return sorted(correspondences, key=lambda kv: rank[kv[0]])


def stacked_rows(correspondences):
    """All Prop. 13 rows (k × 27) of (kind, views) correspondences, in their order."""
    return np.vstack([constraint_rows(k, v) for k, v in correspondences])


def stacked_rows_many(corrs):
    """stacked_rows of N instances with one sequence of kinds (the canonically ordered
    correspondences of one problem): (N, k, 27)."""
    parts = []
    for c, (kind, _) in enumerate(corrs[0]):
        u, v, w = (np.array([corr[c][1][j] for corr in corrs]) for j in range(3))
        parts.append(constraint_rows_many(kind, u, v, w))
    return np.concatenate(parts, axis=1)

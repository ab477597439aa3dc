"""Square polynomial systems of the form  L · Φ(x) = 0  on a fixed affine chart.

Φ is a vector of features of the unknowns x:
- KIND_TRIFOCAL: Φ(x) = vec(T) for x = (q2, q3, t2, t3) ∈ C^14 (DESIGN §3):
  T[i,j,k] = R2[j,i]·t3[k] − t2[j]·R3[k,i], R = quaternion_to_rotation(q) unnormalised.
  Three random complex affine patches α·q2 = 1, β·q3 = 1, γ·(t2, t3) = 1 leave 11
  unknowns: the square system is 11 linear forms of vec(T).
- KIND_MONOMIAL: Φ_e(x) = Π_v x_v^E[e, v], for small test systems and the machinery
  tests (any polynomial system is L·(monomials)).

A parameter homotopy moves L along L(s) = P + s·Q, s ∈ [0, 1] (the gamma trick is
P = γ·L0, Q = L1 − γ·L0). The chart (patches) is eliminated linearly: one pivot
coordinate per patch is a function of the others, so Newton systems are d × d with
d = n − #patches (11 for the trifocal system), and x stays on the patches exactly.

Every kernel takes arrays and writes into preallocated outputs (no allocation in the
hot path); the Jacobian comes from the bilinear structure of T, not from an expanded
polynomial.
"""

from dataclasses import dataclass

import numpy as np
from numba import njit

KIND_MONOMIAL = 0
KIND_TRIFOCAL = 1

N_TRIFOCAL_VARS = 14
N_TRIFOCAL_FEATURES = 27
Q2, Q3, T2, T3 = slice(0, 4), slice(4, 8), slice(8, 11), slice(11, 14)


# ----------------------------------------------------------------------------------
# chart: affine patches eliminated by pivot coordinates


@dataclass(frozen=True)
class Chart:
    """Affine patches c_b · x[block_b] = 1, eliminated by one pivot coordinate each."""

    n: int  # full number of unknowns
    red_index: np.ndarray  # (d,) full index of each reduced coordinate
    pivot_of: np.ndarray  # (d,) full index of the pivot it moves, or -1
    fold_coef: np.ndarray  # (d,) d x_pivot / d x_reduced = -c_v / c_pivot
    blocks: tuple  # ((start, stop, coef ndarray), ...) for checks and projection
    pivots: np.ndarray  # (#patches,) full index of each pivot coordinate
    pivot_offset: np.ndarray  # (#patches,) 1 / c_pivot: x_p = offset + Σ fold·x_v

    @property
    def d(self):
        return len(self.red_index)

    @classmethod
    def free(cls, n):
        return cls(n, np.arange(n, dtype=np.int64), -np.ones(n, np.int64),
                   np.zeros(n, np.complex128), (), np.zeros(0, np.int64),
                   np.zeros(0, np.complex128))

    @classmethod
    def patches(cls, n, blocks):
        """blocks: sequence of (start, stop, coef) with coef·x[start:stop] = 1."""
        red, piv, fold, pivots, offset = [], [], [], [], []
        covered = np.zeros(n, bool)
        norm_blocks = []
        for start, stop, coef in blocks:
            coef = np.asarray(coef, np.complex128)
            assert coef.shape == (stop - start,)
            covered[start:stop] = True
            p = start + int(np.argmax(np.abs(coef)))  # best-conditioned pivot
            pivots.append(p)
            offset.append(1.0 / coef[p - start])
            for v in range(start, stop):
                if v != p:
                    red.append(v)
                    piv.append(p)
                    fold.append(-coef[v - start] / coef[p - start])
            norm_blocks.append((start, stop, coef))
        for v in range(n):
            if not covered[v]:
                red.append(v)
                piv.append(-1)
                fold.append(0.0)
        order = np.argsort(red, kind="stable")
        return cls(n, np.asarray(red, np.int64)[order], np.asarray(piv, np.int64)[order],
                   np.asarray(fold, np.complex128)[order], tuple(norm_blocks),
                   np.asarray(pivots, np.int64), np.asarray(offset, np.complex128))

    def residual(self, x):
        """Max |c·x_block − 1| over the patches (0 on the chart)."""
        x = np.atleast_2d(x)
        r = 0.0
        for start, stop, coef in self.blocks:
            r = max(r, float(np.max(np.abs(x[:, start:stop] @ coef - 1.0))))
        return r

    def project(self, x):
        """Scale each block of x onto its patch (x must be off the patch's zero set)."""
        x = np.array(x, np.complex128)
        for start, stop, coef in self.blocks:
            x[..., start:stop] /= (x[..., start:stop] @ coef)[..., None]
        return x


@dataclass(frozen=True)
class System:
    """Feature map Φ and chart; the linear forms L live in the homotopy, not here."""

    kind: int
    n_features: int
    chart: Chart
    exponents: np.ndarray  # (n_features, n) int64; empty for the trifocal system

    @property
    def n(self):
        return self.chart.n

    @property
    def d(self):
        return self.chart.d

    def features(self, x):
        """Φ at points x (..., n) → (..., n_features), numpy reference."""
        x = np.asarray(x, np.complex128)
        flat = x.reshape(-1, self.n)
        out = np.empty((flat.shape[0], self.n_features), np.complex128)
        for r in range(flat.shape[0]):
            features(self.kind, self.exponents, flat[r], out[r])
        return out.reshape(x.shape[:-1] + (self.n_features,))

    def alternative_charts(self):
        """The same projective system on other charts, in the order to retry lost paths
        in (paths that ran off to this chart's infinity); () where there is none.

        Points move between the charts with convert_points.
        """
        if self.kind != KIND_TRIFOCAL:
            return ()
        return tuple(alternative_trifocal_system(self, k) for k in (1, 2))

    def convert_points(self, X, dst):
        """Points X (rows) of this system in the chart of dst, one of its
        alternative_charts() or the system they came from."""
        if dst is self:
            return np.array(np.atleast_2d(X), np.complex128)
        if self.kind != KIND_TRIFOCAL or dst.kind != KIND_TRIFOCAL:
            raise ValueError("no other chart for this kind of system")
        return convert_chart(X, dst)


def trifocal_system(alpha, beta, gamma):
    """The calibrated trifocal system on patches α·q2 = 1, β·q3 = 1, γ·(t2,t3) = 1."""
    chart = Chart.patches(N_TRIFOCAL_VARS, [(0, 4, alpha), (4, 8, beta), (8, 14, gamma)])
    return System(KIND_TRIFOCAL, N_TRIFOCAL_FEATURES, chart, np.zeros((0, 0), np.int64))


def monomial_system(exponents):
    """Features x^E[e] for each row e of the exponent matrix, no patches."""
    exponents = np.asarray(exponents, np.int64)
    return System(KIND_MONOMIAL, exponents.shape[0], Chart.free(exponents.shape[1]),
                  exponents)


# ----------------------------------------------------------------------------------
# quaternion → rotation (unnormalised), its partials and Taylor series


@njit(cache=True, nogil=True, inline="always")
def rotation_into(a, b, c, d, R):
    R[0, 0] = a * a + b * b - c * c - d * d
    R[0, 1] = 2.0 * (b * c - a * d)
    R[0, 2] = 2.0 * (b * d + a * c)
    R[1, 0] = 2.0 * (b * c + a * d)
    R[1, 1] = a * a - b * b + c * c - d * d
    R[1, 2] = 2.0 * (c * d - a * b)
    R[2, 0] = 2.0 * (b * d - a * c)
    R[2, 1] = 2.0 * (c * d + a * b)
    R[2, 2] = a * a - b * b - c * c + d * d


@njit(cache=True, nogil=True)
def rotation_partials(a, b, c, d, dR):
    """dR[p] = ∂R/∂q_p (each linear in q). Real or complex, as rotation_into."""
    # ∂/∂a
    dR[0, 0, 0] = 2 * a; dR[0, 0, 1] = -2 * d; dR[0, 0, 2] = 2 * c
    dR[0, 1, 0] = 2 * d; dR[0, 1, 1] = 2 * a; dR[0, 1, 2] = -2 * b
    dR[0, 2, 0] = -2 * c; dR[0, 2, 1] = 2 * b; dR[0, 2, 2] = 2 * a
    # ∂/∂b
    dR[1, 0, 0] = 2 * b; dR[1, 0, 1] = 2 * c; dR[1, 0, 2] = 2 * d
    dR[1, 1, 0] = 2 * c; dR[1, 1, 1] = -2 * b; dR[1, 1, 2] = -2 * a
    dR[1, 2, 0] = 2 * d; dR[1, 2, 1] = 2 * a; dR[1, 2, 2] = -2 * b
    # ∂/∂c
    dR[2, 0, 0] = -2 * c; dR[2, 0, 1] = 2 * b; dR[2, 0, 2] = 2 * a
    dR[2, 1, 0] = 2 * b; dR[2, 1, 1] = 2 * c; dR[2, 1, 2] = 2 * d
    dR[2, 2, 0] = -2 * a; dR[2, 2, 1] = 2 * d; dR[2, 2, 2] = -2 * c
    # ∂/∂d
    dR[3, 0, 0] = -2 * d; dR[3, 0, 1] = -2 * a; dR[3, 0, 2] = 2 * b
    dR[3, 1, 0] = 2 * a; dR[3, 1, 1] = -2 * d; dR[3, 1, 2] = 2 * c
    dR[3, 2, 0] = 2 * b; dR[3, 2, 1] = 2 * c; dR[3, 2, 2] = 2 * d


@njit(cache=True, nogil=True)
def _rotation_series(qs, k_lo, K, Rs):
    """Taylor coefficients Rs[k], k_lo ≤ k ≤ K, of R(q(h)) for q(h) = Σ qs[k] h^k."""
    for k in range(k_lo, K + 1):
        aa = bb = cc = dd = ab = ac = ad = bc = bd = cd = 0j
        for l in range(k + 1):
            a0, b0, c0, d0 = qs[l, 0], qs[l, 1], qs[l, 2], qs[l, 3]
            a1, b1, c1, d1 = qs[k - l, 0], qs[k - l, 1], qs[k - l, 2], qs[k - l, 3]
            aa += a0 * a1; bb += b0 * b1; cc += c0 * c1; dd += d0 * d1
            ab += a0 * b1; ac += a0 * c1; ad += a0 * d1
            bc += b0 * c1; bd += b0 * d1; cd += c0 * d1
        Rs[k, 0, 0] = aa + bb - cc - dd
        Rs[k, 0, 1] = 2.0 * (bc - ad)
        Rs[k, 0, 2] = 2.0 * (bd + ac)
        Rs[k, 1, 0] = 2.0 * (bc + ad)
        Rs[k, 1, 1] = aa - bb + cc - dd
        Rs[k, 1, 2] = 2.0 * (cd - ab)
        Rs[k, 2, 0] = 2.0 * (bd - ac)
        Rs[k, 2, 1] = 2.0 * (cd + ab)
        Rs[k, 2, 2] = aa - bb - cc + dd


# ----------------------------------------------------------------------------------
# features, Jacobians and Taylor series


@njit(cache=True, nogil=True)
def features(kind, E, x, phi):
    """phi ← Φ(x)."""
    if kind == KIND_TRIFOCAL:
        R2 = np.empty((3, 3), np.complex128)
        R3 = np.empty((3, 3), np.complex128)
        rotation_into(x[0], x[1], x[2], x[3], R2)
        rotation_into(x[4], x[5], x[6], x[7], R3)
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    phi[9 * i + 3 * j + k] = R2[j, i] * x[11 + k] - x[8 + j] * R3[k, i]
    else:
        for e in range(E.shape[0]):
            v = 1.0 + 0j
            for j in range(E.shape[1]):
                for _ in range(E[e, j]):
                    v *= x[j]
            phi[e] = v


@njit(cache=True, nogil=True)
def residual_and_jacobian(kind, E, L, x, phi, F, Jx, work):
    """phi ← Φ(x), F ← L·Φ(x), Jx ← L·∂Φ/∂x  (full coordinates, m × n).

    work: complex (≥ 27·14 + 200) scratch; the trifocal branch uses the bilinear
    structure of T (about 2000 complex multiply-adds, no 27 × 14 product).
    """
    m = L.shape[0]
    features(kind, E, x, phi)
    if kind == KIND_TRIFOCAL:
        R2 = work[0:9].reshape((3, 3))
        R3 = work[9:18].reshape((3, 3))
        dR2 = work[18:54].reshape((4, 3, 3))
        dR3 = work[54:90].reshape((4, 3, 3))
        M3 = work[90:99].reshape((3, 3))  # Σ_k L[a,ijk] t3[k], indexed [i, j]
        M2 = work[99:108].reshape((3, 3))  # Σ_j L[a,ijk] t2[j], indexed [i, k]
        rotation_into(x[0], x[1], x[2], x[3], R2)
        rotation_into(x[4], x[5], x[6], x[7], R3)
        rotation_partials(x[0], x[1], x[2], x[3], dR2)
        rotation_partials(x[4], x[5], x[6], x[7], dR3)
        for a in range(m):
            for i in range(3):
                for j in range(3):
                    M3[i, j] = 0j
                    M2[i, j] = 0j
            for k in range(3):
                Jx[a, 11 + k] = 0j
                Jx[a, 8 + k] = 0j
            for i in range(3):
                for j in range(3):
                    for k in range(3):
                        l = L[a, 9 * i + 3 * j + k]
                        M3[i, j] += l * x[11 + k]
                        M2[i, k] += l * x[8 + j]
                        Jx[a, 11 + k] += l * R2[j, i]
                        Jx[a, 8 + j] -= l * R3[k, i]
            f = 0j
            for k in range(3):
                f += Jx[a, 11 + k] * x[11 + k] + Jx[a, 8 + k] * x[8 + k]
            F[a] = f  # T is linear in (t2, t3) jointly
            for p in range(4):
                g2 = 0j
                g3 = 0j
                for i in range(3):
                    for j in range(3):
                        g2 += M3[i, j] * dR2[p, j, i]
                        g3 += M2[i, j] * dR3[p, j, i]
                Jx[a, p] = g2
                Jx[a, 4 + p] = -g3
    else:
        n = x.shape[0]
        nf = E.shape[0]
        dphi = work[: nf * n].reshape((nf, n))
        for e in range(nf):
            for v in range(n):
                if E[e, v] == 0:
                    dphi[e, v] = 0j
                    continue
                g = E[e, v] + 0j
                for j in range(n):
                    p = E[e, j] - (1 if j == v else 0)
                    for _ in range(p):
                        g *= x[j]
                dphi[e, v] = g
        for a in range(m):
            f = 0j
            for e in range(nf):
                f += L[a, e] * phi[e]
            F[a] = f
            for v in range(n):
                g = 0j
                for e in range(nf):
                    g += L[a, e] * dphi[e, v]
                Jx[a, v] = g


SERIES_WORK = 18 * 8  # complex scratch of features_series for orders ≤ 7


@njit(cache=True, nogil=True)
def features_series(kind, E, xs, k_lo, K, out, work):
    """out[k] ← k-th Taylor coefficient of Φ(Σ_l xs[l] h^l), for k_lo ≤ k ≤ K.

    Incremental: orders below k_lo must be unchanged since the previous call with the
    same work array (the trifocal branch caches the rotation series there).
    """
    if kind == KIND_TRIFOCAL:
        R2s = work[0 : 9 * 8].reshape((8, 3, 3))
        R3s = work[9 * 8 : 18 * 8].reshape((8, 3, 3))
        _rotation_series(xs[:, 0:4], k_lo, K, R2s)
        _rotation_series(xs[:, 4:8], k_lo, K, R3s)
        for k in range(k_lo, K + 1):
            for i in range(3):
                for j in range(3):
                    for kk in range(3):
                        v = 0j
                        for l in range(k + 1):
                            v += R2s[l, j, i] * xs[k - l, 11 + kk]
                            v -= xs[l, 8 + j] * R3s[k - l, kk, i]
                        out[k, 9 * i + 3 * j + kk] = v
    else:
        n = xs.shape[1]
        acc = np.empty(K + 1, np.complex128)
        tmp = np.empty(K + 1, np.complex128)
        for e in range(E.shape[0]):
            acc[:] = 0j
            acc[0] = 1.0
            for j in range(n):
                for _ in range(E[e, j]):
                    for k in range(K + 1):
                        v = 0j
                        for l in range(k + 1):
                            v += acc[l] * xs[k - l, j]
                        tmp[k] = v
                    acc[:] = tmp[:]
            for k in range(k_lo, K + 1):
                out[k, e] = acc[k]


@njit(cache=True, nogil=True)
def fold_jacobian(Jx, red_index, pivot_of, fold_coef, Ju):
    """Ju ← Jx restricted to the chart (chain rule through the pivot coordinates)."""
    m = Jx.shape[0]
    for c in range(red_index.shape[0]):
        v = red_index[c]
        p = pivot_of[c]
        if p >= 0:
            fc = fold_coef[c]
            for a in range(m):
                Ju[a, c] = Jx[a, v] + fc * Jx[a, p]
        else:
            for a in range(m):
                Ju[a, c] = Jx[a, v]


@njit(cache=True, nogil=True)
def unfold_step(du, red_index, pivot_of, fold_coef, dx):
    """dx ← the full-coordinate step of a chart step du (stays on the patches)."""
    dx[:] = 0j
    for c in range(red_index.shape[0]):
        dx[red_index[c]] += du[c]
        p = pivot_of[c]
        if p >= 0:
            dx[p] += fold_coef[c] * du[c]


@njit(cache=True, nogil=True)
def snap_to_chart(x, red_index, pivot_of, fold_coef, pivots, pivot_offset):
    """Recompute the pivot coordinates so that x lies on the patches exactly.

    Many unfolded steps accumulate rounding off the patch; this keeps it at 1e-16.
    """
    for b in range(pivots.shape[0]):
        x[pivots[b]] = pivot_offset[b]
    for c in range(red_index.shape[0]):
        p = pivot_of[c]
        if p >= 0:
            x[p] += fold_coef[c] * x[red_index[c]]


def trifocal_patches(system):
    """(α, β, γ) of a trifocal system's chart."""
    return tuple(coef for _, _, coef in system.chart.blocks)


def alternative_trifocal_system(system, k=1):
    """The same projective system on other (deterministic, generic) patches.

    A path whose projective solution passes near the chart's hyperplane at infinity
    (α·q2 → 0, seen as |q2| → ∞ with t3 → 0 at finite T) is followed in this chart
    instead; convert_chart maps points both ways.
    """
    import zlib

    seed = zlib.crc32(b"".join(np.ascontiguousarray(c).tobytes()
                               for c in trifocal_patches(system))) + k
    rng = np.random.default_rng(seed)
    cn = lambda m: rng.standard_normal(m) + 1j * rng.standard_normal(m)  # noqa: E731
    return trifocal_system(cn(4), cn(4), cn(6))


def convert_chart(X, dst):
    """Map trifocal points (any patches) to dst's patches, the tensor up to scale.

    q2' = q2/a, q3' = q3/b, t2' = k b² t2, t3' = k a² t3 (a = α'·q2, b = β'·q3) gives
    T' = k·T, so every solution of L·vec(T) = 0 stays a solution.
    """
    X = np.array(np.atleast_2d(X), np.complex128)
    al, be, ga = trifocal_patches(dst)
    a = X[:, Q2] @ al
    b = X[:, Q3] @ be
    Y = np.empty_like(X)
    Y[:, Q2] = X[:, Q2] / a[:, None]
    Y[:, Q3] = X[:, Q3] / b[:, None]
    Y[:, T2] = X[:, T2] * (b**2)[:, None]
    Y[:, T3] = X[:, T3] * (a**2)[:, None]
    Y[:, 8:14] /= (Y[:, 8:14] @ ga)[:, None]
    return Y

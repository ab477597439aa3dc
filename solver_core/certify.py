"""Interval certificates for returned solutions (Krawczyk test in arb/acb ball arithmetic,
python-flint; Breiding, Rose, Timme, "Certifying zeros of polynomial systems using
interval arithmetic", as HomotopyContinuation.jl's certify). README, "Certificates".

The systems certified are square: 11 equations in the 11 reduced coordinates u of an
affine chart (solver_core.system.Chart: each patch's pivot coordinate is
offset + Σ fold·u, floats as stored, so the chart is exact),

    F(u) = M · R · vec(T(x(u))),

R: the exact Prop. 13 rows of the instance's canonical data (each row is an outer
product of three data-derived 3-vectors, computed in balls from the float data: the
exact rows of exactly those numbers lie in the balls); M: a fixed float matrix. Two
systems are used:

- tracked: M = the problem's complex randomiser on the solver's chart: the square
  system the solver tracks (it tracks the float rounding of it). Certified: exactly one
  zero in a box X around the point, enclosed in K(X) ⊂ int X. Its coefficients and
  chart are complex (a real configuration has complex chart coordinates), so realness
  is not decided on it, but non-realness is: an entry of R(q)/(q·q) or a translation
  ratio (chart-free) whose ball excludes the real axis.
- real (real data, for the points not already proven non-real): M = a fixed real random
  matrix (or, without PPP, the 11 rows of ExactRows.keep), real patches chosen at the
  point. conj(K(X)) ⊂ X proves its unique zero in X real.

Genuineness: without PPP each 3-row block ([c]× · ...: PPL, PLP, LLL) satisfies
Σ_a c_a · row_a = 0 exactly, so R = B · R[keep] with B exact in balls; M·B proven
invertible makes the tracked system's zeros exactly the points satisfying every stacked
row ("proven"). Otherwise all rows are evaluated over K(X): a row whose ball excludes 0
proves the zero not genuine ("excluded"); else "numerical" (with #PPP > 0 there are
more independent rows than unknowns and no interval test proves that they all vanish).
Physical: 0 ∉ q·q over K(X) for both quaternions.

Distinctness: the tracked enclosures are compared by a sweep (sorted by the lower end
of one real interval, then only boxes meeting there are compared in all 22). On a chart
distinct points are distinct configurations (q up to sign and t up to scale are fixed
by the patches), so disjoint enclosures are distinct solutions. Points whose enclosures
meet, or uncertified points within CLUSTER_TOL of another point, form a Cluster.

Each test runs at 53 bits, then 106, then 212 (the midpoint refined by Newton's method
at that precision first).
"""

import time
import zlib
from dataclasses import dataclass, field

import numpy as np
from flint import acb, acb_mat, arb, ctx

from .system import (
    KIND_TRIFOCAL,
    convert_chart,
    residual_and_jacobian,
    trifocal_system,
)

BITS = (53, 106, 212)
# Newton iterations on the midpoint at each precision before the test (the double
# endpoint is already polished by the solver; higher precisions need a few)
NEWTON_ITERS = {53: 0, 106: 3, 212: 4}
# box radius = factor × |C·F(x̃)| (the Newton step), tried in this order: K(X) ⊂ int X
# needs r > |C·F| + (width of I − C·J(X)) · r, and that width grows with r
RADIUS_FACTORS = (4.0, 32.0, 256.0)
# uncertified points closer than this (chart ∞-norm, relative to max(1, |x|)) to another
# point cannot be told apart: a cluster (the solver's own DISTINCT_TOL is 1e-6 on the
# configurations)
CLUSTER_TOL = 1e-6
# the certified zero (the box's midpoint after Newton) must lie this close to the point
# given (∞-norm, relative to max(1, |x|)): a certificate is for the returned point, not
# for some zero Newton's method reached from it (the solver's DISTINCT_TOL: a point
# farther away would count as another solution)
POINT_TOL = 1e-6
# imaginary parts at most this (relative) are zeroed in the real system's midpoint, so
# Newton in real arithmetic keeps it real (a proof does not depend on the midpoint)
REAL_MIDPOINT_TOL = 1e-8


# ----------------------------------------------------------------------------------
# exact rows of the data, in ball arithmetic


def _cross(v):
    z = acb(0)
    return [[z, -v[2], v[1]], [v[2], z, -v[0]], [-v[1], v[0], z]]


def _row_factors(kind, views):
    """Each Prop. 13 row of one correspondence as (u, v, w) with row = u ⊗ v ⊗ w,
    in constraint_rows' order, and for a 3-row block ([c]× in one slot) the vector c
    (Σ_a c_a·row_a = 0 exactly, as cᵀ[c]× = 0); None for PLL and PPP."""
    u, v, w = ([acb(complex(c)) for c in np.asarray(a).ravel()] for a in views)
    if kind == "PLL":
        return [(u, v, w)], None
    if kind == "LLL":
        cu = _cross(u)
        return [(cu[a], v, w) for a in range(3)], (u, views[0])
    if kind == "PLP":  # T(x, l', −) then [x'']×: row a = x ⊗ l' ⊗ [x'']×[a, :]
        cw = _cross(w)
        return [(u, v, cw[a]) for a in range(3)], (w, views[2])
    if kind == "PPL":
        cv = _cross(v)
        return [(u, cv[a], w) for a in range(3)], (v, views[1])
    if kind == "PPP":  # row 3a + b: x ⊗ [x']×[a, :] ⊗ [x'']×[:, b]
        cv, cw = _cross(v), _cross(w)
        return [(u, cv[a], [cw[k][b] for k in range(3)]) for a in range(3)
                for b in range(3)], None
    raise ValueError(f"no Prop. 13 rows for kind {kind!r}")


def _largest(c):
    return int(np.argmax(np.abs(np.asarray(c).ravel())))


@dataclass
class ExactRows:
    """The Prop. 13 rows of float data in balls holding the exact rows of exactly
    those numbers. Without PPP: `keep`, 11 of them whose zeros are those of all (each
    3-row block loses the row of its largest |c_a|), and B (k × 11) with
    rows = B · rows[keep] exactly (in balls)."""

    rows: acb_mat  # k × 27
    keep: list | None
    B: acb_mat | None


def exact_rows(corr, prec):
    """ExactRows of the canonical correspondences `corr`, at `prec` bits."""
    old = ctx.prec
    ctx.prec = prec
    try:
        rows, keep, drops, ppp = [], [], [], False
        for kind, views in corr:
            factors, block = _row_factors(kind, views)
            ppp |= kind == "PPP"
            first = len(rows)
            d = None if block is None else _largest(block[1])
            for a, (u, v, w) in enumerate(factors):
                if a != d:
                    keep.append(len(rows))
                rows.append([u[i] * v[j] * w[k] for i in range(3) for j in range(3)
                             for k in range(3)])
            if d is not None:  # row_d = −Σ_{a≠d} (c_a / c_d) row_a
                c = block[0]
                drops.append((first + d, [(first + a, -(c[a] / c[d])) for a in range(3)
                                          if a != d]))
        if ppp or len(keep) != 11:
            return ExactRows(acb_mat(rows), None, None)
        col = {r: j for j, r in enumerate(keep)}
        B = [[acb(0)] * 11 for _ in rows]
        for r, j in col.items():
            B[r][j] = acb(1)
        for r, combo in drops:
            for a, coef in combo:
                B[r][col[a]] = coef
        return ExactRows(acb_mat(rows), keep, acb_mat(B))
    finally:
        ctx.prec = old


# ----------------------------------------------------------------------------------
# the square system and its Jacobian in ball arithmetic


def _rotation(a, b, c, d):
    return [[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d]]


def _rotation_partials(a, b, c, d):
    """∂R/∂(a, b, c, d), as system.rotation_partials."""
    return [[[2 * a, -2 * d, 2 * c], [2 * d, 2 * a, -2 * b], [-2 * c, 2 * b, 2 * a]],
            [[2 * b, 2 * c, 2 * d], [2 * c, -2 * b, -2 * a], [2 * d, 2 * a, -2 * b]],
            [[-2 * c, 2 * b, 2 * a], [2 * b, 2 * c, 2 * d], [-2 * a, 2 * d, -2 * c]],
            [[-2 * d, -2 * a, 2 * b], [2 * a, -2 * d, 2 * c], [2 * b, 2 * c, 2 * d]]]


def tensor(x):
    """vec(T(x)) as a 27 × 1 acb_mat (DESIGN §3: T_ijk = R2[j,i] t3[k] − t2[j] R3[k,i])."""
    R2, R3 = _rotation(*x[0:4]), _rotation(*x[4:8])
    t2, t3 = x[8:11], x[11:14]
    return acb_mat([[R2[j][i] * t3[k] - t2[j] * R3[k][i]] for i in range(3)
                    for j in range(3) for k in range(3)])


class Rows:
    """The 11 × 27 coefficient balls L of a square system and their midpoints as
    complex doubles (for the approximate inverse)."""

    def __init__(self, L):
        self.L = L
        self.mid = np.array([[complex(L[a, b].mid()) for b in range(27)] for a in range(11)])


class Square:
    """L·vec(T(x(u))) = 0 on an affine chart: x(u) puts the 11 reduced coordinates u
    at chart.red_index and each block's pivot at offset + Σ fold·u (solver_core.system
    Chart: exactly the solver's chart, floats as stored), so the system is 11 × 11 in
    u. L = M·R in balls at the precision the Square was made at."""

    def __init__(self, L, chart, real):
        self.L = L if isinstance(L, Rows) else Rows(L)
        self.chart = chart
        self.real = real  # every coefficient real (M, R and the chart)
        self._fold = [acb(complex(c)) for c in chart.fold_coef]
        self._offset = {int(p): acb(complex(o)) for p, o in zip(chart.pivots,
                                                                chart.pivot_offset)}
        # plain ints: numpy scalars in the per-entry loops cost more than the ball ops
        self._red = [int(v) for v in chart.red_index]
        self._piv = [int(v) for v in chart.pivot_of]
        self._pairs = list(zip(self._red, self._piv, self._fold))

    def full(self, u):
        """x(u): the 14 chart coordinates (acb) of reduced coordinates u."""
        x = [None] * 14
        for p, o in self._offset.items():
            x[p] = o
        for (v, p, f), uc in zip(self._pairs, u):
            x[v] = uc
            if p >= 0:
                x[p] = x[p] + f * uc
        return x

    def reduce(self, x):
        """u of chart points x (n, 14), complex doubles."""
        return np.asarray(x)[..., self.chart.red_index]

    def value(self, u):
        """F(u) as an 11 × 1 acb_mat."""
        return self.L.L * tensor(self.full(u))

    def jacobian(self, u):
        """∂F/∂u (11 × 11 acb_mat): the chain rule through the pivots, folded into the
        rotation partials (a reduced q-coordinate moves its block's pivot too)."""
        x = self.full(u)
        t2, t3 = x[8:11], x[11:14]
        R2, R3 = _rotation(*x[0:4]), _rotation(*x[4:8])
        dR2, dR3 = _rotation_partials(*x[0:4]), _rotation_partials(*x[4:8])
        z = acb(0)
        # ∂T_ijk/∂x_w for a translation coordinate w: −R3[k][i] (w = t2_j), R2[j][i] (t3_k)
        cols = []
        for v, p, f in self._pairs:
            if v < 8:
                dR, o = (dR2, 0) if v < 4 else (dR3, 4)
                G = [[dR[v - o][a][b] + f * dR[p - o][a][b] for b in range(3)]
                     for a in range(3)]
                cols.append((0 if v < 4 else 1, G, None))
            else:
                cols.append((2, (v, p), f))
        rows = []
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    r = []
                    for kind, G, f in cols:
                        if kind == 0:
                            r.append(G[j][i] * t3[k])
                        elif kind == 1:
                            r.append(-(t2[j] * G[k][i]))
                        else:
                            dv, dp = (-R3[k][i] if w == 8 + j else R2[j][i] if w == 11 + k
                                      else z for w in G)
                            r.append(dv + f * dp)
                    rows.append(r)
        return self.L.L * acb_mat(rows)

    def approx_inverse(self, u):
        """An approximate inverse of ∂F/∂u at the float point u (numpy, double): the
        Krawczyk operator's C may be any matrix; a good one makes K(X) small."""
        ch = self.chart
        x = np.zeros(14, np.complex128)
        x[ch.red_index] = u
        x[ch.pivots] = ch.pivot_offset
        np.add.at(x, ch.pivot_of, ch.fold_coef * u)
        phi = np.empty(27, np.complex128)
        F = np.empty(11, np.complex128)
        Jx = np.empty((11, 14), np.complex128)
        work = np.empty(27 * 14 + 200, np.complex128)
        residual_and_jacobian(KIND_TRIFOCAL, _NO_EXPONENTS, self.L.mid, x, phi, F, Jx, work)
        Ju = Jx[:, ch.red_index] + Jx[:, ch.pivot_of] * ch.fold_coef[None, :]
        return np.linalg.inv(Ju)


_NO_EXPONENTS = np.zeros((0, 0), np.int64)


def tracked_square(randomizer, rows, system):
    """The square system the solver tracks: randomiser · exact rows, its chart."""
    M = acb_mat([[acb(complex(c)) for c in r] for r in np.asarray(randomizer)])
    return Square(Rows(M * rows), system.chart, False)


def real_randomizer(name, k):
    """A fixed real (11, k) matrix of the problem (seeded by its name), for the real
    system of real data."""
    rng = np.random.default_rng(zlib.crc32(("trifocal-certify-real:" + name).encode()))
    return rng.standard_normal((11, k))


def _real_patches(x):
    """Real patches well conditioned at x: each block's own direction, rotated to real."""
    out = []
    for blk in (x[0:4], x[4:8]):
        v = blk * np.exp(-1j * np.angle(blk[np.argmax(np.abs(blk))]))
        out.append(v.real / np.dot(v.real, v.real))
    # the translations after moving the quaternions onto their real patches
    y = convert_chart(x[None], trifocal_system(out[0], out[1], np.ones(6)))[0]
    t = y[8:14] * np.exp(-1j * np.angle(y[8 + np.argmax(np.abs(y[8:14]))]))
    out.append(t.real / np.dot(t.real, t.real))
    return tuple(out)


def on_chart(x, chart):
    """x (14,) with its pivots recomputed from the others: exactly on `chart`."""
    y = np.array(x, np.complex128)
    y[chart.pivots] = chart.pivot_offset
    np.add.at(y, chart.pivot_of, chart.fold_coef * y[chart.red_index])
    return y


# ----------------------------------------------------------------------------------
# Krawczyk


@dataclass
class Box:
    """A Krawczyk certificate in reduced chart coordinates u: exactly one zero of the
    system in X = mid ± radius (each real and imaginary part), enclosed in K ⊂ int X."""

    mid: list  # acb midpoints (exact)
    radius: float  # half-width of X in every real and imaginary part
    X: list  # acb: the box (made at `bits`: rebuilt at a lower precision it would move)
    K: list  # acb enclosure of the zero
    bits: int

    def real_status(self):
        """True: conj(K) ⊂ X (the zero is real; only for real systems); False: some
        coordinate's imaginary part of K excludes 0 (not real); None: undecided."""
        old = ctx.prec
        ctx.prec = self.bits  # conjugate() rounds to the context's precision
        try:
            if all(Xi.contains(Ki.conjugate()) for Xi, Ki in zip(self.X, self.K)):
                return True
            if any(not Ki.imag.contains(0) for Ki in self.K):
                return False
            return None
        finally:
            ctx.prec = old


def _abs_up(z):
    return float(z.abs_upper())


def _attempt(sq, u0, bits):
    """One Krawczyk test at `bits` around u0 (11 reduced coordinates): a Box or None.

    K(X) = ũ − C·F(ũ) + (I − C·J(X))·(X − ũ) ⊂ int X proves exactly one zero in X
    (Rump 1983: the inclusion alone implies C and every J in J(X) nonsingular, i.e.
    the ‖I − C·J(X)‖ < 1 of Krawczyk's original test is not needed separately)."""
    ctx.prec = bits
    n = len(u0)
    x = [acb(complex(c)) for c in u0]
    try:
        for _ in range(NEWTON_ITERS[bits]):
            dx = sq.jacobian(x).solve(sq.value(x))
            x = [(x[i] - dx[i, 0]).mid() for i in range(n)]
        F = sq.value(x)
        if bits <= 53:  # double precision is all C can use here: numpy's inverse
            Cn = sq.approx_inverse(np.array([complex(v) for v in x]))
            if not np.all(np.isfinite(Cn)):
                return None
            C = acb_mat([[acb(a.real, a.imag) for a in r] for r in Cn.tolist()])
        else:
            C = sq.jacobian(x).mid().inv().mid()
    except (ZeroDivisionError, np.linalg.LinAlgError):  # singular at this precision
        return None
    scale = max(1.0, max(_abs_up(v) for v in x))
    if max(abs(complex(v) - c) for v, c in zip(x, u0)) > POINT_TOL * scale:
        return None  # Newton went elsewhere: no certificate for this point
    y = C * F
    ynorm = max(_abs_up(y[i, 0]) for i in range(n))
    eye = acb_mat([[acb(1) if i == j else acb(0) for j in range(n)] for i in range(n)])
    for factor in RADIUS_FACTORS:
        r = max(factor * ynorm, 16.0 * scale * 2.0 ** -bits)
        X = [acb(arb(v.real, r), arb(v.imag, r)) for v in x]
        D = acb_mat([[X[i] - x[i]] for i in range(n)])
        MD = (eye - C * sq.jacobian(X)) * D
        K = [x[i] - y[i, 0] + MD[i, 0] for i in range(n)]
        if all(Xi.contains_interior(Ki) for Xi, Ki in zip(X, K)):
            return Box(x, r, X, K, bits)
    return None


def krawczyk(sq, u0, bits=BITS):
    """Certify a zero of sq near u0 (reduced chart coordinates): the first precision
    of `bits` that succeeds gives the Box; None if none does."""
    old = ctx.prec
    try:
        for b in bits:
            box = _attempt(sq, u0, b)
            if box is not None:
                return box
        return None
    finally:
        ctx.prec = old


def rows_exclude(rows, x, bits):
    """True when some exact stacked row's value over the chart box x (14 acb) excludes
    0 (no point of the box satisfies all the rows: the zero is not genuine)."""
    old = ctx.prec
    ctx.prec = bits
    try:
        v = rows * tensor(x)
        return any(not v[a, 0].contains(0) for a in range(v.nrows()))
    finally:
        ctx.prec = old


def physical_proven(x, bits):
    """0 ∉ q2·q2 and 0 ∉ q3·q3 over the chart box x (the zero is off the
    non-physical loci)."""
    old = ctx.prec
    ctx.prec = bits
    try:
        return all(not sum((x[i] * x[i] for i in blk), acb(0)).contains(0)
                   for blk in (range(0, 4), range(4, 8)))
    finally:
        ctx.prec = old


# ----------------------------------------------------------------------------------
# distinctness


def _intervals(box):
    """(2n, 2) float bounds of K (real, imaginary parts), widened one ulp outwards."""
    b = np.empty((2 * len(box.K), 2))
    for i, k in enumerate(box.K):
        for j, part in enumerate((k.real, k.imag)):
            b[2 * i + j] = (float(part.lower()), float(part.upper()))
    b[:, 0] = np.nextafter(b[:, 0], -np.inf)
    b[:, 1] = np.nextafter(b[:, 1], np.inf)
    return b


def overlapping_pairs(bounds):
    """Index pairs (i, j) of boxes (n, m, 2) (m real intervals each) that intersect: a
    sweep over the interval with the widest spread of lower ends (sorted by lower end,
    a box meets only those that start before it ends), then all m intervals."""
    n = len(bounds)
    if n < 2:
        return []
    c = int(np.argmax(bounds[:, :, 0].max(axis=0) - bounds[:, :, 0].min(axis=0)))
    order = np.argsort(bounds[:, c, 0], kind="stable")
    pairs = []
    for a in range(n):
        i = order[a]
        hi = bounds[i, c, 1]
        for b in range(a + 1, n):
            j = order[b]
            if bounds[j, c, 0] > hi:
                break
            if np.all((bounds[i, :, 0] <= bounds[j, :, 1]) & (bounds[j, :, 0] <= bounds[i, :, 1])):
                pairs.append((int(i), int(j)))
    return pairs


def _components(n, pairs):
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in pairs:
        parent[find(i)] = find(j)
    groups = {}
    for i in range(n):
        groups.setdefault(find(i), []).append(i)
    return [g for g in groups.values() if len(g) > 1]


def _near_pairs(X, idx, tol=CLUSTER_TOL):
    """Pairs (i, j), i in idx, j any, of chart points within tol (∞-norm, relative)."""
    from scipy.spatial import cKDTree

    if not len(idx) or len(X) < 2:
        return []
    scale = np.maximum(1.0, np.abs(X).max(axis=1))
    tree = cKDTree(np.hstack([X.real, X.imag]))
    out = []
    for i in idx:
        for j in tree.query_ball_point(np.hstack([X[i].real, X[i].imag]),
                                       r=tol * scale.max(), p=np.inf):
            if j != i and np.max(np.abs(X[i] - X[j])) <= tol * max(scale[i], scale[j]):
                out.append((int(i), int(j)))
    return out


# ----------------------------------------------------------------------------------
# certifying a solution set


@dataclass
class PointCertificate:
    unique_zero: bool
    real: bool | None
    genuine: str  # "proven", "numerical" or "excluded"
    physical: bool | None
    radius: float | None
    bits: int | None
    seconds: float
    cluster: int = 1  # returned points merged into this one (unseparable)
    same_zero: bool | None = None  # cluster: proven to be one zero (see Cluster)
    box: Box | None = field(default=None, repr=False)

    def to_json(self):
        out = {"unique_zero": self.unique_zero, "real": self.real, "genuine": self.genuine,
               "physical": self.physical, "radius": self.radius, "bits": self.bits}
        if self.cluster > 1:
            out["cluster"] = self.cluster
            out["same_zero"] = bool(self.same_zero)
        return out


@dataclass
class Cluster:
    """Returned points that no certificate separates. same_zero: every member is
    certified and one member's box X holds every member's enclosure K, so all of
    them are its unique zero in X (the points are proven duplicates); else the
    members are only numerically close (uncertified points, or boxes that merely
    overlap)."""

    members: list  # indices into the points
    same_zero: bool
    centre: int  # the member whose box holds the others' enclosures (same_zero)


@dataclass
class Certification:
    certificates: list  # PointCertificate per input point
    clusters: list  # Cluster: points that cannot be told apart
    seconds: float


def configuration_not_real(x, bits):
    """True when the configuration of every point of the chart box x (14 acb) is
    proven non-real: an entry of R2 = R(q2)/(q2·q2) or R3, or a ratio of the camera
    translations (t2/(q2·q2), t3/(q3·q3)) to their largest, has an imaginary part that
    excludes 0 (all are independent of the chart; a real configuration has them real)."""
    old = ctx.prec
    ctx.prec = bits
    try:
        n2 = sum((x[i] * x[i] for i in range(0, 4)), acb(0))
        n3 = sum((x[i] * x[i] for i in range(4, 8)), acb(0))
        if n2.contains(0) or n3.contains(0):
            return False
        ents = [e / n2 for r in _rotation(*x[0:4]) for e in r]
        ents += [e / n3 for r in _rotation(*x[4:8]) for e in r]
        t = [x[8 + i] / n2 for i in range(3)] + [x[11 + i] / n3 for i in range(3)]
        m = max(range(6), key=lambda i: abs(complex(t[i].mid())))
        if not t[m].contains(0):
            ents += [ti / t[m] for ti in t]
        return any(not e.imag.contains(0) for e in ents)
    finally:
        ctx.prec = old


def certify_points(problem, corr, system, X, bits=BITS):
    """Certificates of the chart points X (n, 14) of `system` (the solver's chart)
    for the canonical correspondences `corr` of `problem`."""
    t_all = time.perf_counter()
    X = np.array(np.atleast_2d(X), np.complex128)
    # exactly on the chart the Square parametrises (the pivots from the others)
    X = np.array([on_chart(x, system.chart) for x in system.chart.project(X)]).reshape(-1, 14)
    ex = {b: exact_rows(corr, b) for b in bits}
    rows_all = {b: e.rows for b, e in ex.items()}
    genuine_rows = ex[bits[0]].keep
    real_data = all(np.all(np.imag(np.asarray(v)) == 0) for _, vs in corr for v in vs)
    k = rows_all[bits[0]].nrows()
    tracked = {b: _at(b, tracked_square, problem.randomizer(), rows_all[b], system)
               for b in bits}
    # without PPP the tracked rows are M·B·rows[keep]: M·B proven invertible makes the
    # tracked system's zeros exactly those of every stacked row (genuine)
    tracked_genuine = ex[bits[0]].B is not None and _at(
        bits[0], _invertible, problem.randomizer(), ex[bits[0]].B)
    if genuine_rows is not None:
        sel = np.zeros((11, k))
        sel[np.arange(11), genuine_rows] = 1.0
        second_M = sel
    elif real_data:
        second_M = real_randomizer(problem.name, k)
    else:
        second_M = None
    second_L = None if second_M is None else {
        b: _at(b, lambda M, R: Rows(acb_mat([[acb(float(c)) for c in r] for r in M]) * R),
               second_M, rows_all[b]) for b in bits}

    certs = []
    for x in X:
        t0 = time.perf_counter()
        sq = _Sq(tracked)
        box = krawczyk(sq, sq.reduce(x), bits)
        real = None
        genuine = "numerical"
        physical = None
        if box is not None:
            xb = _at(box.bits, sq.by_bits[box.bits].full, box.K)
            if rows_exclude(rows_all[box.bits], xb, box.bits):
                genuine = "excluded"
            elif tracked_genuine:
                genuine = "proven"
            physical = physical_proven(xb, box.bits) or None
            if configuration_not_real(xb, box.bits):
                real = False
        # the second system: realness of real-data points not already proven non-real,
        # genuineness without PPP when M·B was not proven invertible
        need_real = real_data and real is None
        need_genuine = genuine_rows is not None and genuine == "numerical"
        if second_L is not None and genuine != "excluded" and (need_real or need_genuine):
            chart = trifocal_system(*_real_patches(x)).chart if real_data else system.chart
            y = on_chart(convert_chart(x[None], trifocal_system(
                *(c for _, _, c in chart.blocks)))[0], chart)
            if real_data:
                scale = max(1.0, float(np.abs(y).max()))
                y = np.where(np.abs(y.imag) <= REAL_MIDPOINT_TOL * scale, y.real + 0j, y)
            sq2 = _Sq({b: _at(b, Square, second_L[b], chart, real_data) for b in bits})
            box2 = krawczyk(sq2, sq2.reduce(y), bits)
            if box2 is not None:
                if need_real:
                    real = box2.real_status()
                if genuine_rows is not None:
                    genuine = "proven"
        certs.append(PointCertificate(
            unique_zero=box is not None, real=real, genuine=genuine, physical=physical,
            radius=None if box is None else float(box.radius),
            bits=None if box is None else box.bits,
            seconds=time.perf_counter() - t0, box=box))

    # distinctness: overlapping enclosures, and uncertified points near another point
    ok = [i for i, c in enumerate(certs) if c.box is not None]
    bounds = np.array([_intervals(certs[i].box) for i in ok]).reshape(len(ok), 22, 2)
    pairs = [(ok[i], ok[j]) for i, j in overlapping_pairs(bounds)]
    pairs += _near_pairs(X, [i for i, c in enumerate(certs) if c.box is None])
    clusters = [_cluster(group, certs) for group in _components(len(X), pairs)]
    return Certification(certs, clusters, time.perf_counter() - t_all)


def _invertible(M, B):
    """Whether M·B (M float, B balls) is proven invertible."""
    MB = acb_mat([[acb(complex(c)) for c in r] for r in np.asarray(M)]) * B
    try:
        MB.inv()
        return True
    except ZeroDivisionError:
        return False


def _cluster(group, certs):
    boxes = [certs[i].box for i in group]
    if all(b is not None for b in boxes):
        for i, bi in zip(group, boxes):
            if all(all(Xa.contains(Kb) for Xa, Kb in zip(bi.X, bj.K)) for bj in boxes):
                return Cluster(list(group), True, i)
    return Cluster(list(group), False, -1)


def _at(bits, f, *args):
    old = ctx.prec
    ctx.prec = bits
    try:
        return f(*args)
    finally:
        ctx.prec = old


class _Sq:
    """A square system per precision (its coefficient balls computed at that
    precision), looked up by the precision set in the ball context."""

    def __init__(self, by_bits):
        self.by_bits = by_bits

    def _cur(self):
        return self.by_bits[ctx.prec]

    def value(self, x):
        return self._cur().value(x)

    def jacobian(self, x):
        return self._cur().jacobian(x)

    def approx_inverse(self, x):
        return self._cur().approx_inverse(x)

    def reduce(self, x):
        return next(iter(self.by_bits.values())).reduce(x)


# ----------------------------------------------------------------------------------
# the solver's hook


def certify_solutions(problem, corr, system, sols, bits=BITS):
    """Certify the solver's solutions (Solution.x on `system`'s chart) in place and
    return (kept, summary): each kept Solution gets `certified` (PointCertificate's
    JSON); excluded points (a stacked row proven nonzero) are dropped; each cluster of
    points that cannot be told apart is reported as one solution (the one with a
    certificate and the smallest residual, `certified.cluster` = its size)."""
    if not sols:
        return [], certification_summary([], Certification([], [], 0.0), 0, 0)
    cert = certify_points(problem, corr, system, np.array([s.x for s in sols]), bits)
    drop = set()
    for cl in cert.clusters:
        group = cl.members
        best = cl.centre if cl.same_zero else min(
            group, key=lambda i: (not cert.certificates[i].unique_zero,
                                  cert.certificates[i].genuine == "excluded",
                                  sols[i].residual))
        cert.certificates[best].cluster = len(group)
        cert.certificates[best].same_zero = cl.same_zero
        drop.update(i for i in group if i != best)
    excluded = 0
    for i, c in enumerate(cert.certificates):
        if c.genuine == "excluded" and i not in drop:
            drop.add(i)
            excluded += 1
    kept = []
    for i, (s, c) in enumerate(zip(sols, cert.certificates)):
        if i in drop:
            continue
        s.certified = c.to_json()
        if c.real is not None and c.real != s.real:
            s.warnings.append(f"the certificate proves the solution {'' if c.real else 'not '}"
                              f"real; the numerical test (REAL_TOL) said "
                              f"{'real' if s.real else 'complex'}")
        kept.append(s)
    merged = sum(len(c.members) - 1 for c in cert.clusters)
    return kept, certification_summary(kept, cert, excluded, merged)


def certification_summary(kept, cert, excluded, merged):
    """stats.certificates: counts over the kept solutions and the time spent."""
    cs = [s.certified for s in kept]
    per = [c.seconds for c in cert.certificates]
    return {
        "points": len(cert.certificates),
        "unique_zero": sum(1 for c in cs if c["unique_zero"]),
        # overlapping enclosures were merged into clusters: the kept ones are disjoint
        "distinct": sum(1 for c in cs if c["unique_zero"]),
        "real": sum(1 for c in cs if c["real"] is True),
        "non_real": sum(1 for c in cs if c["real"] is False),
        "real_undecided": sum(1 for c in cs if c["real"] is None),
        "genuine_proven": sum(1 for c in cs if c["genuine"] == "proven"),
        "physical": sum(1 for c in cs if c["physical"]),
        "excluded": int(excluded),
        "clusters": len(cert.clusters),
        "merged": int(merged),
        # merged points proven to be the zero of another returned point's box
        "duplicates_proven": sum(len(c.members) - 1 for c in cert.clusters if c.same_zero),
        "bits": {str(b): sum(1 for c in cs if c["bits"] == b) for b in BITS},
        "seconds": round(cert.seconds, 4),
        "ms_per_point": round(1e3 * float(np.mean(per)), 3) if per else 0.0,
    }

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
  point (coordinate patches: each block's largest coordinate set to 1). conj(K(X)) ⊂ X
  proves its unique zero in X real.

Genuineness: without PPP each 3-row block ([c]× · ...: PPL, PLP, LLL) satisfies
Σ_a c_a · row_a = 0 exactly, so R = B · R[keep] with B exact in balls; M·B proven
invertible makes the tracked system's zeros exactly the points satisfying every stacked
row ("proven"; no row can then exclude 0, so none is evaluated). Otherwise all rows are
evaluated over K(X): a row whose ball excludes 0 proves the zero not genuine
("excluded"); else "numerical" (with #PPP > 0 there are more independent rows than
unknowns and no interval test proves that they all vanish). Physical: 0 ∉ q·q over K(X)
for both quaternions.

Distinctness: the tracked boxes are compared by a sweep on float bounds of X ⊃ K
(sorted by the lower end of one real interval, then only boxes meeting there are
compared in all 22); flint's overlap test of the enclosures K decides the pairs found.
On a chart distinct points are distinct configurations (q up to sign and t up to scale
are fixed by the patches), so disjoint enclosures are distinct solutions. Points whose
enclosures meet, or uncertified points within CLUSTER_TOL of another point, form a
Cluster.

Evaluation: vec(T) is linear in the translations and quadratic in each quaternion, so
every column of the Jacobian is a constant matrix (L·Z_c, formed once per system and
precision) times monomials of x; J over a box is three ball matrix-vector products.

Each test runs at 53 bits (C: the double inverse of the Jacobian, for all points in one
numpy batch), then 106, then 212: there the midpoint takes Newton steps at that
precision (C: the approximate inverse of the Jacobian of the step), the test after each.
"""

import gc
import time
import zlib
from dataclasses import dataclass, field

import numpy as np
from flint import acb, acb_mat, arb, ctx

from .blas import one_blas_thread
from .system import convert_chart, trifocal_system

BITS = (53, 106, 212)
# above 53 bits the midpoint first takes chord steps with the double inverse (at most
# this many: each gains about as many digits as the double inverse is accurate) and is
# tested; if that fails, Newton steps (at most NEWTON_ITERS), the test after each
CHORD_STEPS = 8
NEWTON_ITERS = {53: 0, 106: 3, 212: 4}
# box radius = factor × |C·F(x̃)| (the Newton step), tried in this order: K(X) ⊂ int X
# needs r > |C·F| + (width of I − C·J(X)) · r, and that width grows with r (a larger
# box is not tried once (I − C·J(X))·(X − x̃) spreads over r)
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
# vec(T) and its Jacobian: constant integer matrices times monomials of x
#
# T_ijk = R2[j,i]·t3[k] − t2[j]·R3[k,i] is linear in t = (t2, t3) and each R quadratic
# in its quaternion, so ∂vec(T)/∂x_c = Z_c · (monomials of x) with Z_c a fixed integer
# 27 × n matrix: for a q2 coordinate the 12 monomials q2_c'·t3_k, for q3 the 12
# q3_c'·t2_j, for a translation the 20 quadratics of q2 and q3; and vec(T) = Z_T times
# the 60 cubics q2_a q2_b t3_k, q3_a q3_b t2_j. L·Z_c is formed once per system (balls,
# at its precision): a Jacobian over a box is then three ball matrix-vector products in C
# instead of 27 × 11 entries built in Python.

_QUAD = tuple((a, b) for a in range(4) for b in range(a, 4))  # the quadratics of q
# the quadratics of q2 then q3 as index pairs into x (float_jacobians)
_QUAD_A, _QUAD_B = (np.array([o + p[i] for o in (0, 4) for p in _QUAD]) for i in (0, 1))
_BLOCK_MONOMIALS = (12, 12, 20)  # monomials of a q2, q3, translation coordinate's column


def _rotation(a, b, c, d):
    return [[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d]]


def _rotation_forms():
    """(coef, hess): R(q)[r][s] = Σ_m coef[r][s][m]·q_a q_b over _QUAD, and
    ∂R[r][s]/∂q_c = Σ_c' hess[r][s][c][c']·q_c' (integers, from _rotation)."""
    e = [[int(i == a) for i in range(4)] for a in range(4)]
    R = [_rotation(*v) for v in e]
    coef = [[[0] * 10 for _ in range(3)] for _ in range(3)]
    hess = [[[[0] * 4 for _ in range(4)] for _ in range(3)] for _ in range(3)]
    for m, (a, b) in enumerate(_QUAD):
        Rab = _rotation(*[e[a][i] + e[b][i] for i in range(4)]) if a != b else None
        for r in range(3):
            for s in range(3):
                c = R[a][r][s] if a == b else Rab[r][s] - R[a][r][s] - R[b][r][s]
                coef[r][s][m] = c
                hess[r][s][a][b] += c
                hess[r][s][b][a] += c
    return coef, hess


def _vec_index(i, j, k):
    return 9 * i + 3 * j + k


_Z_CACHE = {}


def _z_matrices():
    """(Z_c for the 14 chart coordinates, Z_T): integer numpy arrays (see above; the
    monomial orders are those of _monomials and _cubics)."""
    if "z" not in _Z_CACHE:
        coef, hess = _rotation_forms()
        cols = [np.zeros((27, _BLOCK_MONOMIALS[0 if c < 4 else 1 if c < 8 else 2]), np.int64)
                for c in range(14)]
        ZT = np.zeros((27, 60), np.int64)
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    r = _vec_index(i, j, k)
                    for c in range(4):
                        for c2 in range(4):
                            # ∂/∂q2_c: ∂R2[j,i]/∂q2_c · t3_k; ∂/∂q3_c: −t2_j · ∂R3[k,i]/∂q3_c
                            cols[c][r, 3 * c2 + k] += hess[j][i][c][c2]
                            cols[4 + c][r, 3 * c2 + j] -= hess[k][i][c][c2]
                    for m in range(10):
                        cols[11 + k][r, m] += coef[j][i][m]  # ∂/∂t3_k: R2[j,i]
                        cols[8 + j][r, 10 + m] -= coef[k][i][m]  # ∂/∂t2_j: −R3[k,i]
                        ZT[r, 3 * m + k] += coef[j][i][m]
                        ZT[r, 30 + 3 * m + j] -= coef[k][i][m]
        _Z_CACHE["z"] = (cols, ZT)
    return _Z_CACHE["z"]


def _contractions():
    """The ball products behind every L·Z_c and L·Z_T, grouped so that no product
    multiplies by Z's zeros: with L_k (rows k·nrows + a) the columns 9i + 3j + k of L
    (as 3i + j) and L_j the columns 9i + 3j + k (as 3i + k),
        L_k · G2: [a, 4c + c'] = ∂²R2[j,i]/∂q_c∂q_c' contracted: L·Z_{q2_c}[a, 3c' + k];
                  [a, 16 + m] = L·Z_{t3_k}[a, m] = L·Z_T[a, 3m + k]
        L_j · G3: the same for q3 and t2 (L·Z_{q3_c}[a, 3c' + j], L·Z_{t2_j}[a, 10 + m],
                  L·Z_T[a, 30 + 3m + j]).
    (G2, G3) as exact integer acb_mats, q columns first (16) then t (10)."""
    if "g" not in _Z_CACHE:
        coef, hess = _rotation_forms()
        G2 = [[hess[j][i][c][c2] for c in range(4) for c2 in range(4)] + coef[j][i]
              for i in range(3) for j in range(3)]
        G3 = [[-hess[k][i][c][c2] for c in range(4) for c2 in range(4)]
              + [-v for v in coef[k][i]] for i in range(3) for k in range(3)]
        _Z_CACHE["g"] = tuple((acb_mat([r[:16] for r in G]), acb_mat([r[16:] for r in G]))
                              for G in (G2, G3))
    return _Z_CACHE["g"]


def _monomials(x):
    """The monomials of the chart point x (14 acb) the Jacobian columns are linear in:
    (q2_c·t3_k, q3_c·t2_j, quadratics of q2 then q3), as lists."""
    q2, q3, t2, t3 = x[0:4], x[4:8], x[8:11], x[11:14]
    return ([a * b for a in q2 for b in t3], [a * b for a in q3 for b in t2],
            [q2[a] * q2[b] for a, b in _QUAD] + [q3[a] * q3[b] for a, b in _QUAD])


def _cubics(x):
    """The 60 cubics vec(T(x)) is linear in (Z_T's columns), as a 60 × 1 acb_mat."""
    q2, q3, t2, t3 = x[0:4], x[4:8], x[8:11], x[11:14]
    out = []
    for q, t in ((q2, t3), (q3, t2)):
        for a, b in _QUAD:
            p = q[a] * q[b]
            out += (p * t[0], p * t[1], p * t[2])
    return acb_mat(60, 1, out)


def tensor(x):
    """vec(T(x)) as a 27 × 1 acb_mat (DESIGN §3: T_ijk = R2[j,i] t3[k] − t2[j] R3[k,i])."""
    return acb_mat(_z_matrices()[1].tolist()) * _cubics(x)


class Rows:
    """k linear forms in vec(T): coefficient balls L (k × 27) made at `bits`, and,
    formed when first needed (at `bits`): L·Z_T, L·Z_c per chart coordinate (also as
    complex doubles), and per chart the Jacobian blocks with the chart's folds."""

    def __init__(self, L, bits=None):
        self.L = L
        self.bits = ctx.prec if bits is None else bits
        self._grouped = {}
        self._cubic = None
        self._cols = None
        self._mids = None
        self._blocks = {}  # per chart with folds (None: every coordinate, unfolded)
        self._select = {}  # per fold-free chart: where its reduced columns are

    def _products(self, part):
        """Entries of L_k·G2 and L_j·G3 (_contractions), q (part 0) or t (part 1)."""
        if part not in self._grouped:
            n = self.L.nrows()
            e = self.L.entries()
            Lk = acb_mat(3 * n, 9, [e[27 * a + 9 * i + 3 * j + k] for k in range(3)
                                    for a in range(n) for i in range(3) for j in range(3)])
            Lj = acb_mat(3 * n, 9, [e[27 * a + 9 * i + 3 * j + k] for j in range(3)
                                    for a in range(n) for i in range(3) for k in range(3)])
            (G2q, G2t), (G3q, G3t) = _contractions()
            G2, G3 = (G2q, G3q) if part == 0 else (G2t, G3t)
            self._grouped[part] = _at(self.bits, lambda: ((Lk * G2).entries(),
                                                          (Lj * G3).entries()))
        return self._grouped[part]

    @property
    def cubic(self):
        """L·Z_T (k × 60): L·vec(T(x)) = cubic · _cubics(x)."""
        if self._cubic is None:
            n = self.L.nrows()
            W2, W3 = self._products(1)
            self._cubic = acb_mat(n, 60, [W[(s * n + a) * 10 + m] for a in range(n)
                                          for W in (W2, W3) for m in range(10)
                                          for s in range(3)])
        return self._cubic

    def columns(self):
        """Entries (row-major) of L·Z_c for the 14 chart coordinates c (k × 12, 12, 20)."""
        if self._cols is None:
            n = self.L.nrows()
            (Q2, Q3), (T2, T3) = self._products(0), self._products(1)
            z = acb(0)
            q = [[W[(s * n + a) * 16 + 4 * c + c2] for a in range(n) for c2 in range(4)
                  for s in range(3)] for W in (Q2, Q3) for c in range(4)]
            t2 = [[e for a in range(n) for e in [z] * 10 + T3[(j * n + a) * 10:][:10]]
                  for j in range(3)]
            t3 = [[e for a in range(n) for e in T2[(k * n + a) * 10:][:10] + [z] * 10]
                  for k in range(3)]
            self._cols = q + t2 + t3
        return self._cols

    def column_mids(self):
        """L·Z_c as complex doubles, one matrix (44 × 14·k): the monomials of a point
        (_monomials, concatenated) times it are ∂F_a/∂x_c at column k·c + a."""
        if self._mids is None:
            Lm = np.array([complex(e.mid()) for e in self.L.entries()]).reshape(-1, 27)
            n = len(Lm)
            A = np.zeros((44, 14 * n), np.complex128)
            for c, Z in enumerate(_z_matrices()[0]):
                off = (0, 12, 24)[0 if c < 4 else 1 if c < 8 else 2]
                A[off:off + Z.shape[1], n * c:n * (c + 1)] = (Lm @ Z).T
            self._mids = A
        return self._mids

    def jacobian_blocks(self, chart):
        """(blocks, select): stacked matrices, each with the monomials of x it multiplies
        (0: q2·t3, 1: q3·t2, 2: the quadratics of q2 and q3, 3: of q2, 4: of q3; see
        _monomials), whose products, concatenated, hold row
        (v, a) = ∂F_a/∂u_v at position select[k·v + a] (in order where select is None).
        A chart without folds (coordinate patches) takes the 14 coordinates' columns as
        they are, shared by all such charts; a chart with folds gets L·Z_v + fold_v ·
        L·Z_pivot(v) per reduced coordinate v, formed once per chart."""
        fold = bool(np.any(chart.fold_coef != 0))
        key = (chart.red_index.tobytes(), chart.pivot_of.tobytes(),
               chart.fold_coef.tobytes()) if fold else None
        if key not in self._blocks:
            self._blocks[key] = _at(self.bits, self._stack, chart if fold else None)
        blocks, order = self._blocks[key]
        red = (key, chart.red_index.tobytes())
        if red not in self._select:
            wanted = [(v, a) for v in chart.red_index.tolist() for a in range(self.L.nrows())]
            pos = {va: i for i, va in enumerate(order)}
            self._select[red] = None if order == wanted else [pos[va] for va in wanted]
        return blocks, self._select[red]

    def _stack(self, chart):
        """(blocks, order) of jacobian_blocks: order[i] = (v, a) of the i-th row. A
        translation coordinate's column holds the quadratics of one quaternion only
        (t3: q2's, t2: q3's) unless its fold reaches into the other half: such columns
        are stacked on their 10 monomials alone."""
        cols = self.columns()
        if chart is None:  # every coordinate, in order
            coords = [(v, -1, 0) for v in range(14)]
        else:
            coords = zip(chart.red_index.tolist(), chart.pivot_of.tolist(),
                         chart.fold_coef.tolist())
        n = self.L.nrows()
        mats = {}

        def mat(c):  # L·Z_c as a matrix, for the folds' whole-matrix operations
            if c not in mats:
                mats[c] = acb_mat(n, len(cols[c]) // n, cols[c])
            return mats[c]

        def half(v):  # which quadratics a translation's own column holds: 3 (q2), 4 (q3)
            return 3 if v >= 11 else 4

        groups = {}
        for v, p, f in coords:
            e = cols[v]
            folded = p >= 0 and f != 0
            if folded:
                e = (mat(v) + mat(p) * acb(f.real, f.imag)).entries()
            if v < 8:
                which = 0 if v < 4 else 1
            elif folded and half(p) != half(v):
                which = 2
            else:  # keep the 10 monomials of its half
                which = half(v)
                lo = 0 if which == 3 else 10
                e = [x for a in range(n) for x in e[20 * a + lo:20 * a + lo + 10]]
            groups.setdefault(which, []).append((v, e))
        blocks, order = [], []
        for which in sorted(groups):
            group = groups[which]
            entries = [x for _, e in group for x in e]
            blocks.append((acb_mat(n * len(group), len(entries) // (n * len(group)), entries),
                           which))
            order += [(v, a) for v, _ in group for a in range(n)]
        return blocks, order


class Square:
    """L·vec(T(x(u))) = 0 on an affine chart: x(u) puts the 11 reduced coordinates u
    at chart.red_index and each block's pivot at offset + Σ fold·u (solver_core.system
    Chart: exactly the solver's chart, floats as stored), so the system is 11 × 11 in
    u. L = M·R in balls at the precision the Rows were made at."""

    def __init__(self, L, chart, real):
        self.L = L if isinstance(L, Rows) else Rows(L)
        self.bits = self.L.bits
        self.chart = chart
        self.real = real  # every coefficient real (M, R and the chart)
        self._blocks, self._select = self.L.jacobian_blocks(chart)
        self._offset = {int(p): acb(complex(o)) for p, o in zip(chart.pivots,
                                                                chart.pivot_offset)}
        # plain ints: numpy scalars in the per-entry loops cost more than the ball ops
        self._pairs = [(v, p, acb(complex(f)) if p >= 0 and f != 0 else None)
                       for v, p, f in zip(chart.red_index.tolist(), chart.pivot_of.tolist(),
                                          chart.fold_coef.tolist())]
        # the folded columns in doubles (float_jacobians): (44, 11·k), [:, k·v + a]
        k = self.L.L.nrows()
        A = self.L.column_mids().reshape(44, 14, k)
        fold = np.where(chart.pivot_of >= 0, chart.fold_coef, 0)  # no pivot: fold 0
        A = A[:, chart.red_index] + A[:, np.maximum(chart.pivot_of, 0)] * fold[:, None]
        self._mid_blocks = A.reshape(44, -1)

    def full(self, u):
        """x(u): the 14 chart coordinates (acb) of reduced coordinates u."""
        x = [None] * 14
        for p, o in self._offset.items():
            x[p] = o
        for (v, p, f), uc in zip(self._pairs, u):
            x[v] = uc
            if f is not None:
                x[p] = x[p] + f * uc
        return x

    def reduce(self, x):
        """u of chart points x (n, 14), complex doubles."""
        return np.asarray(x)[..., self.chart.red_index]

    def value(self, u):
        """F(u) as an 11 × 1 acb_mat."""
        return self.L.cubic * _cubics(self.full(u))

    def jacobian(self, u):
        """∂F/∂u (11 × 11 acb_mat) over the box u: the chart's Jacobian blocks times
        the monomials of x(u) (Rows.jacobian_blocks)."""
        m2, m3, quad = _monomials(self.full(u))
        mono = (m2, m3, quad, quad[:10], quad[10:])  # as Rows._stack's blocks name them
        flat = []
        for A, which in self._blocks:
            flat += (A * acb_mat(len(mono[which]), 1, mono[which])).entries()
        if self._select is not None:
            flat = [flat[i] for i in self._select]
        return acb_mat(11, 11, flat).transpose()

    def float_jacobians(self, X):
        """∂F/∂u at chart points X (n, 14), complex doubles (n, 11, 11), from the
        midpoints of L·Z_c: for approximate inverses and estimates only."""
        X = np.atleast_2d(X)
        q2, q3, t2, t3 = X[:, 0:4], X[:, 4:8], X[:, 8:11], X[:, 11:14]
        mono = np.concatenate([(q2[:, :, None] * t3[:, None, :]).reshape(-1, 12),
                               (q3[:, :, None] * t2[:, None, :]).reshape(-1, 12),
                               X[:, _QUAD_A] * X[:, _QUAD_B]], axis=1)
        return (mono @ self._mid_blocks).reshape(len(X), 11, -1).transpose(0, 2, 1)

    def approx_inverse(self, u):
        """An approximate inverse of ∂F/∂u at the float point u (numpy, double): the
        Krawczyk operator's C may be any matrix; a good one makes K(X) small."""
        ch = self.chart
        x = np.zeros(14, np.complex128)
        x[ch.red_index] = u
        x[ch.pivots] = ch.pivot_offset
        np.add.at(x, ch.pivot_of[ch.pivot_of >= 0], (ch.fold_coef * u)[ch.pivot_of >= 0])
        return np.linalg.inv(self.float_jacobians(x)[0])


def tracked_square(randomizer, rows, system):
    """The square system the solver tracks: randomiser · exact rows, its chart."""
    M = acb_mat([[acb(complex(c)) for c in r] for r in np.asarray(randomizer)])
    return Square(Rows(M * rows), system.chart, False)


def real_randomizer(name, k):
    """A fixed real (11, k) matrix of the problem (seeded by its name), for the real
    system of real data."""
    rng = np.random.default_rng(zlib.crc32(("trifocal-certify-real:" + name).encode()))
    return rng.standard_normal((11, k))


def _real_system(x):
    """A trifocal system on real patches at the chart point x: in each block its
    largest coordinate set to 1 (coordinate patches: real, and the chart has no folds,
    so every real system shares the rows' Jacobian columns)."""
    def unit(n, p):
        e = np.zeros(n)
        e[p] = 1.0
        return e

    p2, p3 = int(np.argmax(np.abs(x[0:4]))), int(np.argmax(np.abs(x[4:8])))
    # the translations once the quaternions are on their patches (convert_chart)
    t = np.abs(np.concatenate([x[8:11] * x[4 + p3] ** 2, x[11:14] * x[p2] ** 2]))
    key = (p2, p3, int(np.argmax(t)))
    if key not in _REAL_SYSTEMS:
        _REAL_SYSTEMS[key] = trifocal_system(unit(4, p2), unit(4, p3), unit(6, key[2]))
    return _REAL_SYSTEMS[key]


_REAL_SYSTEMS = {}


def on_chart(x, chart):
    """x (..., 14) with its pivots recomputed from the others: exactly on `chart`."""
    y = np.array(x, np.complex128)
    y[..., chart.pivots] = chart.pivot_offset
    for c in np.flatnonzero(chart.pivot_of >= 0):  # in Chart's order, as the solver sums
        y[..., chart.pivot_of[c]] += chart.fold_coef[c] * y[..., chart.red_index[c]]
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
    approx: np.ndarray = field(default=None, repr=False)  # mid in doubles (≤ 1 ulp off)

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


_EYE = acb_mat([[acb(int(i == j)) for j in range(11)] for i in range(11)])


def _ball_matrix(C):
    """The complex double matrix C as an exact acb_mat."""
    return acb_mat(*C.shape, list(map(acb, C.real.ravel().tolist(), C.imag.ravel().tolist())))


def _attempt(sq, u0, bits, C0=None):
    """One Krawczyk test at `bits` around u0 (11 reduced coordinates): a Box or None.

    K(X) = ũ − C·F(ũ) + (I − C·J(X))·(X − ũ) ⊂ int X proves exactly one zero in X
    (Rump 1983: the inclusion alone implies C and every J in J(X) nonsingular, i.e.
    the ‖I − C·J(X)‖ < 1 of Krawczyk's original test is not needed separately).
    At 53 bits ũ = u0 and C = C0 (a double inverse of the Jacobian at u0). Above, ũ is
    u0 refined at `bits`: first by chord steps with C0 (a point that fails at 53 bits
    mostly fails on the rounding of F(u0), not on C), then, if that test fails, by
    Newton steps (_newton)."""
    ctx.prec = bits
    x = [acb(c.real, c.imag) for c in np.asarray(u0).tolist()]
    scale = max(1.0, float(np.abs(u0).max()))
    try:
        if bits <= 53:  # double precision is all C can use here: numpy's inverse
            Cn = sq.approx_inverse(u0) if C0 is None else C0
            if not np.all(np.isfinite(Cn)):
                return None
            return _inclusion(sq, x, _ball_matrix(Cn), sq.value(x), bits, scale,
                              np.array(u0, np.complex128))
        F = sq.value(x)
        if C0 is not None and np.all(np.isfinite(C0)):
            box = _chord(sq, x, F, _ball_matrix(C0), u0, bits, scale)
            if box is not None:
                return box
        return _newton(sq, x, F, u0, bits, scale)
    except (ZeroDivisionError, np.linalg.LinAlgError):  # singular at this precision
        return None


def _refined(x, u0, scale):
    """The refined midpoint in doubles, or None when it left the point given."""
    approx = np.array([complex(v) for v in x])
    return None if np.abs(approx - u0).max() > POINT_TOL * scale else approx


def _chord(sq, x, F, C, u0, bits, scale):
    """x ← x − C·F(x) with the fixed C while the steps at least halve, until they reach
    the precision (at most CHORD_STEPS), then the test with that C."""
    last = np.inf
    for _ in range(CHORD_STEPS):
        dx = (C * F).entries()
        step = max([_abs_up(d) for d in dx])
        if not step <= last / 2:  # not contracting (or not finite): stop here
            break
        x = [(v - d).mid() for v, d in zip(x, dx)]
        F = sq.value(x)
        last = step
        if step <= 16.0 * scale * 2.0 ** -bits:
            break
    approx = _refined(x, u0, scale)
    return None if approx is None else _inclusion(sq, x, C, F, bits, scale, approx)


def _newton(sq, x, F, u0, bits, scale):
    """Newton steps at `bits` (C the approximate inverse of the Jacobian at the step's
    point), the test after each (at most NEWTON_ITERS[bits])."""
    for _ in range(NEWTON_ITERS[bits]):
        C = sq.jacobian(x).mid().solve(_EYE, algorithm="approx")  # no bounds needed
        dx = C * F
        if not all(d.is_finite() for d in dx.entries()):
            return None  # (numerically) singular: C is not finite
        x = [(v - d).mid() for v, d in zip(x, dx.entries())]
        approx = _refined(x, u0, scale)
        if approx is None:
            return None  # Newton went elsewhere: no certificate for this point
        F = sq.value(x)
        box = _inclusion(sq, x, C, F, bits, scale, approx)
        if box is not None:
            return box
        if max(_abs_up(d) for d in dx.entries()) <= 16.0 * scale * 2.0 ** -bits:
            return None  # converged at this precision: more steps only add rounding
    return None


def _inclusion(sq, x, C, F, bits, scale, approx):
    """K(X) ⊂ int X for boxes X = x ± r, r = factor·|C·F| (RADIUS_FACTORS): the
    Box of the first that passes, or None. A larger box is not tried once I − C·J(X)
    spreads D = X − x over a radius ≥ r: J(X) only widens with X, so it fails too."""
    y = (C * F).entries()
    ynorm = max([_abs_up(v) for v in y])
    for factor in RADIUS_FACTORS:
        r = max(factor * ynorm, 16.0 * scale * 2.0 ** -bits)
        d = acb(arb(0, r), arb(0, r))
        X = [v + d for v in x]  # x exact: the sum is exact, its radius d's
        MD = ((_EYE - C * sq.jacobian(X)) * acb_mat(len(x), 1, [d] * len(x))).entries()
        K = [xi - yi + m for xi, yi, m in zip(x, y, MD)]
        if all(Xi.contains_interior(Ki) for Xi, Ki in zip(X, K)):
            return Box(x, r, X, K, bits, approx)
        if max(max(float(m.real.rad()), float(m.imag.rad())) for m in MD) >= r:
            return None
    return None


def krawczyk(sq, u0, bits=BITS, C0=None):
    """Certify a zero of sq near u0 (reduced chart coordinates): the first precision
    of `bits` that succeeds gives the Box; None if none does. C0: a double
    approximate inverse of the Jacobian at u0 (for 53 bits), computed if not given."""
    old = ctx.prec
    try:
        for b in bits:
            box = _attempt(sq, u0, b, C0)
            if box is not None:
                return box
        return None
    finally:
        ctx.prec = old


def rows_exclude(rows, x, bits):
    """True when some exact stacked row's value over the chart box x (14 acb) excludes
    0 (no point of the box satisfies all the rows: the zero is not genuine). rows: a
    Rows made at `bits`."""
    old = ctx.prec
    ctx.prec = bits
    try:
        v = rows.cubic * _cubics(x)
        return any(not e.contains(0) for e in v.entries())
    finally:
        ctx.prec = old


# ----------------------------------------------------------------------------------
# distinctness


def _intervals(box):
    """(2n, 2) float bounds of K (real, imaginary parts), outwards: midpoint ± radius
    (acb.rad bounds both parts), widened by 8 ulps of their size for the roundings of
    the conversions and of the float sums."""
    m = np.array([complex(k.mid()) for k in box.K])
    mid = np.column_stack([m.real, m.imag]).ravel()
    rad = np.repeat([float(k.rad()) for k in box.K], 2)
    pad = 8 * np.finfo(float).eps * (np.abs(mid) + rad) + np.finfo(float).tiny
    return np.column_stack([mid - rad - pad, mid + rad + pad])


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
    skipped: bool = False  # not attempted: the solve's time limit came first

    def to_json(self):
        out = {"unique_zero": self.unique_zero, "real": self.real, "genuine": self.genuine,
               "physical": self.physical, "radius": self.radius, "bits": self.bits}
        if self.skipped:
            out["skipped"] = "time limit"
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


def configuration_facts(x, bits):
    """(physical, non_real) for every point of the chart box x (14 acb). physical:
    0 ∉ q2·q2 and 0 ∉ q3·q3 (off the non-physical loci). non_real: an entry of R2 =
    R(q2)/(q2·q2) or R3, or a ratio of the camera translations (t2/(q2·q2),
    t3/(q3·q3)) to their largest, has an imaginary part that excludes 0 (all are
    independent of the chart; a real configuration has them real). The entries are
    tried one at a time: the first usually decides a complex point."""
    old = ctx.prec
    ctx.prec = bits
    try:
        squares = [v * v for v in x[0:8]]
        n2 = squares[0] + squares[1] + squares[2] + squares[3]
        n3 = squares[4] + squares[5] + squares[6] + squares[7]
        if n2.contains(0) or n3.contains(0):
            return False, False

        def entries():
            for (a, b, c, d), (aa, bb, cc, dd), n in ((x[0:4], squares[0:4], n2),
                                                        (x[4:8], squares[4:8], n3)):
                yield (aa + bb - cc - dd) / n  # _rotation's entries, one at a time
                yield 2 * (b * c - a * d) / n
                yield 2 * (b * d + a * c) / n
                yield 2 * (b * c + a * d) / n
                yield (aa - bb + cc - dd) / n
                yield 2 * (c * d - a * b) / n
                yield 2 * (b * d - a * c) / n
                yield 2 * (c * d + a * b) / n
                yield (aa - bb - cc + dd) / n
            t = [x[8 + i] / n2 for i in range(3)] + [x[11 + i] / n3 for i in range(3)]
            m = max(range(6), key=lambda i: abs(complex(t[i].mid())))
            if not t[m].contains(0):
                yield from (ti / t[m] for ti in t)

        return True, any(not e.imag.contains(0) for e in entries())
    finally:
        ctx.prec = old


def certify_points(problem, corr, system, X, bits=BITS, deadline=None):
    """Certificates of the chart points X (n, 14) of `system` (the solver's chart)
    for the canonical correspondences `corr` of `problem`. Points whose turn comes
    after `deadline` (time.monotonic()) are not attempted (PointCertificate.skipped)."""
    # BLAS on one thread: the float estimates are small products, which a second
    # thread only slows down (4× in CPU time on two busy cores)
    # no cyclic garbage is made here, only many small ball objects, whose allocations
    # would start collections of the caller's whole heap (5-8 % of the time)
    collect = gc.isenabled()
    gc.disable()
    try:
        with one_blas_thread():
            return _certify_points(problem, corr, system, X, bits, deadline)
    finally:
        if collect:
            gc.enable()



def _certify_points(problem, corr, system, X, bits, deadline=None):
    t_all = time.perf_counter()
    X = np.array(np.atleast_2d(X), np.complex128)
    # exactly on the chart the Square parametrises (the pivots from the others)
    X = on_chart(system.chart.project(X), system.chart)
    ex = _Lazy(lambda b: exact_rows(corr, b))  # each precision when first needed
    rows_all = _Lazy(lambda b: Rows(ex[b].rows, b))
    genuine_rows = ex[bits[0]].keep
    real_data = all(np.all(np.imag(np.asarray(v)) == 0) for _, vs in corr for v in vs)
    k = rows_all[bits[0]].L.nrows()
    randomizer = problem.randomizer()
    tracked = _Sq(lambda b: tracked_square(randomizer, rows_all[b].L, system), system.chart)
    # without PPP the tracked rows are M·B·rows[keep]: M·B proven invertible makes the
    # tracked system's zeros exactly those of every stacked row (genuine)
    tracked_genuine = ex[bits[0]].B is not None and _at(
        bits[0], _invertible, randomizer, ex[bits[0]].B)
    if genuine_rows is not None:
        sel = np.zeros((11, k))
        sel[np.arange(11), genuine_rows] = 1.0
        second_M = sel
    elif real_data:
        second_M = real_randomizer(problem.name, k)
    else:
        second_M = None
    second_L = None if second_M is None else _Lazy(lambda b: Rows(acb_mat(
        [[acb(float(c)) for c in r] for r in second_M]) * rows_all[b].L, b))

    U = tracked.reduce(X)
    C0 = _float_inverses(tracked.at(bits[0]), X)
    certs = []
    second_squares = {}  # the second system's squares, by chart (coordinate patches repeat)
    for x, u, c0 in zip(X, U, C0):
        if deadline is not None and time.monotonic() > deadline:
            certs.append(PointCertificate(False, None, "numerical", None, None, None, 0.0,
                                          skipped=True))
            continue
        t0 = time.perf_counter()
        box = krawczyk(tracked, u, bits, c0)
        real = None
        genuine = "numerical"
        physical = None
        if box is not None:
            xb = _at(box.bits, tracked.at(box.bits).full, box.K)
            if tracked_genuine:  # every zero of the tracked system is genuine
                genuine = "proven"
            elif rows_exclude(rows_all[box.bits], xb, box.bits):
                genuine = "excluded"
            physical, non_real = configuration_facts(xb, box.bits)
            physical = physical or None
            if non_real:
                real = False
        # the second system: realness of real-data points not already proven non-real,
        # genuineness without PPP when M·B was not proven invertible
        need_real = real_data and real is None
        need_genuine = genuine_rows is not None and genuine == "numerical"
        if second_L is not None and genuine != "excluded" and (need_real or need_genuine):
            second = _real_system(x) if real_data else system
            chart = second.chart
            y = on_chart(convert_chart(x[None], second)[0], chart)
            if real_data:
                scale = max(1.0, float(np.abs(y).max()))
                y = np.where(np.abs(y.imag) <= REAL_MIDPOINT_TOL * scale, y.real + 0j, y)
            key = chart.red_index.tobytes() + chart.pivots.tobytes()
            if key not in second_squares:
                second_squares[key] = _Sq(lambda b, chart=chart: Square(second_L[b], chart,
                                                                 real_data), chart)
            sq2 = second_squares[key]
            c2 = _float_inverses(sq2.at(bits[0]), y)[0]
            box2 = krawczyk(sq2, sq2.reduce(y), bits, c2)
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
    # (the sweep on float bounds of the boxes X ⊃ K finds every pair whose enclosures
    # might meet; flint's overlaps decides)
    ok = [i for i, c in enumerate(certs) if c.box is not None]
    bounds = _outer_bounds([certs[i].box for i in ok])
    pairs = [(ok[i], ok[j]) for i, j in overlapping_pairs(bounds)
             if _at(max(certs[ok[i]].bits, certs[ok[j]].bits), _meet,
                    certs[ok[i]].box.K, certs[ok[j]].box.K)]
    pairs += _near_pairs(X, [i for i, c in enumerate(certs) if c.box is None])
    clusters = [_cluster(group, certs) for group in _components(len(X), pairs)]
    return Certification(certs, clusters, time.perf_counter() - t_all)


def _outer_bounds(boxes):
    """(n, 22, 2) float bounds holding each box X, hence its K (real, imaginary parts):
    mid ± radius, the radius as X's balls hold it (rounded up to 30 bits) and widened by
    8 ulps of the bounds' size for the midpoint's (approx: within an ulp) and the float
    sums' roundings."""
    if not boxes:
        return np.zeros((0, 22, 2))
    m = np.array([b.approx for b in boxes])
    m = np.stack([m.real, m.imag], axis=2).reshape(len(boxes), 22)
    r = np.array([b.radius for b in boxes])[:, None] * (1.0 + 2.0 ** -28)
    pad = 8 * np.finfo(float).eps * (np.abs(m) + r) + np.finfo(float).tiny
    return np.stack([m - r - pad, m + r + pad], axis=2)


def _meet(K1, K2):
    """Whether the enclosures K1 and K2 (acb boxes) intersect."""
    return all(a.overlaps(b) for a, b in zip(K1, K2))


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


class _Lazy(dict):
    """make(bits), made at that precision when first asked for."""

    def __init__(self, make):
        super().__init__()
        self._make = make

    def __missing__(self, bits):
        self[bits] = v = _at(bits, self._make, bits)
        return v


class _Sq:
    """A square system per precision (its coefficient balls computed at that
    precision, when first needed), looked up by the precision set in the ball context."""

    def __init__(self, make, chart):
        self.by_bits = _Lazy(make)
        self.chart = chart

    def at(self, bits):
        return self.by_bits[bits]

    def value(self, x):
        return self.at(ctx.prec).value(x)

    def jacobian(self, x):
        return self.at(ctx.prec).jacobian(x)

    def approx_inverse(self, x):
        return self.at(ctx.prec).approx_inverse(x)

    def reduce(self, x):
        return np.asarray(x)[..., self.chart.red_index]


def _float_inverses(sq, X):
    """Double inverses of sq's Jacobian at the chart points X (n, 14), in one batch;
    NaN where singular."""
    J = sq.float_jacobians(X)
    try:
        return np.linalg.inv(J)
    except np.linalg.LinAlgError:
        out = np.full_like(J, np.nan)
        for i, Ji in enumerate(J):
            try:
                out[i] = np.linalg.inv(Ji)
            except np.linalg.LinAlgError:
                pass
        return out


# ----------------------------------------------------------------------------------
# the solver's hook


def certify_solutions(problem, corr, system, sols, bits=BITS, deadline=None):
    """Certify the solver's solutions (Solution.x on `system`'s chart) in place and
    return (kept, summary): each kept Solution gets `certified` (PointCertificate's
    JSON); excluded points (a stacked row proven nonzero) are dropped; each cluster of
    points that cannot be told apart is reported as one solution (the one with a
    certificate and the smallest residual, `certified.cluster` = its size). Points
    reached after `deadline` are not attempted (`certified.skipped`)."""
    if not sols:
        return [], certification_summary([], Certification([], [], 0.0), 0, 0)
    cert = certify_points(problem, corr, system, np.array([s.x for s in sols]), bits,
                          deadline)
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
        "skipped": sum(1 for c in cs if c.get("skipped")),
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

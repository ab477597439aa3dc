"""Monodromy solving and the trace test for slices L·Φ(x) = 0 of a parametrised variety.

Monodromy (DESIGN §5): start from one point x0 and linear forms L0 through Φ(x0); move
L0 around loops L0 → L1 → L2 → L0 of random complex vertices; endpoints that are new
solutions join the set and are sent around every loop in turn. The number of solutions
is not known in advance: completeness is certified by the trace test, which tracks the
set along the pencil ℓ_i + s·ℓ' to s = ±1 and checks that the centroid of the points
Φ(x)/ℓ'(Φ(x)) (the chart in which the slices are parallel) is affine-linear in s.

The slices are linear forms on Φ itself, or, given an embedding matrix M, on the
ambient coordinates M·Φ: a variety parametrised through monomials Φ (e.g. a rational
parametrisation of a subvariety, solver_core.components) is still sliced by forms on
vec(T); the tracker gets their pull-backs L·M.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .tolerances import DEGENERATE_PHI_TOL, DISTINCT_CHART_TOL, TRACE_TOL
from .tracker import DEFAULT, Code, track


def complex_normal(rng, *shape):
    """Standard complex Gaussian entries (the generic choices of every construction)."""
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2)


def random_forms_through(rng, d, phi):
    """d random complex linear forms vanishing at the feature vector phi."""
    R = complex_normal(rng, d, phi.shape[0])
    u = complex_normal(rng, phi.shape[0])
    return R - np.outer(R @ phi, u) / (u @ phi)


def ambient(system, X, embedding=None):
    """The coordinates the slices are forms on: Φ(X), or M·Φ(X) for an embedding M."""
    phi = system.features(X)
    return phi if embedding is None else phi @ embedding.T


def pull_back(L, embedding=None):
    """Forms L on the ambient coordinates as forms on Φ (what the tracker takes)."""
    return L if embedding is None else L @ embedding


def is_degenerate(system, x, tol=DEGENERATE_PHI_TOL, embedding=None):
    """True where Φ(x) ≈ 0 (or M·Φ(x) ≈ 0) relative to the size of x (e.g. the T ≡ 0
    family).

    Such points solve L·Φ = 0 for every L; they are never valid slice points.
    """
    x = np.atleast_2d(x)
    phi = ambient(system, x, embedding)
    xn = np.max(np.abs(x), axis=1)
    # Φ is cubic for the trifocal system: compare with |x|^3 (monomials: degree ≤ 3 too)
    return np.max(np.abs(phi), axis=1) <= tol * np.maximum(xn, 1.0) ** 3


class PointSet:
    """Numerically distinct points (relative tolerance on the ∞-norm)."""

    def __init__(self, n, tol=DISTINCT_CHART_TOL):
        self.tol = tol
        self.points = np.zeros((0, n), np.complex128)
        self._tree = None

    def __len__(self):
        return len(self.points)

    def _tree_of(self):
        if self._tree is None and len(self.points):
            self._tree = cKDTree(np.hstack([self.points.real, self.points.imag]))
        return self._tree

    def add(self, X):
        """Add the rows of X that are new; returns their indices into .points."""
        start = len(self.points)
        keep = self.add_mask(X)
        return list(range(start, start + int(keep.sum())))

    def add_mask(self, X):
        """Add the rows of X that are new; returns the mask of rows that were added."""
        X = np.atleast_2d(X)
        if len(X) == 0:
            return np.zeros(0, bool)
        Y = np.hstack([X.real, X.imag])
        r = self.tol * np.maximum(1.0, np.max(np.abs(X), axis=1))
        keep = np.ones(len(X), bool)
        tree = self._tree_of()
        if tree is not None:
            hits = tree.query_ball_point(Y, r, p=np.inf)
            keep &= np.array([not h for h in hits])
        # duplicates inside the batch: keep the first of each cluster
        idx = np.flatnonzero(keep)
        if len(idx) > DIRECT_MAX:
            _drop_later_duplicates_tree(Y, r, idx, keep)
        elif len(idx) > 1:
            _drop_later_duplicates_direct(Y, r, idx, keep)
        if keep.any():
            self.points = np.vstack([self.points, X[keep]])
            self._tree = None
        return keep


# Batches up to this size are compared row by row, not through a k-d tree: the anchor
# method dedups its <= 3 solutions per instance, and a tree per instance cost ~0.1 ms of
# ~1.7 ms an instance (cProfile, solve_many).
DIRECT_MAX = 8


def _drop_later_duplicates_tree(Y, r, idx, keep):
    """keep[idx[a]] = False where an earlier kept row idx[b] is within r[idx[a]]
    (∞-norm of Y), by a k-d tree."""
    sub = cKDTree(Y[idx])
    for a, hits in enumerate(sub.query_ball_point(Y[idx], r[idx], p=np.inf)):
        if keep[idx[a]] and any(b < a and keep[idx[b]] for b in hits):
            keep[idx[a]] = False


def _drop_later_duplicates_direct(Y, r, idx, keep):
    """_drop_later_duplicates_tree's rule by direct comparison, in index order."""
    for a in range(1, len(idx)):
        earlier = idx[:a][keep[idx[:a]]]
        if len(earlier) and np.any(np.max(np.abs(Y[earlier] - Y[idx[a]]), axis=1)
                                   <= r[idx[a]]):
            keep[idx[a]] = False


def distinct(X, tol=DISTINCT_CHART_TOL):
    """True when the rows of X are pairwise distinct at relative tolerance tol."""
    s = PointSet(X.shape[1], tol)
    return len(s.add(X)) == len(X)


@dataclass
class MonodromyResult:
    points: np.ndarray  # (N, n) solutions of L0·Φ = 0
    L0: np.ndarray  # (d, n_ambient): forms on Φ, or on M·Φ given an embedding
    paths: int  # paths tracked (each loop edge counts once per point)
    failed: int  # paths that did not end SUCCESS (or ended degenerate)
    loops: int
    trace_residual: float
    certified: bool
    history: list = field(default_factory=list)  # (paths so far, points so far)


def _segment(system, X, La, Lb, options, threads, embedding=None):
    """Track X from La to Lb (straight segment; generic complex endpoints)."""
    La, Lb = pull_back(La, embedding), pull_back(Lb, embedding)
    r = track(system, La, Lb - La, X, options, threads=threads)
    ok = r.codes == Code.SUCCESS
    ok &= ~is_degenerate(system, r.x, embedding=embedding) if ok.any() else ok
    return r.x, ok


def trace_test(system, L0, X, rng, options=DEFAULT, threads=1, ell=None, embedding=None):
    """Relative trace residual of the slice points X of L0 (small: X is complete).

    Returns (residual, n_failed_paths). residual = |c(1) − 2c(0) + c(−1)| / max |c(s)|
    for the centroids c(s) of Φ/ℓ'(Φ) over the points moved to the slice L0 + s·ℓ'.
    With an embedding M, L0 and ℓ' are forms on M·Φ and the centroids are of M·Φ.
    """
    X = np.atleast_2d(X)
    d, nf = L0.shape
    if ell is None:
        ell = complex_normal(rng, nf)
    shift = pull_back(np.outer(np.ones(d), ell), embedding)
    cents = []
    failed = 0
    for sgn in (-1.0, 1.0):
        r = track(system, pull_back(L0, embedding), sgn * shift, X, options,
                  threads=threads)
        failed += int(np.sum(r.codes != Code.SUCCESS))
        phi = ambient(system, r.x, embedding)
        cents.append(np.mean(phi / (phi @ ell)[:, None], axis=0))
    phi0 = ambient(system, X, embedding)
    c0 = np.mean(phi0 / (phi0 @ ell)[:, None], axis=0)
    size = max(np.max(np.abs(c)) for c in (cents[0], c0, cents[1]))
    return float(np.max(np.abs(cents[1] - 2 * c0 + cents[0])) / size), failed


def monodromy_solve(system, rng, *, n_loops=3, max_loops=12, trace_tol=TRACE_TOL,
                    options=DEFAULT, threads=1, progress=None, max_paths=None,
                    embedding=None):
    """All solutions of a random slice L0·Φ = 0, certified by the trace test.

    Each of n_loops loops carries every known point once; new points are queued for
    every loop. When no loop has pending points the trace test runs; if it fails, one
    more loop is added (up to max_loops). progress(points, paths) is called per batch.
    embedding: M (n_ambient × n_features); every slice (L0, the loops' vertices, the
    trace test's pencil) is then a random form on M·Φ, and the result's L0 is too.
    """
    d = system.d
    nf = system.n_features if embedding is None else embedding.shape[0]
    x0 = system.chart.project(complex_normal(rng, system.n))
    phi0 = ambient(system, x0[None], embedding)[0]
    L0 = random_forms_through(rng, d, phi0)
    sols = PointSet(system.n)
    sols.add(x0[None])
    loops = []
    pending = []  # per loop: indices not yet sent around it

    def add_loop():
        loops.append((complex_normal(rng, d, nf), complex_normal(rng, d, nf)))
        pending.append(list(range(len(sols))))

    for _ in range(n_loops):
        add_loop()
    paths = failed = 0
    history = []
    trace_res = np.inf
    while True:
        while any(pending):
            for li, (L1, L2) in enumerate(loops):
                idx = pending[li]
                if not idx:
                    continue
                pending[li] = []
                X = sols.points[idx]
                alive = np.ones(len(X), bool)
                for La, Lb in ((L0, L1), (L1, L2), (L2, L0)):
                    Xn, ok = _segment(system, X[alive], La, Lb, options, threads,
                                      embedding)
                    paths += int(alive.sum())
                    failed += int((~ok).sum())
                    X[alive] = Xn
                    alive[np.flatnonzero(alive)[~ok]] = False
                new = sols.add(X[alive])
                for lj in range(len(loops)):
                    pending[lj].extend(new)
                history.append((paths, len(sols)))
                if progress:
                    progress(len(sols), paths)
                if max_paths and paths >= max_paths:
                    break
            if max_paths and paths >= max_paths:
                break
        trace_res, tfail = trace_test(system, L0, sols.points, rng, options, threads,
                                      embedding=embedding)
        paths += 2 * len(sols)
        failed += tfail
        if (trace_res <= trace_tol and tfail == 0) or len(loops) >= max_loops or (
                max_paths and paths >= max_paths):
            break
        add_loop()
    return MonodromyResult(sols.points.copy(), L0, paths, failed, len(loops),
                           trace_res, bool(trace_res <= trace_tol and tfail == 0), history)

"""Monodromy + trace test on small parametrised varieties of known degree (seconds)."""

import numpy as np
import pytest

from solver_core.monodromy import (
    PointSet,
    distinct,
    monodromy_solve,
    trace_test,
)
from solver_core.system import monomial_system


def veronese(k, n):
    """Monomials of degree ≤ k in n variables: the Veronese v_k(P^n), degree k^n."""
    exps = [e for e in np.ndindex(*(k + 1,) * n) if sum(e) <= k]
    return monomial_system(exps)


@pytest.mark.parametrize("k,n", [(3, 2), (2, 3), (4, 2)])
def test_monodromy_finds_the_degree_and_certifies_it(rng, k, n):
    sy = veronese(k, n)
    res = monodromy_solve(sy, rng)
    assert res.certified, res.trace_residual
    assert len(res.points) == k**n  # came out of the computation, not an input
    assert res.trace_residual < 1e-10
    assert distinct(res.points)
    F = sy.features(res.points) @ res.L0.T
    assert np.abs(F).max() < 1e-10


def test_trace_test_fails_when_a_point_is_missing(rng):
    sy = veronese(3, 2)
    res = monodromy_solve(sy, rng)
    full, _ = trace_test(sy, res.L0, res.points, rng)
    partial, _ = trace_test(sy, res.L0, res.points[1:], rng)
    assert full < 1e-10
    assert partial > 1e-4


def test_incomplete_run_is_not_certified(rng):
    """Stopped early (path budget), the set is incomplete and the certificate says so."""
    sy = veronese(4, 2)
    res = monodromy_solve(sy, rng, n_loops=1, max_loops=1, max_paths=6)
    assert len(res.points) < 16
    assert not res.certified


def test_point_set_dedupes_relative_to_size():
    s = PointSet(2, tol=1e-7)
    X = np.array([[1.0, 2.0], [1.0 + 1e-9, 2.0], [1e6, 0.0], [1e6 + 1e-3, 0.0], [3.0, 0.0]])
    assert s.add(X) == [0, 1, 2]
    assert s.add(X[[1, 4]] + 0j) == []
    assert len(s) == 3


def test_small_batches_dedup_as_the_tree_does(rng):
    """PointSet compares batches of <= DIRECT_MAX rows directly (the anchor method's few
    solutions per instance) and larger ones through a k-d tree: both keep the same rows,
    and a new set's mask is that rule's."""
    from solver_core.monodromy import (
        DIRECT_MAX,
        _drop_later_duplicates_direct,
        _drop_later_duplicates_tree,
    )

    dropped = 0
    for _ in range(500):
        n = int(rng.integers(1, 2 * DIRECT_MAX))
        X = rng.standard_normal((n, 24)) + 1j * rng.standard_normal((n, 24))
        X *= 10.0 ** rng.integers(-3, 4)
        for a in range(1, n):
            if rng.random() < 0.6:  # near copies of an earlier row, either side of tol
                X[a] = X[rng.integers(0, a)] + rng.choice([1e-12, 1e-9, 1e-7]) * \
                    rng.standard_normal(24)
        Y = np.hstack([X.real, X.imag])
        r = 1e-8 * np.maximum(1.0, np.abs(X).max(axis=1))
        idx = np.arange(n)
        direct, tree = np.ones(n, bool), np.ones(n, bool)
        _drop_later_duplicates_direct(Y, r, idx, direct)
        _drop_later_duplicates_tree(Y, r, idx, tree)
        assert (direct == tree).all()
        assert (PointSet(24, 1e-8).add_mask(X) == tree).all()
        dropped += int(n - tree.sum())
    assert dropped > 100  # the near copies within tolerance were there to drop

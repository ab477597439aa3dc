"""Path tracker on small systems with known answers, status codes, budgets, threads."""

import multiprocessing as mp
import time
from dataclasses import replace

import numpy as np
import pytest

from solver_core.monodromy import complex_normal
from solver_core.system import monomial_system
from solver_core.tracker import (
    CONSERVATIVE,
    DEFAULT,
    FAST,
    PRESETS,
    Code,
    TrackerOptions,
    gamma_homotopy,
    random_gamma,
    track,
)

QUADRATIC = monomial_system([[2], [1], [0]])  # features x², x, 1
START = np.array([[1.0], [-1.0]])  # roots of x² − 1
L_START = np.array([[1.0, 0.0, -1.0]])


def _univariate(target, rng, options=DEFAULT):
    P, Q = gamma_homotopy(L_START, np.array([target], float), random_gamma(rng))
    return track(QUADRATIC, P, Q, START, options)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_two_regular_roots(rng, preset):
    r = _univariate([2.0, -3.0, 1.0], rng, PRESETS[preset])  # 2x² − 3x + 1: 1 and 1/2
    assert list(r.codes) == [Code.SUCCESS, Code.SUCCESS]
    assert np.allclose(sorted(r.x.ravel().real), [0.5, 1.0], atol=1e-14)
    assert np.all(np.abs(r.x.imag) < 1e-14)
    assert np.all(r.residual <= 1e-12) and np.all(r.condition < 100)


def test_path_to_infinity(rng):
    r = _univariate([0.0, 1.0, -2.0], rng)  # degree drops: x − 2 has one root
    codes = sorted(r.codes)
    assert codes == [Code.SUCCESS, Code.AT_INFINITY]
    ok = r.codes == Code.SUCCESS
    assert abs(r.x[ok][0, 0] - 2.0) < 1e-13


def test_singular_endpoint(rng):
    r = _univariate([1.0, -2.0, 1.0], rng)  # (x − 1)²: both paths meet at a double root
    assert list(r.codes) == [Code.SINGULAR_ENDPOINT] * 2, (r.codes, r.condition)
    assert np.allclose(r.x.ravel(), 1.0, atol=1e-5)


def test_bezout_system_all_roots(rng):
    """Total-degree homotopy for two random conics and a cubic pair: all 6 roots."""
    exps = [(a, b) for a in range(4) for b in range(4) if a + b <= 3]
    sy = monomial_system(exps)
    col = {e: i for i, e in enumerate(exps)}
    # target: a random quadric and a random cubic in (x, y): Bézout number 6
    L1 = complex_normal(rng, 2, len(exps))
    for e in exps:
        if sum(e) == 3:
            L1[0, col[e]] = 0
    # start: x² − 1, y³ − 1
    L0 = np.zeros((2, len(exps)), complex)
    L0[0, col[(2, 0)]], L0[0, col[(0, 0)]] = 1, -1
    L0[1, col[(0, 3)]], L0[1, col[(0, 0)]] = 1, -1
    starts = np.array([[a, np.exp(2j * np.pi * k / 3)] for a in (1, -1) for k in range(3)])
    r = track(sy, *gamma_homotopy(L0, L1, random_gamma(rng)), starts)
    assert np.all(r.codes == Code.SUCCESS)
    F = sy.features(r.x) @ L1.T
    assert np.abs(F).max() < 1e-12 * np.abs(L1).max() * np.abs(sy.features(r.x)).max()
    d = np.abs(r.x[:, None, :] - r.x[None, :, :]).max(axis=2) + np.eye(6)
    assert d.min() > 1e-6  # six distinct roots


def test_max_steps_and_time_limit(rng):
    P, Q = gamma_homotopy(L_START, np.array([[2.0, -3.0, 1.0]]), random_gamma(rng))
    r = track(QUADRATIC, P, Q, START, replace(DEFAULT, max_steps=2), retry=False)
    assert set(r.codes) == {Code.MAX_STEPS}
    # the retry (same homotopy, conservative options) recovers the lost paths
    r = track(QUADRATIC, P, Q, START, replace(DEFAULT, max_steps=2))
    assert set(r.codes) == {Code.SUCCESS} and r.retried == 2
    assert np.allclose(sorted(r.x.ravel().real), [0.5, 1.0], atol=1e-14)
    r = track(QUADRATIC, P, Q, START, deadline=time.monotonic() - 1)
    assert set(r.codes) == {Code.NOT_STARTED}
    assert np.array_equal(r.x, START.astype(complex))


def test_time_limit_inside_a_path(rng):
    """A path that cannot finish (tiny steps forever) stops at the wall-clock deadline."""
    slow = replace(CONSERVATIVE, h_max=1e-9, h_init=1e-9, max_steps=10**9)
    P, Q = gamma_homotopy(L_START, np.array([[2.0, -3.0, 1.0]]), random_gamma(rng))
    t0 = time.monotonic()
    r = track(QUADRATIC, P, Q, START, slow, time_limit=0.3)
    assert time.monotonic() - t0 < 3.0
    assert Code.TIME_LIMIT in set(r.codes)
    assert set(r.codes) <= {Code.TIME_LIMIT, Code.NOT_STARTED}


def test_options_validation():
    with pytest.raises(ValueError):
        TrackerOptions(chord_iters=0)
    with pytest.raises(ValueError):
        TrackerOptions(reject_factor=1.0)
    with pytest.raises(ValueError):
        TrackerOptions(min_step_factor=3.0)
    assert FAST.trust_fraction >= DEFAULT.trust_fraction >= CONSERVATIVE.trust_fraction
    a = DEFAULT.to_array(deadline=5.0)
    assert a[-1] == 5.0 and len(a) == len(DEFAULT.to_dict()) + 1


def test_termination_decides_why_a_path_stops():
    from solver_core.tracker import is_tracking, termination

    o = DEFAULT.to_array()
    h = 0.01
    assert is_tracking(termination(0.5, h, 1.0, 10, 2, o))
    assert termination(0.5, h, 2e8, 10, 2, o) == Code.AT_INFINITY
    assert not is_tracking(termination(1.0, h, 1.0, 10, 2, o))  # at s = 1: the endpoint
    assert termination(0.5, h, 1.0, 1990, 10, o) == Code.MAX_STEPS
    assert termination(0.5, 1e-13, 1.0, 10, 2, o) == Code.STEP_SIZE_TOO_SMALL
    assert termination(1 - 1e-4, 1e-13, 1.0, 10, 2, o) == Code.SINGULAR_ENDPOINT
    assert termination(0.5, h, 1.0, 10, 2, DEFAULT.to_array(-1.0)) == Code.TIME_LIMIT


# ----------------------------------------------------------------------------------
# the kernels' dense linear algebra and the condition estimate


@pytest.mark.parametrize("d", [1, 2, 5, 11, 16])
def test_lu_solve_matches_numpy(rng, d):
    from solver_core.tracker import lu_factor, lu_solve

    for _ in range(5):
        A = complex_normal(rng, d, d)
        b = complex_normal(rng, d)
        LU, piv = A.copy(), np.zeros(d, np.int64)
        ratio = lu_factor(LU, piv)
        assert 0.0 < ratio <= 1.0
        x = np.zeros(d, complex)
        b0 = b.copy()
        lu_solve(LU, piv, b, x)
        assert np.array_equal(b, b0)  # b is left unchanged
        ref = np.linalg.solve(A, b)
        assert np.abs(x - ref).max() <= 1e-12 * np.linalg.cond(A) * np.abs(ref).max()


def test_lu_pivoting_and_singular_matrices(rng):
    from solver_core.tracker import lu_factor, lu_solve

    # a zero (1, 1) entry and a tiny (2, 2) one after elimination: needs row exchanges
    A = np.array([[0, 2, 1], [1, 1, 1], [3, 0, 1e-3]], complex) + 1j * np.eye(3) * [0, 1, 0]
    LU, piv = A.copy(), np.zeros(3, np.int64)
    assert lu_factor(LU, piv) > 0 and not np.array_equal(piv, np.arange(3))
    b = complex_normal(rng, 3)
    x = np.zeros(3, complex)
    lu_solve(LU, piv, b, x)
    assert np.allclose(x, np.linalg.solve(A, b), rtol=0, atol=1e-13)
    # permutation matrices: solved exactly
    P = np.eye(5, dtype=complex)[[3, 0, 4, 1, 2]]
    LU, piv = P.copy(), np.zeros(5, np.int64)
    assert lu_factor(LU, piv) == 1.0
    lu_solve(LU, piv, b := complex_normal(rng, 5), x := np.zeros(5, complex))
    assert np.array_equal(P @ x, b)
    # exactly singular: a zero column, and an exactly rank-deficient integer matrix
    for S in (np.array([[1, 0, 2], [3, 0, 1], [2, 0, 5]], complex),
              np.array([[1, 2, 3], [2, 4, 6], [1, 0, 1]], complex)):
        assert lu_factor(S.copy(), np.zeros(3, np.int64)) == 0.0


def _numpy_condition(J, L, phi, xnorm):
    D = np.abs(L * phi[None, :]).sum(axis=1)
    return np.abs(np.linalg.inv(J / D[:, None])).sum(axis=1).max() / max(1.0, xnorm)


@pytest.mark.parametrize("d", [1, 3, 11])
def test_solution_condition_matches_numpy(rng, d):
    from solver_core.tracker import solution_condition

    nf = 2 * d + 1
    LU, piv = np.zeros((d, d), complex), np.zeros(d, np.int64)
    col, tmp = np.zeros(d, complex), np.zeros(d, complex)
    for xnorm in (0.5, 30.0):
        J = complex_normal(rng, d, d)
        J[:, 0] *= 1e-4  # not a well-scaled matrix
        L = complex_normal(rng, d, nf)
        phi = complex_normal(rng, nf)
        J0 = J.copy()
        c = solution_condition(J, L, phi, xnorm, LU, piv, col, tmp)
        assert np.array_equal(J, J0)
        ref = _numpy_condition(J, L, phi, xnorm)
        assert abs(c - ref) <= 1e-10 * ref
    J[:, -1] = 0.0  # singular Jacobian
    assert solution_condition(J, L, phi, 1.0, LU, piv, col, tmp) == np.inf
    L[0] = 0.0  # an equation that vanishes identically
    assert solution_condition(J0, L, phi, 1.0, LU, piv, col, tmp) == np.inf


def _trifocal_batch(seed):
    from solver_core.witness_set import load_witness_set

    ws = load_witness_set()
    rng = np.random.default_rng(seed)
    P, Q = gamma_homotopy(ws.L, complex_normal(rng, 11, 27), random_gamma(rng))
    return ws, P, Q


def test_threads_give_identical_results():
    ws, P, Q = _trifocal_batch(7)
    X = ws.points[:64]
    a = track(ws.system, P, Q, X, threads=1)
    b = track(ws.system, P, Q, X, threads=2)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.codes, b.codes)
    assert np.array_equal(a.steps, b.steps)


def _child(q):
    ws, P, Q = _trifocal_batch(7)
    r = track(ws.system, P, Q, ws.points[:8], threads=2)
    q.put(int(np.sum(r.codes == Code.SUCCESS)))


def test_tracking_in_a_forked_child():
    """RQ work-horses are forked children: threaded tracking must work there."""
    ws, P, Q = _trifocal_batch(7)  # load and JIT in the parent first, as a worker does
    track(ws.system, P, Q, ws.points[:2], threads=2)
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    p.join(120)
    assert p.exitcode == 0
    assert q.get(timeout=5) == 8


def test_polynomial_parameter_path():
    """L(s) cubic in s (as in data homotopies): x² = (1 + s)³ from x = ±1 to ±2^1.5."""
    from solver_core.tracker import track_polynomial

    C = np.zeros((4, 1, 3))
    C[0, 0] = [1.0, 0.0, -1.0]
    C[1, 0, 2], C[2, 0, 2], C[3, 0, 2] = -3.0, -3.0, -1.0
    r = track_polynomial(QUADRATIC, C, START)
    assert set(r.codes) == {Code.SUCCESS}
    assert np.allclose(r.x.ravel(), [2**1.5, -(2**1.5)], atol=1e-13)
    assert np.max(r.steps) < 40


def test_retry_in_an_alternative_chart():
    """A path through the chart's infinity (α·q2 = 0 at s = 1/2) is lost in the chart
    with DEFAULT and CONSERVATIVE options and rescued in an alternative chart, which
    the System provides (the tracker knows no chart)."""
    from solver_core.witness_set import load_witness_set

    ws = load_witness_set()
    sy = ws.system
    al = sy.chart.blocks[0][2]
    rng = np.random.default_rng(5)
    xs = complex_normal(rng, 14)
    j = int(np.argmax(np.abs(al)))
    xs[j] -= (al @ xs[0:4]) / al[j]  # α·q2 = 0: at the chart's infinity
    phi = sy.features(xs)
    Lm = complex_normal(rng, 11, 27)
    Lm -= np.outer(Lm @ phi, phi.conj()) / (phi.conj() @ phi)  # Lm·Φ(xs) = 0
    P, Q = ws.L, 2 * (Lm - ws.L)  # L(1/2) = Lm
    X0 = ws.points[39:40]  # the path through xs (found by tracking all 4912)
    lost = track(sy, P, Q, X0, retry=False)
    assert lost.codes[0] in (Code.STEP_SIZE_TOO_SMALL, Code.AT_INFINITY)
    r = track(sy, P, Q, X0)
    assert r.codes[0] == Code.SUCCESS and r.retried == 1 and r.rechart == 1
    assert sy.chart.residual(r.x) < 1e-13
    assert r.residual[0] <= DEFAULT.polish_tol

"""Building and certifying the start systems of the optimal solvers (DESIGN §7).

A start system of problem w is a seeded generic complex instance p0, solved by the
witness method. Its certificate: the count equals the degree, the points are distinct
and solve the rows, and monodromy loops in the data space (p0 → p1 → p2 → p0, random
complex data) permute the solutions without producing a new one.
"""

import time
import zlib

import numpy as np

from . import __version__
from .cameras import normal_forms, tight_residuals
from .filters import isotropy
from .geometry import canonical_order, stacked_rows
from .monodromy import PointSet, complex_normal
from .problems import REGISTRY
from .solve import solve_canonical
from .start_systems import StartSystem, data_rows_polynomial
from .tolerances import (
    SOLUTION_COND_MAX,
    START_DISTINCT_TOL,
    START_GENUINE_RESIDUAL,
    START_PHYSICAL_TOL,
    START_VERIFY_RESIDUAL,
    TIGHT_TOL,
)
from .tracker import CONSERVATIVE, DATA, Code, refine, track_polynomial

MONODROMY_LOOPS = 2
# a witness solve of a start instance may take minutes (11PLL-like degrees, 1 thread)
BUILD_TIME_LIMIT_S = 3600.0


def monodromy_check(ss, rng, loops=MONODROMY_LOOPS, threads=1, max_attempts=None,
                    options=DATA):
    """Move the data around random loops (p0 → p1 → p2 → p0, random complex data).

    A clean loop permutes the start solutions: every path succeeds and no endpoint is
    new. A loop with a lost path proves nothing and is replaced by another (up to
    max_attempts); a new solution means the start set is incomplete.
    """
    corr0 = ss.correspondences()
    max_attempts = max_attempts or loops + 3
    clean = attempts = new = 0
    lost = []
    while clean < loops and attempts < max_attempts:
        attempts += 1
        p1 = [(k, tuple(complex_normal(rng, 3) for _ in range(3))) for k, _ in corr0]
        p2 = [(k, tuple(complex_normal(rng, 3) for _ in range(3))) for k, _ in corr0]
        X = ss.points
        ok = np.ones(len(X), bool)
        codes = {}
        for a, b in ((corr0, p1), (p1, p2), (p2, corr0)):
            C = data_rows_polynomial(ss.problem.randomizer(), a, b, 1.0)
            r = track_polynomial(ss.system, C, X, options, threads=threads)
            # an ill-conditioned start solution (condition 1e8..1e10) ends "singular"
            # for the tracker but is accepted as a solution by the filters
            ok &= (r.codes == Code.SUCCESS) | ((r.codes == Code.SINGULAR_ENDPOINT)
                                               & (r.condition <= SOLUTION_COND_MAX))
            for c, k in r.counts().items():
                if c != "success":
                    codes[c] = codes.get(c, 0) + k
            X = r.x
        known = PointSet(ss.system.n, START_DISTINCT_TOL)
        known.add(ss.points)
        fresh = known.add_mask(X[ok])
        # an endpoint that is not a start point is either a new solution (the start
        # set was incomplete) or a jump onto a non-solution of the square system
        genuine = int(genuine_mask(ss, X[ok][fresh]).sum())
        new += genuine
        added = int(fresh.sum())
        distinct = len(PointSet(ss.system.n, START_DISTINCT_TOL).add(X[ok])) == int(ok.sum())
        if ok.all() and distinct and added == 0:
            clean += 1
        elif not ok.all():
            lost.append(codes)
        elif added > genuine:
            lost.append({"jumped_paths": added - genuine})
        else:
            lost.append({"merged_paths": 1})  # two paths met: not a clean permutation
    return {"loops": clean, "attempts": attempts, "new_solutions": new,
            "lost_in_discarded_loops": lost}


def genuine_mask(ss, X):
    """Mask of points of X that are solutions of p0 (refined, physical, tight)."""
    if len(X) == 0:
        return np.zeros(0, bool)
    corr = canonical_order(ss.correspondences())
    X, res = refine(ss.system, stacked_rows(corr), X, iters=4)
    iso2, iso3 = isotropy(X[:, 0:4]), isotropy(X[:, 4:8])
    R2, R3, t = normal_forms(X)
    tight = tight_residuals(corr, R2, R3, t)
    # start instances are random complex data, where solutions this close to the
    # non-physical locus do not occur: the certificate keeps its fixed margin
    return ((res < START_GENUINE_RESIDUAL) & (iso2 > START_PHYSICAL_TOL)
            & (iso3 > START_PHYSICAL_TOL) & (tight <= TIGHT_TOL))


def build_start_system(name, witness_set=None, threads=None):
    """Solve a seeded random complex instance by the witness method and certify it."""
    from .witness_set import load_witness_set

    ws = witness_set or load_witness_set()
    problem = REGISTRY[name]
    seed = zlib.crc32(f"trifocal-start:{name}".encode())
    rng = np.random.default_rng(seed)
    corr = [(k, tuple(complex_normal(rng, 3) for _ in range(3))) for k in problem.kinds]
    t0 = time.perf_counter()
    res = solve_canonical(problem, corr, seed=seed, method="witness", witness_set=ws,
                          threads=threads, time_limit_s=BUILD_TIME_LIMIT_S)
    if res.n_solutions != problem.degree:
        raise RuntimeError(f"{name}: witness method found {res.n_solutions} of "
                           f"{problem.degree} solutions")
    alpha, beta, gamma = (c for _, _, c in ws.system.chart.blocks)
    ss = StartSystem(name, np.array([v for _, v in corr]), np.array([s.x for s in res.solutions]),
                     alpha, beta, gamma, seed, __version__, {})
    cert = certify_by_monodromy(ss, rng, MONODROMY_LOOPS, threads)
    cert.update(degree=ss.degree, witness_seconds=res.stats["seconds"],
                seconds=round(time.perf_counter() - t0, 2), witness_set=ws.version)
    if cert["new_solutions"] or cert["loops"] < MONODROMY_LOOPS:
        raise RuntimeError(f"{name}: monodromy check failed: {cert}")
    ss.certificate = cert
    return ss


def certify_by_monodromy(ss, rng, loops, threads=None):
    """monodromy_check with the data-homotopy options, and again conservatively when it
    did not get `loops` clean loops or saw a new solution: a path that jumped or was lost
    proves nothing either way, and the conservative options rarely lose one. The
    result's "options" says which run it is."""
    cert = monodromy_check(ss, rng, loops=loops, threads=threads or 1)
    cert["options"] = "data"
    if cert["new_solutions"] or cert["loops"] < loops:
        cert = monodromy_check(ss, rng, loops=loops, threads=threads or 1,
                               options=CONSERVATIVE)
        cert["options"] = "conservative"
    return cert


def verify_start_system(ss, threads=None, seed=None):
    """Recompute the certificate of a stored start system. Returns a dict with 'ok'."""
    _, res = refine(ss.system, stacked_rows(ss.correspondences()), ss.points, iters=0)
    distinct = len(PointSet(ss.system.n, START_DISTINCT_TOL).add(ss.points)) == ss.degree
    rng = np.random.default_rng(ss.seed + 1 if seed is None else seed)
    mono = certify_by_monodromy(ss, rng, 1, threads)
    out = {"problem": ss.name, "degree": ss.degree, "paper_degree": ss.problem.degree,
           "distinct": distinct, "max_residual": float(res.max()), **mono,
           "start_system": ss.version}
    out["ok"] = bool(ss.degree == ss.problem.degree and distinct
                     and res.max() < START_VERIFY_RESIDUAL
                     and mono["new_solutions"] == 0 and mono["loops"] == 1)
    return out

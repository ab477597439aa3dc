"""Start systems of the optimal solvers (DESIGN §7; the seed paper's closing remark).

For problem w: one generic complex instance p0 (canonical correspondences), solved by the
witness method, and its deg(w) solutions. Any instance p1 is then solved by tracking
only deg(w) paths of the same randomised system while the data moves p0 → p1:
every data vector follows v(s) = (1 − s)·γ·v0 + s·v1, so the Prop. 13 rows (trilinear
in the three views) and L(s) = randomiser · rows(s) are cubic in s.

Certificate of a start system: the count equals the degree, the points are distinct
and solve the rows, and monodromy loops in the data space (p0 → p1 → p2 → p0, random
complex data) permute the solutions without producing a new one.
"""

import hashlib
import itertools
import json
import time
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import __version__
from .geometry import constraint_rows
from .monodromy import PointSet, complex_normal
from .problems import PROBLEMS, REGISTRY, START_SYSTEM_DIR, start_system_path
from .system import trifocal_system
from .tracker import CONSERVATIVE, DATA, Code, refine, track_polynomial

FORMAT_VERSION = 1
DEFAULT_DIR = START_SYSTEM_DIR
MONODROMY_LOOPS = 2
START_PHYSICAL_TOL = 1e-6  # |q·q| / |q|² of a genuine start solution exceeds this


def _file(name, directory=DEFAULT_DIR):
    return start_system_path(name, directory)


def data_rows_polynomial(randomizer, corr0, corr1, gamma):
    """Coefficients C (4, 11, 27) of L(s) = randomiser · rows(v(s)), exact.

    Rows are trilinear in the views: with v(s) = a + s·b (a = γ·v0, b = v1 − γ·v0)
    the coefficient of s^k sums the rows with b in k of the three slots.
    """
    C = []
    for k in range(4):
        blocks = []
        for (kind, v0), (kind1, v1) in zip(corr0, corr1):
            assert kind == kind1
            a = [gamma * np.asarray(x, complex) for x in v0]
            b = [np.asarray(y, complex) - ax for y, ax in zip(v1, a)]
            acc = 0
            for S in itertools.combinations(range(3), k):
                views = tuple(b[i] if i in S else a[i] for i in range(3))
                acc = acc + constraint_rows(kind, views)
            blocks.append(acc)
        C.append(randomizer @ np.vstack(blocks))
    return np.array(C)


@dataclass
class StartSystem:
    """A solved generic complex instance of one problem, on fixed patches."""

    name: str
    data: np.ndarray  # (n_corr, 3, 3) complex: canonical views, canonical order
    points: np.ndarray  # (degree, 14) solutions of randomiser · rows(p0) · vec(T) = 0
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    seed: int
    code_version: str
    certificate: dict
    stored_version: str | None = None  # hash of the file's arrays, set by load

    @property
    def problem(self):
        return REGISTRY[self.name]

    @property
    def degree(self):
        return len(self.points)

    @property
    def system(self):
        return trifocal_system(self.alpha, self.beta, self.gamma)

    def correspondences(self):
        return [(k, tuple(v)) for k, v in zip(self.problem.kinds, self.data)]

    @property
    def version(self):
        """Content hash of what is stored (points as complex64, as in the file)."""
        if self.stored_version:
            return self.stored_version
        h = hashlib.sha256()
        for a in (self.data, self.points.astype(np.complex64), self.alpha, self.beta,
                  self.gamma):
            h.update(np.ascontiguousarray(a).tobytes())
        return f"{FORMAT_VERSION}-{h.hexdigest()[:12]}"

    def homotopy_to(self, corr1, gamma):
        """C (4, 11, 27) of the data homotopy p0 → corr1 (canonical order)."""
        return data_rows_polynomial(self.problem.randomizer(), self.correspondences(),
                                    corr1, gamma)

    def track_to(self, corr1, gamma, deadline=None, threads=1, options=DATA, paths=None):
        """Track the deg(w) start solutions (or those indexed by paths) to the instance
        corr1 (canonical order)."""
        C = self.homotopy_to(corr1, gamma)
        C /= np.linalg.norm(C[0], axis=1, keepdims=True)[None]  # scale rows only
        X0 = self.points if paths is None else self.points[paths]
        return track_polynomial(self.system, C, X0, options, threads=threads,
                                deadline=deadline)

    def save(self, directory=DEFAULT_DIR):
        path = _file(self.name, directory)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(format_version=FORMAT_VERSION, name=self.name, seed=self.seed,
                    code_version=self.code_version, certificate=self.certificate)
        # complex64 halves the file; load() polishes back to full precision by Newton
        np.savez_compressed(path, data=self.data, points=self.points.astype(np.complex64),
                            alpha=self.alpha, beta=self.beta, gamma=self.gamma,
                            meta=json.dumps(meta))
        return path


def _load(path):
    with np.load(path) as f:
        meta = json.loads(str(f["meta"]))
        if meta["format_version"] != FORMAT_VERSION:
            raise ValueError(f"{path}: format {meta['format_version']}")
        ss = StartSystem(meta["name"], f["data"], f["points"].astype(np.complex128),
                         f["alpha"], f["beta"], f["gamma"], int(meta["seed"]),
                         meta["code_version"], meta["certificate"])
    ss.stored_version = ss.version  # before polishing changes the points' low bits
    rows = np.vstack([constraint_rows(k, v) for k, v in ss.correspondences()])
    ss.points, res = refine(ss.system, rows, ss.points, iters=4)
    # a sanity check that points and data belong together (the certificate was made
    # at build time); ill-conditioned solutions polish to ~1e-12 only
    if not np.all(res < 1e-10):
        raise ValueError(f"{path}: {int(np.sum(res >= 1e-10))} start points do not polish")
    return ss


@lru_cache(maxsize=None)
def _load_cached(path_str, mtime):
    return _load(Path(path_str))


def load_start_system(name, directory=DEFAULT_DIR):
    """The stored start system of a canonical problem name, or None if not built."""
    path = _file(name, directory)
    if not path.exists():
        return None
    return _load_cached(str(path.resolve()), path.stat().st_mtime_ns)


def available(directory=DEFAULT_DIR):
    """Names of the problems whose start systems are stored."""
    return [p.name for p in PROBLEMS if _file(p.name, directory).exists()]


def monodromy_check(ss, rng, loops=MONODROMY_LOOPS, threads=1, max_attempts=None,
                    options=DATA):
    """Move the data around random loops (p0 → p1 → p2 → p0, random complex data).

    A clean loop permutes the start solutions: every path succeeds and no endpoint is
    new. A loop with a lost path proves nothing and is replaced by another (up to
    max_attempts); a new solution means the start set is incomplete.
    """
    from .solve import SOLUTION_COND_MAX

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
        known = PointSet(ss.system.n, 1e-6)
        known.add(ss.points)
        fresh = known.add_mask(X[ok])
        # an endpoint that is not a start point is either a new solution (the start
        # set was incomplete) or a jump onto a non-solution of the square system
        genuine = int(_genuine(ss, X[ok][fresh]).sum())
        new += genuine
        added = int(fresh.sum())
        distinct = len(PointSet(ss.system.n, 1e-6).add(X[ok])) == int(ok.sum())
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


def _genuine(ss, X):
    """Mask of points of X that are solutions of p0 (refined, physical, tight)."""
    from .solve import (
        TIGHT_TOL,
        canonical_order,
        isotropy,
        normal_forms,
        tight_residuals,
    )

    if len(X) == 0:
        return np.zeros(0, bool)
    corr = canonical_order(ss.correspondences())
    rows = np.vstack([constraint_rows(k, v) for k, v in corr])
    X, res = refine(ss.system, rows, X, iters=4)
    iso2, iso3 = isotropy(X[:, 0:4]), isotropy(X[:, 4:8])
    R2, R3, t = normal_forms(X)
    tight = tight_residuals(corr, R2, R3, t)
    # start instances are random complex data, where solutions this close to the
    # non-physical locus do not occur: the certificate keeps its fixed margin
    return (res < 1e-13) & (iso2 > START_PHYSICAL_TOL) & (iso3 > START_PHYSICAL_TOL) & (
        tight <= TIGHT_TOL)


def build_start_system(name, witness_set=None, threads=None):
    """Solve a seeded random complex instance by the witness method and certify it."""
    from .solve import solve_canonical
    from .witness_set import load_witness_set

    ws = witness_set or load_witness_set()
    problem = REGISTRY[name]
    seed = zlib.crc32(f"trifocal-start:{name}".encode())
    rng = np.random.default_rng(seed)
    corr = [(k, tuple(complex_normal(rng, 3) for _ in range(3))) for k in problem.kinds]
    t0 = time.perf_counter()
    res = solve_canonical(problem, corr, seed=seed, method="witness", witness_set=ws,
                          threads=threads, time_limit_s=3600)
    if res.n_solutions != problem.degree:
        raise RuntimeError(f"{name}: witness method found {res.n_solutions} of "
                           f"{problem.degree} solutions")
    alpha, beta, gamma = (c for _, _, c in ws.system.chart.blocks)
    ss = StartSystem(name, np.array([v for _, v in corr]), np.array([s.x for s in res.solutions]),
                     alpha, beta, gamma, seed, __version__, {})
    cert = monodromy_check(ss, rng, threads=threads or 1)
    if cert["new_solutions"] or cert["loops"] < MONODROMY_LOOPS:
        # a path that jumped looks like a new solution: check again conservatively
        cert = monodromy_check(ss, rng, threads=threads or 1, options=CONSERVATIVE)
    cert.update(degree=ss.degree, witness_seconds=res.stats["seconds"],
                seconds=round(time.perf_counter() - t0, 2), witness_set=ws.version)
    if cert["new_solutions"] or cert["loops"] < MONODROMY_LOOPS:
        raise RuntimeError(f"{name}: monodromy check failed: {cert}")
    ss.certificate = cert
    return ss


def verify_start_system(ss, threads=None, seed=None):
    """Recompute the certificate of a stored start system. Returns a dict with 'ok'."""
    rows = np.vstack([constraint_rows(k, v) for k, v in ss.correspondences()])
    _, res = refine(ss.system, rows, ss.points, iters=0)
    distinct = len(PointSet(ss.system.n, 1e-6).add(ss.points)) == ss.degree
    rng = np.random.default_rng(ss.seed + 1 if seed is None else seed)
    mono = monodromy_check(ss, rng, loops=1, threads=threads or 1)
    out = {"problem": ss.name, "degree": ss.degree, "paper_degree": ss.problem.degree,
           "distinct": distinct, "max_residual": float(res.max()), **mono,
           "start_system": ss.version}
    out["ok"] = bool(ss.degree == ss.problem.degree and distinct and res.max() < 1e-12
                     and mono["new_solutions"] == 0 and mono["loops"] == 1)
    return out

"""Solve one instance of a minimal problem: correspondences → every consistent
calibrated configuration (A, B, C), real and complex (seed paper §6, DESIGN §6, §8).

Pipeline (witness method): stack the Prop. 13 rows of the correspondences (canonical
views), randomise them with the problem's fixed 11 × k matrix, move the witness slice
L to that target (gamma trick), then keep endpoints that
  1. satisfy every stacked row (in L_special),
  2. are physical (q·q not ≈ 0 for both quaternions),
  3. pass the tight Theorem 8 checks (residual ≤ TIGHT_TOL),
  4. are distinct (configurations compared modulo the sign of the translations).
Independent centres and epipole avoidance are checks that flag a solution with a
warning; they never drop it.
"""

import time
from dataclasses import dataclass, field

import numpy as np

from . import __version__
from .geometry import (
    constraint_rows,
    quaternion_to_rotation,
)
from .monodromy import PointSet
from .problems import KINDS5, auto_method
from .tracker import (
    CONSERVATIVE,
    DEFAULT,
    Code,
    default_threads,
    gamma_homotopy,
    random_gamma,
    refine,
    track,
)

TIGHT_TOL = 1e-10  # true solutions sit near 1e-14; spurious near-solutions at 1e-9..1e-7
L_SPECIAL_TOL = 1e-6  # stacked-row residual of an endpoint in L_special (incl. singular)
# |q·q| / |q|² must exceed both: the floor, and the endpoint's forward error bound
# (condition × backward error, the latter ≤ the tracker's polish_tol = 1e-12). Points of
# the non-physical loci (q·q = 0) come out at 1e-12..1e-6 depending on their condition;
# genuine solutions of real data were seen down to q·q/|q|² = 1.6e-8 (results/solve.md)
PHYSICAL_TOL = 1e-10
PHYSICAL_ERROR = 1e-12
BOTH_ISOTROPIC_TOL = 1e-6  # both quaternions this close: the T ≡ 0 family
REAL_TOL = 1e-8  # max |imaginary part| of normalised R2, R3, t for a real solution
DISTINCT_TOL = 1e-6  # relative tolerance between normalised configurations
# full optimal runs with a new γ before the witness fallback, when solutions are missing
OPTIMAL_EXTRA_GAMMAS = 1
SOLUTION_COND_MAX = 1e10  # endpoint condition above this: singular, not a solution
RANK_TOL = 1e-10  # singular values of the stacked rows below this (relative) are zero
EPIPOLE_TOL = 1e-8  # |l·e| / (|l||e|) or |x × e| / (|x||e|) below this: through an epipole
CENTRES_TOL = 1e-6  # σ3/σ1 of the stacked centres below this: nearly collinear


@dataclass
class Solution:
    """One configuration in the canonical view order (A = [I | 0])."""

    R2: np.ndarray
    R3: np.ndarray
    t2: np.ndarray
    t3: np.ndarray
    real: bool
    residual: float
    cheiral: bool | None = None
    warnings: list = field(default_factory=list)
    x: np.ndarray | None = None  # the refined endpoint (q2, q3, t2, t3) on the chart
    path: int = -1  # index of the path (start point) that produced it

    def cameras(self):
        A = np.hstack([np.eye(3), np.zeros((3, 1))]).astype(complex)
        return A, np.hstack([self.R2, self.t2[:, None]]), np.hstack([self.R3, self.t3[:, None]])


@dataclass
class SolveResult:
    """Everything a solve produced; to_json() is the pinned output format."""

    problem: str
    input_problem: str
    degree: int
    view_order: tuple
    status: str
    warnings: list
    solutions: list  # Solution, real ones first
    stages: dict
    stats: dict
    versions: dict
    real_only: bool = False

    @property
    def n_solutions(self):
        return len(self.solutions)

    @property
    def n_real(self):
        return sum(1 for s in self.solutions if s.real)

    def user_cameras(self, sol):
        """The solution's three cameras in the user's view order."""
        cams = sol.cameras()
        out = [None, None, None]
        for k, user_view in enumerate(self.view_order):
            out[user_view] = cams[k]
        return out

    def to_json(self):
        sols = []
        for s in self.solutions:
            if self.real_only and not s.real:
                continue
            cams = self.user_cameras(s)
            sols.append({
                "real": bool(s.real),
                "cameras": [np.real(P).tolist() for P in cams],
                "cameras_imag": None if s.real else [np.imag(P).tolist() for P in cams],
                "residual": float(s.residual),
                "cheiral": s.cheiral,
                "warnings": list(s.warnings),
            })
        return {
            "problem": self.problem,
            "input_problem": self.input_problem,
            "degree": self.degree,
            "view_order": list(self.view_order),
            "status": self.status,
            "warnings": list(self.warnings),
            "n_solutions": self.n_solutions,
            "n_real": self.n_real,
            "solutions": sols,
            "stages": dict(self.stages),
            "stats": dict(self.stats),
            "versions": dict(self.versions),
        }


# ----------------------------------------------------------------------------------
# building blocks


def canonical_order(correspondences):
    """Correspondences sorted by canonical kind (KINDS5), user order within a kind: the
    row order the problem's randomiser expects."""
    rank = {k: i for i, k in enumerate(KINDS5)}
    return sorted(correspondences, key=lambda kv: rank[kv[0]])


def stacked_rows(correspondences):
    """All Prop. 13 rows (k × 27) of canonical (kind, views) in canonical order."""
    return np.vstack([constraint_rows(k, v) for k, v in correspondences])


def normal_form(x):
    """(R2, R3, t2, t3) of an endpoint x = (q2, q3, t2, t3): DESIGN §8.

    R = R(q)/(q·q) ∈ SO(3, C) whatever the patch, t/(q·q) the matching translation,
    then the 6-vector (t2, t3) scaled to t·t = 1 (bilinear) and its sign fixed so that
    the entry of largest modulus has positive real part.
    """
    q2, q3 = x[0:4], x[4:8]
    n2, n3 = q2 @ q2, q3 @ q3
    R2 = quaternion_to_rotation(q2) / n2
    R3 = quaternion_to_rotation(q3) / n3
    t = np.concatenate([x[8:11] / n2, x[11:14] / n3])
    tt = t @ t
    if abs(tt) > 1e-12 * np.vdot(t, t).real:
        t = t / np.sqrt(tt)
    else:  # isotropic translation: only the Hermitian norm is available
        t = t / np.linalg.norm(t)
    i = np.argmax(np.abs(t))
    if t[i].real < 0:
        t = -t
    return R2, R3, t[:3], t[3:]


def _is_real(R2, R3, t):
    return max(np.abs(R2.imag).max(), np.abs(R3.imag).max(), np.abs(t.imag).max()) <= REAL_TOL


def _triangulate(cams, views, kind):
    """DLT point from the views where the correspondence has a point (None if < 2)."""
    rows = []
    for P, v, f in zip(cams, views, kind):
        if f == "P":
            x = np.asarray(v, float)
            rows.append(x[0] * P[2] - x[2] * P[0])
            rows.append(x[1] * P[2] - x[2] * P[1])
            rows.append(x[0] * P[1] - x[1] * P[0])
    if len(rows) < 6:
        return None
    X = np.linalg.svd(np.array(rows))[2][-1]
    return X


def _depths(cams, X):
    """Depth of X in each calibrated camera ([R | t], R ∈ SO(3)): z of R X + t w."""
    w = X[3]
    if abs(w) < 1e-12 * np.abs(X).max():
        return None  # point at infinity: no depth
    return [float((P[2] @ X) / w) for P in cams]


def cheirality(cams, correspondences):
    """(n_in_front, n_behind, n_points): triangulated points of correspondences with
    ≥ 2 point views, in front of / behind all three cameras; n_points = 0: not applicable.

    n_behind is n_in_front of the configuration with t negated: it has the same images,
    the same triangulated points with w negated, and every depth negated.
    """
    front = back = total = 0
    for kind, views in correspondences:
        X = _triangulate(cams, views, kind)
        if X is None:
            continue
        d = _depths(cams, X)
        if d is None:
            continue
        total += 1
        front += all(z > 0 for z in d)
        back += all(z < 0 for z in d)
    return front, back, total


def epipole_warnings(R2, R3, t, correspondences):
    """Lemma 10's avoidance of epipoles, for N configurations at once: per solution, a
    list of warnings for points at an epipole and lines through one."""
    N = len(R2)
    cams = [np.broadcast_to(np.hstack([np.eye(3), np.zeros((3, 1))]).astype(complex),
                            (N, 3, 4)),
            np.concatenate([R2, t[:, :3, None]], axis=2),
            np.concatenate([R3, t[:, 3:, None]], axis=2)]
    centres = np.zeros((N, 3, 4), complex)
    centres[:, 0, 3] = 1.0
    centres[:, 1, :3] = -np.einsum("nji,nj->ni", R2, t[:, :3])
    centres[:, 2, :3] = -np.einsum("nji,nj->ni", R3, t[:, 3:])
    centres[:, 1:, 3] = 1.0
    out = [[] for _ in range(N)]
    for ci, (kind, views) in enumerate(correspondences):
        for v in range(3):
            feat = np.asarray(views[v])
            feat = feat / np.linalg.norm(feat)
            for w in range(3):
                if w == v:
                    continue
                e = np.einsum("nij,nj->ni", cams[v], centres[:, w])
                ne = np.linalg.norm(e, axis=1)
                ne = np.where(ne > 0, ne, np.inf)
                if kind[v] == "L":
                    close = np.abs(e @ feat) / ne < EPIPOLE_TOL
                    what = "a line through"
                else:
                    close = np.linalg.norm(np.cross(e, feat), axis=1) / ne < EPIPOLE_TOL
                    what = "a point at"
                for n in np.flatnonzero(close):
                    out[n].append(f"correspondence {ci} ({kind}): {what} the epipole of "
                                  f"view {w} in view {v} (Lemma 10's converse may not apply)")
    return out


# ----------------------------------------------------------------------------------
# the same definitions, vectorised over many candidate configurations


def normal_forms(X):
    """normal_form for every row of X: arrays R2 (N,3,3), R3 (N,3,3), t (N,6)."""
    q2, q3 = X[:, 0:4], X[:, 4:8]
    n2 = np.einsum("ij,ij->i", q2, q2)
    n3 = np.einsum("ij,ij->i", q3, q3)
    R2 = quaternion_to_rotation(q2) / n2[:, None, None]
    R3 = quaternion_to_rotation(q3) / n3[:, None, None]
    t = np.concatenate([X[:, 8:11] / n2[:, None], X[:, 11:14] / n3[:, None]], axis=1)
    tt = np.einsum("ij,ij->i", t, t)
    herm = np.einsum("ij,ij->i", t, t.conj()).real
    ok = np.abs(tt) > 1e-12 * herm
    scale = np.where(ok, np.sqrt(np.where(ok, tt, 1.0)), np.sqrt(herm))
    t = t / scale[:, None]
    big = t[np.arange(len(t)), np.argmax(np.abs(t), axis=1)]
    t = np.where((big.real < 0)[:, None], -t, t)
    return R2, R3, t


def _unit_rows(v):
    v = np.asarray(v)
    return v / np.linalg.norm(v)


def tight_residuals(corr, R2, R3, t):
    """geometry.tight_residual_max for N configurations A = [I|0], B = [R2|t2],
    C = [R3|t3] at once (same definition: unit data and cameras, σ_{r+1}/σ_1)."""
    N = len(R2)
    A = np.broadcast_to(np.hstack([np.eye(3), np.zeros((3, 1))]).astype(complex), (N, 3, 4))
    B = np.concatenate([R2, t[:, :3, None]], axis=2)
    C = np.concatenate([R3, t[:, 3:, None]], axis=2)
    cams = [P / np.linalg.norm(P, axis=(1, 2), keepdims=True) for P in (A, B, C)]
    worst = np.zeros(N)

    def ratio(M, r):
        sv = np.linalg.svd(M, compute_uv=False)
        return sv[:, r] / sv[:, 0]

    def two_view(P, x, Q, y):
        M = np.zeros((N, 6, 6), complex)
        M[:, :3, :4], M[:, :3, 4] = P, x
        M[:, 3:, :4], M[:, 3:, 5] = Q, y
        return M

    for kind, views in corr:
        u, v, w = (_unit_rows(a) for a in views)
        if kind == "PPP":
            M = np.zeros((N, 9, 7), complex)
            for b, (P, x) in enumerate(zip(cams, (u, v, w))):
                M[:, 3 * b:3 * b + 3, :4], M[:, 3 * b:3 * b + 3, 4 + b] = P, x
            r = np.maximum.reduce([ratio(M, 6), ratio(two_view(cams[0], u, cams[1], v), 5),
                                   ratio(two_view(cams[0], u, cams[2], w), 5),
                                   ratio(two_view(cams[1], v, cams[2], w), 5)])
        elif kind in ("PPL", "PLP"):
            P2, x2, P3, l3 = ((cams[1], v, cams[2], w) if kind == "PPL"
                              else (cams[2], w, cams[1], v))
            M = np.zeros((N, 7, 6), complex)
            M[:, 0:3, :4], M[:, 0:3, 4] = cams[0], u
            M[:, 3:6, :4], M[:, 3:6, 5] = P2, x2
            M[:, 6, :4] = np.einsum("i,nij->nj", l3, P3)
            r = ratio(M, 5)
        elif kind == "LLL":
            M = np.stack([np.einsum("nij,i->nj", P, l) for P, l in zip(cams, (u, v, w))],
                         axis=2)
            r = ratio(M, 2)
        elif kind == "PLL":
            # closed-form T (= Definition 12 for A = [I|0]); the ratio is scale-free
            T = (np.einsum("nji,nk->nijk", R2, t[:, 3:])
                 - np.einsum("nj,nki->nijk", t[:, :3], R3))
            val = np.einsum("nijk,i,j,k->n", T, u, v, w)
            nT = np.linalg.norm(T.reshape(N, 27), axis=1)
            r = np.where(nT > 0, np.abs(val) / np.where(nT > 0, nT, 1.0), np.inf)
        else:
            raise ValueError(f"unknown canonical kind {kind!r}")
        worst = np.maximum(worst, r)
    return worst


def centre_ratios(R2, R3, t):
    """σ3/σ1 of the three unit centres (0,0,0,1), (−R2ᵀt2, 1), (−R3ᵀt3, 1)."""
    N = len(R2)
    Z = np.zeros((N, 3, 4), complex)
    Z[:, 0, 3] = 1.0
    Z[:, 1, :3] = -np.einsum("nji,nj->ni", R2, t[:, :3])
    Z[:, 2, :3] = -np.einsum("nji,nj->ni", R3, t[:, 3:])
    Z[:, 1:, 3] = 1.0
    Z /= np.linalg.norm(Z, axis=2, keepdims=True)
    sv = np.linalg.svd(Z, compute_uv=False)
    return sv[:, 2] / sv[:, 0]


# ----------------------------------------------------------------------------------
# the solve


def _empty_stages():
    return {"endpoints": 0, "in_L_special": 0, "physical": 0, "tight": 0, "distinct": 0}


def solve_instance(instance, witness_set=None, threads=None, options=DEFAULT):
    """Solve a validated Instance (solver_core.payload) with its options."""
    return solve_canonical(instance.problem, instance.canonical_correspondences(),
                           method=instance.method,
                           seed=instance.seed, seed_derived=instance.seed_derived,
                           view_order=tuple(instance.view_order),
                           input_problem=instance.relabelling.input_problem,
                           time_limit_s=instance.time_limit_s,
                           real_only=instance.real_only, witness_set=witness_set,
                           threads=threads, options=options)


def solve_canonical(problem, correspondences, *, seed, seed_derived=False,
                    view_order=(0, 1, 2), input_problem=None, time_limit_s=60.0,
                    real_only=False, method="witness", witness_set=None, threads=None,
                    options=DEFAULT):
    """Solve canonical (kind, views) data of `problem` (views in the canonical order;
    complex data allowed, as for random complex instances).

    method: "witness" (4912 paths), "optimal" (deg(w) paths from the problem's start
    system; its lost solutions are recovered by the witness method) or "auto"
    (optimal when a start system exists). stats.method says what produced the answer.
    """
    from .start_systems import load_start_system
    from .witness_set import load_witness_set

    t0 = time.perf_counter()
    deadline = time.monotonic() + time_limit_s
    threads = threads or default_threads()
    ws = witness_set or load_witness_set()
    corr = canonical_order(list(correspondences))
    rows = stacked_rows(corr)
    warnings = []
    stats = {"method": method, "paths": 0, "failed_paths": 0, "seconds": 0.0,
             "seed": int(seed), "seed_derived": bool(seed_derived)}
    versions = {"trifocal": __version__, "witness_set": ws.version, "start_system": None}
    base = dict(problem=problem.name, input_problem=input_problem or problem.name,
                degree=problem.degree, view_order=tuple(view_order),
                versions=versions, real_only=real_only)

    # degenerate data (duplicated correspondences, coincident points...): the rows
    # lose rank and the solution set is not finite; say so instead of tracking
    sv = np.linalg.svd(rows, compute_uv=False)
    expected = min(11 + problem.weights[0], rows.shape[0])
    rank = int(np.sum(sv > RANK_TOL * sv[0])) if sv[0] > 0 else 0
    if rank < expected:
        warnings.append(f"the {rows.shape[0]} constraint rows have rank {rank} < "
                        f"{expected} = 11 + #PPP: the correspondences are degenerate "
                        f"(duplicated, coincident or otherwise dependent data)")
        stats["seconds"] = round(time.perf_counter() - t0, 4)
        return SolveResult(status="degenerate", warnings=warnings, solutions=[],
                           stages=_empty_stages(), stats=stats, **base)

    rng = np.random.default_rng(seed)
    gamma = random_gamma(rng)
    use_start = method == "optimal" or (method == "auto" and auto_method(problem) == "optimal")
    start = load_start_system(problem.name) if use_start else None
    timed_out = 0
    if start is not None:
        versions["start_system"] = start.version
        r = start.track_to(corr, gamma, deadline=deadline, threads=threads, options=options)
        stats.update(method="optimal", paths=int(start.degree), path_status=r.counts(),
                     retried_paths=int(r.retried))
        f = _solutions_from_endpoints(start.system, rows, corr, r, stats)
        sols, stages, timed_out, failed = f.solutions, f.stages, f.timed_out, f.failed
        if len(sols) < problem.degree and not timed_out:
            # a path that jumped ends on a non-solution or on another path's solution;
            # which of two coinciding paths jumped is unknown, so every path without a
            # solution of its own is retracked, same homotopy, conservatively
            own = {s_.path for s_ in sols} - set(f.duplicate_paths())
            lost = np.setdiff1d(np.arange(start.degree), sorted(own))
            r2 = start.track_to(corr, gamma, deadline=deadline, threads=threads,
                                options=CONSERVATIVE, paths=lost)
            r.x[lost], r.codes[lost], r.condition[lost] = r2.x, r2.codes, r2.condition
            stats["retried_paths"] += len(lost)
            f = _solutions_from_endpoints(start.system, rows, corr, r, stats)
            sols, stages, timed_out, failed = f.solutions, f.stages, f.timed_out, f.failed
        for _ in range(OPTIMAL_EXTRA_GAMMAS):
            if len(sols) >= problem.degree or timed_out:
                break
            # another γ: another homotopy, whose paths avoid this one's near-collisions;
            # the solution sets are merged (each solution is certified on its own)
            r3 = start.track_to(corr, random_gamma(rng), deadline=deadline,
                                threads=threads, options=options)
            f = _solutions_from_endpoints(start.system, rows, corr, r3, stats)
            timed_out = f.timed_out
            sols = _merge_solutions(sols, f.solutions)
            stages["distinct"] = len(sols)
            stats["paths"] += int(start.degree)
            stats["optimal_runs"] = stats.get("optimal_runs", 1) + 1
        stats["failed_paths"] = failed
        if len(sols) < problem.degree and not timed_out:
            # lost solutions: the witness method recomputes the full set
            stats["optimal_found"] = len(sols)
            start = None
    if start is None:
        target = problem.randomizer() @ rows
        target = target / np.linalg.norm(target, axis=1, keepdims=True)  # scale only
        P, Q = gamma_homotopy(ws.L, target, gamma)
        r = track(ws.system, P, Q, ws.points, options, threads=threads, deadline=deadline)
        was_optimal = "optimal_found" in stats
        stats.update(method="optimal+witness" if was_optimal else "witness",
                     paths=int(ws.degree) + (stats["paths"] if was_optimal else 0),
                     path_status=r.counts(), retried_paths=int(r.retried))
        f = _solutions_from_endpoints(ws.system, rows, corr, r, stats)
        sols, stages, timed_out, failed = f.solutions, f.stages, f.timed_out, f.failed
        if len(sols) < problem.degree and not timed_out:
            # a solution lost to this γ (a near-collision of paths): one more witness
            # run with another γ, solution sets merged (each solution is certified)
            P, Q = gamma_homotopy(ws.L, target, random_gamma(rng))
            r2 = track(ws.system, P, Q, ws.points, options, threads=threads,
                       deadline=deadline)
            f = _solutions_from_endpoints(ws.system, rows, corr, r2, stats)
            timed_out = f.timed_out
            sols = _merge_solutions(sols, f.solutions)
            stages["distinct"] = len(sols)
            failed = min(failed, f.failed)
            stats["paths"] += int(ws.degree)
            stats["witness_runs"] = 2
        stats["failed_paths"] = failed

    _finish_solutions(sols, corr)
    sols.sort(key=lambda s: (not s.real, s.residual))
    n = len(sols)
    if timed_out:
        status = "time_limit"
        warnings.append(f"time limit of {time_limit_s:g} s reached: "
                        f"{timed_out} of {stats['paths']} paths not finished")
    elif n == problem.degree:
        status = "complete"
    elif n > problem.degree:
        # an instance has at most deg(w) isolated solutions: the set holds near-duplicates
        # of ill-conditioned solutions (or spurious points) that the checks did not part
        status = "excess"
        warnings.append(f"found {n} solutions, more than the degree {problem.degree}: at "
                        f"least {n - problem.degree} are near-duplicates of ill-conditioned "
                        "solutions or spurious (near-degenerate data)")
    else:
        status = "incomplete"
        warnings.append(f"found {n} of {problem.degree} solutions; "
                        f"{stats['failed_paths']} paths failed")
    stats["seconds"] = round(time.perf_counter() - t0, 4)
    return SolveResult(status=status, warnings=warnings, solutions=sols, stages=stages,
                       stats=stats, **base)


def solution_keys(sols):
    """(n, 24) R2, R3, t2, t3 of each solution: what distinctness and comparisons use."""
    return np.array([np.concatenate([s.R2.ravel(), s.R3.ravel(), s.t2, s.t3]) for s in sols])


def _merge_solutions(a, b):
    """a plus the solutions of b that are not in a (same DISTINCT_TOL as the filter)."""
    if not b:
        return a
    ps = PointSet(24, DISTINCT_TOL)
    if a:
        ps.add(solution_keys(a))
    new = ps.add_mask(solution_keys(b))
    return a + [s for s, k in zip(b, new) if k]


def _duplicate_paths(sols, tol=DISTINCT_TOL):
    """Paths whose solution coincides with another path's (one of them jumped)."""
    if len(sols) < 2:
        return []
    from scipy.spatial import cKDTree

    keys = solution_keys(sols)
    scale = np.maximum(1.0, np.abs(keys).max(axis=1))
    tree = cKDTree(np.hstack([keys.real, keys.imag]))
    dup = set()
    for i, j in tree.query_pairs(r=2 * tol * scale.max(), p=np.inf):
        if np.max(np.abs(keys[i] - keys[j])) <= tol * max(scale[i], scale[j]):
            dup.update((sols[i].path, sols[j].path))
    return sorted(dup)


@dataclass
class Filtered:
    """What the filters of DESIGN §6 keep of one tracking run."""

    solutions: list  # distinct certified Solutions, each with the path that found it
    stages: dict  # how many endpoints passed each filter
    timed_out: int  # paths stopped by the deadline
    failed: int  # paths that did not reach s = 1
    candidates: list  # the certified solutions before the distinct filter

    def duplicate_paths(self):
        """Paths whose solution another path also reached (one of them jumped); only
        the optimal method's retrack needs them, so they are found on demand."""
        return _duplicate_paths(self.candidates)


def isotropy(q):
    """|q·q| / |q|² per row: 0 on the non-physical locus, 1 for a real quaternion."""
    return np.abs(np.einsum("ij,ij->i", q, q)) / np.einsum("ij,ij->i", q, q.conj()).real


def physical_mask(X, cond):
    """Endpoints that are physical: neither quaternion isotropic beyond its error.

    A regular point of a non-physical locus (q2·q2 = 0 or q3·q3 = 0) has q·q = 0 to
    within its forward error, condition × 1e-12, while a genuine solution of real data
    can sit as close as 1e-8 to such a locus (rotation entries ~1e8) and be well
    conditioned. Points of the T ≡ 0 family (both quaternions isotropic) stall at
    q·q/|q|² ≈ 1e-9..1e-6 with any condition estimate: both isotropic within
    BOTH_ISOTROPIC_TOL is non-physical.
    """
    cond = np.minimum(np.asarray(cond, float), SOLUTION_COND_MAX)  # beyond: dropped as singular
    thr = np.maximum(PHYSICAL_TOL, PHYSICAL_ERROR * cond)
    i2, i3 = isotropy(X[:, 0:4]), isotropy(X[:, 4:8])
    return (np.minimum(i2, i3) > thr) & (np.maximum(i2, i3) > BOTH_ISOTROPIC_TOL)


def _solutions_from_endpoints(system, rows, corr, r, stats):
    """Filters of DESIGN §6 on a TrackResult (stats gets singular_near_solutions)."""
    reached = np.isin(r.codes, (Code.SUCCESS, Code.SINGULAR_ENDPOINT, Code.ACCURACY_LIMIT))
    timed_out = int(np.sum(np.isin(r.codes, (Code.TIME_LIMIT, Code.NOT_STARTED))))
    failed = int(np.sum(~reached))
    X = r.x[reached]
    cond = r.condition[reached]
    path = np.flatnonzero(reached)
    stages = _empty_stages()
    stages["endpoints"] = int(len(X))

    # 1. in L_special: every stacked row, relative to the sizes of row and tensor
    phi = system.features(X)
    rn = np.linalg.norm(rows, axis=1)
    res_rows = np.abs(phi @ rows.T) / (rn[None, :] * np.linalg.norm(phi, axis=1)[:, None])
    keep = res_rows.max(axis=1) <= L_SPECIAL_TOL
    X, cond, path = X[keep], cond[keep], path[keep]
    stages["in_L_special"] = int(len(X))
    # Gauss–Newton on all stacked rows: isolated exact solutions sharpen to ~1e-16
    X, _ = refine(system, rows, X, iters=4)

    # 2. physical: neither quaternion isotropic, beyond the endpoint's accuracy
    keep = physical_mask(X, cond)
    X, cond, path = X[keep], cond[keep], path[keep]
    stages["physical"] = int(len(X))

    # 3. tight Theorem 8 checks on the normalised configurations
    if len(X):
        R2s, R3s, ts = normal_forms(X)
        res = tight_residuals(corr, R2s, R3s, ts)
    else:
        res = np.zeros(0)
    # a solution is a regular endpoint: spurious near-solutions (tight residual
    # 1e-13..1e-11 even after refinement, on excess components of L_special when
    # #PPP > 0) all sat at singular endpoints (condition ≥ 1e12)
    ok = (res <= TIGHT_TOL) & (cond <= SOLUTION_COND_MAX)
    stats["singular_near_solutions"] = int(np.sum((res <= TIGHT_TOL) & ~ok))
    sols = [Solution(R2s[i], R3s[i], ts[i, :3], ts[i, 3:], _is_real(R2s[i], R3s[i], ts[i]),
                     float(res[i]), x=X[i], path=int(path[i])) for i in np.flatnonzero(ok)]
    stages["tight"] = len(sols)

    # 4. distinct (modulo the translation sign, fixed in normal_form)
    candidates = sols
    if sols:
        keys = solution_keys(sols)
        keep = PointSet(keys.shape[1], DISTINCT_TOL).add_mask(keys)
        sols = [s for s, k in zip(sols, keep) if k]
    stages["distinct"] = len(sols)
    return Filtered(sols, stages, timed_out, failed, candidates)


def _finish_solutions(sols, corr):
    """Sign of real translations by cheirality, then the checks that only warn."""
    for s in sols:
        if not s.real:
            continue
        s.R2, s.R3, s.t2, s.t3 = s.R2.real, s.R3.real, s.t2.real, s.t3.real
        A, B, C = (P.real for P in s.cameras())
        front, back, total = cheirality((A, B, C), corr)
        if total:
            if back > front:  # negating t keeps every image and reverses every depth
                s.t2, s.t3 = -s.t2, -s.t3
                front = back
            s.cheiral = bool(front == total)
    if not sols:
        return
    R2 = np.array([s.R2 for s in sols], complex)
    R3 = np.array([s.R3 for s in sols], complex)
    t = np.array([np.concatenate([s.t2, s.t3]) for s in sols], complex)
    ratios = centre_ratios(R2, R3, t)
    epi = epipole_warnings(R2, R3, t, corr)
    for s, ratio, w in zip(sols, ratios, epi):
        if ratio < CENTRES_TOL:
            s.warnings.append(f"centres nearly collinear (σ3/σ1 = {ratio:.1e}): Theorem 8's "
                              "equations may not cut out the multi-view variety")
        s.warnings.extend(w)


def solve(payload, *, method=None, seed=None, witness_set=None, threads=None):
    """Solve a payload (dict, JSON text or Instance); returns a SolveResult.

    method/seed override the payload's options. The one entry point used by the CLI
    and the worker. Raises payload.InputError for invalid input.
    """
    from dataclasses import replace

    from .payload import InputError, Instance, parse_payload, parse_payload_json

    if isinstance(payload, Instance):
        inst = payload
    elif isinstance(payload, (str, bytes)):
        inst = parse_payload_json(payload)
    else:
        inst = parse_payload(payload)
    if seed is not None:
        inst = replace(inst, seed=int(seed), seed_derived=False)
    if method is not None:
        inst = replace(inst, method=method)
    if inst.method == "optimal":
        from .start_systems import load_start_system

        if load_start_system(inst.problem.name) is None:
            raise InputError([{"loc": "options.method",
                               "msg": f"no optimal start system for {inst.problem.name} "
                                      "(build it with `trifocal starts build`); use "
                                      "'auto' or 'witness'"}])
    return solve_instance(inst, witness_set=witness_set, threads=threads)

"""Solve one instance of a minimal problem: correspondences → every consistent
calibrated configuration (A, B, C), real and complex (seed paper §6, DESIGN §6, §7, §8).

A ladder of strategies; each runs only while solutions are missing and the deadline has
not passed, and each returns a Step (its filtered endpoints and what it tracked):
  1. optimal:        the deg(w) start solutions of the problem's start system, moved
                     along the data homotopy p0 → p1 with γ1 (DESIGN §7);
  2. retrack:        every path of that run without a solution of its own, again on the
                     same homotopy, conservatively (a path that jumped ends on a
                     non-solution or on another path's solution);
  3. optimal, new γ: all deg(w) paths once more with another γ (another homotopy
                     permutes which start reaches which solution);
  4. witness:        the 4912 witness points moved to the instance's slice, γ1;
  5. witness, new γ.
The solutions of the final method's steps are merged (a witness run recomputes the full
set, so the optimal steps' solutions are not carried into it); stages and stats are
derived from the steps. Filters: solver_core.filters; tolerances: solver_core.tolerances.

For 1PPP+4PPL and 5PPL+1PLL, "auto" first runs the closed form (elimination: the
deg(w) solutions from two eigenproblems, solver_core.elimination) through the same
filters, and climbs the ladder above only when solutions are missing; the method
"elimination" runs the closed form alone.

The anchor method (solve_anchor) runs no ladder: a few real paths from learned anchors
(solver_core.anchors), whose endpoints pass the same tight check, distinctness and
cheirality as the ladder's; its answer is partial by design (status "partial", or
"no_solution" when no path reached a solution). For 1PPP+4PPL
(problems.PHYSICAL_CLOSED_FORM) it is the closed form's physical mode instead: every
real solution with the points in front, through the same checks.
"""

import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import __version__, start_systems
from .blas import one_blas_thread
from .cameras import tight_residuals
from .certify import certify_solutions
from .filters import (
    REACHED,
    Filtered,
    empty_stages,
    filter_endpoints,
    finish_real,
    finish_solutions,
    merge_solutions,
)
from .geometry import canonical_order, stacked_rows, stacked_rows_many
from .monodromy import PointSet
from .payload import DEFAULT_ANCHOR_TRIES, InputError, certify_anchor_error  # TRIES = anchors'
from .problems import CLOSED_FORM, PHYSICAL_CLOSED_FORM, auto_method
from .result import Solution, SolveResult, solution_keys
from .settings import solver_threads
from .tolerances import DISTINCT_TOL, RANK_TOL, TIGHT_TOL
from .tracker import CONSERVATIVE, DEFAULT, gamma_homotopy, random_gamma, track

# full optimal runs with a new γ before the witness fallback, when solutions are missing
OPTIMAL_EXTRA_GAMMAS = 1
# witness runs with a new γ when the first one misses solutions
WITNESS_EXTRA_GAMMAS = 1

OPTIMAL, WITNESS, ANCHOR, ELIMINATION = "optimal", "witness", "anchor", "elimination"


@dataclass
class Step:
    """What one strategy of the ladder did."""

    strategy: str
    method: str  # OPTIMAL or WITNESS: the homotopy family it tracked
    filtered: Filtered  # what the filters kept of its endpoints
    paths: int  # paths of a full run (a retrack's paths count as retried)
    retried: int  # paths tracked again (the tracker's own retries, the retrack)
    failed: int  # paths of this homotopy still short of s = 1 after this step
    path_status: dict = field(default_factory=dict)
    seconds: float = 0.0
    run: object = None  # the TrackResult
    system: object = None  # the system of run's endpoints where not the method's usual one


@dataclass
class SolveContext:
    """One instance being solved: what every strategy reads."""

    problem: object
    corr: list
    rows: np.ndarray
    witness_set: object
    start: object  # StartSystem or None
    rng: np.random.Generator
    gamma: complex  # γ1, shared by the first optimal and the first witness run
    deadline: float
    threads: int
    options: object
    progress: object = None  # progress(strategy, paths_done, paths_total) or None


def _paths_progress(ctx, strategy, total):
    """The tracker's progress callback for one step: counts paths, tells ctx.progress."""
    if ctx.progress is None:
        return None
    done = [0]

    def tick(n):
        done[0] += n
        ctx.progress(strategy, done[0], total)

    ctx.progress(strategy, 0, total)
    return tick


def _optimal_run(ctx, gamma, strategy):
    t0 = time.perf_counter()
    r = ctx.start.track_to(ctx.corr, gamma, deadline=ctx.deadline, threads=ctx.threads,
                           options=ctx.options,
                           progress=_paths_progress(ctx, strategy, int(ctx.start.degree)))
    f = filter_endpoints(ctx.start.system, ctx.rows, ctx.corr, r)
    return Step(strategy, OPTIMAL, f, int(ctx.start.degree), int(r.retried), f.failed,
                r.counts(), time.perf_counter() - t0, r)


def optimal(ctx, steps):
    """Track the start system's deg(w) solutions to the instance with γ1: the first
    optimal run (the ladder's first step, or auto's after the closed form)."""
    if ctx.start is None or any(s.method == OPTIMAL for s in steps):
        return None
    return _optimal_run(ctx, ctx.gamma, "optimal")


def retrack(ctx, steps):
    """Retrack, conservatively and on the same homotopy, every path of the first
    optimal run without a solution of its own: which of two coinciding paths jumped is
    unknown, so both are retracked. The retrack's solutions are merged with the run's,
    never substituted: a solution reached only by a coinciding pair whose two retracks
    both fail stays found."""
    if not steps or steps[-1].strategy != "optimal":
        return None
    first = steps[-1]
    f = first.filtered
    own = {s.path for s in f.solutions} - set(f.duplicate_paths())
    lost = np.setdiff1d(np.arange(ctx.start.degree), sorted(own))
    t0 = time.perf_counter()
    r = ctx.start.track_to(ctx.corr, ctx.gamma, deadline=ctx.deadline, threads=ctx.threads,
                           options=CONSERVATIVE, paths=lost,
                           progress=_paths_progress(ctx, "retrack", len(lost)))
    fr = filter_endpoints(ctx.start.system, ctx.rows, ctx.corr, r, paths=lost)
    rescued = int(np.sum(~np.isin(first.run.codes[lost], REACHED) & np.isin(r.codes, REACHED)))
    return Step("retrack", OPTIMAL, fr, 0, len(lost) + int(r.retried), first.failed - rescued,
                r.counts(), time.perf_counter() - t0, r)


def optimal_new_gamma(ctx, steps):
    """All deg(w) paths again with a new γ: another homotopy, whose paths avoid this
    one's near-collisions; each solution is certified on its own before the merge."""
    if ctx.start is None or not steps or steps[-1].method != OPTIMAL:
        return None
    return _optimal_run(ctx, random_gamma(ctx.rng), "optimal_new_gamma")


def _witness_run(ctx, gamma, strategy):
    ws = ctx.witness_set
    target = ctx.problem.randomizer() @ ctx.rows
    target = target / np.linalg.norm(target, axis=1, keepdims=True)  # scale only
    P, Q = gamma_homotopy(ws.L, target, gamma)
    t0 = time.perf_counter()
    r = track(ws.system, P, Q, ws.points, ctx.options, threads=ctx.threads,
              deadline=ctx.deadline, progress=_paths_progress(ctx, strategy, int(ws.degree)))
    f = filter_endpoints(ws.system, ctx.rows, ctx.corr, r)
    return Step(strategy, WITNESS, f, int(ws.degree), int(r.retried), f.failed, r.counts(),
                time.perf_counter() - t0, r)


def witness(ctx, steps):
    """The witness method: all 4912 witness points to the instance's slice, γ1."""
    if any(s.method == WITNESS for s in steps):
        return None
    return _witness_run(ctx, ctx.gamma, "witness")


def witness_new_gamma(ctx, steps):
    """One more witness run with a new γ (a solution lost to a near-collision of paths
    under one γ is found under another)."""
    if not steps or steps[-1].method != WITNESS:
        return None
    return _witness_run(ctx, random_gamma(ctx.rng), "witness_new_gamma")


def elimination(ctx, steps):
    """The closed form (solver_core.elimination), for the problems that have one: all
    deg(w) solutions from two eigenproblems in ~2 ms instead of deg(w) paths, as
    endpoints for the same filters as tracked ones. When some are missing (an
    ill-conditioned instance), "auto" goes on down the ladder."""
    from .elimination import closed_form_endpoints

    if steps or ctx.problem.name not in CLOSED_FORM:
        return None
    t0 = time.perf_counter()
    system, r = closed_form_endpoints(ctx.problem.name, ctx.corr, ctx.rows)
    f = filter_endpoints(system, ctx.rows, ctx.corr, r)
    return Step("elimination", ELIMINATION, f, 0, 0, int(ctx.problem.degree) - len(f.solutions),
                {"eigen_solutions": len(r.codes)}, time.perf_counter() - t0, r, system)


def ladder():
    """The strategies in the order they are tried."""
    return ([optimal, retrack] + [optimal_new_gamma] * OPTIMAL_EXTRA_GAMMAS
            + [witness] + [witness_new_gamma] * WITNESS_EXTRA_GAMMAS)


def run_ladder(ctx, strategies):
    """Run the strategies that apply, in order, until the final method's solution set
    is complete or the deadline passed. Returns (steps, {method: the merged solutions
    of its steps})."""
    steps, found = [], {}
    for strategy in strategies:
        if steps and (steps[-1].filtered.timed_out
                      or len(found[steps[-1].method]) >= ctx.problem.degree):
            break
        step = strategy(ctx, steps)
        if step is not None:
            found[step.method] = merge_solutions(found.get(step.method, []),
                                                 step.filtered.solutions)
            steps.append(step)
    return steps, found


def _stats_of(steps, found, seed_stats):
    """stats and stages derived from the steps (README, "Output"): the stages are the
    final method's first run with the merged count as distinct (each step's own are in
    stats.steps); failed_paths is the fewest failures of one of its homotopies."""
    final = steps[-1].method
    mine = [s for s in steps if s.method == final]
    full_runs = [s for s in mine if s.paths]
    stats = {
        "method": final if steps[0].method == final else f"{steps[0].method}+{final}",
        "paths": sum(s.paths for s in steps),
        "failed_paths": min(s.failed for s in mine),
        "seconds": 0.0,
        **seed_stats,
        "path_status": dict(mine[0].path_status),
        "retried_paths": sum(s.retried for s in steps),
        "singular_near_solutions": sum(s.filtered.singular_near_solutions for s in mine),
    }
    if len(full_runs) > 1:
        stats[f"{final}_runs"] = len(full_runs)
    if final == WITNESS and OPTIMAL in found:
        stats["optimal_found"] = len(found[OPTIMAL])
    stats["steps"] = [{"strategy": s.strategy, "paths": s.paths or s.retried,
                       "solutions": len(s.filtered.solutions), "failed": s.failed,
                       "stages": dict(s.filtered.stages), "seconds": round(s.seconds, 4)}
                      for s in steps]
    stages = dict(mine[0].filtered.stages)
    stages["distinct"] = len(found[final])
    return stats, stages


def solve_instance(instance, witness_set=None, threads=None, options=DEFAULT, progress=None):
    """Solve a validated Instance (solver_core.payload) with its options."""
    return solve_canonical(instance.problem, instance.canonical_correspondences(),
                           method=instance.method,
                           seed=instance.seed, seed_derived=instance.seed_derived,
                           view_order=tuple(instance.view_order),
                           input_problem=instance.relabelling.input_problem,
                           time_limit_s=instance.time_limit_s,
                           real_only=instance.real_only, witness_set=witness_set,
                           threads=threads, options=options,
                           anchor_tries=instance.anchor_tries, certify=instance.certify,
                           progress=progress)


def rank_deficiency(problem, rows):
    """A warning when the stacked rows have rank below min(11 + #PPP, k) (duplicated,
    coincident or otherwise dependent data: the solution set is not finite), else None."""
    return rank_deficiencies(problem, rows[None])[0]


def rank_deficiencies(problem, rows):
    """rank_deficiency of each of N instances' stacked rows (N, k, 27), in one batched
    SVD (in solve_many's anchor groups, cProfile: an SVD per instance took 0.13 ms and
    its rows 0.18 ms of ~1.7 ms an instance)."""
    sv = np.linalg.svd(rows, compute_uv=False)
    k = rows.shape[1]
    expected = min(11 + problem.weights[0], k)
    ranks = np.where(sv[:, 0] > 0, np.sum(sv > RANK_TOL * sv[:, :1], axis=1), 0)
    return [None if rank >= expected else
            (f"the {k} constraint rows have rank {rank} < {expected} = 11 + #PPP: the "
             "correspondences are degenerate (duplicated, coincident or otherwise dependent "
             "data)") for rank in ranks.tolist()]


def _anchor_input_error(msg):
    from .payload import InputError

    return InputError([{"loc": "options.method", "msg": msg}])


def check_anchor_input(problem, corr):
    """InputError (loc options.method) unless the anchor method applies: a problem with
    an anchor layout, real data."""
    from .payload import InputError, anchor_method_errors

    errs = anchor_method_errors(problem.name)
    if errs:
        raise InputError(errs)
    if any(np.iscomplexobj(v) and np.any(np.imag(v) != 0) for _, vs in corr for v in vs):
        raise _anchor_input_error("the anchor method tracks real paths: complex data need "
                                  "'auto', 'optimal' or 'witness'")


def solve_anchor(problem, corr, *, t0, base, seed_stats, tries=DEFAULT_ANCHOR_TRIES):
    """The anchor method on canonical, canonically ordered, real correspondences
    (check_anchor_input): solve_anchor_many of one instance."""
    [res] = solve_anchor_many(problem, [(corr, base, seed_stats)], tries=tries, t0=t0)
    return res


def solve_anchor_many(problem, items, *, tries=DEFAULT_ANCHOR_TRIES, t0=None):
    """The anchor method on N instances of one problem, items [(corr, base,
    seed_stats)] (corr canonical, canonically ordered, real: check_anchor_input), in
    one kernel call: the real configurations that the paths of `tries` ranked anchors
    reach (solver_core.anchors), each kept only if its tight residual is ≤ TIGHT_TOL
    (the filters' threshold), then distinct (DISTINCT_TOL, as the filters) and finished
    as the ladder's solutions (cheirality sign, warnings), all instances' solutions
    checked at once, BLAS on one thread (solver_core.blas). Each instance's result is
    the one it gets alone; stats.seconds is the call's time per instance (one's share
    of the batch). InputError (loc options.method) if the problem's anchor set is not
    stored."""
    t0 = time.perf_counter() if t0 is None else t0
    with one_blas_thread():
        return _solve_anchor_many(problem, items, tries, t0)


def _solve_anchor_many(problem, items, tries, t0):
    from . import anchors

    real = [[(k, tuple(np.real(v) for v in vs)) for k, vs in corr] for corr, _, _ in items]
    closed_form = problem.name in PHYSICAL_CLOSED_FORM
    if closed_form:
        out = _physical_closed_form_many(real)
    else:
        # the directory is read at call time (tests and tools point anchors.ANCHOR_DIR
        # elsewhere)
        out = anchors.solve_correspondences_many(problem.name, real, tries=tries,
                                                 directory=anchors.ANCHOR_DIR)
    if out is None:
        raise _anchor_input_error(f"no anchor set stored for {problem.name} (build it with "
                                  f"`trifocal anchors build --problem {problem.name}`); use "
                                  "'auto', 'optimal' or 'witness'")
    owner = np.array([n for n, (raw, _) in enumerate(out) for _ in raw], int)
    raw = [r for sols, _ in out for r in sols]
    sols_of = [[] for _ in items]
    n_tight = np.zeros(len(items), int)
    if raw:
        R2 = np.array([r[0] for r in raw], float)
        R3 = np.array([r[2] for r in raw], float)
        t = np.array([np.concatenate([r[1], r[3]]) for r in raw], float)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        # the normal form's sign (largest entry positive) before distinctness; cheirality
        # decides the sign afterwards, as for the ladder's solutions
        big = t[np.arange(len(t)), np.argmax(np.abs(t), axis=1)]
        t = np.where((big < 0)[:, None], -t, t)
        # every solution's own instance's data, one row each: (kind, views (M, 3))
        rows = [(k, tuple(np.array([real[n][c][1][v] for n in owner]) for v in range(3)))
                for c, (k, _) in enumerate(real[0])]
        res = tight_residuals(rows, R2, R3, t)
        tight = np.flatnonzero(res <= TIGHT_TOL)
        for i in tight:
            n_tight[owner[i]] += 1
            sols_of[owner[i]].append((i, Solution(R2[i], R3[i], t[i, :3].copy(),
                                                  t[i, 3:].copy(), True, float(res[i]),
                                                  path=int(raw[i][4]))))
        kept = []
        for n, pairs in enumerate(sols_of):
            if len(pairs) > 1:  # two anchors reaching the same configuration: one solution
                keep = PointSet(24, DISTINCT_TOL).add_mask(solution_keys([s for _, s in
                                                                          pairs]))
                pairs = [p for p, k in zip(pairs, keep) if k]
                sols_of[n] = pairs
            kept += [i for i, _ in pairs]
        if kept:
            kept = np.array(kept)
            krows = [(k, tuple(v[kept] for v in vs)) for k, vs in rows]
            t2, t3, cheiral, warns = finish_real(R2[kept], R3[kept], t[kept, :3],
                                                 t[kept, 3:], krows)
            fin = {int(i): (t2[j], t3[j], cheiral[j], warns[j]) for j, i in enumerate(kept)}
            for pairs in sols_of:
                for i, s in pairs:
                    s.t2, s.t3, s.cheiral, w = fin[i]
                    s.warnings.extend(w)
    seconds = round((time.perf_counter() - t0) / max(1, len(items)), 4)
    results = []
    for (_, base, seed_stats), (_, astats), pairs, nt in zip(items, out, sols_of, n_tight):
        sols = sorted((s for _, s in pairs), key=lambda s: s.residual)
        tried, reached, n = astats["anchors_tried"], astats["anchors_reached"], len(sols)
        stages = empty_stages()
        stages.update(endpoints=tried, in_L_special=reached, physical=reached,
                      tight=int(nt), distinct=n)
        stats = {"method": ANCHOR, "paths": tried, "failed_paths": tried - reached,
                 "seconds": seconds, **seed_stats, "anchors_tried": tried,
                 "anchors_reached": reached, "anchors": astats["anchors"],
                 "anchor_tries": int(tries), "tight_rejected": reached - int(nt),
                 "closed_form": closed_form}
        base["versions"]["anchor_set"] = astats["anchor_set"]
        if closed_form:
            status = "partial" if n else "no_solution"
            warnings = [f"the anchor method returns only the physical real solutions (every "
                        f"point in front of the three cameras), for {problem.name} all of "
                        f"them, in closed form: {n} of at most {problem.degree}; use 'auto' "
                        "for the complete set"]
        elif n:
            status = "partial"
            warnings = [f"the anchor method returns only the real solutions its paths "
                        f"reached ({n} of at most {problem.degree}); use 'auto' for the "
                        "complete set"]
        else:
            status = "no_solution"
            warnings = [f"no anchor path reached a solution ({tried} anchors tried): the "
                        "instance may still have real solutions; use 'auto' for the "
                        "complete set"]
        results.append(SolveResult(status=status, warnings=warnings, solutions=sols,
                                   stages=stages, stats=stats, **base))
    return results


def _physical_closed_form_many(real):
    """The anchor method's raw answer, as anchors.solve_correspondences_many gives it,
    for a problem with a physical closed form (problems.PHYSICAL_CLOSED_FORM): every
    physical solution of each instance (no paths: path is the solution's index)."""
    from .elimination import physical_correspondences_many

    stats = {"anchor_set": None, "anchors": 0, "anchors_tried": 0}
    return [([(R2, t2, R3, t3, j) for j, (R2, t2, R3, t3) in enumerate(sols)],
             {**stats, "anchors_reached": len(sols)})
            for sols in physical_correspondences_many(real)]


def _prepare(problem, correspondences, *, t0, seed, seed_derived, view_order,
             input_problem, real_only, method, ws, certify, check_rank=True):
    """What every method starts from: (canonically ordered corr, stacked rows, the
    result's base fields, seed stats), or the finished SolveResult of degenerate data.
    InputError where the anchor method does not apply. check_rank=False: the caller
    builds the rows and makes the rank check (solve_many: one batched SVD per group,
    rank_deficiencies); rows is then None."""
    corr = canonical_order(list(correspondences))
    rows = stacked_rows(corr) if check_rank else None
    versions = {"trifocal": __version__, "witness_set": None if ws is None else ws.version,
                "start_system": None}
    if method == ANCHOR:
        check_anchor_input(problem, corr)
        if certify:
            raise InputError([certify_anchor_error()])
        versions["anchor_set"] = None
    base = dict(problem=problem.name, input_problem=input_problem or problem.name,
                degree=problem.degree, view_order=tuple(view_order),
                versions=versions, real_only=real_only)
    seed_stats = {"seed": int(seed), "seed_derived": bool(seed_derived)}
    if check_rank:
        degenerate = rank_deficiency(problem, rows)
        if degenerate:
            return degenerate_result(degenerate, method, t0, base, seed_stats)
    return corr, rows, base, seed_stats


def degenerate_result(warning, method, t0, base, seed_stats):
    """The result of degenerate data: said so instead of tracking a set that is not
    finite."""
    stats = {"method": method, "paths": 0, "failed_paths": 0,
             "seconds": round(time.perf_counter() - t0, 4), **seed_stats}
    return SolveResult(status="degenerate", warnings=[warning], solutions=[],
                       stages=empty_stages(), stats=stats, **base)


def solve_canonical(problem, correspondences, *, seed, seed_derived=False,
                    view_order=(0, 1, 2), input_problem=None, time_limit_s=60.0,
                    real_only=False, method="witness", witness_set=None, threads=None,
                    options=DEFAULT, anchor_tries=DEFAULT_ANCHOR_TRIES, certify=False,
                    progress=None):
    """Solve canonical (kind, views) data of `problem` (views in the canonical order;
    complex data allowed, as for random complex instances, except for "anchor").

    progress: called as progress(strategy, paths_done, paths_total) while a strategy
    of the ladder tracks (every tracker.PROGRESS_CHUNK paths), or None.

    certify: interval certificates of the solutions (solver_core.certify; the ladder's
    methods, not "anchor"): excluded points are dropped, unseparable ones merged,
    status follows the certified count, `certified` says whether deg(w) distinct
    solutions were certified.

    method: "witness" (4912 paths), "optimal" (deg(w) paths from the problem's start
    system; its lost solutions are recovered by the witness method), "auto"
    (optimal when a start system exists and the registry says it is faster) or
    "anchor" (anchor_tries real paths from learned anchors, solve_anchor: a partial
    answer, real solutions only; no witness set is loaded, versions.witness_set is
    null). stats.method says what produced the answer.
    """
    from .witness_set import load_witness_set

    t0 = time.perf_counter()
    deadline = time.monotonic() + time_limit_s
    threads = threads or solver_threads()
    ws = None if method in (ANCHOR, ELIMINATION) else (witness_set or load_witness_set())
    ready = _prepare(problem, correspondences, t0=t0, seed=seed, seed_derived=seed_derived,
                     view_order=view_order, input_problem=input_problem,
                     real_only=real_only, method=method, ws=ws, certify=certify)
    if isinstance(ready, SolveResult):
        return ready
    corr, rows, base, seed_stats = ready
    versions = base["versions"]
    if method == ANCHOR:
        return solve_anchor(problem, corr, t0=t0, base=base, seed_stats=seed_stats,
                            tries=anchor_tries)

    rng = np.random.default_rng(seed)
    gamma = random_gamma(rng)
    closed = method == "auto" and auto_method(problem) == ELIMINATION
    # auto's fallback after the closed form is the optimal ladder where a start exists
    use_start = method == "optimal" or (method == "auto" and (
        closed or auto_method(problem) == OPTIMAL))
    start = start_systems.load_start_system(problem.name) if use_start else None
    if start is not None:
        versions["start_system"] = start.version
    ctx = SolveContext(problem, corr, rows, ws, start, rng, gamma, deadline, threads, options,
                       progress)
    strategies = ([elimination] if method == ELIMINATION else
                  [elimination] + ladder() if closed else ladder())
    steps, found = run_ladder(ctx, strategies)
    stats, stages = _stats_of(steps, found, seed_stats)
    sols = found[steps[-1].method]

    finish_solutions(sols, corr)
    sols.sort(key=lambda s: (not s.real, s.residual))
    warnings = []
    certified = None
    if certify:
        system = steps[-1].system or (start.system if steps[-1].method == OPTIMAL
                                      else ws.system)
        sols, certified, cwarn = _certify(problem, corr, system, sols, stats, stages,
                                          deadline)
        warnings += cwarn
    n = len(sols)
    timed_out = steps[-1].filtered.timed_out
    skipped = stats["certificates"]["skipped"] if certify else 0
    if skipped and not timed_out:
        status = "time_limit"
        warnings.append(f"time limit of {time_limit_s:g} s reached while certifying: "
                        f"{skipped} of {n} solutions not attempted")
    elif timed_out:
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
    elif steps[-1].method == ELIMINATION:
        status = "incomplete"
        warnings.append(f"found {n} of {problem.degree} solutions: the closed form's "
                        f"other {problem.degree - n} did not pass the checks (ill-conditioned "
                        "eigenvectors); 'auto' or 'optimal' tracks paths for them")
    else:
        status = "incomplete"
        warnings.append(f"found {n} of {problem.degree} solutions; "
                        f"{stats['failed_paths']} paths failed")
    stats["seconds"] = round(time.perf_counter() - t0, 4)
    return SolveResult(status=status, warnings=warnings, solutions=sols, stages=stages,
                       stats=stats, certified=certified, **base)


def _certify(problem, corr, system, sols, stats, stages, deadline=None):
    """Certificates of the solutions (solver_core.certify), within the solve's deadline:
    (kept solutions, whether deg(w) distinct ones are certified, warnings);
    stats.certificates and the stages `excluded`, `certified` say what happened."""
    kept, summary = certify_solutions(problem, corr, system, sols, deadline=deadline)
    stats["certificates"] = summary
    stages["excluded"] = summary["excluded"]
    stages["certified"] = summary["distinct"]
    warnings = []
    if summary["excluded"]:
        warnings.append(f"{summary['excluded']} solutions dropped: a stacked row is proven "
                        "nonzero on their certified box (not genuine)")
    dup = summary["duplicates_proven"]
    if dup:
        warnings.append(f"{dup} solutions dropped: proven duplicates (each is the unique "
                        "zero of another solution's certified box)")
    if summary["merged"] > dup:
        warnings.append(f"{summary['merged'] - dup} solutions merged into clusters that no "
                        "certificate separates (numerically close, not proven the same)")
    uncertified = len(kept) - summary["unique_zero"] - summary["skipped"]
    if uncertified:
        warnings.append(f"{uncertified} solutions not certified (Krawczyk failed up to "
                        "212 bits): ill-conditioned or singular")
    ok = summary["distinct"] == problem.degree == len(kept)
    return kept, ok, warnings


def solve(payload, *, method=None, seed=None, witness_set=None, threads=None,
          certify=None, progress=None):
    """Solve a payload (dict, JSON text or Instance); returns a SolveResult.

    method/seed/certify override the payload's options, validated as options are (an unknown
    method is an InputError at loc "method", not a silent default). The one entry point
    used by the CLI and the worker. Raises payload.InputError for invalid input.
    """
    inst = instance_of(payload, method=method, seed=seed, certify=certify)
    return solve_instance(inst, witness_set=witness_set, threads=threads, progress=progress)


def instance_of(payload, *, method=None, seed=None, certify=None):
    """The validated Instance solve() runs for a payload (dict, JSON text or Instance)
    with its overrides; InputError for invalid input."""
    from .payload import (
        InputError,
        Instance,
        anchor_method_errors,
        elimination_method_errors,
        option_override_errors,
        parse_payload,
        parse_payload_json,
    )

    errs = option_override_errors(method=method, seed=seed)
    if errs:
        raise InputError(errs)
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
    if certify is not None:
        inst = replace(inst, certify=bool(certify))
    if inst.method == ELIMINATION:  # as for "anchor" below
        errs = elimination_method_errors(inst.problem.name)
        if errs:
            raise InputError(errs)
    if inst.method == ANCHOR:  # method= may name it for a payload validated without it
        errs = anchor_method_errors(inst.problem.name)
        if errs:
            raise InputError(errs)
    if inst.method == "optimal" and start_systems.load_start_system(inst.problem.name) is None:
        raise InputError([{"loc": "options.method",
                           "msg": f"no optimal start system for {inst.problem.name} "
                                  "(build it with `trifocal starts build`); use "
                                  "'auto' or 'witness'"}])
    return inst


def solve_many(payloads, *, threads=None):
    """solve() of each payload, with the anchor method's instances of one problem (and
    one anchor_tries) solved together in one kernel call (solve_anchor_many): per
    payload its SolveResult, or the InputError solve() would raise for it. Each result
    is the one solve() gives; an anchor instance's stats.seconds is its share of its
    group's time. For 3PPP+1PPL in the worker's windows (256), three anchor paths:
    ~0.8 ms of CPU an instance on a 2-core AMD EPYC (1.5 ms before the group's rank
    check was batched and validation vectorised), of which the kernel is ~0.25 ms,
    validation ~0.15 ms and the tight checks' SVDs ~0.1 ms (cProfile)."""
    out: list = [None] * len(payloads)
    groups: dict = {}
    for i, p in enumerate(payloads):
        try:
            inst = instance_of(p)
            if inst.method != ANCHOR:
                out[i] = solve_instance(inst, threads=threads)
                continue
            t0 = time.perf_counter()
            corr, _, base, seed_stats = _prepare(
                inst.problem, inst.canonical_correspondences(), t0=t0, seed=inst.seed,
                seed_derived=inst.seed_derived, view_order=inst.view_order,
                input_problem=inst.relabelling.input_problem, real_only=inst.real_only,
                method=ANCHOR, ws=None, certify=inst.certify, check_rank=False)
        except InputError as e:
            out[i] = e
            continue
        groups.setdefault((inst.problem.name, inst.anchor_tries), (inst.problem, []))[1] \
            .append((i, (corr, base, seed_stats), t0))
    for (_, tries), (problem, group) in groups.items():
        # the rank check of the whole group in one batched SVD (_prepare's, per instance)
        degenerate = rank_deficiencies(problem, stacked_rows_many([m[0] for _, m, _ in group]))
        members = []
        for (i, m, t0), warning in zip(group, degenerate):
            if warning:
                out[i] = degenerate_result(warning, ANCHOR, t0, m[1], m[2])
            else:
                members.append((i, m))
        if not members:
            continue
        try:
            res = solve_anchor_many(problem, [m for _, m in members], tries=tries)
        except InputError as e:  # no anchor set stored for the problem
            res = [e] * len(members)
        for (i, _), r in zip(members, res):
            out[i] = r
    return out

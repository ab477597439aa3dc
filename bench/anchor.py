"""Anchor solvers on held-out synthetic scenes (never anchors or training scenes: another
seed than the builds'), per problem and scene family, noiseless and with pixel noise.

Per (problem, family, noise): success = the true configuration among the returned ones
(every entry within 1e-6 noiseless; rotations and translation directions within 1° with
noise), µs per sample (selection + tracking, one thread, the median of --repeats runs),
µs per correct solution (µs per sample / success), paths per sample, and "not tight":
returned configurations whose Theorem 8 residual fails TIGHT_TOL (must be 0: no wrong
answer). The optimal method's time on the first --optimal scenes of each family gives
the speed ratio per correct solution. The shifted family ("wide") was never built from.

Also measured: one real step (evaluate + 11×11 LU + solve) against one complex step of
the complete solvers' kernel, and, with --reference DIR, the learned 4p3v solver of
Hruby et al. on the same scenes in the same run (bench/reference_4p3v.py). --predictor
rk4 | midpoint | euler tracks every problem with that predictor of the loose trackers
(default: each problem's own, anchors.tracker_options); --tracker KEY=VALUE,... sets any
other of their options (e.g. reuse_jacobian=0: the pose tracker as it was).

  python bench/anchor.py --out results/anchor.json --markdown results/anchor.md
"""

import dataclasses
import json
import os
import subprocess
import sys
import time

# one thread, as the table says: BLAS threads that spin after the MLP's products took
# the tracker's core on a loaded machine (selection ~70 µs instead of ~2 µs per sample)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

from solver_core import anchors as an  # noqa: E402
from solver_core.cameras import tight_residuals  # noqa: E402
from solver_core.problems import REGISTRY  # noqa: E402
from solver_core.scenes import FAMILIES, SHIFTED_FAMILIES  # noqa: E402
from solver_core.tolerances import TIGHT_TOL  # noqa: E402

NOISY_DEG = 1.0  # a noisy sample is solved when every angle is within this


def _timed_solve(aset, S, tries, repeats, selector, options=None):
    """(solutions, µs per sample of selection, of tracking): medians of repeats. options:
    the tracker's (default: the problem's, anchors.tracker_options)."""
    sel, trk = [], []
    aset.ranked_anchors(S.data[:2], tries, selector)  # the tree is built once per set
    for _ in range(repeats):
        t0 = time.perf_counter()
        order = aset.ranked_anchors(S.data, tries, selector)
        t1 = time.perf_counter()
        an.solve_samples_cams(aset.problem, S.data, aset.data, aset.x, aset.chart, order,
                              options, aset.formulation)
        t2 = time.perf_counter()
        sel.append((t1 - t0) / len(S) * 1e6)
        trk.append((t2 - t1) / len(S) * 1e6)
    sol = an.solve_normalised(aset, S.data, S.Q, S.perm, order=order, options=options)
    return sol, float(np.median(sel)), float(np.median(trk))


def _not_tight(aset, S, sol):
    """Returned configurations whose tight (Theorem 8) residual on the normalised data
    exceeds TIGHT_TOL: the checks a complete solve applies."""
    bad = 0
    kinds = an.LAYOUTS[aset.problem].kinds
    R2n, t2n, R3n, t3n = an.cams_split(sol.cams)
    for i in np.flatnonzero(sol.ok):
        corr = [(k, tuple(S.data[i, c])) for c, k in enumerate(kinds)]
        t = np.concatenate([t2n[i], t3n[i]])[None]
        r = tight_residuals(corr, R2n[i][None].astype(complex), R3n[i][None].astype(complex),
                            t.astype(complex))
        bad += int(r[0] > TIGHT_TOL)
    return bad


def _optimal_seconds(problem, S, n):
    """Median seconds of the optimal method (complete solution set) on the first n."""
    from solver_core.solve import solve_canonical

    secs = []
    kinds = an.LAYOUTS[problem].kinds
    for i in range(min(n, len(S))):
        corr = [(k, tuple(S.data[i, c])) for c, k in enumerate(kinds)]
        t0 = time.perf_counter()
        solve_canonical(REGISTRY[problem], corr, seed=i, method="optimal", threads=1)
        secs.append(time.perf_counter() - t0)
    return float(np.median(secs)) if secs else None


def step_costs(repeats=200000):
    """µs of one real step (trifocal evaluate + 11×11 LU + solve), of one complex one
    (residual_and_jacobian + fold + LU + solve of the complete solvers' kernel) and of
    one depth step of 3PPP+1PPL (evaluate + the solve for the tangent)."""
    from numba import njit

    from solver_core import real_tracker as rt
    from solver_core import system as sy
    from solver_core import tracker as tr

    rng = np.random.default_rng(0)
    C = rng.standard_normal((4, 11, 27))
    x = rng.standard_normal(14)
    chart = rt.chart_of(x)

    @njit
    def real_steps(C, x, chart, n):
        Ls = np.empty((11, 27)); phi = np.empty(27); F = np.empty(11)  # noqa: E702
        Jx = np.empty((11, 14)); Ju = np.empty((11, 11)); sc = np.empty(120)  # noqa: E702
        piv = np.empty(11, np.int64); du = np.empty(11)  # noqa: E702
        for _ in range(n):
            rt.form_L(C, 0.5, Ls)
            rt.evaluate(Ls, x, chart, phi, F, Jx, Ju, sc)
            rt.lu_factor(Ju, piv)
            rt.lu_solve_neg(Ju, piv, F, du)
        return du[0]

    cn = lambda m: rng.standard_normal(m) + 1j * rng.standard_normal(m)  # noqa: E731
    sys_c = sy.trifocal_system(cn(4), cn(4), cn(6))
    red, pof, fold = sys_c.chart.red_index, sys_c.chart.pivot_of, sys_c.chart.fold_coef
    Cc = C + 0.3j * rng.standard_normal(C.shape)
    xc = x + 0.3j * rng.standard_normal(14)

    @njit
    def complex_steps(Cc, xc, red, pof, fold, n):
        Ls = np.empty((11, 27), np.complex128); phi = np.empty(27, np.complex128)  # noqa: E702
        F = np.empty(11, np.complex128); Jx = np.empty((11, 14), np.complex128)  # noqa: E702
        Ju = np.empty((11, 11), np.complex128); work = np.empty(600, np.complex128)  # noqa: E702
        piv = np.empty(11, np.int64); du = np.empty(11, np.complex128)  # noqa: E702
        E = np.zeros((0, 0), np.int64)
        for _ in range(n):
            tr._eval_L(Cc, 0.5, Ls)
            sy.residual_and_jacobian(1, E, Ls, xc, phi, F, Jx, work)
            sy.fold_jacobian(Jx, red, pof, fold, Ju)
            tr.lu_factor(Ju, piv)
            tr.lu_solve(Ju, piv, F, du)
        return du[0]

    from solver_core import depth_tracker as dt

    a_d, b_d = rng.standard_normal((4, 3, 3)), rng.standard_normal((4, 3, 3))
    z_d = rng.standard_normal(12)
    if hasattr(dt, "evaluate_blocks"):
        @njit
        def depth_steps(a, b, z, n):
            xa = np.empty((4, 3, 3)); xd = np.empty((4, 3, 3))  # noqa: E702
            dt.path_data(a, b, xa, xd)
            F = np.empty(12); Hs = np.empty(12); X = np.empty((3, 4, 3))  # noqa: E702
            Y = np.empty((3, 4, 3)); dY = np.empty((3, 4, 3))  # noqa: E702
            JB = np.empty((6, dt.NB + 1)); JC = np.empty((6, dt.NC + 1))  # noqa: E702
            S = np.empty((3, 4)); dz = np.empty(12)  # noqa: E702
            for _ in range(n):
                dt.evaluate_blocks(xa, xd, 0.5, z, F, Hs, JB, JC, X, Y, dY)
                dt.eliminate_neg(JB, JC, S, Hs, dz)
            return dz[0]
    else:  # the dense kernel before the blocks
        @njit
        def depth_steps(a, b, z, n):
            F = np.empty(12); J = np.empty((12, 12)); Hs = np.empty(12)  # noqa: E702
            Y = np.empty((3, 4, 3)); dY = np.empty((3, 4, 3))  # noqa: E702
            piv = np.empty(12, np.int64); dz = np.empty(12)  # noqa: E702
            for _ in range(n):
                dt.evaluate_depths(a, b, 0.5, z, F, J, Hs, Y, dY)
                tr.lu_factor(J, piv)
                rt.lu_solve_neg(J, piv, Hs, dz)
            return dz[0]

    real_steps(C, x, chart, 10)
    complex_steps(Cc, xc, red, pof, fold, 10)
    depth_steps(a_d, b_d, z_d, 10)
    out = {}
    for name, f, args in (("real_step_us", real_steps, (C, x, chart)),
                          ("complex_step_us", complex_steps, (Cc, xc, red, pof, fold)),
                          ("depth_step_us", depth_steps, (a_d, b_d, z_d))):
        best = []
        for _ in range(5):
            t0 = time.perf_counter()
            f(*args, repeats)
            best.append((time.perf_counter() - t0) / repeats * 1e6)
        out[name] = round(float(np.median(best)), 3)
    out["ratio"] = round(out["complex_step_us"] / out["real_step_us"], 2)
    return out


def tracker_options(problem, predictor="", form=None, overrides=""):
    """The tracker options of a formulation (default: the problem's), with another
    predictor when one is named and the KEY=VALUE,... overrides (each cast to its
    field's type)."""
    o = an.tracker_options(problem, form)
    if predictor:
        o = dataclasses.replace(o, predictor=predictor)
    for item in filter(None, overrides.split(",")):
        key, _, value = item.partition("=")
        o = dataclasses.replace(o, **{key: type(getattr(o, key))(float(value))})
    return o


def run(problems, families, count, seed, noise, tries_list, repeats, n_optimal,
        directory=an.ANCHOR_DIR, predictor="", overrides=""):
    rows = []
    for problem in problems:
        aset = an.load_anchor_set(problem, directory)
        if aset is None:
            print(f"{problem}: no anchor set (trifocal anchors build)", file=sys.stderr)
            continue
        options = tracker_options(problem, predictor, aset.formulation, overrides)
        built_for = set(aset.meta.get("families", FAMILIES))
        for fam in families:
            opt_s = None
            for px in (0.0, noise):
                S = an.scene_samples(problem, (fam,), count, seed=seed, noise_px=px)
                if px == 0.0 and n_optimal:
                    opt_s = _optimal_seconds(problem, S, n_optimal)
                for tries, selector in ((t, sel) for t in tries_list for sel in an.SELECTORS):
                    sol, us_sel, us_trk = _timed_solve(aset, S, tries, repeats, selector,
                                                       options)
                    if px == 0.0:
                        hit = sol.ok & an.same_configuration(sol.R2, sol.t2, sol.R3, sol.t3,
                                                             S.truth, 1e-6)
                    else:
                        # the noisy instance's own continuation of the truth
                        hit = sol.ok & S.truth_defined & an.same_configuration(
                            sol.R2, sol.t2, sol.R3, sol.t3, S.truth, 1e-6)
                    success = float(np.mean(hit))
                    us = us_sel + us_trk
                    per_correct = us / success if success > 0 else None
                    row = {
                        "problem": problem, "family": fam,
                        "built_for": fam in built_for, "noise_px": px, "tries": tries,
                        "selector": selector,
                        "samples": len(S), "success": round(success, 4),
                        "truth_defined": round(float(np.mean(S.truth_defined)), 4),
                        "returned": round(float(np.mean(sol.ok)), 4),
                        "not_tight": _not_tight(aset, S, sol),
                        "us_per_sample": round(us, 1), "us_select": round(us_sel, 1),
                        "us_track": round(us_trk, 1),
                        "us_per_correct": round(per_correct, 1) if per_correct else None,
                        "paths_per_sample": round(float(np.mean(sol.info[:, 0])), 2),
                        "steps_per_sample": round(float(np.mean(sol.info[:, 4])), 1),
                        "anchors": aset.n_anchors, "anchor_set": aset.version,
                    }
                    if opt_s is not None:
                        row["optimal_s"] = round(opt_s, 4)
                        if per_correct:
                            row["speedup_per_correct"] = round(opt_s * 1e6 / per_correct, 1)
                    rows.append(row)
                    print(json.dumps(row), file=sys.stderr)
    return rows


def markdown(result):
    lines = ["# Anchor solvers: held-out scenes", "",
             f"Commit {result['provenance'].get('commit')}, "
             f"`{result['provenance'].get('command')}`, {result['provenance'].get('date')}, "
             f"{result['provenance'].get('machine')}. One thread. Success: the true "
             "configuration among those returned (noiseless: every entry within 1e-6; "
             f"noisy: every angle within {NOISY_DEG}°). µs are medians of "
             f"{result['repeats']} runs of selection + tracking. `wide` was never built "
             "from.", ""] + [line for note in result.get("notes", []) for line in (note, "")]
    sc = result.get("step_costs")
    if sc:
        lines += [f"One real step (evaluate + 11×11 LU + solve): {sc['real_step_us']} µs; "
                  f"one complex step of the complete solvers' kernel: "
                  f"{sc['complex_step_us']} µs (×{sc['ratio']})"
                  + (f"; one depth step of 3PPP+1PPL (evaluate + solve): "
                     f"{sc['depth_step_us']} µs" if "depth_step_us" in sc else "") + ".", ""]
    lines += ["| problem | family | noise px | tries | selector | success | returned | "
              "not tight | µs/sample | µs select | µs track | µs/correct | paths/sample | "
              "steps/sample | optimal s | speed-up per correct |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        fam = r["family"] + ("" if r["built_for"] else " (shifted)")
        lines.append(
            f"| {r['problem']} | {fam} | {r['noise_px']:g} | {r['tries']} | {r['selector']} | "
            f"{r['success']:.3f} | {r['returned']:.3f} | {r['not_tight']} | "
            f"{r['us_per_sample']:.0f} | {r.get('us_select', '—')} | {r.get('us_track', '—')} | "
            f"{r['us_per_correct'] if r['us_per_correct'] is not None else '—'} | "
            f"{r['paths_per_sample']} | {r.get('steps_per_sample', '—')} | "
            f"{r.get('optimal_s', '—')} | "
            f"{r.get('speedup_per_correct', '—')} |")
    ref = result.get("reference_4p3v")
    if ref:
        lines += ["", "## Reference: learned 4p3v (Hruby et al.) on the same scenes", "",
                  "```json", json.dumps(ref, indent=1)[:4000], "```"]
    return "\n".join(lines) + "\n"


def _set_formulation(problem, directory):
    """The stored set's formulation (None: no set; the problem's build one)."""
    aset = an.load_anchor_set(problem, directory)
    return aset.formulation if aset is not None else None


def main():
    ap = parser(__doc__, count=300, seed=8128, noise=1.0, repeats=3, optimal=5,
                tries="1,3", problems=",".join(an.ANCHOR_PROBLEMS),
                families=",".join(FAMILIES + SHIFTED_FAMILIES), markdown="", reference="",
                anchor_dir=str(an.ANCHOR_DIR), predictor="", tracker="")
    a = ap.parse_args()
    problems = [p for p in a.problems.split(",") if p]
    families = [f for f in a.families.split(",") if f]
    tries = [int(t) for t in a.tries.split(",")]
    result = {"seed": a.seed, "count_per_family": a.count, "repeats": a.repeats,
              "tries": tries,
              "tracker_options": {p: dataclasses.asdict(tracker_options(
                  p, a.predictor, _set_formulation(p, a.anchor_dir), a.tracker))
                  for p in problems},
              "step_costs": step_costs()}
    result["rows"] = run(problems, families, a.count, a.seed, a.noise, tries, a.repeats,
                         a.optimal, a.anchor_dir, a.predictor, a.tracker)
    if a.reference:
        cmd = [sys.executable, os.path.join(os.path.dirname(__file__), "reference_4p3v.py"),
               "--source", a.reference, "--n", str(a.count), "--seed", str(a.seed)]
        out = subprocess.run(cmd, capture_output=True, text=True)
        try:
            result["reference_4p3v"] = json.loads(out.stdout)
        except json.JSONDecodeError:
            result["reference_4p3v"] = {"error": out.stderr[-2000:]}
    emit(result, a.out, a.markdown, markdown)


if __name__ == "__main__":
    main()

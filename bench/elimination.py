"""The closed-form 1PPP+4PPL solver (solver_core.elimination) on the anchor benchmark's
held-out scenes (bench/anchor.py: the same seed and families, never anchors or training
scenes), noiseless and with pixel noise.

Physical mode (what RANSAC calls: solver "elimination" of the estimator): per family and
noise, success = the true configuration among the returned ones (every entry within
1e-6 of the noiseless truth, or of the noisy instance's own continuation of it, as
bench/anchor.py; that continuation is a tracked path and often fails with noise: see
truth_defined), within_1deg = a returned one within 1° of the exact truth in every
rotation and translation direction, configurations returned per sample, "not tight"
(returned ones whose Theorem 8 residual on the sample fails TIGHT_TOL: must be 0), µs
per sample (one thread, the median of --repeats runs over the family's samples) and µs
per correct solution; the same unpolished (polish=False, what the estimator calls: the
Gauss–Newton polish on the stacked rows, which makes every answer pass the tight check,
costs about as much as the rest).

Complete mode (the API's method "elimination" and auto's first step): on the first
--complete scenes of each family, the closed form's own count (160 unless an
elimination step was singular), the kernel's µs, and solve_canonical's status and
seconds with method "elimination" (the kernel plus the same filters as tracked
endpoints) against method "optimal" (160 tracked paths), the ratio of medians; the
same for 5PPL+1PLL on --complete-5ppl scenes of geometry.synthetic_scene.

  python bench/elimination.py --out results/elimination.json --markdown results/elimination.md
"""

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

from solver_core import anchors as an  # noqa: E402
from solver_core.cameras import tight_residuals  # noqa: E402
from solver_core.elimination import physical_solutions, solve_1ppp_4ppl  # noqa: E402
from solver_core.problems import REGISTRY  # noqa: E402
from solver_core.solve import solve_canonical  # noqa: E402
from solver_core.tolerances import TIGHT_TOL  # noqa: E402

PROBLEM = "1PPP+4PPL"


def _split(d):
    return d[:, :, 0], d[:, :, 1], d[:, 0, 2], d[:, 1:, 2]


def physical_row(S, repeats):
    x1, x2, xc, lc = (np.ascontiguousarray(a) for a in _split(S.data))
    for polish in (True, False):
        physical_solutions(x1[:2], x2[:2], xc[:2], lc[:2], polish=polish)  # compiled
    secs, raw = [], []
    for _ in range(repeats):  # alternating: the machine's speed drifts
        t0 = time.perf_counter()
        cams, own, _ = physical_solutions(x1, x2, xc, lc)
        t1 = time.perf_counter()
        raw_cams, raw_own, _ = physical_solutions(x1, x2, xc, lc, polish=False)
        raw.append(time.perf_counter() - t1)
        secs.append(t1 - t0)
    us = float(np.median(secs)) / len(S) * 1e6
    us_raw = float(np.median(raw)) / len(S) * 1e6
    # compare in the normalised frames, t scaled to |(t2, t3)| = 1 as the truth
    t = np.concatenate([cams[:, 1, :, 3], cams[:, 2, :, 3]], axis=1)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    truth = tuple(a[own] for a in S.truth_frame)
    same = an.same_configuration(cams[:, 1, :, :3], t[:, :3], cams[:, 2, :, :3], t[:, 3:],
                                 truth, 1e-6)
    hit = np.zeros(len(S), bool)
    hit[own[same]] = True
    hit &= S.truth_defined
    # the noisy criterion: every angle within 1° of the exact (noise-free) truth,
    # in the original frames
    R2, t2, R3, t3 = an.solution_from_frame(S.Q[own], S.perm[own], cams[:, 1, :, :3],
                                            t[:, :3], cams[:, 2, :, :3], t[:, 3:])
    exact = getattr(S, "exact_truth", S.truth)
    err = an.rotation_errors_deg(R2, t2, R3, t3, tuple(a[own] for a in exact))
    close = np.zeros(len(S), bool)
    close[own[err <= 1.0]] = True
    kinds = REGISTRY[PROBLEM].kinds
    bad = 0
    for h in range(len(cams)):
        corr = [(k, tuple(S.data[own[h], c])) for c, k in enumerate(kinds)]
        r = tight_residuals(corr, cams[h, 1, :, :3][None].astype(complex),
                            cams[h, 2, :, :3][None].astype(complex), t[h][None].astype(complex))
        bad += int(r[0] > TIGHT_TOL)
    success = float(hit.mean())
    # unpolished (the estimator's call): the same success test
    tr = np.concatenate([raw_cams[:, 1, :, 3], raw_cams[:, 2, :, 3]], axis=1)
    tr /= np.linalg.norm(tr, axis=1, keepdims=True)
    same_raw = an.same_configuration(raw_cams[:, 1, :, :3], tr[:, :3], raw_cams[:, 2, :, :3],
                                     tr[:, 3:], tuple(a[raw_own] for a in S.truth_frame),
                                     1e-6)
    hit_raw = np.zeros(len(S), bool)
    hit_raw[raw_own[same_raw]] = True
    hit_raw &= S.truth_defined
    return {"samples": len(S), "success": round(success, 4),
            "success_unpolished": round(float(hit_raw.mean()), 4),
            "us_per_sample_unpolished": round(us_raw, 1),
            "within_1deg": round(float(close.mean()), 4),
            "truth_defined": round(float(np.mean(S.truth_defined)), 4),
            "returned_per_sample": round(len(cams) / len(S), 2), "not_tight": bad,
            "us_per_sample": round(us, 1),
            "us_per_correct": round(us / success, 1) if success else None,
            "us_per_within_1deg": round(us / close.mean(), 1) if close.any() else None}


def complete_row(S, n):
    kinds = REGISTRY[PROBLEM].kinds
    counts, kern, elim, opt, status = [], [], [], [], []
    d = S.data[0]
    solve_1ppp_4ppl(d[:, 0], d[:, 1], d[0, 2], d[1:, 2])  # compiled / loaded
    warm = [(k, tuple(d[c])) for c, k in enumerate(kinds)]
    for m in ("elimination", "optimal"):
        solve_canonical(REGISTRY[PROBLEM], warm, seed=0, method=m, threads=1)
    for i in range(min(n, len(S))):
        d = S.data[i]
        t0 = time.perf_counter()
        R2, _, _, _ = solve_1ppp_4ppl(d[:, 0], d[:, 1], d[0, 2], d[1:, 2])
        kern.append(time.perf_counter() - t0)
        counts.append(len(R2))
        corr = [(k, tuple(d[c])) for c, k in enumerate(kinds)]
        t0 = time.perf_counter()
        r = solve_canonical(REGISTRY[PROBLEM], corr, seed=i, method="elimination", threads=1)
        elim.append(time.perf_counter() - t0)
        status.append(f"{r.status}:{r.n_solutions}")
        t0 = time.perf_counter()
        o = solve_canonical(REGISTRY[PROBLEM], corr, seed=i, method="optimal", threads=1)
        opt.append(time.perf_counter() - t0)
        status[-1] += f"/optimal {o.status}:{o.n_solutions}"
    uniq, cnt = np.unique(status, return_counts=True)
    return {"scenes": len(counts), "closed_form_counts": dict(zip(*map(
                lambda a: a.tolist(), np.unique(counts, return_counts=True)))),
            "kernel_us_median": round(float(np.median(kern)) * 1e6, 1),
            "elimination_s_median": round(float(np.median(elim)), 4),
            "optimal_s_median": round(float(np.median(opt)), 4),
            "speedup": round(float(np.median(opt)) / float(np.median(elim)), 1),
            "statuses": dict(zip(uniq.tolist(), cnt.tolist()))}


def complete_5ppl_row(n, seed):
    """Complete mode of 5PPL+1PLL on n scenes of geometry.synthetic_scene (no anchor
    scenes exist for it): the same columns as complete_row."""
    from solver_core.geometry import synthetic_scene

    p = REGISTRY["5PPL+1PLL"]
    elim, opt, status = [], [], []
    for i in range(-1, n):  # scene -1: compiles and loads, not counted
        rng = np.random.default_rng([seed, max(i, 0)])
        scene = synthetic_scene(rng)
        corr = [scene.correspondence(k, rng) for k in p.kinds]
        t0 = time.perf_counter()
        r = solve_canonical(p, corr, seed=max(i, 0), method="elimination", threads=1)
        t1 = time.perf_counter()
        o = solve_canonical(p, corr, seed=max(i, 0), method="optimal", threads=1)
        t2 = time.perf_counter()
        if i >= 0:
            elim.append(t1 - t0)
            opt.append(t2 - t1)
            status.append(f"{r.status}:{r.n_solutions}/optimal {o.status}:{o.n_solutions}")
    uniq, cnt = np.unique(status, return_counts=True)
    return {"family": "synthetic_scene", "scenes": n,
            "elimination_s_median": round(float(np.median(elim)), 4),
            "optimal_s_median": round(float(np.median(opt)), 4),
            "speedup": round(float(np.median(opt)) / float(np.median(elim)), 1),
            "statuses": dict(zip(uniq.tolist(), cnt.tolist()))}


def markdown(result):
    p = result["provenance"]
    out = ["# 1PPP+4PPL in closed form: held-out scenes", "",
           f"Commit {p.get('commit')}, `{p.get('command')}`, {p.get('date')}, "
           f"{p.get('machine')}. One thread. Scenes: bench/anchor.py's held-out ones "
           f"(seed {result['seed']}, {result['count']} per family); `wide` is the shifted "
           "family no anchor set was built from.", "",
           "Physical mode (RANSAC's solver \"elimination\"): success = the true "
           "configuration among those returned (entries within 1e-6; noisy: of the "
           "instance's own continuation of the truth).", "",
           "| family | noise px | success | within 1° | returned / sample | not tight "
           "| µs / sample | µs / correct | unpolished: success, µs / sample |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in result["physical"]:
        out.append(f"| {r['family']} | {r['noise_px']:g} | {r['success']:.3f} | "
                   f"{r['within_1deg']:.3f} | "
                   f"{r['returned_per_sample']} | {r['not_tight']} | {r['us_per_sample']} | "
                   f"{r['us_per_correct']} | {r['success_unpolished']:.3f}, "
                   f"{r['us_per_sample_unpolished']} |")
    out += ["", "Complete mode (the API's method \"elimination\", auto's first step) against "
            "the optimal method (160 tracked paths), same scenes, medians:", "",
            "| family | scenes | closed-form counts | kernel µs | elimination s | optimal s "
            "| speed-up | statuses |", "|---|---|---|---|---|---|---|---|"]
    for r in result["complete"]:
        out.append(f"| {r['family']} | {r['scenes']} | {r['closed_form_counts']} | "
                   f"{r['kernel_us_median']} | {r['elimination_s_median']} | "
                   f"{r['optimal_s_median']} | {r['speedup']} | {r['statuses']} |")
    r = result.get("complete_5ppl_1pll")
    if r:
        out += ["", f"5PPL+1PLL, complete mode on {r['scenes']} scenes of "
                "geometry.synthetic_scene (no anchor scenes exist for it): elimination "
                f"{r['elimination_s_median']} s, optimal {r['optimal_s_median']} s "
                f"(×{r['speedup']}); {r['statuses']}."]
    return "\n".join(out) + "\n"


def main():
    ap = parser(__doc__, count=300, seed=8128, noise=1.0, repeats=3, complete=10,
                complete_5ppl=20, families="object,forward,sideways,wide", markdown="")
    a = ap.parse_args()
    result = {"seed": a.seed, "count": a.count, "repeats": a.repeats,
              "physical": [], "complete": []}
    for fam in [f for f in a.families.split(",") if f]:
        for px in (0.0, a.noise):
            S = an.scene_samples(PROBLEM, (fam,), a.count, seed=a.seed, noise_px=px)
            row = {"family": fam, "noise_px": px, **physical_row(S, a.repeats)}
            result["physical"].append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
            if px == 0.0 and a.complete:
                row = {"family": fam, **complete_row(S, a.complete)}
                result["complete"].append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
    if a.complete_5ppl:
        result["complete_5ppl_1pll"] = complete_5ppl_row(a.complete_5ppl, a.seed)
        print(json.dumps(result["complete_5ppl_1pll"]), file=sys.stderr, flush=True)
    emit(result, a.out, a.markdown, markdown)


if __name__ == "__main__":
    main()

"""Solve benchmark: optimal vs witness method on random real synthetic scenes.

For each problem: --scenes seeded scenes solved by the optimal method (deg(w) paths,
with its fallbacks) and the first --witness-scenes of them also by the witness method,
one thread each (--threads). Reports per problem the median and p95 solve time of both,
the fraction solved by the optimal method alone, the fraction where the true
configuration was returned, whether the two methods returned the same solution set,
the distribution of the number of real solutions, and (with --noise) the errors of the
best real solution under Gaussian image noise. Prints JSON lines; --resume skips
problems already in --out; --markdown writes the summary table.

  python bench/solve.py --problems 1PPP+4PPL --scenes 20 --out results/solve.jsonl
  python bench/solve.py --markdown results/solve.md --out results/solve.jsonl --plots
"""

import argparse
import json
import os
import platform
import sys
import zlib
from collections import Counter

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from solver_core.geometry import synthetic_scene  # noqa: E402
from solver_core.problems import PROBLEMS, REGISTRY  # noqa: E402
from solver_core.provenance import provenance  # noqa: E402
from solver_core.result import solution_keys  # noqa: E402
from solver_core.solve import solve_canonical  # noqa: E402
from solver_core.tolerances import DISTINCT_TOL  # noqa: E402

NOISE_PX = 0.5
PLOTS_FILE = "results/solve_real_counts.png"
FOCAL_PX = 1000.0


def _truth(scene):
    t = np.concatenate([scene.B[:, 3], scene.C[:, 3]])
    return scene.B[:, :3], scene.C[:, :3], t / np.linalg.norm(t)


def _errors(res, truth):
    """(rotation error deg, translation-direction error deg) of the best real solution.

    Angles from chordal distances (arcsin), well conditioned near zero where arccos of
    a cosine near 1 is not.
    """
    R2, R3, t = truth
    best = (np.inf, np.inf)
    for s in res.solutions:
        if not s.real:
            continue
        ts = np.concatenate([s.t2, s.t3]).real
        ts = ts / np.linalg.norm(ts)
        rot = max(_rot_angle(s.R2.real, R2), _rot_angle(s.R3.real, R3))
        d = min(np.linalg.norm(ts - t), np.linalg.norm(ts + t))  # direction up to sign
        tr = float(np.degrees(2 * np.arcsin(min(1.0, d / 2))))
        if rot + tr < sum(best):
            best = (rot, tr)
    return best


def _rot_angle(Ra, Rb):
    """Angle of Ra Rbᵀ from ‖Ra − Rb‖_F = 2√2 sin(θ/2)."""
    d = np.linalg.norm(Ra - Rb)
    return float(np.degrees(2 * np.arcsin(min(1.0, d / (2 * np.sqrt(2))))))


def same_set(a, b, tol=DISTINCT_TOL):
    """The two results hold the same configurations (up to order), relative to the
    size of each configuration (complex ones far from real reach entries of 1e2+).

    The tolerance is the solver's own distinctness test: ill-conditioned solutions
    (entries ~3e3) from the two methods agree to ~2e-7 only."""
    if a.n_solutions != b.n_solutions:
        return False
    if not a.n_solutions:
        return True
    A, B = solution_keys(a.solutions), solution_keys(b.solutions)
    scale = np.maximum(1.0, np.abs(A).max(axis=1))
    d = np.abs(A[:, None, :] - B[None, :, :]).max(axis=2) / scale[:, None]
    return bool(np.all(d.min(axis=1) < tol) and np.all(d.min(axis=0) < tol))


def _noisy(corr, rng, sigma):
    out = []
    for kind, views in corr:
        nv = []
        for f, v in zip(kind, views):
            v = np.array(v, float)
            if f == "P":
                v = v / v[2]
                v[:2] += rng.normal(0, sigma, 2)
            else:
                # perturb the line through two of its points, each by image noise
                d = np.cross(v, [0.0, 0.0, 1.0])
                p0 = np.cross(v, d)
                p0 = p0 / p0[2]
                d = d / np.linalg.norm(d[:2])
                p1, p2 = p0 - 0.2 * d, p0 + 0.2 * d
                p1[:2] += rng.normal(0, sigma, 2)
                p2[:2] += rng.normal(0, sigma, 2)
                v = np.cross(p1, p2)
            nv.append(v)
        out.append((kind, tuple(nv)))
    return out


def bench_problem(name, scenes, witness_scenes, threads, noise, noise_scenes=None):
    p = REGISTRY[name]
    rows = []
    for i in range(scenes):
        seed = zlib.crc32(f"bench-solve:{name}:{i}".encode())
        rng = np.random.default_rng(seed)
        scene = synthetic_scene(rng)
        corr = [scene.correspondence(k, rng) for k in p.kinds]
        opt = solve_canonical(p, corr, seed=seed, method="optimal", threads=threads)
        truth = _truth(scene)
        rot, tr = _errors(opt, truth)
        row = {"seed": seed, "t_optimal": opt.stats["seconds"], "method": opt.stats["method"],
               "status": opt.status, "n": opt.n_solutions, "n_real": opt.n_real,
               "truth_found": bool(max(rot, tr) < 1e-6)}  # degrees: ~2e-8 rad
        if i < witness_scenes:
            wit = solve_canonical(p, corr, seed=seed, method="witness", threads=threads)
            row.update(t_witness=wit.stats["seconds"], witness_n=wit.n_solutions,
                       same_set=same_set(opt, wit))
        if noise and (noise_scenes is None or i < noise_scenes):
            sigma = NOISE_PX / FOCAL_PX
            noisy = solve_canonical(p, _noisy(corr, rng, sigma), seed=seed, method="optimal",
                                    threads=threads)
            nrot, ntr = _errors(noisy, truth)
            row.update(noise_status=noisy.status, noise_n_real=noisy.n_real,
                       noise_rot_deg=nrot, noise_trans_deg=ntr)
        rows.append(row)
    t_opt = [r["t_optimal"] for r in rows]
    t_wit = [r["t_witness"] for r in rows if "t_witness" in r]
    out = {
        "problem": name, "degree": p.degree, "scenes": scenes, "threads": threads,
        "optimal_median_s": float(np.median(t_opt)),
        "optimal_p95_s": float(np.percentile(t_opt, 95)),
        "witness_median_s": float(np.median(t_wit)) if t_wit else None,
        "witness_p95_s": float(np.percentile(t_wit, 95)) if t_wit else None,
        "optimal_alone": float(np.mean([r["method"] == "optimal" and r["status"] == "complete"
                                        for r in rows])),
        "complete": float(np.mean([r["status"] == "complete" for r in rows])),
        "truth_found": float(np.mean([r["truth_found"] for r in rows])),
        "same_set_as_witness": (float(np.mean([r["same_set"] for r in rows if "same_set" in r]))
                                if t_wit else None),
        "mean_real": float(np.mean([r["n_real"] for r in rows])),
        "real_histogram": dict(sorted(Counter(r["n_real"] for r in rows).items())),
        "rows": rows,
        **{k: v for k, v in provenance().items() if k in ("commit", "command", "date")},
    }
    if t_wit:
        out["speedup"] = out["witness_median_s"] / out["optimal_median_s"]
        out["speedup_target"] = 0.8 * 4912 / p.degree
    if noise:
        noisy_rows = [r for r in rows if "noise_rot_deg" in r]
        out["noise_scenes"] = len(noisy_rows)
        nz = [r for r in noisy_rows if np.isfinite(r["noise_rot_deg"])]
        med = (lambda key: float(np.median([r[key] for r in nz])) if nz else None)  # noqa: E731
        out["noise_median_rot_deg"] = med("noise_rot_deg")
        out["noise_median_trans_deg"] = med("noise_trans_deg")
        out["noise_no_real_solution"] = len(noisy_rows) - len(nz)
    return out


def real_counts(results):
    """{problem: [n_real of each noiseless scene]} in the results' order."""
    return {r["problem"]: [row["n_real"] for row in r["rows"]] for r in results}


def write_plots(results, path):
    """The per-problem histograms of real-solution counts (solver_core.plot) as a PNG."""
    from solver_core.plot import real_count_histograms

    with open(path, "wb") as f:
        f.write(real_count_histograms(real_counts(results)))


def markdown(results, plots=None):
    """results/solve.md; plots: the histogram PNG's path relative to the file, linked."""
    rows = [row for r in results for row in r["rows"]]
    n = len(rows)
    alone = sum(row["method"] == "optimal" and row["status"] == "complete" for row in rows)
    complete = sum(row["status"] == "complete" for row in rows)
    truth = sum(row["truth_found"] for row in rows)
    compared = [row for row in rows if "same_set" in row]
    same = sum(row["same_set"] for row in compared)
    met = sum(r.get("speedup", 0) >= r.get("speedup_target", np.inf) for r in results)
    bad = [(r["problem"], row) for r in results for row in r["rows"]
           if row["status"] != "complete"]
    noisy = [row for row in rows if "noise_status" in row]
    noisy_status = Counter(row["noise_status"] for row in noisy)
    ratios = [r["speedup"] / r["speedup_target"] for r in results if r.get("speedup")]
    per_path_ms = [1e3 * r["optimal_median_s"] / r["degree"] for r in results]
    slower = [r["degree"] for r in results if r.get("speedup") is not None and r["speedup"] < 1]
    by_name = {r["problem"]: r for r in results}
    lines = ["# Optimal vs witness method (bench/solve.py)", "",
             f"Machine: {platform.machine()}, {len(os.sched_getaffinity(0))} cores, one thread "
             "per solve. Times include filtering and output objects. Made by `python "
             "bench/solve.py --markdown results/solve.md --out results/solve.jsonl` from "
             "the rows below.", "",
             f"- Problems: {len(results)}; noiseless instances: {n}.",
             f"- Optimal method alone complete: {alone}/{n} ({alone / max(n, 1):.1%}); "
             f"complete with the fallbacks: {complete}/{n} ({complete / max(n, 1):.1%}).",
             f"- True configuration among the real solutions: {truth}/{n}.",
             f"- Same solution set as the witness method: {same}/{len(compared)} compared.",
             f"- Speedup target (0.8 × 4912/deg) met: {met} of {len(results)} problems; "
             f"speedup / target: median {np.median(ratios):.2f}, range "
             f"{min(ratios):.2f}–{max(ratios):.2f}." if ratios else "- Speedup: –",
             f"- Optimal solve time per path (median solve / degree): median "
             f"{np.median(per_path_ms):.2f} ms, range {min(per_path_ms):.2f}–"
             f"{max(per_path_ms):.2f} ms.",
             f"- The witness method is faster (speedup < 1) on {len(slower)} problems, degrees "
             f"{min(slower)}–{max(slower)}; the optimal one on every problem of degree "
             f"< {min(slower)}." if slower else "- The optimal method is faster on every problem.",
             ]
    if "1PPP+4PPL" in by_name:
        r = by_name["1PPP+4PPL"]
        lines.append(f"- 1PPP+4PPL: median {1e3 * r['optimal_median_s']:.0f} ms, p95 "
                     f"{1e3 * r['optimal_p95_s']:.0f} ms (target: 50 ms median).")
    if noisy:
        lines.append(f"- Noisy solves ({NOISE_PX} px at focal {FOCAL_PX:g} px): {len(noisy)}; "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(noisy_status.items()))
                     + f"; without a real solution: "
                     f"{sum(r.get('noise_no_real_solution', 0) for r in results)}.")
    commits = sorted({str(r.get("commit")) for r in results})
    commands = sorted({r["command"] for r in results if r.get("command")})
    lines.append(f"- Code: commit {', '.join(commits)}; commands: "
                 + "; ".join(f"`{c}`" for c in commands) + ".")
    if plots:
        lines.append(f"- Real solutions per instance, per problem: [{os.path.basename(plots)}]"
                     f"({plots}) (histograms of the table's real-histogram column).")
    lines.append("")
    if bad:
        lines += ["Instances not complete (problem, seed, status, found, method):", ""]
        lines += [f"- {name}, seed {row['seed']}: {row['status']}, {row['n']} found "
                  f"({row['method']})" for name, row in bad]
        lines.append("")
    lines += ["| problem | deg | optimal median / p95 (s) | witness median / p95 (s) | speedup "
              "(target) | optimal alone | complete | truth found | same set | mean real | "
              "real histogram | noise rot / trans (deg) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        sp = (f"{r['speedup']:.1f} ({r['speedup_target']:.1f})" if r.get("speedup") else "–")
        wit = (f"{r['witness_median_s']:.2f} / {r['witness_p95_s']:.2f}"
               if r["witness_median_s"] is not None else "–")
        noise = (f"{r['noise_median_rot_deg']:.3f} / {r['noise_median_trans_deg']:.3f}"
                 if r.get("noise_median_rot_deg") is not None else "–")
        hist = " ".join(f"{k}:{v}" for k, v in r["real_histogram"].items())
        same = f"{r['same_set_as_witness']:.0%}" if r["same_set_as_witness"] is not None else "–"
        lines.append(
            f"| {r['problem']} | {r['degree']} | {r['optimal_median_s']:.3f} / "
            f"{r['optimal_p95_s']:.3f} | {wit} | {sp} | {r['optimal_alone']:.0%} | "
            f"{r['complete']:.0%} | {r['truth_found']:.0%} | {same} | {r['mean_real']:.1f} | "
            f"{hist} | {noise} |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--problems", nargs="*", default=None)
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--witness-scenes", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--noise", action="store_true", help="also solve with 0.5 px noise")
    ap.add_argument("--noise-scenes", type=int, default=None,
                    help="noisy solves on the first N scenes only (default: all)")
    ap.add_argument("--out", default=None, help="JSON lines file (appended)")
    ap.add_argument("--resume", action="store_true", help="skip problems already in --out")
    ap.add_argument("--markdown", default=None, help="write the summary of --out here")
    ap.add_argument("--plots", nargs="?", const=PLOTS_FILE, default=None, metavar="PNG",
                    help=f"write per-problem histograms of real-solution counts (default "
                         f"{PLOTS_FILE}; needs trifocal[plot]) and link them from --markdown")
    args = ap.parse_args()
    done = {}
    if args.out and os.path.exists(args.out):
        with open(args.out) as f:
            for line in f:
                r = json.loads(line)
                done[r["problem"]] = r
    # --markdown alone only summarises what --out already holds
    summarise_only = args.markdown and args.problems is None and done
    names = [] if summarise_only else (args.problems or [p.name for p in PROBLEMS])
    if names:
        for name in names:
            if args.resume and name in done:
                continue
            r = bench_problem(name, args.scenes, args.witness_scenes, args.threads, args.noise,
                              args.noise_scenes)
            summary = {k: v for k, v in r.items() if k != "rows"}
            print(json.dumps(summary), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(r) + "\n")
            done[name] = r
    order = [done[n] for n in (p.name for p in PROBLEMS) if n in done]
    if args.plots:
        write_plots(order, args.plots)
    if args.markdown:
        link = (os.path.relpath(args.plots, os.path.dirname(os.path.abspath(args.markdown)))
                if args.plots else None)
        with open(args.markdown, "w") as f:
            f.write(markdown(order, plots=link))


if __name__ == "__main__":
    main()

"""Certificate benchmark (solver_core.certify): time per point at 53/106/212 bits, the
whole-solve overhead of options.certify, and the verdict of the proof on the scenes the
solve benchmark left `excess` or `incomplete` (results/solve.jsonl).

Parts (--parts, comma-separated):
  points    Example 5's 160 solutions, on the witness method's chart and on the optimal
            one's, certified with each precision alone (53, 106, 212 bits) and with the
            ladder 53 → 106 → 212: ms per point (median, p95, mean; in the ladder also
            by the precision that succeeded) and how many are certified at each.
  overhead  solve without and with certify, alternated (--reps each), one thread:
            Example 5 (1PPP+4PPL) by the witness and the optimal method, and an 11PLL
            synthetic scene (--skip-11pll to leave it out: ~4912 points).
  scenes    the solve benchmark's scenes whose status was excess or incomplete (the
            noise-free rows), re-solved (optimal, the benchmark's seed) with certify.
  theorem6  Theorem 6 certified: per problem (--problems, default all 66) the first
            random complex instance of results/theorem6.md (seed crc32("0:NAME:0"),
            witness method), solved with certify: certified distinct solutions.
  compare   solver_core/certify.py as of git revision --baseline against the current
            one, alternated (--reps each) on the same solutions (Example 5 by both
            methods, the 11PLL scene unless --skip-11pll): certify_points' CPU and wall
            seconds, their ratio, and whether both prove the same.

  python bench/certify.py --out results/certify.json
"""

import importlib.util
import json
import os
import subprocess
import time
import zlib

import numpy as np
from common import emit, parser

from solver_core import certify as C
from solver_core.degrees import instance_seed, random_complex_instance
from solver_core.geometry import canonical_order, synthetic_scene
from solver_core.payload import parse_payload
from solver_core.problems import PROBLEMS, REGISTRY
from solver_core.solve import solve, solve_canonical
from solver_core.start_systems import load_start_system
from solver_core.witness_set import load_witness_set

EXAMPLE5 = "examples/example5.json"
SOLVE_RESULTS = "results/solve.jsonl"


def _ms(seconds):
    a = 1e3 * np.asarray(seconds, float)
    if not len(a):
        return {}
    return {"median": round(float(np.median(a)), 3), "p95": round(float(np.percentile(a, 95)), 3),
            "mean": round(float(np.mean(a)), 3)}


def _example5_points(method):
    """(problem, canonical correspondences, chart system, chart points, solve result)
    of Example 5 solved by `method`, one thread."""
    inst = parse_payload(json.load(open(EXAMPLE5)))
    res = solve(inst, threads=1, method=method)
    corr = canonical_order(inst.canonical_correspondences())
    X = np.array([s.x for s in res.solutions])
    return inst.problem, corr, _chart(inst.problem, res), X, res


def _chart(problem, res):
    """The system whose chart the solutions of `res` are on (its final method's)."""
    return (load_start_system(problem.name).system if res.stats["method"] == "optimal"
            else load_witness_set().system)


def points_part():
    out = {}
    for method in ("witness", "optimal"):
        problem, corr, system, X, res = _example5_points(method)
        out["problem"] = problem.name
        entry = {"points": len(X), "n_real": res.n_real}
        C.certify_points(problem, corr, system, X[:4])  # warm (numba, ball contexts)
        for name, bits in (("53", (53,)), ("106", (106,)), ("212", (212,)), ("ladder", C.BITS)):
            cert = C.certify_points(problem, corr, system, X, bits)
            cs = cert.certificates
            entry[name] = {
                "certified": sum(c.unique_zero for c in cs),
                "real": sum(c.real is True for c in cs),
                "non_real": sum(c.real is False for c in cs),
                "ms_per_point": _ms([c.seconds for c in cs]),
                "total_s": round(cert.seconds, 3),
                "bits_used": {str(b): sum(c.bits == b for c in cs) for b in C.BITS},
                "clusters": len(cert.clusters),
            }
            if name == "ladder":  # a point certified at 106 paid for its 53-bit test too
                entry[name]["ms_per_point_by_bits"] = {
                    str(b): _ms([c.seconds for c in cs if c.bits == b]) for b in C.BITS
                    if any(c.bits == b for c in cs)}
            print(method, name, json.dumps(entry[name]), flush=True)
        out[method] = entry
    return out


def _timed(payload, reps, **kw):
    plain, cert, last = [], [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        solve(payload, threads=1, **kw)
        plain.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        last = solve(payload, threads=1, certify=True, **kw)
        cert.append(time.perf_counter() - t0)
    p, c = float(np.median(plain)), float(np.median(cert))
    st = last.stats["certificates"]
    return {"solve_s": round(p, 3), "solve_certify_s": round(c, 3),
            "overhead": round((c - p) / p, 3), "certify_s": st["seconds"],
            "ms_per_point": st["ms_per_point"], "points": st["points"],
            "certified": last.certified, "n": last.n_solutions,
            "distinct": st["distinct"], "real": st["real"], "non_real": st["non_real"],
            "real_undecided": st["real_undecided"], "method": last.stats["method"]}


def overhead_part(reps, skip_11pll):
    e5 = json.load(open(EXAMPLE5))
    solve(e5, threads=1)  # warm: witness set, start system, kernels
    out = {"1PPP+4PPL witness": _timed(e5, reps, method="witness")}
    print(json.dumps(out), flush=True)
    out["1PPP+4PPL optimal"] = _timed(e5, reps, method="optimal")
    print(json.dumps(out["1PPP+4PPL optimal"]), flush=True)
    if not skip_11pll:
        out["11PLL"] = _timed(_scene_payload("11PLL"), 1)
        print(json.dumps(out["11PLL"]), flush=True)
    return out


def _scene_payload(name):
    """The synthetic scene's payload for problem `name` (seed crc32("bench-certify:NAME"))."""
    rng = np.random.default_rng(zlib.crc32(f"bench-certify:{name}".encode()))
    scene = synthetic_scene(rng)
    corr = [scene.correspondence(k, rng) for k in REGISTRY[name].kinds]
    return {"correspondences": [{"type": k, "views": [list(map(float, v)) for v in vs]}
                                for k, vs in corr]}


def _certify_at(rev):
    """solver_core/certify.py as of git revision `rev`, loaded beside the current one."""
    root = os.path.join(os.path.dirname(__file__), "..")
    src = subprocess.run(["git", "show", f"{rev}:solver_core/certify.py"], cwd=root,
                         capture_output=True, text=True, check=True).stdout
    mod = importlib.util.module_from_spec(
        importlib.util.spec_from_loader(f"solver_core.certify_{rev}", loader=None))
    mod.__package__ = "solver_core"  # its relative imports: this tree's modules
    exec(compile(src, f"{rev}:solver_core/certify.py", "exec"), mod.__dict__)
    return mod


def _verdict(cert):
    cs = cert.certificates
    return {"certified": sum(c.unique_zero for c in cs), "real": sum(c.real is True for c in cs),
            "non_real": sum(c.real is False for c in cs), "clusters": len(cert.clusters),
            "genuine_proven": sum(c.genuine == "proven" for c in cs),
            "bits": {str(b): sum(c.bits == b for c in cs) for b in C.BITS}}


def compare_part(rev, reps, skip_11pll):
    base = _certify_at(rev)
    cases = [("1PPP+4PPL witness", _example5_points("witness")),
             ("1PPP+4PPL optimal", _example5_points("optimal"))]
    if not skip_11pll:
        inst = parse_payload(_scene_payload("11PLL"))
        res = solve(inst, threads=1)
        cases.append(("11PLL", (inst.problem, canonical_order(inst.canonical_correspondences()),
                                _chart(inst.problem, res),
                                np.array([s.x for s in res.solutions]), res)))
    out = {"baseline": rev}
    for name, (problem, corr, system, X, _) in cases:
        runs = {"baseline": [], "current": []}
        verdicts = {}
        for mod in (base, C):
            mod.certify_points(problem, corr, system, X[:4])  # warm
        for _ in range(reps):
            for key, mod in (("baseline", base), ("current", C)):
                t0, w0 = time.process_time(), time.perf_counter()
                cert = mod.certify_points(problem, corr, system, X)
                runs[key].append((time.process_time() - t0, time.perf_counter() - w0))
                verdicts[key] = _verdict(cert)
        row = {"points": len(X)}
        for key, r in runs.items():
            row[key] = {"cpu_s": round(float(np.median([a for a, _ in r])), 3),
                        "wall_s": round(float(np.median([b for _, b in r])), 3),
                        **verdicts[key]}
        row["speedup_cpu"] = round(row["baseline"]["cpu_s"] / row["current"]["cpu_s"], 2)
        row["speedup_wall"] = round(row["baseline"]["wall_s"] / row["current"]["wall_s"], 2)
        row["same_proofs"] = all(verdicts["baseline"][k] == verdicts["current"][k]
                                 for k in ("certified", "real", "non_real", "clusters",
                                           "genuine_proven"))
        print(name, json.dumps(row), flush=True)
        out[name] = row
    return out


def _bad_scenes():
    """(problem, index, seed, recorded row) of the noise-free rows not complete."""
    out = []
    for line in open(SOLVE_RESULTS):
        d = json.loads(line)
        for r in d["rows"]:
            if r.get("status") in ("excess", "incomplete"):
                i = next(i for i in range(1000)
                         if zlib.crc32(f"bench-solve:{d['problem']}:{i}".encode()) == r["seed"])
                out.append((d["problem"], i, r["seed"], r))
    return out


def _cluster_detail(res, cert_sols):
    return [{"size": s.certified["cluster"], "residual": float(s.residual), "real": bool(s.real),
             "certified": s.certified} for s in cert_sols if s.certified.get("cluster", 1) > 1]


def scenes_part():
    rows = []
    for name, i, seed, rec in _bad_scenes():
        p = REGISTRY[name]
        rng = np.random.default_rng(seed)
        scene = synthetic_scene(rng)
        corr = [scene.correspondence(k, rng) for k in p.kinds]
        t0 = time.perf_counter()
        res = solve_canonical(p, corr, seed=seed, method="optimal", threads=1)
        t_solve = time.perf_counter() - t0
        before = res.n_solutions
        # certify the very solutions of that solve (the same chart as its final method)
        system = _chart(p, res)
        corr_c = canonical_order(list(corr))
        t0 = time.perf_counter()
        kept, st = C.certify_solutions(p, corr_c, system, list(res.solutions))
        t_cert = time.perf_counter() - t0
        uncertified = [s for s in kept if not s.certified["unique_zero"]]
        row = {"problem": name, "degree": p.degree, "scene": i, "seed": seed,
               "recorded": {"status": rec["status"], "n": rec["n"]},
               "status": res.status, "method": res.stats["method"], "n": before,
               "n_after": len(kept), "certified_distinct": st["distinct"],
               "uncertified": len(uncertified), "excluded": st["excluded"],
               "clusters": st["clusters"], "merged": st["merged"],
               "duplicates_proven": st["duplicates_proven"],
               "genuine_proven": st["genuine_proven"], "real": st["real"],
               "non_real": st["non_real"], "real_undecided": st["real_undecided"],
               "numerically_real": res.n_real, "bits": st["bits"],
               "solve_s": round(t_solve, 2), "certify_s": round(t_cert, 2),
               "clusters_detail": _cluster_detail(res, kept),
               "uncertified_detail": [{"residual": float(s.residual), "real": bool(s.real)}
                                      for s in uncertified]}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def theorem6_part(names):
    rows = []
    for p in ([REGISTRY[n] for n in names] if names else PROBLEMS):
        seed = instance_seed(0, p, 0)
        corr = random_complex_instance(p, np.random.default_rng(seed))
        t0 = time.perf_counter()
        res = solve_canonical(p, corr, seed=seed, method="witness", time_limit_s=600,
                              certify=True)
        st = res.stats["certificates"]
        row = {"problem": p.name, "degree": p.degree, "seed": seed, "status": res.status,
               "certified": res.certified, "n": res.n_solutions,
               "returned": res.stages["distinct"], "distinct": st["distinct"],
               "unique_zero": st["unique_zero"], "genuine_proven": st["genuine_proven"],
               "physical": st["physical"], "excluded": st["excluded"],
               "duplicates_proven": st["duplicates_proven"], "merged": st["merged"],
               "bits": st["bits"], "certify_s": st["seconds"],
               "ms_per_point": st["ms_per_point"],
               "seconds": round(time.perf_counter() - t0, 2)}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return {"problems": len(rows), "certified": sum(bool(r["certified"]) for r in rows),
            "rows": rows}


def main():
    ap = parser(__doc__, parts="points,overhead,scenes", reps=3)
    ap.add_argument("--skip-11pll", action="store_true")
    ap.add_argument("--problems", nargs="*", default=None, help="theorem6: these only")
    ap.add_argument("--baseline", default="074ba1c", help="compare: the revision to time against")
    args = ap.parse_args()
    parts = args.parts.split(",")
    result = {}
    if "points" in parts:
        result["points"] = points_part()
    if "overhead" in parts:
        result["overhead"] = overhead_part(args.reps, args.skip_11pll)
    if "scenes" in parts:
        result["scenes"] = scenes_part()
    if "theorem6" in parts:
        result["theorem6"] = theorem6_part(args.problems)
    if "compare" in parts:
        result["compare"] = compare_part(args.baseline, args.reps, args.skip_11pll)
    emit(result, args.out)


if __name__ == "__main__":
    main()

"""Certificate benchmark (solver_core.certify): time per point at 53/106/212 bits, the
whole-solve overhead of options.certify, and the verdict of the proof on the scenes the
solve benchmark left `excess` or `incomplete` (results/solve.jsonl).

Parts (--parts, comma-separated):
  points    Example 5's 160 solutions certified with each precision alone (53, 106,
            212 bits) and with the ladder 53 → 106 → 212: ms per point (median, p95,
            mean) and how many are certified at each.
  overhead  solve without and with certify, alternated (--reps each), one thread:
            Example 5 (1PPP+4PPL) by the witness and the optimal method, and an 11PLL
            synthetic scene (--skip-11pll to leave it out: ~4912 points).
  scenes    the solve benchmark's scenes whose status was excess or incomplete (the
            noise-free rows), re-solved (optimal, the benchmark's seed) with certify.
  theorem6  Theorem 6 certified: per problem (--problems, default all 66) the first
            random complex instance of results/theorem6.md (seed crc32("0:NAME:0"),
            witness method), solved with certify: certified distinct solutions.

  python bench/certify.py --out results/certify.json
"""

import json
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


def points_part():
    inst = parse_payload(json.load(open(EXAMPLE5)))
    res = solve(inst, threads=1)
    corr = canonical_order(inst.canonical_correspondences())
    system = load_witness_set().system
    X = np.array([s.x for s in res.solutions])
    out = {"problem": inst.problem.name, "points": len(X), "n_real": res.n_real}
    C.certify_points(inst.problem, corr, system, X[:4])  # warm (numba, ball contexts)
    for name, bits in (("53", (53,)), ("106", (106,)), ("212", (212,)), ("ladder", C.BITS)):
        cert = C.certify_points(inst.problem, corr, system, X, bits)
        cs = cert.certificates
        out[name] = {
            "certified": sum(c.unique_zero for c in cs),
            "real": sum(c.real is True for c in cs),
            "non_real": sum(c.real is False for c in cs),
            "ms_per_point": _ms([c.seconds for c in cs]),
            "total_s": round(cert.seconds, 3),
            "bits_used": {str(b): sum(c.bits == b for c in cs) for b in C.BITS},
            "clusters": len(cert.clusters),
        }
        print(name, json.dumps(out[name]), flush=True)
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
        rng = np.random.default_rng(zlib.crc32(b"bench-certify:11PLL"))
        scene = synthetic_scene(rng)
        p = REGISTRY["11PLL"]
        corr = [scene.correspondence(k, rng) for k in p.kinds]
        payload = {"correspondences": [{"type": k, "views": [list(map(float, v)) for v in vs]}
                                       for k, vs in corr]}
        out["11PLL"] = _timed(payload, 1)
        print(json.dumps(out["11PLL"]), flush=True)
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
        system = (load_start_system(name).system if res.stats["method"] == "optimal"
                  else load_witness_set().system)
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
    emit(result, args.out)


if __name__ == "__main__":
    main()

"""Tracker benchmark: a generic 4912-path parameter homotopy from the stored witness set,
and a data homotopy (the optimal solver's paths) from a stored start system.

Prints JSON: paths, failures by status, steps per path (median/p95), µs per path on 1
thread and on 2, whether all endpoints are distinct; for the data homotopy (1PPP+4PPL,
160 paths to a seeded real scene, one thread) µs per path and per step attempt and the
solutions found; with --build, the wall time of a full witness-set build.
Run: python bench/tracker.py [--seed N] [--preset NAME] [--build] [--out results/tracker.json]
"""

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

from solver_core.monodromy import complex_normal, distinct  # noqa: E402
from solver_core.tracker import PRESETS, gamma_homotopy, random_gamma, track  # noqa: E402
from solver_core.witness_set import (  # noqa: E402
    build_witness_set,
    load_witness_set,
    relative_residuals,
)


def homotopy_bench(seed, preset, repeats):
    ws = load_witness_set()
    system = ws.system
    rng = np.random.default_rng(seed)
    L1 = complex_normal(rng, *ws.L.shape)
    P, Q = gamma_homotopy(ws.L, L1, random_gamma(rng))
    opts = PRESETS[preset]
    track(system, P, Q, ws.points[:2], opts)  # JIT (cached on disk after the first run)
    out = {}
    for threads in (1, 2):
        times = []
        for _ in range(repeats):
            r = track(system, P, Q, ws.points, opts, threads=threads)
            times.append(r.seconds)
        out[f"us_per_path_{threads}_thread"] = round(1e6 * float(np.median(times)) / ws.degree, 1)
        out[f"wall_s_{threads}_thread"] = round(float(np.median(times)), 3)
    ok = r.success
    steps = r.steps + r.rejected
    out.update({
        "paths": int(ws.degree),
        "status_counts": r.counts(),
        "failed_paths": int((~ok).sum()),
        "endpoints_distinct": bool(distinct(r.x[ok])),
        "max_relative_residual": float(relative_residuals(system, P + Q, r.x[ok]).max()),
        "median_steps": float(np.median(r.steps)),
        "p95_steps": float(np.percentile(r.steps, 95)),
        "median_rejected": float(np.median(r.rejected)),
        "median_steps_incl_rejected": float(np.median(steps)),
        "max_condition": float(r.condition[ok].max()),
        "retried_paths": int(r.retried),
        "rescued_in_other_chart": int(r.rechart),
    })
    return out


def data_homotopy_bench(seed, preset, repeats, name="1PPP+4PPL"):
    """The optimal solver's tracking alone: deg(w) paths p0 → a real scene, 1 thread."""
    from solver_core.filters import filter_endpoints
    from solver_core.geometry import canonical_order, stacked_rows, synthetic_scene
    from solver_core.problems import REGISTRY
    from solver_core.start_systems import load_start_system

    p = REGISTRY[name]
    ss = load_start_system(name)
    rng = np.random.default_rng(seed)
    scene = synthetic_scene(rng)
    corr = canonical_order([scene.correspondence(k, rng) for k in p.kinds])
    gamma = random_gamma(rng)
    opts = PRESETS[preset]
    ss.track_to(corr, gamma, threads=1, options=opts, paths=[0])  # JIT
    times = []
    for _ in range(repeats):
        r = ss.track_to(corr, gamma, threads=1, options=opts)
        times.append(r.seconds)
    attempts = int((r.steps + r.rejected).sum())
    found = filter_endpoints(ss.system, stacked_rows(corr), corr, r)
    t = float(np.median(times))
    return {"problem": name, "paths": int(ss.degree), "wall_s_1_thread": round(t, 3),
            "us_per_path_1_thread": round(1e6 * t / ss.degree, 1),
            "us_per_step_attempt": round(1e6 * t / attempts, 2),
            "median_steps": float(np.median(r.steps)),
            "median_rejected": float(np.median(r.rejected)),
            "status_counts": r.counts(), "solutions_found": len(found.solutions)}


_COLD = """
import time; t0 = time.perf_counter()
import numpy as np
from solver_core.tracker import track, gamma_homotopy
from solver_core.witness_set import load_witness_set
ws = load_witness_set()
rng = np.random.default_rng(0)
L1 = rng.standard_normal(ws.L.shape) + 1j * rng.standard_normal(ws.L.shape)
r = track(ws.system, *gamma_homotopy(ws.L, L1, 1.0), ws.points[:1])
print(time.perf_counter() - t0)
"""


def second_process_start():
    """Seconds for a fresh interpreter to import, load the set and track one path."""
    import subprocess

    root = os.path.join(os.path.dirname(__file__), "..")
    p = subprocess.run([sys.executable, "-c", _COLD], capture_output=True, text=True,
                       cwd=root, check=True)
    return round(float(p.stdout.strip().splitlines()[-1]), 3)


def main():
    ap = parser(__doc__, seed=1, repeats=3)
    ap.add_argument("--preset", default="default", choices=sorted(PRESETS))
    ap.add_argument("--build", action="store_true", help="also time a full witness build")
    args = ap.parse_args()
    res = {"benchmark": "tracker", "seed": args.seed, "preset": args.preset}
    res["homotopy"] = homotopy_bench(args.seed, args.preset, args.repeats)
    res["data_homotopy"] = data_homotopy_bench(args.seed, args.preset, args.repeats)
    res["second_process_start_s"] = second_process_start()
    if args.build:
        t0 = time.perf_counter()
        ws = build_witness_set(seed=args.seed)
        res["build"] = {"degree": ws.degree, "paths": ws.paths,
                        "failed_paths": ws.build_stats.failed,
                        "wall_s": round(time.perf_counter() - t0, 1),
                        "trace_test_residual": ws.trace_residual}
    emit(res, args.out)


if __name__ == "__main__":
    main()

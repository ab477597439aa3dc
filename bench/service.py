"""Service benchmark: what the API, the queue and the storage add to the raw solver.

On a live loopback stack (own redis-server, the API under uvicorn, real workers):
  1. overhead: --overhead-jobs sequential POST /v1/solve of distinct 1PPP+4PPL
     instances on 1 worker; overhead = client wall time − the solver's own seconds.
     --overhead-method anchor: distinct 3PPP+1PPL anchor-method instances instead (the
     small jobs: a kernel of ~0.1 ms, 4.5-5 ms of solve() in all, and a result of at most
     one configuration, where a complete 1PPP+4PPL answer carries 160).
     Redis fsyncs its append-only file per write (--overhead-fsync always, the default
     and the condition of the earlier figures) or once a second (everysec: what
     `trifocal serve` and docker-compose.yml run).
  2. throughput: --jobs distinct 1PPP+4PPL instances submitted in batches of
     --batch-size to 2 workers; lost = jobs that never reached a terminal state.
     The raw solver on the same 2 cores (2 forked processes, --raw-jobs of the same
     instances, one thread each) gives the baseline; the ratio is the target (≥ 0.8).
  3. submit latency: --submit-jobs individual POST /v1/jobs (new instances) from
     --clients threads, then cancelled.
  4. anchor_batch: --anchor-jobs 3PPP+1PPL anchor-method instances (the three scene
     families) in batches of --anchor-batch-size on 2 workers, end to end (submit, wait,
     read every result page); the same instances through solve() in 2 forked warmed
     processes give the raw throughput (anchor_ratio), and through solve_many in the
     worker's windows, as a chunk runs them (anchor_ratio_batched); the target is
     ≥ 0.8.
  5. overhead_paired (--overhead-baseline DIR): the overhead part's jobs on two stacks
     up at once, one running this checkout and one running DIR (another checkout of
     the project, e.g. `git worktree add /tmp/base HEAD~1`; the same virtualenv),
     sequential POST /v1/solve alternating between them in ABBA order: both see the
     same machine state, which on these shared 2-core machines moves the overhead
     by 2× within minutes (separate runs cannot resolve a 1 ms change). Reports each
     side's median / p95 and the median of the paired differences (baseline − this).
Prints one JSON object (and writes it to --out).

  python bench/service.py --jobs 1000 --out results/service.json
"""

import json
import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

from tests.svc.stack import Stack, cpu_s, instance, rss_kib, wait_terminal  # noqa: E402

PROBLEM = "1PPP+4PPL"


def _pct(xs, q):
    return float(np.percentile(xs, q)) if len(xs) else None


def instances(n, seed):
    rng = np.random.default_rng(seed)
    return [instance(rng, PROBLEM)[0] for _ in range(n)]


def _stamp(s):
    from datetime import datetime

    return datetime.fromisoformat(s.replace("Z", "+00:00")).timestamp()


def overhead(stack, payloads):
    """Sequential POST /v1/solve; overhead = wall − the solver's seconds, and where it
    goes, from the job's own timestamps (same clock: loopback): submit (POST to the
    job's created_at: validation, dedup, enqueue), dequeue (created_at to started_at),
    in_worker (started_at to ended_at minus the solver's seconds: parse, encode, store,
    rq's bookkeeping), answer (ended_at to the response's last byte)."""
    rows, phases = [], []
    with stack.client() as c:
        for p in payloads:
            t0 = time.time()
            r = c.post("/v1/solve", json=p, params={"wait_s": 60})
            t1 = time.time()
            j = r.json()
            assert r.status_code == 200 and j["status"] == "finished", j
            solve = j["result"]["stats"]["seconds"]
            rows.append((t1 - t0, solve))
            created, started, ended = (_stamp(j[k]) for k in
                                       ("created_at", "started_at", "ended_at"))
            phases.append((created - t0, started - created, ended - started - solve,
                           t1 - ended))
    over = [1e3 * (w - s) for w, s in rows]
    names = ("submit", "dequeue", "in_worker", "answer")
    return {"jobs": len(rows), "overhead_ms_median": _pct(over, 50),
            "overhead_ms_p95": _pct(over, 95),
            "phases_ms_median": {n: round(1e3 * _pct([ph[i] for ph in phases], 50), 2)
                                 for i, n in enumerate(names)},
            "solve_s_median": _pct([s for _, s in rows], 50),
            "wall_s_median": _pct([w for w, _ in rows], 50)}


def overhead_paired(stack, base, payloads, warmup=20):
    """Sequential POST /v1/solve alternating between stack (this checkout) and base in
    ABBA order after `warmup` untimed jobs each: per side the overhead's median and p95,
    and the median of (base − this) over the pairs."""
    rows = {"this": [], "baseline": []}
    with stack.client() as c_this, base.client() as c_base:
        clients = {"this": c_this, "baseline": c_base}
        for i, p in enumerate(payloads[:2 * warmup]):
            clients[("this", "baseline")[i % 2]].post("/v1/solve", json=p,
                                                      params={"wait_s": 60})
        for i, p in enumerate(payloads[2 * warmup:]):
            side = ("this", "baseline")[(i + i // 2) % 2]
            t0 = time.time()
            r = clients[side].post("/v1/solve", json=p, params={"wait_s": 60})
            wall = time.time() - t0
            j = r.json()
            assert r.status_code == 200 and j["status"] == "finished", j
            rows[side].append(1e3 * (wall - j["result"]["stats"]["seconds"]))
    n = min(len(v) for v in rows.values())
    return {**{side: {"jobs": len(v), "overhead_ms_median": _pct(v, 50),
                      "overhead_ms_p95": _pct(v, 95)} for side, v in rows.items()},
            "paired_baseline_minus_this_ms_median": _pct(
                [b - a for a, b in zip(rows["this"][:n], rows["baseline"][:n])], 50)}


def throughput(stack, payloads, batch_size):
    ids, batch_ms, bids = [], [], []
    pids = [w.pid for w in stack.workers]
    rss0 = {p: rss_kib(p) for p in pids}
    t0 = time.perf_counter()
    with stack.client() as c:
        for i in range(0, len(payloads), batch_size):
            tb = time.perf_counter()
            r = c.post("/v1/batches", json={"items": payloads[i:i + batch_size]})
            batch_ms.append(1e3 * (time.perf_counter() - tb))
            assert r.status_code == 202, r.text
            ids += r.json()["job_ids"]
            bids.append(r.json()["id"])
        # batch counts every 3 s: polling each job would take the CPU it measures
        while time.perf_counter() - t0 < 3600:
            time.sleep(3.0)
            counts = [c.get(f"/v1/batches/{b}").json()["counts"] for b in bids]
            if sum(k[s] for k in counts for s in ("finished", "failed", "cancelled")) \
                    >= len(ids):
                break
        wall = time.perf_counter() - t0
        jobs = wait_terminal(c, ids, timeout_s=60)
    statuses = {}
    for j in jobs.values():
        statuses[j["status"]] = statuses.get(j["status"], 0) + 1
    return {"jobs": len(ids), "terminal": len(jobs), "lost": len(ids) - len(jobs),
            "statuses": statuses, "wall_s": round(wall, 2),
            "jobs_per_s": round(len(jobs) / wall, 3),
            "batch_submit_ms_median": _pct(batch_ms, 50), "batch_size": batch_size,
            "worker_rss_kib_before": list(rss0.values()),
            "worker_rss_kib_after": [rss_kib(p) for p in pids]}


def _raw_solve(p):
    from solver_core.solve import solve

    t = time.perf_counter()
    res = solve(p, threads=1)
    return time.perf_counter() - t, res.status


def raw(payloads, procs=2):
    import multiprocessing as mp

    from worker.main import warm

    warm()  # like a worker: loaded and compiled before forking
    ctx = mp.get_context("fork")
    t0 = time.perf_counter()
    with ctx.Pool(procs) as pool:
        out = pool.map(_raw_solve, payloads, chunksize=1)
    wall = time.perf_counter() - t0
    return {"jobs": len(out), "procs": procs, "wall_s": round(wall, 2),
            "jobs_per_s": round(len(out) / wall, 3),
            "solve_s_median": _pct([t for t, _ in out], 50),
            "complete": sum(s == "complete" for _, s in out)}


ANCHOR_PROBLEM = "3PPP+1PPL"


def anchor_instances(n, seed):
    """n anchor-method instances (method "anchor", an explicit seed each) from the
    anchor sets' scene families in turn (solver_core.scenes)."""
    from solver_core import anchors as an

    kinds = an.LAYOUTS[ANCHOR_PROBLEM].kinds
    fams = ("object", "forward", "sideways")
    out = []
    for f, fam in enumerate(fams):
        m = n // len(fams) + (f < n % len(fams))
        S = an.scene_samples(ANCHOR_PROBLEM, (fam,), m, seed=seed + f, noise_px=0.0)
        out += [{"correspondences": [{"type": k, "views": [[float(x) for x in v]
                                                            for v in S.data[i][c]]}
                                     for c, k in enumerate(kinds)],
                 "options": {"method": "anchor", "seed": seed + len(out) + i}}
                for i in range(m)]
    return out


def _wait_batch(c, bid, limit_s=600):
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < limit_s:
        k = c.get(f"/v1/batches/{bid}").json()["counts"]
        if k["queued"] + k["running"] == 0:
            return k
        time.sleep(0.5)
    raise RuntimeError(f"batch {bid} not done in {limit_s} s")


def _wait_warm(stack, limit_s=600):
    """Seconds until every worker's log says its background warm-up (anchor, closed-form
    and estimator kernels) is done: until then that compile shares the cores with the
    timed batch (py-spy: ~12 % of a worker's samples after the warm-up batch)."""
    from worker.main import BACKGROUND_WARM_DONE

    done = BACKGROUND_WARM_DONE.encode()
    t0 = time.perf_counter()
    logs = [stack.dir / f"worker{i}.log" for i in range(len(stack.workers))]
    while time.perf_counter() - t0 < limit_s:
        if all(p.exists() and done in p.read_bytes() for p in logs):
            return round(time.perf_counter() - t0, 2)
        time.sleep(0.5)
    raise RuntimeError(f"workers not warm in {limit_s} s")


def anchor_batch(stack, payloads, batch_size, warmup=()):
    """Submit payloads in batches, wait until every item ended, then read every result
    page (limit 200): end-to-end instances per second, what came back, and the CPU
    seconds each process of the stack spent on it. The `warmup` payloads (other
    instances: no dedup with the timed ones) are solved first, untimed: a simple
    worker listens before its anchor sets are loaded and compiled (in a background
    thread), and a service in use has warm workers; then it waits until every worker
    has logged the end of that background warm-up."""
    procs = {"api": [stack.api.pid], "workers": [w.pid for w in stack.workers],
             "redis": [stack.redis.pid]}
    waited = None
    if warmup:
        with httpx.Client(base_url=stack.url, timeout=120) as c:
            r = c.post("/v1/batches", json={"items": list(warmup)})
            assert r.status_code == 202, r.text[:500]
            _wait_batch(c, r.json()["id"])
        waited = _wait_warm(stack)
    cpu0 = {k: sum(cpu_s(p) for p in v) for k, v in procs.items()}
    t0 = time.perf_counter()
    bids, submit_ms = [], []
    with httpx.Client(base_url=stack.url, timeout=120) as c:
        for i in range(0, len(payloads), batch_size):
            tb = time.perf_counter()
            r = c.post("/v1/batches", json={"items": payloads[i:i + batch_size]})
            submit_ms.append(1e3 * (time.perf_counter() - tb))
            assert r.status_code == 202, r.text[:500]
            bids.append(r.json()["id"])
        t_submitted = time.perf_counter()
        while time.perf_counter() - t0 < 3600:
            counts = [c.get(f"/v1/batches/{b}").json()["counts"] for b in bids]
            if sum(k["queued"] + k["running"] for k in counts) == 0:
                break
            time.sleep(1.0)  # each poll reads every item's status: as a client would
        t_done = time.perf_counter()
        statuses, solved, results = {}, 0, 0
        for b in bids:
            cursor = 0
            while cursor is not None:
                page = c.get(f"/v1/batches/{b}/results",
                             params={"cursor": cursor, "limit": 200}).json()
                for it in page["items"]:
                    statuses[it["status"]] = statuses.get(it["status"], 0) + 1
                    if it["result"] is not None:
                        results += 1
                        solved += it["result"]["n_solutions"] > 0
                cursor = page["next_cursor"] and int(page["next_cursor"])
    wall = time.perf_counter() - t0
    cpu = {k: round(sum(cpu_s(p) for p in v) - cpu0[k], 2) for k, v in procs.items()}
    n = len(payloads)
    return {"instances": n, "batch_size": batch_size, "batches": len(bids),
            "warmup_instances": len(warmup), "waited_for_warm_s": waited,
            "cpu_s": cpu, "worker_cpu_ms_per_instance": round(1e3 * cpu["workers"] / n, 3),
            "statuses": statuses, "lost": n - sum(statuses.values()),
            "results": results, "with_a_solution": solved,
            "submit_ms_per_batch_median": _pct(submit_ms, 50),
            "submit_s": round(t_submitted - t0, 2), "solved_s": round(t_done - t0, 2),
            "wall_s": round(wall, 2), "instances_per_s": round(n / wall, 1)}


def _raw_many_cpu(ps):
    """solve() of each payload: (whether it returned a solution, CPU seconds of all)."""
    from solver_core.solve import solve

    t = time.process_time()
    out = [solve(p, threads=1).n_solutions > 0 for p in ps]
    return out, time.process_time() - t


def _raw_batched_cpu(ps):
    """solve_many() of the payloads in the worker's windows (WINDOW_MAX items), results
    encoded as JSON as a chunk stores them: (whether each returned a solution, CPU
    seconds of all)."""
    from solver_core.solve import solve_many
    from worker.chunk_tasks import WINDOW_MAX

    t = time.process_time()
    out = []
    for i in range(0, len(ps), WINDOW_MAX):
        out += [r.to_json()["n_solutions"] > 0 for r in solve_many(ps[i:i + WINDOW_MAX],
                                                                   threads=1)]
    return out, time.process_time() - t


def raw_anchor(payloads, procs=2, chunk=100, batched=False):
    """The same instances solved in procs forked processes, warmed as a worker is: the
    solver's own throughput on these cores, one solve() per instance, or (batched)
    solve_many over the worker's windows, as a chunk job runs them."""
    import multiprocessing as mp

    from worker.main import warm

    warm()
    ctx = mp.get_context("fork")
    if batched:
        chunk = max(chunk, -(-len(payloads) // procs))
    parts = [payloads[i:i + chunk] for i in range(0, len(payloads), chunk)]
    t0 = time.perf_counter()
    with ctx.Pool(procs) as pool:
        got = pool.map(_raw_batched_cpu if batched else _raw_many_cpu, parts)
    wall = time.perf_counter() - t0
    out = [x for part, _ in got for x in part]
    cpu = sum(c for _, c in got)
    return {"instances": len(out), "procs": procs, "batched": batched,
            "wall_s": round(wall, 2),
            "instances_per_s": round(len(out) / wall, 1), "with_a_solution": int(sum(out)),
            "cpu_ms_per_instance": round(1e3 * cpu / len(out), 3)}


def submit_latency(stack, payloads, clients):
    with stack.client() as c:
        def one(p):
            t = time.perf_counter()
            r = c.post("/v1/jobs", json=p)
            return 1e3 * (time.perf_counter() - t), r.status_code, r.json()["id"]

        with ThreadPoolExecutor(clients) as pool:
            out = list(pool.map(one, payloads))
        for _, _, jid in out:
            c.delete(f"/v1/jobs/{jid}")
    ms = [m for m, _, _ in out]
    return {"jobs": len(out), "clients": clients, "accepted": sum(s == 202 for _, s, _ in out),
            "submit_ms_p50": _pct(ms, 50), "submit_ms_p99": _pct(ms, 99)}


def main():
    ap = parser(__doc__, overhead_jobs=30, jobs=1000, raw_jobs=300, batch_size=100,
                submit_jobs=300, clients=8, seed=20261212)
    ap.add_argument("--overhead-modes", nargs="*", default=["fork", "simple"],
                    help="worker modes whose per-job overhead is measured")
    ap.add_argument("--overhead-fsync", nargs="*", default=["always"],
                    choices=["always", "everysec"],
                    help="Redis appendfsync of the overhead stacks (one run per value; "
                         "results keyed mode, or mode/everysec)")
    ap.add_argument("--overhead-method", default="complete", choices=["complete", "anchor"],
                    help="the overhead part's jobs: complete 1PPP+4PPL solves, or "
                         "3PPP+1PPL anchor-method instances (results keyed mode/anchor)")
    ap.add_argument("--overhead-baseline", default=None, metavar="DIR",
                    help="also run the overhead part paired against the checkout DIR "
                         "(results key overhead_paired; simple workers, everysec)")
    ap.add_argument("--throughput-mode", default="fork")
    ap.add_argument("--parts", nargs="*", default=["overhead", "throughput", "anchor_batch"],
                    choices=["overhead", "throughput", "anchor_batch"],
                    help="what to measure (throughput includes submit latency and raw; "
                         "anchor_batch: --anchor-jobs anchor instances in batches)")
    ap.add_argument("--anchor-jobs", type=int, default=10_000)
    ap.add_argument("--anchor-batch-size", type=int, default=2500)
    ap.add_argument("--anchor-warmup", type=int, default=200,
                    help="anchor instances solved first, untimed (0: a cold start)")
    ap.add_argument("--anchor-mode", default="simple",
                    help="worker mode of the anchor batch (simple: trifocal serve's)")
    args = ap.parse_args()

    out = {"problem": PROBLEM, "seed": args.seed}
    work = Path(tempfile.mkdtemp(prefix="trifocal-bench-"))
    pay = instances(args.overhead_jobs + args.jobs + args.submit_jobs, args.seed)
    a, b = args.overhead_jobs, args.overhead_jobs + args.jobs
    out["overhead"] = {}
    small = args.overhead_method == "anchor"
    over_pay = anchor_instances(a, args.seed + 2 * 10**6) if small and "overhead" in \
        args.parts else pay[:a]
    for mode in args.overhead_modes if "overhead" in args.parts else ():
        for fsync in args.overhead_fsync:
            name = mode if fsync == "always" else f"{mode}/{fsync}"
            name += "/anchor" if small else ""
            with Stack(work / f"one-{mode}-{fsync}", workers=1, appendfsync=fsync,
                       env={"TRIFOCAL_WORKER_MODE": mode}) as stack:
                # a simple worker compiles the closed form in the background (~33 s
                # with an empty numba cache): the first 1PPP+4PPL job would wait on it
                warm_s = _wait_warm(stack) if mode == "simple" else None
                out["overhead"][name] = {"appendfsync": fsync, "warm_wait_s": warm_s,
                                         "method": args.overhead_method,
                                         **overhead(stack, over_pay)}
            print(name, json.dumps(out["overhead"][name]), file=sys.stderr)
    if args.overhead_baseline and "overhead" in args.parts:
        env = {"TRIFOCAL_WORKER_MODE": "simple"}
        with Stack(work / "paired-this", workers=1, appendfsync="everysec", env=env) as a, \
                Stack(work / "paired-base", workers=1, appendfsync="everysec", env=env,
                      root=Path(args.overhead_baseline).resolve()) as b:
            _wait_warm(a)
            _wait_warm(b)
            n = len(over_pay)
            extra = (anchor_instances(n + 40, args.seed + 3 * 10**6) if small
                     else instances(n + 40, args.seed + 3 * 10**6))
            out["overhead_paired"] = {"baseline_dir": str(Path(args.overhead_baseline).resolve()),
                                      "method": args.overhead_method,
                                      **overhead_paired(a, b, over_pay + extra)}
        print("paired", json.dumps(out["overhead_paired"]), file=sys.stderr)
    if "anchor_batch" in args.parts:
        anchor = anchor_instances(args.anchor_jobs, args.seed)
        warmup = anchor_instances(args.anchor_warmup, args.seed + 10**6) \
            if args.anchor_warmup else []
        with Stack(work / "anchor", workers=2, appendfsync="everysec",
                   env={"TRIFOCAL_WORKER_MODE": args.anchor_mode}) as stack:
            out["anchor_batch"] = {"problem": ANCHOR_PROBLEM, "mode": args.anchor_mode,
                                   "workers": 2,
                                   **anchor_batch(stack, anchor, args.anchor_batch_size,
                                                  warmup)}
        print(json.dumps(out["anchor_batch"]), file=sys.stderr)
        # the raw solver two ways: solve() per instance (as a user calls it), and
        # solve_many over the worker's windows (what a chunk runs: the stricter baseline)
        out["anchor_raw"] = raw_anchor(anchor)
        out["anchor_raw_batched"] = raw_anchor(anchor, batched=True)
        rate = out["anchor_batch"]["instances_per_s"]
        out["anchor_ratio"] = round(rate / out["anchor_raw"]["instances_per_s"], 3)
        out["anchor_ratio_batched"] = round(
            rate / out["anchor_raw_batched"]["instances_per_s"], 3)
        print(json.dumps(out["anchor_raw"]), json.dumps(out["anchor_raw_batched"]),
              out["anchor_ratio"], out["anchor_ratio_batched"], file=sys.stderr)
    if "throughput" not in args.parts:
        emit(out, args.out)
        return
    out["throughput_mode"] = args.throughput_mode
    with Stack(work / "two", workers=2,
               env={"TRIFOCAL_WORKER_MODE": args.throughput_mode}) as stack:
        out["throughput"] = throughput(stack, pay[a:b], args.batch_size)
        print(json.dumps(out["throughput"]), file=sys.stderr)
        out["submit"] = submit_latency(stack, pay[b:], args.clients)
    out["raw"] = raw(pay[a:a + min(args.raw_jobs, args.jobs)])
    out["throughput_ratio"] = round(out["throughput"]["jobs_per_s"] / out["raw"]["jobs_per_s"],
                                    3)
    emit(out, args.out)


if __name__ == "__main__":
    main()

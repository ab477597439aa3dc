"""Reliability run: each fault of tests/svc/test_faults.py (and the killed horse and
killed worker of test_worker.py) repeated --repeat times on live loopback stacks, then a
bounded load test. Prints one JSON object (and writes it to --out); exits 1 if any job
was lost or any fault was not survived.

  python bench/reliability.py --repeat 5 --out results/reliability.json
"""

import json
import os
import signal
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

from tests.svc.stack import Stack, children, instance, rss_kib, wait_terminal  # noqa: E402
from tests.svc.test_faults import api_restart, redis_restart, time_limit  # noqa: E402


def _slow_job(client, seed):
    """A witness-method Example-5-sized job (~5 s): long enough to be killed mid-solve."""
    payload, _ = instance(np.random.default_rng(seed))
    payload["options"] = {"method": "witness"}
    return client.post("/v1/jobs", json=payload).json()["id"]


def _wait_running(client, jid, timeout_s=120):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        j = client.get(f"/v1/jobs/{jid}", params={"result": False}).json()
        if j["status"] == "running":
            return
        time.sleep(0.05)
    raise RuntimeError("job never ran")


def horse_kill(stack, seed):
    with stack.client() as c:
        jid = _slow_job(c, seed)
        _wait_running(c, jid)
        time.sleep(0.5)
        busy = [w for w in stack.workers if w.poll() is None and children(w.pid)]
        for h in children(busy[0].pid):
            os.kill(h, signal.SIGKILL)
        t0 = time.monotonic()
        j = wait_terminal(c, [jid], 300)[jid]
    return {"status": j["status"], "attempts": j["attempts"],
            "finished_after_kill_s": round(time.monotonic() - t0, 1),
            "workers_alive": sum(w.poll() is None for w in stack.workers)}


def worker_kill(stack, seed):
    with stack.client() as c:
        jid = _slow_job(c, seed)
        _wait_running(c, jid)
        time.sleep(0.5)
        busy = [w for w in stack.workers if w.poll() is None and children(w.pid)][0]
        for pid in [busy.pid, *children(busy.pid)]:
            os.kill(pid, signal.SIGKILL)
        busy.wait()
        t0 = time.monotonic()
        stack.start_worker()  # what trifocal serve's supervisor does
        j = wait_terminal(c, [jid], 300)[jid]
    return {"status": j["status"], "attempts": j["attempts"],
            "recovered_s": round(time.monotonic() - t0, 1)}


def load(stack, submissions, distinct, clients, seed):
    rng = np.random.default_rng(seed)
    pays = [instance(rng)[0] for _ in range(distinct)]
    order = [pays[i % distinct] for i in range(submissions)]
    rss0 = [rss_kib(w.pid) for w in stack.workers]
    t0 = time.perf_counter()
    with stack.client() as c:
        def one(p):
            t = time.perf_counter()
            r = c.post("/v1/jobs", json=p)
            return 1e3 * (time.perf_counter() - t), r.status_code, r.json().get("id")

        with ThreadPoolExecutor(clients) as pool:
            out = list(pool.map(one, order))
        ids = sorted({jid for _, _, jid in out if jid})
        jobs = wait_terminal(c, ids, 3600, poll_s=1.0)
    wall = time.perf_counter() - t0
    ms = [m for m, _, _ in out]
    statuses = {}
    for j in jobs.values():
        statuses[j["status"]] = statuses.get(j["status"], 0) + 1
    return {"submissions": submissions, "distinct": distinct, "clients": clients,
            "accepted": sum(s in (200, 202) for _, s, _ in out), "jobs": len(ids),
            "terminal": len(jobs), "lost": len(ids) - len(jobs), "statuses": statuses,
            "submit_ms_p50": float(np.percentile(ms, 50)),
            "submit_ms_p99": float(np.percentile(ms, 99)),
            "wall_s": round(wall, 1), "jobs_per_s": round(len(jobs) / wall, 3),
            "worker_rss_kib_before": rss0,
            "worker_rss_kib_after": [rss_kib(w.pid) for w in stack.workers]}


def main():
    ap = parser(__doc__, repeat=5, submissions=2000, distinct=400, clients=16)
    ap.add_argument("--skip", nargs="*", default=[], help="fault names to skip")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="trifocal-reliability-"))
    out = {"repeat": args.repeat}
    ok = True
    faults = {"horse_kill": (horse_kill, 1), "worker_kill": (worker_kill, 1),
              "redis_restart": (redis_restart, 1), "api_restart": (api_restart, 1),
              "time_limit": (time_limit, 1)}
    for name, (fn, workers) in faults.items():
        if name in args.skip:
            continue
        runs = []
        with Stack(work / name, workers=workers) as stack:
            for k in range(args.repeat):
                try:
                    runs.append(fn(stack, seed=1000 * k + len(name)))
                except Exception as e:  # a fault not survived is a result, not a crash
                    runs.append({"error": f"{type(e).__name__}: {e}"})
                print(name, json.dumps(runs[-1]), file=sys.stderr, flush=True)
        out[name] = runs
    for name, runs in out.items():
        if name == "repeat":
            continue
        for r in runs:
            good = ("error" not in r and r.get("status", "finished") in ("finished",)
                    and r.get("terminal", 0) == r.get("n", 0)
                    and r.get("finished_survived", True))
            if name == "time_limit":
                good = "error" not in r and r["slow"][0] == "failed" and r["next"] == "finished"
            ok &= bool(good)
    if "load" not in args.skip:
        with Stack(work / "load", workers=2) as stack:
            out["load"] = load(stack, args.submissions, args.distinct, args.clients, seed=7)
        ok &= out["load"]["lost"] == 0
    out["all_survived"] = bool(ok)
    emit(out, args.out)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()

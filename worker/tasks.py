"""The job function rq runs (enqueued by the API as "worker.tasks.solve_job")."""

from __future__ import annotations

import logging
import time

from rq import get_current_job

from service.metrics import bucket
from service.store import Keys
from solver_core.payload import InputError, parse_payload
from solver_core.settings import get_settings
from solver_core.solve import solve

log = logging.getLogger("trifocal.worker")


def _progress(job, stage, **extra):
    if job is not None:
        job.meta["progress"] = {"stage": stage, **extra}
        job.save_meta()


def _record(job, outcome: str, seconds: float | None):
    """Counters for /metrics, and keep the batch and dedup keys as long as the result."""
    if job is None:
        return
    s = get_settings()
    keys = Keys(s.key_prefix)
    with job.connection.pipeline() as pipe:
        pipe.hincrby(keys.outcomes, outcome, 1)
        if seconds is not None:
            pipe.hincrby(keys.solve_seconds, bucket(seconds), 1)
            pipe.hincrbyfloat(keys.solve_seconds, "sum", seconds)
        ttl = s.result_ttl_s
        if job.meta.get("batch"):
            pipe.expire(keys.batch(job.meta["batch"]), ttl)
            pipe.expire(keys.batch_jobs(job.meta["batch"]), ttl)
        if job.meta.get("dedup"):
            pipe.expire(keys.dedup(job.meta["scope"], job.meta["dedup"]), ttl)
        pipe.execute()


def solve_job(payload: dict) -> dict:
    """Solve one validated payload; returns {"result": pinned solve JSON}.

    A solve that ends at its time limit (or on input the API should have refused) is a
    failed job with the reason in meta["error"] (not an exception: rq would retry it,
    and retries are for dead workers). The partial result is kept.
    """
    job = get_current_job()
    if job is not None:
        s = get_settings()
        key = Keys(s.key_prefix).attempts(job.id)
        with job.connection.pipeline() as pipe:
            pipe.incr(key)
            pipe.expire(key, s.result_ttl_s)
            pipe.execute()
        job.meta.pop("error", None)
    _progress(job, "solving")
    t0 = time.perf_counter()
    try:
        inst = parse_payload(payload)
        # solve() refuses what this worker cannot do (an anchor set not stored here)
        res = solve(inst, threads=get_settings().threads)
    except InputError as e:
        if job is not None:
            job.meta["error"] = f"invalid input: {e}"
        _progress(job, "done")
        _record(job, "invalid", None)
        return {"result": None}
    out = res.to_json()
    seconds = time.perf_counter() - t0
    if job is not None:
        if out["status"] == "time_limit":
            job.meta["error"] = (f"time limit: the solve stopped after its time limit of "
                                 f"{inst.time_limit_s:g} s ({out['n_solutions']} of "
                                 f"{out['degree']} solutions found)")
        job.meta["progress"] = {"stage": "done", "paths": out["stats"].get("paths")}
        job.save_meta()
    _record(job, "time_limit" if out["status"] == "time_limit" else out["status"], seconds)
    log.info("solved %s: %s, %d solutions in %.3f s", inst.problem.name, out["status"],
             out["n_solutions"], seconds)
    return {"result": out}

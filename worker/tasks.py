"""The job functions rq runs, by dotted path: solve_job and estimate_job (one job each);
a batch's small items run in worker.chunk_tasks.solve_chunk (service/chunks.py)."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import orjson
from rq import get_current_job

from service.metrics import bucket
from service.store import Keys, exception_words, real_only
from solver_core.payload import InputError, parse_payload
from solver_core.settings import get_settings
from solver_core.solve import solve

log = logging.getLogger("trifocal.worker")
PROGRESS_PERIOD_S = 0.5  # a running job writes its progress at most this often

# Set by a worker that runs jobs in its own process (simple mode, worker/main.py) when
# rq asks it to stop the running job: the solve's progress callback raises StopJob at
# its next call (every 128 paths, or every estimation batch), so a stop needs no fork.
STOP = threading.Event()


class StopJob(BaseException):
    """The running job was asked to stop (a BaseException: no `except Exception` of the
    solver or of run_solve takes it for a solver error)."""


def _check_stop():
    if STOP.is_set():
        raise StopJob("stopped on request")


def _progress(job, stage, **extra):
    if job is not None:
        job.meta["progress"] = {"stage": stage, **extra}
        job.save_meta()


def encode_result(out: dict) -> dict[str, bytes]:
    """The result as JSON bytes, whole and with its real solutions only: what the API
    sends as it is (store.Keys.result). orjson: 0.3 ms for Example 5's 160 solutions,
    where json.dumps took 12 ms of every job (a non-finite float becomes null, which
    is valid JSON; json.dumps wrote NaN, which is not)."""
    return {"full": orjson.dumps(out), "real": orjson.dumps(real_only(out))}


def _record(job, outcome: str, seconds: float | None, encoded: dict | None = None,
            pipe=None):
    """Counters for /metrics, the result's bytes (encode_result: store.Keys.result), and
    keep the batch and dedup keys as long as the result; onto pipe."""
    s = get_settings()
    keys = Keys(s.key_prefix)
    if encoded is not None:
        pipe.delete(keys.result(job.id))
        pipe.hset(keys.result(job.id), mapping=encoded)
        pipe.expire(keys.result(job.id), s.result_ttl_s)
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


def finish(job, outcome: str, seconds: float | None, result: dict | None = None):
    """The job's end: its meta (final stage, error), the result's bytes and the counters
    (_record). A worker that takes them (worker/main.py's _EndInOneTransaction sets
    job.trifocal_end) writes them in the transaction that records the job's success, so
    the result, the meta and the finished status appear together, in one round trip;
    elsewhere (another worker class) they are written here, in one."""
    if job is None:
        return
    meta = job.serializer.dumps(job.meta)
    encoded = None if result is None else encode_result(result)

    def write(pipe):
        pipe.hset(job.key, "meta", meta)
        _record(job, outcome, seconds, encoded, pipe)

    end = getattr(job, "trifocal_end", None)
    if isinstance(end, list):
        end.append(write)
        return
    with job.connection.pipeline() as pipe:
        write(pipe)
        pipe.execute()


# The first stage of the jobs of this module, by function name (start_meta)
_START_STAGE = {"solve_job": "solving", "estimate_job": "estimating"}


def start_meta(job) -> bool:
    """Set the meta a job of this module starts with (no error, its first stage) on
    job.meta; True when it is one of them. A simple worker writes it in the transaction
    that starts the job (worker/main.py), and the job then needs no write of its own
    (_begin)."""
    try:
        module, _, name = (job.func_name or "").rpartition(".")
    except Exception:  # undecodable data: rq fails the job when it runs it
        return False
    stage = _START_STAGE.get(name) if module == __name__ else None
    if stage is None:
        return False
    job.meta.pop("error", None)
    job.meta["progress"] = {"stage": stage}
    return True


def _begin(job, stage: str):
    """A job's first step: no error, meta progress {"stage": stage}; written unless the
    worker wrote just that when it started the job (start_meta)."""
    if job is None:
        return
    if "error" in job.meta or job.meta.get("progress") != {"stage": stage}:
        job.meta.pop("error", None)
        _progress(job, stage)


def _failed(job, reason: str, outcome: str) -> dict:
    """End the job as failed with reason (meta["error"]) and no result, unretried."""
    if job is not None:
        job.meta["error"] = reason
        job.meta["progress"] = {"stage": "done"}
    finish(job, outcome, None)
    return {"result": None}


def _paths_progress(job):
    """solve()'s progress callback: meta["progress"] = stage "solving", the ladder's
    strategy, paths done of its total and an ETA from its rate so far; written at most
    every PROGRESS_PERIOD_S (and at each strategy's start)."""
    if job is None:
        return None
    state = {"strategy": None, "t0": 0.0, "last": 0.0}

    def progress(strategy, done, total):
        _check_stop()
        now = time.perf_counter()
        if strategy != state["strategy"]:
            state.update(strategy=strategy, t0=now, last=0.0)
        elif now - state["last"] < PROGRESS_PERIOD_S and done < total:
            return
        state["last"] = now
        rate = done / (now - state["t0"]) if done and now > state["t0"] else None
        eta = round((total - done) / rate, 1) if rate else None
        _progress(job, "solving", strategy=strategy, paths_done=int(done),
                  paths_total=int(total), eta_s=eta)

    return progress


@dataclass
class SolveOutcome:
    """One solve's end: the pinned solve JSON (None when it failed before a result), the
    reason it failed (None: it did not), the outcome counted in /metrics, seconds."""

    out: dict | None
    error: str | None
    outcome: str
    seconds: float | None


def run_solve(payload: dict, job_id: str = "-", progress=None) -> SolveOutcome:
    """Solve one validated payload, no Redis I/O: what solve_job and solve_chunk store.

    A solve that ends at its time limit, on input the API should have refused, or with
    an exception of the solver is a failure with its reason (not an exception: rq would
    retry it, and retries are for dead workers); the traceback goes to the worker log.
    The partial result of a time limit is kept.
    """
    t0 = time.perf_counter()
    try:
        inst = parse_payload(payload)
        # solve() refuses what this worker cannot do (an anchor set not stored here)
        res = solve(inst, threads=get_settings().threads, progress=progress)
    except InputError as e:
        return invalid_outcome(e)
    except Exception as e:
        # a bug, not a dead worker: rerunning the same solve would fail the same way
        log.exception("job %s: the solver raised", job_id)
        return SolveOutcome(None, f"internal error in the solver: {exception_words(e)}",
                            "error", None)
    return solve_outcome(res.to_json(), time.perf_counter() - t0, inst.time_limit_s)


def invalid_outcome(e: InputError) -> SolveOutcome:
    """The failure of input the API should have refused."""
    return SolveOutcome(None, f"invalid input: {e}", "invalid", None)


def solve_outcome(out: dict, seconds: float, time_limit_s: float) -> SolveOutcome:
    """A finished solve's outcome: its pinned JSON, failed with the reason when it ended
    at its time limit (solving or certifying; the partial result is kept)."""
    error = None
    skipped = (out["stats"].get("certificates") or {}).get("skipped")
    if out["status"] == "time_limit" and skipped:
        error = (f"time limit: certification stopped at the time limit of "
                 f"{time_limit_s:g} s ({skipped} of {out['n_solutions']} solutions "
                 "not certified)")
    elif out["status"] == "time_limit":
        error = (f"time limit: the solve stopped after its time limit of "
                 f"{time_limit_s:g} s ({out['n_solutions']} of "
                 f"{out['degree']} solutions found)")
    return SolveOutcome(out, error, out["status"], seconds)


def solve_job(payload: dict) -> dict:
    """Solve one validated payload (run_solve). In a job, the pinned solve JSON is stored
    as bytes (store.Keys.result) and {"stored": true} returned; called directly, it
    returns {"result": pinned solve JSON}. A failure ends the job with its reason in
    meta["error"]."""
    job = get_current_job()
    # (the worker counted this attempt when it started the job: worker/main.py)
    _begin(job, "solving")
    r = run_solve(payload, job.id if job is not None else "-", _paths_progress(job))
    if r.out is None:
        return _failed(job, r.error, r.outcome)
    if job is not None:
        if r.error:
            job.meta["error"] = r.error
        job.meta["progress"] = {"stage": "done", "paths": r.out["stats"].get("paths")}
    finish(job, r.outcome, r.seconds, r.out)
    log.info("solved %s: %s, %d solutions in %.3f s", r.out["problem"], r.out["status"],
             r.out["n_solutions"], r.seconds)
    # outside a job (a direct call) the result is returned; in one, it is stored as bytes
    # above, and rq's serializer gets only a marker
    return {"result": r.out} if job is None else {"stored": True}


def estimate_job(payload: dict) -> dict:
    """Run one validated estimation request (solver_core.estimation), as solve_job: the
    result's JSON stored as bytes, {"stored": true} returned in a job; progress in
    meta["progress"] (samples drawn of those needed, the best model's inliers) at most
    every PROGRESS_PERIOD_S; failures with their reason, unretried."""
    from solver_core.estimation import estimate_request
    from solver_core.estimation_input import parse_estimation

    job = get_current_job()
    _begin(job, "estimating")
    t0 = time.perf_counter()
    last = [0.0]

    def progress(done, needed, inliers):
        _check_stop()
        now = time.perf_counter()
        if job is not None and now - last[0] >= PROGRESS_PERIOD_S:
            last[0] = now
            _progress(job, "estimating", samples=int(done), samples_needed=int(needed),
                      inliers=int(inliers))

    try:
        inp = parse_estimation(payload)
        res = estimate_request(inp, progress=progress)
    except InputError as e:
        return _failed(job, f"invalid input: {e}", "invalid")
    except Exception as e:
        log.exception("job %s: the estimator raised", job.id if job is not None else "-")
        return _failed(job, f"internal error in the estimator: {exception_words(e)}", "error")
    out = res.to_dict()
    seconds = time.perf_counter() - t0
    if job is not None:
        job.meta["progress"] = {"stage": "done", "samples": out["iterations"]}
    finish(job, "estimation_" + out["status"], seconds, out)
    log.info("estimated: %s (%s), %d samples in %.3f s", out["status"], out["stopped"],
             out["iterations"], seconds)
    return {"result": out} if job is None else {"stored": True}

"""Prometheus text of the queue, the workers and the solves (workers write the counts)."""

from __future__ import annotations

from rq.registry import (
    CanceledJobRegistry,
    FailedJobRegistry,
    FinishedJobRegistry,
    StartedJobRegistry,
)

# Upper bounds (s) of the solve-time histogram buckets; worker/tasks.py fills them
# (keys: store.Keys.outcomes and store.Keys.solve_seconds).
SOLVE_BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0)


def bucket(seconds: float) -> str:
    """The histogram field a solve time is counted in."""
    return next((f"{b:g}" for b in SOLVE_BUCKETS if seconds <= b), "inf")


def render(store) -> str:
    r, q, keys = store.redis, store.queue, store.keys
    kw = {"queue": q}
    by_status = {
        "queued": q.count,
        "running": StartedJobRegistry(**kw).count,
        "finished": FinishedJobRegistry(**kw).count,
        "failed": FailedJobRegistry(**kw).count,
        "cancelled": CanceledJobRegistry(**kw).count,
    }
    lines = ["# HELP trifocal_jobs Jobs held in Redis, by rq status.",
             "# TYPE trifocal_jobs gauge"]
    lines += [f'trifocal_jobs{{status="{s}"}} {n}' for s, n in by_status.items()]
    lines += ["# HELP trifocal_queue_length Jobs waiting for a worker.",
              "# TYPE trifocal_queue_length gauge", f"trifocal_queue_length {q.count}",
              "# HELP trifocal_workers Workers listening on the queue with a live heartbeat.",
              "# TYPE trifocal_workers gauge",
              f"trifocal_workers {store.live_workers()[0]}"]
    out = {k.decode(): int(v) for k, v in r.hgetall(keys.outcomes).items()}
    lines += ["# HELP trifocal_jobs_completed_total Jobs a worker ended, by outcome.",
              "# TYPE trifocal_jobs_completed_total counter"]
    lines += [f'trifocal_jobs_completed_total{{outcome="{k}"}} {v}'
              for k, v in sorted(out.items())]
    h = {k.decode(): v.decode() for k, v in r.hgetall(keys.solve_seconds).items()}
    lines += ["# HELP trifocal_solve_seconds Solver wall time per job.",
              "# TYPE trifocal_solve_seconds histogram"]
    cum = 0
    for b in SOLVE_BUCKETS:
        cum += int(h.get(f"{b:g}", 0))
        lines.append(f'trifocal_solve_seconds_bucket{{le="{b:g}"}} {cum}')
    cum += int(h.get("inf", 0))
    lines.append(f'trifocal_solve_seconds_bucket{{le="+Inf"}} {cum}')
    lines.append(f"trifocal_solve_seconds_sum {float(h.get('sum', 0.0)):.6f}")
    lines.append(f"trifocal_solve_seconds_count {cum}")
    return "\n".join(lines) + "\n"

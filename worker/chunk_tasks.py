"""A chunk job: a batch's small items (service/chunks.py), run in windows."""

from __future__ import annotations

import logging
import time
import zlib
from dataclasses import dataclass

import numpy as np
import orjson
from rq import get_current_job

from service.metrics import bucket
from service.store import Keys
from solver_core.payload import InputError
from solver_core.settings import get_settings

from .tasks import SolveOutcome, encode_result, invalid_outcome, run_solve, solve_outcome

log = logging.getLogger("trifocal.worker")

# a chunk's window: items marked started together and stored together (one pipeline
# each), about this many seconds of solving, at most WINDOW_MAX items
WINDOW_S = 0.25
WINDOW_MAX = 256


def solve_chunk(item_ids: list[str]) -> dict:
    """Run a chunk job's batch items (service/chunks.py) in windows: one pipeline marks a
    window's items started (START: items already finished or cancelled are skipped, so
    a retried chunk resumes), the window is solved (run_window: what solve_job would
    store for each, the anchor method's items in one kernel call), one pipeline stores
    their results and ends them (END). Returns counts."""
    from rq.utils import now, utcformat

    from service.chunks import END, PRIOR_SECONDS, START

    job = get_current_job()
    conn = job.connection
    s = get_settings()
    keys = Keys(s.key_prefix)
    start, end = conn.register_script(START), conn.register_script(END)
    worker = job.worker_name or ""
    ran = skipped = 0
    per_item = PRIOR_SECONDS["anchor"]  # seconds, the running mean that sizes windows
    pos = 0
    while pos < len(item_ids):
        size = max(1, min(WINDOW_MAX, int(WINDOW_S / max(per_item, 1e-6))))
        ids = item_ids[pos:pos + size]
        pos += len(ids)
        items = fetch_items(conn, ids)
        with conn.pipeline(transaction=False) as pipe:
            for it in items:
                meta = {**it.meta, "progress": {"stage": "solving"}}
                start(keys=[it.key, keys.attempts(it.id)],
                      args=[utcformat(now()), worker, s.result_ttl_s,
                            orjson.dumps(meta)], client=pipe)
            started = pipe.execute()
        todo = [it for it, ok in zip(items, started) if ok]
        skipped += len(items) - len(todo)
        t0 = time.perf_counter()
        done = list(zip(todo, run_window([it.payload for it in todo],
                                         [it.id for it in todo])))
        if done:
            per_item = 0.5 * per_item + 0.5 * (time.perf_counter() - t0) / len(done)
        _store_items(conn, keys, s, end, done)
        ran += len(done)
    log.info("chunk %s: %d items solved, %d skipped (ended or cancelled)", job.id, ran,
             skipped)
    return {"stored": True, "items": ran, "skipped": skipped}


@dataclass(frozen=True)
class ChunkItem:
    """What a chunk needs of an item's job hash: its id, key, meta and payload."""

    id: str
    key: str
    meta: dict
    payload: dict


def fetch_items(conn, ids: list[str]) -> list[ChunkItem]:
    """The items that still exist, in one round trip: two fields of each job hash
    instead of rq's Job.fetch_many (a Job object per item, its whole hash read; 0.1 ms
    an item, measured alone on an earlier machine). The payload is the first argument
    of the job's data (rq's compressed serializer tuple: function, instance, args,
    kwargs; JSON, as rq's JSONSerializer and service.chunks write it)."""
    from rq.job import Job

    with conn.pipeline(transaction=False) as pipe:
        for i in ids:
            pipe.hmget(Job.key_for(i), "data", "meta")
        rows = pipe.execute()
    out = []
    for i, (data, meta) in zip(ids, rows):
        if data is None:
            continue  # expired or deleted: as Job.fetch_many's None
        try:  # compressed, as rq writes it (rq's restore also takes it uncompressed)
            data = zlib.decompress(data)
        except zlib.error:
            pass
        _, _, args, _ = orjson.loads(data)
        out.append(ChunkItem(i, Job.key_for(i), orjson.loads(meta) if meta else {},
                             args[0]))
    return out


def run_window(payloads: list[dict], ids: list[str]) -> list[SolveOutcome]:
    """run_solve of each payload, the anchor method's together (solve_many: one kernel
    call for a problem's items, ~0.8 ms an item instead of ~2.5 alone), their outcomes
    as run_solve's (solve_outcome); the rest, and every item of a window whose batched
    solve raised, one by one by run_solve (which logs the traceback and fails only the
    item that raised). An anchor item's seconds are its share of the batched call."""
    from solver_core.solve import solve_many

    out: list = [None] * len(payloads)
    batch = [i for i, p in enumerate(payloads)
             if isinstance(p.get("options"), dict) and p["options"].get("method") == "anchor"]
    if len(batch) > 1:
        t0 = time.perf_counter()
        try:
            results = solve_many([payloads[i] for i in batch],
                                 threads=get_settings().threads)
            jsons = [r if isinstance(r, InputError) else r.to_json() for r in results]
        except Exception:  # each item again alone: run_solve says which one raised
            log.warning("a batched anchor solve raised; solving its %d items one by one",
                        len(batch), exc_info=True)
            jsons = None
        if jsons is not None:
            seconds = (time.perf_counter() - t0) / len(batch)
            default = get_settings().time_limit_s
            for i, j in zip(batch, jsons):
                limit = payloads[i]["options"].get("time_limit_s") or default
                out[i] = (invalid_outcome(j) if isinstance(j, InputError)
                          else solve_outcome(j, seconds, limit))
    return [o if o is not None else run_solve(p, jid)
            for o, p, jid in zip(out, payloads, ids)]


def _store_items(conn, keys, s, end, done):
    """One pipeline: each item's result and end (END), the window's outcome counts and
    solve-time histogram, the measured seconds per problem and method (item_seconds),
    and the item's batch and dedup keys kept as long as its result. The measured seconds
    are the window's median per item_seconds field (meta "estimate")."""
    from rq.utils import now, utcformat

    if not done:
        return
    ended = utcformat(now())
    outcomes, buckets, total = {}, {}, 0.0
    seconds_of = {}
    ttl = s.result_ttl_s
    with conn.pipeline(transaction=False) as pipe:
        for it, r in done:
            meta = dict(it.meta)
            meta.pop("error", None)
            if r.error:
                meta["error"] = r.error
            paths = r.out["stats"].get("paths") if r.out is not None else None
            meta["progress"] = {"stage": "done", "paths": paths}
            enc = encode_result(r.out) if r.out is not None else {"full": b"", "real": b""}
            end(keys=[it.key, keys.result(it.id)],
                args=[ended, orjson.dumps(meta), enc["full"],
                      enc["real"], ttl], client=pipe)
            outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
            if r.seconds is not None:
                buckets[bucket(r.seconds)] = buckets.get(bucket(r.seconds), 0) + 1
                total += r.seconds
                if meta.get("estimate"):
                    seconds_of.setdefault(meta["estimate"], []).append(r.seconds)
            if meta.get("dedup"):
                pipe.expire(keys.dedup(meta["scope"], meta["dedup"]), ttl)
        for o, n in outcomes.items():
            pipe.hincrby(keys.outcomes, o, n)
        for b, n in buckets.items():
            pipe.hincrby(keys.solve_seconds, b, n)
        if total:
            pipe.hincrbyfloat(keys.solve_seconds, "sum", total)
        for k, xs in seconds_of.items():
            pipe.hset(keys.item_seconds, k, repr(float(np.median(xs))))
        batches = {it.meta.get("batch") for it, _ in done} - {None}
        for b in batches:
            pipe.expire(keys.batch(b), ttl)
            pipe.expire(keys.batch_jobs(b), ttl)
        pipe.execute()

"""Batches of small instances as chunk jobs: one queue round trip per chunk, not per item.

A batch item whose solve is expected to take under half of Settings.batch_chunk_s (the
anchor method: milliseconds) is not enqueued on its own. It still gets its rq job hash
(its id, payload, meta, dedup key, status and result: every endpoint reads it as any
job), but only a chunk job, `worker.chunk_tasks.solve_chunk(item_ids)`, is pushed onto the
queue. The worker runs the chunk's items in windows, with one pipeline per window to
mark them started and one to store their results.

Every transition of an item is a compare-and-set in Redis (the scripts below), so a
cancellation and a worker never both win:
  queued  → started   START  (also started → started: a retried chunk resumes its
                              unfinished items; finished ones are skipped)
  started → finished  END    (a failure is finished with meta.error, as a solo job's)
  queued  → canceled  CANCEL (a running item finishes: chunked items are small solves)

The chunk job is an ordinary rq job: retried when its worker dies (rq's maintenance, or
`trifocal serve` at once), timed out, counted. When it ends without having run an item
(no retries left, or gone), that item reads as failed with the chunk's reason
(Store: chunk_outcome), so an accepted item is never lost.
"""

from __future__ import annotations

import math

import orjson
from rq import Queue, Retry
from rq.job import Job, JobStatus

from .config import Settings

CHUNK_TASK = "worker.chunk_tasks.solve_chunk"
# the scope of chunk jobs: no caller's scope (store.scope_of: "public" or 16 hex digits)
CHUNK_SCOPE = "-chunk-"
MAX_CHUNK_ITEMS = 1000
# expected seconds of one solve before any was measured (service/store item_seconds)
PRIOR_SECONDS = {"anchor": 0.005, "elimination": 0.03, "optimal": 0.5, "witness": 5.0}
# a chunk holds at most this share of a batch's chunked items, so that every worker
# gets some of a batch (2 workers: 4 chunks at least)
MIN_CHUNKS = 4

START = """
local s = redis.call('HGET', KEYS[1], 'status')
if s == 'queued' or s == 'started' then
  redis.call('HSET', KEYS[1], 'status', 'started', 'started_at', ARGV[1],
             'worker_name', ARGV[2], 'meta', ARGV[4])
  redis.call('INCR', KEYS[2])
  redis.call('EXPIRE', KEYS[2], ARGV[3])
  return 1
end
return 0
"""

END = """
if redis.call('HGET', KEYS[1], 'status') ~= 'started' then
  return 0
end
redis.call('HSET', KEYS[1], 'status', 'finished', 'ended_at', ARGV[1], 'meta', ARGV[2])
redis.call('EXPIRE', KEYS[1], ARGV[5])
redis.call('DEL', KEYS[2])
if ARGV[3] ~= '' then
  redis.call('HSET', KEYS[2], 'full', ARGV[3], 'real', ARGV[4])
  redis.call('EXPIRE', KEYS[2], ARGV[5])
end
return 1
"""

# Items' job hashes (save_items): KEYS the hashes; ARGV[1] the TTL, ARGV[2] the count
# of shared fields, then those (field, value) pairs, then each item's data and meta.
SAVE_ITEMS = """
local n = tonumber(ARGV[2])
local base = {}
for i = 1, 2 * n do base[i] = ARGV[2 + i] end
local off = 2 + 2 * n
for k = 1, #KEYS do
  redis.call('HSET', KEYS[k], 'data', ARGV[off + 2 * k - 1], 'meta', ARGV[off + 2 * k],
             unpack(base))
  redis.call('EXPIRE', KEYS[k], ARGV[1])
end
return #KEYS
"""

CANCEL = """
if redis.call('HGET', KEYS[1], 'status') ~= 'queued' then
  return 0
end
redis.call('HSET', KEYS[1], 'status', 'canceled', 'ended_at', ARGV[1], 'meta', ARGV[2])
redis.call('EXPIRE', KEYS[1], ARGV[3])
return 1
"""


def method_of(instance) -> str:
    """The method that will run (auto resolved as the solver resolves it)."""
    from solver_core.problems import auto_method

    m = getattr(instance, "method", "auto")
    return auto_method(instance.problem) if m == "auto" else m


def estimate_key(instance) -> str:
    """The item_seconds field of an instance: "problem:method"."""
    return f"{instance.problem.name}:{method_of(instance)}"


def expected_seconds(redis, keys, instances) -> list[float]:
    """Expected solve seconds per instance: the latest measured median of its problem
    and method (Keys.item_seconds, written by the workers), else PRIOR_SECONDS."""
    fields = [estimate_key(i) for i in instances]
    unique = list(dict.fromkeys(fields))
    got = dict(zip(unique, redis.hmget(keys.item_seconds, unique))) if unique else {}
    out = []
    for f, inst in zip(fields, instances):
        v = got.get(f)
        try:
            out.append(float(v) if v is not None else PRIOR_SECONDS.get(method_of(inst), 5.0))
        except ValueError:
            out.append(PRIOR_SECONDS.get(method_of(inst), 5.0))
    return out


def plan(seconds: list[float], settings: Settings) -> tuple[list[int], list[list[int]]]:
    """(indices run as jobs of their own, chunks of indices), from each item's expected
    seconds. Items expected under batch_chunk_s / 2 are grouped, in input order: by
    settings.batch_chunk_items when it is > 0 (1: no chunks), else until a chunk's
    expected seconds reach batch_chunk_s, no chunk holding more than 1 / MIN_CHUNKS of
    them (nor MAX_CHUNK_ITEMS). A chunk of one is a job of its own."""
    n = len(seconds)
    fixed = settings.batch_chunk_items
    if fixed == 1:
        return list(range(n)), []
    target = settings.batch_chunk_s
    small = [i for i in range(n) if seconds[i] < target / 2]
    solo = sorted(set(range(n)) - set(small))
    cap = fixed or max(1, min(MAX_CHUNK_ITEMS, math.ceil(len(small) / MIN_CHUNKS)))
    chunks, cur, acc = [], [], 0.0
    for i in small:
        cur.append(i)
        acc += seconds[i]
        if len(cur) >= cap or (not fixed and acc >= target):
            chunks.append(cur)
            cur, acc = [], 0.0
    if cur:
        chunks.append(cur)
    solo += [c[0] for c in chunks if len(c) == 1]
    return sorted(solo), [c for c in chunks if len(c) > 1]


def chunk_data(queue: Queue, chunk_id: str, item_ids: list[str], time_limits: list[float],
               batch_id: str, settings: Settings, timeout_margin_s: int):
    """rq's data for a chunk job: its items' ids; its timeout is the sum of the items'
    time limits plus the margin (each solve enforces its own limit first)."""
    retry = Retry(max=settings.retries) if settings.retries else None
    return Queue.prepare_data(
        CHUNK_TASK, args=(item_ids,), timeout=int(sum(time_limits)) + timeout_margin_s,
        result_ttl=settings.result_ttl_s, failure_ttl=settings.result_ttl_s, ttl=None,
        job_id=chunk_id, retry=retry, description=f"chunk of {len(item_ids)} batch items",
        meta={"scope": CHUNK_SCOPE, "kind": "chunk", "batch": batch_id,
              "items": len(item_ids)})


def save_items(queue: Queue, datas, pipeline, ttl_s: int) -> int:
    """The items' job hashes, status queued, not pushed onto the queue (their chunk is).
    rq expires a job's hash when it ends; an item's ends by END or CANCEL, which expire
    it after ttl_s, and it gets that expiry now too, so that the hash of an item whose
    chunk failed (it never ends) does not stay in Redis for ever. Returns the count."""
    # one SAVE_ITEMS call per run of items sharing a template (one per chunk, as a
    # rule): under cProfile, 2500 items, redis-py's packing of an HSET of ~20 fields per
    # item took 0.87 s, building the fields 0.44 s
    runs: list[tuple[dict, list]] = []
    for d, (base, data, meta) in zip(datas, _item_fields(queue, datas)):
        if not runs or runs[-1][0] is not base:
            runs.append((base, []))
        runs[-1][1].append((Job.key_for(d.job_id), data, meta))
    for base, items in runs:
        args = [ttl_s, len(base)]
        for k, v in base.items():
            args += [k, v]
        for _, data, meta in items:
            args += [data, meta]
        pipeline.eval(SAVE_ITEMS, len(items), *[key for key, _, _ in items], *args)
    return len(datas)


def item_hashes(queue: Queue, datas) -> list[dict]:
    """Each item's job hash, field for field what rq's Job.to_dict writes for
    queue.create_job(..., status=queued), `data` and `meta` as the same JSON values
    (tests/svc/test_chunks.py holds them equal): what save_items writes."""
    return [{**base, "data": data, "meta": meta}
            for base, data, meta in _item_fields(queue, datas)]


def _item_fields(queue: Queue, datas) -> list[tuple[dict, bytes, bytes]]:
    """(shared fields, data, meta) of each item: the shared fields come from one rq Job
    per distinct (function, timeout, TTLs, description, retry), the same dict object for
    every item of that shape, so only the payload (`data`) and `meta` are built per item
    (under cProfile, 2500 items: rq's create_job took 0.26 ms an item, 0.19 ms of it
    its serializer's runtime Protocol check)."""
    templates: dict[tuple, dict] = {}
    out = []
    for d in datas:
        shape = (d.func, d.timeout, d.result_ttl, d.ttl, d.failure_ttl, d.description,
                 None if d.retry is None else (d.retry.max, tuple(d.retry.intervals)))
        base = templates.get(shape)
        if base is None:
            job = queue.create_job(
                d.func, args=(), kwargs=None, timeout=d.timeout, result_ttl=d.result_ttl,
                ttl=d.ttl, failure_ttl=d.failure_ttl, description=d.description,
                job_id=d.job_id, meta={}, status=JobStatus.QUEUED, retry=d.retry)
            base = templates[shape] = {k: v for k, v in job.to_dict().items()
                                       if k not in ("data", "meta")}
        # Job.data: the serializer's (function name, instance, args, kwargs); orjson:
        # the same JSON values as rq's json.dumps, a few times faster. Not compressed, as
        # rq would: rq's restore and fetch_items take it as is (a JSON array is never a
        # zlib stream), and zlib.compress took 14 µs of the API's ~170 µs an item, to
        # save ~420 of 912 bytes (a 3PPP+1PPL item)
        data = orjson.dumps((d.func, None, tuple(d.args or ()), dict(d.kwargs or {})))
        out.append((base, data, orjson.dumps(d.meta or {})))
    return out

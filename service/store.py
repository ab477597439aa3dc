"""Jobs and batches on Redis: rq jobs (JSON-serialised) plus the service's own keys.

rq's job hash is the record of a job (status, timestamps, retries, meta, result); the
service adds, under its key prefix (Keys names every one of them):
  {p}:dedup:{scope}:{key} → job id    identical submissions share one job
  {p}:batch:{id}          → hash       created_at, size, scope
  {p}:batch:{id}:jobs     → list       job ids in input order
  {p}:attempts:{id}       → int        times a worker started the job (worker/main.py;
                                       not in rq's meta, which a retry overwrites)
  {p}:result:{id}         → hash       the solve result as the worker encoded it: "full"
                                       and "real" (real solutions only), JSON bytes sent
                                       as they are (worker/tasks.py; rq's return value is
                                       only a marker, so no serializer parses them)
  {p}:metrics:outcomes    → hash       jobs ended per outcome (worker/tasks.py)
  {p}:metrics:solve_seconds → hash     the solve-time histogram (worker/tasks.py)
  {p}:metrics:item_seconds → hash      mean solve seconds per "problem:method" of the
                                       chunked batch items (service/chunks.py)

Waits (Store.wait, Store.wait_view) run on redis.asyncio, so a waiting request holds no
thread; everything else is rq's, on the synchronous client. A single submission
(Store.asubmit_one) claims its dedup key and queues its job in one transaction.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import os
import re
import secrets
import signal
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone

import redis.asyncio as aioredis
from redis import Redis
from rq import Queue, Retry
from rq.command import send_stop_job_command
from rq.exceptions import InvalidJobOperation, NoSuchJobError
from rq.job import Job, JobStatus
from rq.results import Result
from rq.serializers import JSONSerializer
from rq.utils import utcformat
from rq.worker_registration import get_keys as worker_keys

from . import chunks
from .config import SOLVE_TASK, Settings

# rq keeps running a job this long past its solver time limit before killing the horse:
# the solver's own deadline ends it first; this only catches a hung process.
JOB_TIMEOUT_MARGIN_S = 120

_ID = re.compile(r"^[0-9a-f]{32}$")

_CANCELLED = {JobStatus.STOPPED, JobStatus.CANCELED}
ENDED = ("finished", "failed", "cancelled")

_CLIENT = {"socket_timeout": 10, "socket_connect_timeout": 5, "health_check_interval": 30}


def redis_from_url(url: str) -> Redis:
    return Redis.from_url(url, **_CLIENT)


def async_redis_from_url(url: str) -> aioredis.Redis:
    """The client of the waits; it connects on first use, in the event loop it runs in."""
    return aioredis.Redis.from_url(url, **_CLIENT)


@dataclass(frozen=True)
class Keys:
    """Every Redis key of the service (rq's own keys are rq's): the layout above."""

    prefix: str

    def dedup(self, scope: str, key: str) -> str:
        return f"{self.prefix}:dedup:{scope}:{key}"

    def batch(self, batch_id: str) -> str:
        return f"{self.prefix}:batch:{batch_id}"

    def batch_jobs(self, batch_id: str) -> str:
        return f"{self.prefix}:batch:{batch_id}:jobs"

    def attempts(self, job_id: str) -> str:
        return f"{self.prefix}:attempts:{job_id}"

    def result(self, job_id: str) -> str:
        return f"{self.prefix}:result:{job_id}"

    @property
    def outcomes(self) -> str:
        return f"{self.prefix}:metrics:outcomes"

    @property
    def solve_seconds(self) -> str:
        return f"{self.prefix}:metrics:solve_seconds"

    @property
    def item_seconds(self) -> str:
        return f"{self.prefix}:metrics:item_seconds"


def heartbeat_period_s(settings: Settings) -> int:
    """The longest a live worker goes between heartbeats: an idle one beats before each
    blocking dequeue (maintenance interval + 1 s apart, worker/main.py's worker_ttl), a
    busy one every monitoring interval."""
    return max(settings.worker_maintenance_interval_s + 1,
               settings.worker_monitoring_interval_s)


# A worker whose last heartbeat is older than its period plus this is counted dead
# (rq keeps a killed worker's key for its TTL, worker_ttl + 60 s: 91 s by default).
HEARTBEAT_GRACE_S = 5
# batch_counts: final item states kept this long per batch, for this many batches
ENDED_CACHE_S = 30.0
ENDED_CACHE_BATCHES = 256
_FINAL = ("finished", "failed", "cancelled")


def new_id() -> str:
    """128 random bits: job and batch ids are unguessable."""
    return secrets.token_hex(16)


def valid_id(s: str) -> bool:
    return bool(_ID.match(s))


def _iso(dt: datetime | None) -> str | None:
    if dt is None:
        return None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.astimezone(timezone.utc).isoformat().replace("+00:00", "Z")


def scope_of(api_key: str | None) -> str:
    """The namespace of a caller's jobs: a hash of its API key ("public" without auth)."""
    if not api_key:
        return "public"
    return hashlib.sha256(api_key.encode()).hexdigest()[:16]


def dedup_key(instance) -> str:
    """Identity of a solve: the normalised data and options (solver_core.payload's hash,
    which covers method, real_only and time limit) plus an explicit seed."""
    seed = "derived" if instance.seed_derived else str(instance.seed)
    return hashlib.sha256(f"{instance.data_hash()}:{seed}".encode()).hexdigest()[:32]


# Compare-and-set of dedup keys, many in one call (a batch's new items): claim each for
# its new job unless a concurrent identical submission already replaced what we read.
# KEYS the dedup keys; ARGV[1] the TTL, then per key the id expected to hold it ('':
# none) and the new job's id. Returns the id that holds each key afterwards.
_CLAIM_MANY = """
local out = {}
for k = 1, #KEYS do
  local want, new = ARGV[2 * k], ARGV[2 * k + 1]
  local cur = redis.call('GET', KEYS[k])
  if (cur == false and want == '') or cur == want then
    redis.call('SET', KEYS[k], new, 'EX', ARGV[1])
    out[k] = new
  else
    out[k] = cur
  end
end
return out
"""
CLAIMS_PER_CALL = 1000  # keys per _CLAIM_MANY call: Redis blocks while a script runs


# Claim a dedup key and queue the job that then holds it, in one step: the last command
# of the transaction that writes the job's hash (Store.asubmit_one, _PushClaims). KEYS:
# the dedup key, the queue, the job's hash; ARGV: the id expected to hold the key ('':
# none), the job's id, the key's TTL, the queue's limit, RPUSH or LPUSH. The key is
# claimed as _CLAIM_MANY does and the id pushed, unless the queue is full or another job
# holds the key: then the job's hash just written is deleted. Returns {'claimed', id},
# {'held', the holder's id ('' : none now)} or {'full'}.
_CLAIM_PUSH = """
local cur = redis.call('GET', KEYS[1])
if (cur == false and ARGV[1] == '') or cur == ARGV[1] then
  if redis.call('LLEN', KEYS[2]) + 1 > tonumber(ARGV[4]) then
    redis.call('DEL', KEYS[3])
    return {'full'}
  end
  redis.call('SET', KEYS[1], ARGV[2], 'EX', ARGV[3])
  redis.call(ARGV[5], KEYS[2], ARGV[2])
  return {'claimed', ARGV[2]}
end
redis.call('DEL', KEYS[3])
return {'held', cur or ''}
"""


class _PushClaims:
    """A transaction pipeline on which rq's enqueue runs as it is, except that its push
    of the job id (the last command rq sends for a job) is _CLAIM_PUSH: the job is
    queued only when its dedup key is claimed for it. EVAL, not EVALSHA: a pipeline
    checks its scripts with SCRIPT EXISTS first (one more round trip), and a Redis
    restarted since would answer NOSCRIPT inside the transaction."""

    def __init__(self, pipe, dedup_key: str, expected: str, ttl: int, max_queue: int):
        self._pipe = pipe
        self._claim = (dedup_key, expected, ttl, max_queue)
        self.pushed = False

    def __getattr__(self, name):
        return getattr(self._pipe, name)

    def rpush(self, queue_key, job_id):
        return self._push("RPUSH", queue_key, job_id)

    def lpush(self, queue_key, job_id):
        return self._push("LPUSH", queue_key, job_id)

    def _push(self, command, queue_key, job_id):
        if self.pushed:
            raise RuntimeError("one job per claim")
        self.pushed = True
        dedup_key, expected, ttl, max_queue = self._claim
        return self._pipe.eval(_CLAIM_PUSH, 3, dedup_key, queue_key, Job.key_for(job_id),
                               expected, job_id, ttl, max_queue, command)


@dataclass(frozen=True)
class _Held:
    """The claim found the dedup key held by this job id ("" when gone)."""

    holder: str


class QueueFull(Exception):
    """More than Settings.max_queue jobs are waiting."""


@dataclass
class JobView:
    """What the API reports of a job."""

    id: str
    status: str
    meta: dict
    created_at: str | None
    started_at: str | None
    ended_at: str | None
    retries_left: int | None
    error: str | None
    job: Job
    attempts: int = 0

    def public(self, result=None, deduplicated=False) -> dict:
        m = self.meta
        return {
            "id": self.id, "status": self.status, "problem": m.get("problem", ""),
            "input_problem": m.get("input_problem", ""), "created_at": self.created_at,
            "started_at": self.started_at, "ended_at": self.ended_at,
            "attempts": self.attempts, "retries_left": self.retries_left,
            "progress": m.get("progress"), "deduplicated": deduplicated,
            "batch_id": m.get("batch"), "error": self.error, "result": result,
        }


# An absolute file path (two or more components): what a failure message must not show.
_PATH = re.compile(r"(?:[A-Za-z]:)?(?:[/\\][\w.+@~-]+){2,}[/\\]?")
_MAX_MESSAGE = 300


def scrub_paths(text: str) -> str:
    return _PATH.sub("<path>", text)


def exception_words(exc_or_name, message: str | None = None) -> str:
    """"Type: message" of an exception (or of its name and message), paths left out and
    the message cut at 300 characters: what a failed job tells its user (the
    traceback stays in the worker log)."""
    if isinstance(exc_or_name, BaseException):
        name, message = type(exc_or_name).__name__, str(exc_or_name)
    else:
        name = str(exc_or_name).rsplit(".", 1)[-1]
    msg = " ".join(scrub_paths(message or "").split())
    if len(msg) > _MAX_MESSAGE:
        msg = msg[:_MAX_MESSAGE - 3] + "..."
    return f"{name}: {msg}" if msg else name


def _last_exception(exc_info: str) -> str:
    """The exception of a formatted traceback (its last unindented line and what
    follows), in exception_words."""
    lines = exc_info.rstrip().splitlines()
    for i in range(len(lines) - 1, -1, -1):
        if lines[i] and not lines[i][0].isspace():
            name, _, msg = lines[i].partition(":")
            rest = " ".join(x.strip() for x in lines[i + 1:])
            return exception_words(name.strip(), f"{msg.strip()} {rest}".strip())
    return "unknown error"


def _death(exc_info: str) -> str | None:
    """How the worker died, from rq's record of it; None when it did not."""
    m = re.search(r"waitpid returned (\d+)", exc_info)
    if m:
        status = int(m.group(1))
        if os.WIFSIGNALED(status):
            sig = os.WTERMSIG(status)
            try:
                name = signal.Signals(sig).name
            except ValueError:
                name = f"signal {sig}"
            hint = ": kill -9, or the system ran out of memory" if sig == signal.SIGKILL else ""
            return f"its process was killed by signal {sig} ({name}{hint})"
        return (f"its process exited with status {os.WEXITSTATUS(status)}; the worker log "
                "has the traceback")
    if "AbandonedJobError" in exc_info:
        return ("its worker stopped sending heartbeats: it was killed, or lost its Redis "
                "connection")
    return None


def _failure_reason(job: Job, attempts: int) -> str:
    """Why rq failed a job, in words a user can act on: how the worker died, or the
    exception's type and message; never a traceback or a path (they stay in the worker
    log)."""
    exc = job.exc_info or ""
    if "JobTimeoutException" in exc:
        return ("time limit: the worker killed the job after its time limit (plus a "
                f"{JOB_TIMEOUT_MARGIN_S} s margin)")
    died = _death(exc)
    if died is not None:
        tries = "attempt" if attempts == 1 else "attempts"
        return (f"the worker died while solving: {died} ({attempts} {tries}, no retries "
                "left)")
    if not exc.strip():
        return "failed without a recorded reason; see the worker log"
    return f"internal error: {_last_exception(exc)}; the worker log has the traceback"


def mark_cancelled(job: Job, pipeline=None):
    """Record a cancelled job's end: ended_at now and the final stage "cancelled"
    (rq sets neither when it cancels or stops a job)."""
    job.ended_at = datetime.now(timezone.utc)
    job.meta["progress"] = {"stage": "cancelled"}
    conn = pipeline if pipeline is not None else job.connection
    conn.hset(job.key, mapping={"ended_at": utcformat(job.ended_at),
                                "meta": job.serializer.dumps(job.meta)})


def real_only(result: dict) -> dict:
    """The result with its complex solutions left out (counts kept); an estimation's
    result (no solutions) as it is."""
    if "solutions" not in result:
        return result
    return {**result, "solutions": [s for s in result["solutions"] if s["real"]]}


def _rq_result(view: JobView, real: bool) -> bytes | None:
    """A result kept in rq's return value: jobs that finished before results were
    stored as bytes (a restart keeps them), and an ended job whose worker wrote none."""
    rv = view.job.return_value(refresh=True)
    res = rv.get("result") if isinstance(rv, dict) else None
    if res is None:
        return None
    if real:
        res = real_only(res)
    return json.dumps(res, separators=(",", ":")).encode()


def _api_status(s: JobStatus | None, meta: dict) -> str:
    """The API status of an rq status (a finished solve can carry a failure)."""
    if s == JobStatus.STARTED:
        return "running"
    if s == JobStatus.FINISHED:
        return "failed" if meta.get("error") else "finished"
    if s in _CANCELLED:
        return "cancelled"
    if s == JobStatus.FAILED:
        return "failed"
    return "queued"  # created, queued, deferred, scheduled, or no status written yet


def _status_of(job: Job | None) -> JobStatus | None:
    return None if job is None else job.get_status(refresh=False)


def _job_status(raw: bytes | None) -> JobStatus | None:
    """A job hash's raw status field; None when there is no such job."""
    if raw is None:
        return None
    try:
        return JobStatus(raw.decode())
    except ValueError:
        return JobStatus.QUEUED  # an unknown status: treat the chunk as not ended


def _row_chunk(status: bytes | None, meta: bytes | None) -> str | None:
    """The chunk id of a chunked item's raw job fields, when the item has not ended."""
    if status not in (b"queued", b"started") or not meta:
        return None
    return JSONSerializer.loads(meta).get("chunk")


def _row_status(status: bytes | None, meta: bytes | None, scope: str) -> str | None:
    """The API status from a job hash's raw status and meta fields (no payload or result
    read); None when there is no such job in this scope."""
    meta = JSONSerializer.loads(meta) if meta else {}
    if status is None or meta.get("scope") != scope:
        return None
    try:
        s = JobStatus(status.decode())
    except ValueError:
        s = None
    return _api_status(s, meta)


_OPEN = (JobStatus.QUEUED, JobStatus.STARTED)
_UNSET = object()
_CHUNK_ITEM = object()


def _open_chunk(job: Job | None) -> str | None:
    """The chunk id of a chunked batch item that has not ended (service/chunks.py)."""
    if job is None or not job.meta.get("chunk"):
        return None
    try:
        return job.meta["chunk"] if job.get_status(refresh=False) in _OPEN else None
    except InvalidJobOperation:
        return None


def chunk_outcome(chunk_status: JobStatus | None, chunk: Job | None = None,
                  attempts: int = 0) -> tuple[str, str | None] | None:
    """(API status, reason) of a chunked item that is still queued or started, when its
    chunk job has ended without running it (chunk_status None: the chunk is gone); None
    while the chunk is queued or running. With the chunk's Job, the reason is rq's
    failure of the chunk in the item's words."""
    if chunk_status in _CANCELLED:
        return "cancelled", None
    if chunk_status == JobStatus.FAILED:
        why = _failure_reason(chunk, attempts) if chunk is not None else None
        return "failed", why or "its chunk job failed; see the worker log"
    if chunk_status is None:
        return "failed", "lost: the chunk job that held this batch item is gone"
    if chunk_status == JobStatus.FINISHED:
        return "failed", "not run: its chunk job ended without it; see the worker log"
    return None


def public_status(job: Job, attempts: int = 0, chunk=_UNSET) -> tuple[str, str | None]:
    """(API status, failure reason) of an rq job; chunk: the Job (or None: gone) of a
    chunked item's chunk, when the item has not ended (_open_chunk)."""
    try:
        s = job.get_status(refresh=False)
    except InvalidJobOperation:
        s = None
    if chunk is not _UNSET:
        ended = chunk_outcome(None if chunk is None else chunk.get_status(refresh=False),
                              chunk, attempts)
        if ended is not None:
            return ended
    status = _api_status(s, job.meta)
    if status != "failed":
        return status, None
    if s == JobStatus.FINISHED:
        return status, job.meta.get("error")
    return status, _failure_reason(job, attempts)


class Store:
    def __init__(self, redis: Redis, settings: Settings, aredis: aioredis.Redis | None = None):
        self.redis = redis
        if aredis is None:
            if not settings.redis_url:
                raise RuntimeError("REDIS_URL is not set: pass both Redis clients")
            aredis = async_redis_from_url(settings.redis_url)
        self.aredis = aredis
        self.settings = settings
        self.keys = Keys(settings.key_prefix)
        self.queue = Queue(settings.queue, connection=redis, serializer=JSONSerializer)
        self._claim_many = redis.register_script(_CLAIM_MANY)
        self._ended: dict[tuple[str, str], tuple[float, dict[int, str]]] = {}
        self._ended_lock = threading.Lock()
        self._cancel_item = redis.register_script(chunks.CANCEL)

    # -- jobs
    def fetch(self, job_id: str, scope: str) -> JobView | None:
        """The job, or None if unknown, expired or owned by another scope."""
        if not valid_id(job_id):
            return None
        try:
            job = Job.fetch(job_id, connection=self.redis, serializer=JSONSerializer)
        except NoSuchJobError:
            return None
        (job,), chunks_of = self._settle([job])
        return self._view(job, scope, self.redis.get(self.keys.attempts(job_id)), chunks_of)

    def _settle(self, jobs: list[Job | None]) -> tuple[list[Job | None], dict]:
        """(jobs, the chunk jobs of the chunked items among them that have not ended).
        An item whose chunk reads as ended is read again: a worker writes an item's end
        before its chunk's, so an item read before its chunk finished may have finished
        since (without the second read it would show as failed for a moment)."""
        ids = list(dict.fromkeys(c for c in map(_open_chunk, jobs) if c))
        if not ids:
            return jobs, {}
        chunks_of = dict(zip(ids, Job.fetch_many(ids, connection=self.redis,
                                                 serializer=JSONSerializer)))
        stale = [k for k, j in enumerate(jobs) if (c := _open_chunk(j))
                 and chunk_outcome(_status_of(chunks_of.get(c))) is not None]
        if stale:
            again = Job.fetch_many([jobs[k].id for k in stale], connection=self.redis,
                                   serializer=JSONSerializer)
            jobs = list(jobs)
            for k, j in zip(stale, again):
                jobs[k] = j
        return jobs, chunks_of

    def _view(self, job: Job | None, scope: str, attempts, chunks_of=None) -> JobView | None:
        if job is None or job.meta.get("scope") != scope:
            return None
        attempts = int(attempts or 0)
        cid = _open_chunk(job)
        if cid is not None and chunks_of is not None:
            status, err = public_status(job, attempts, chunks_of.get(cid))
        else:
            status, err = public_status(job, attempts)
        return JobView(job.id, status, job.meta, _iso(job.created_at), _iso(job.started_at),
                       _iso(job.ended_at) if status in ("finished", "failed", "cancelled")
                       else None, job.retries_left, err, job, attempts)

    def fetch_many(self, ids: list[str], scope: str) -> list[JobView | None]:
        if not ids:
            return []
        jobs = Job.fetch_many(ids, connection=self.redis, serializer=JSONSerializer)
        att = self.redis.mget([self.keys.attempts(i) for i in ids])
        jobs, chunks_of = self._settle(jobs)
        return [self._view(j, scope, a, chunks_of) for j, a in zip(jobs, att)]

    def result(self, view: JobView) -> dict | None:
        """The stored solve result of a finished (or time-limited) job, decoded."""
        raw = self.result_json(view)
        return None if raw is None else json.loads(raw)

    def result_json(self, view: JobView, real_only: bool = False) -> bytes | None:
        """The stored result as the JSON bytes the worker wrote (real solutions only
        when real_only), for sending as they are; None when the job has none."""
        return self.results_json([view], real_only)[0]

    def results_json(self, views: list[JobView | None], real_only: bool = False
                     ) -> list[bytes | None]:
        """result_json of each view, in one round trip."""
        want = [v if v is not None and v.status in ("finished", "failed") else None
                for v in views]
        ids = [v.id for v in want if v is not None]
        if not ids:
            return [None] * len(views)
        field = "real" if real_only else "full"
        with self.redis.pipeline(transaction=False) as pipe:
            for i in ids:
                pipe.hget(self.keys.result(i), field)
            got = iter(pipe.execute())
        return [None if v is None else (next(got) or _rq_result(v, real_only)) for v in want]

    def batch_results(self, ids: list[str], scope: str, real_only: bool = False
                      ) -> list[tuple[str, str | None, bytes | None] | None]:
        """(API status, error, stored result JSON) of each job, None when it is gone or
        not in this scope: fetch_many and results_json's answers, in one round trip for
        the finished ones (status, meta and result fields only: no rq Job per item;
        a page read through fetch_many cost 0.35 ms an item, 2500 items in pages of
        200, measured in-process); the others, whose status can
        depend on their chunk or whose reason is in rq's fields, go through fetch_many."""
        field = "real" if real_only else "full"
        with self.redis.pipeline(transaction=False) as pipe:
            for i in ids:
                pipe.hmget(Job.key_for(i), "status", "meta")
                pipe.hget(self.keys.result(i), field)
            got = pipe.execute()
        out: list = [None] * len(ids)
        slow = []
        for k in range(len(ids)):
            (status, meta), raw = got[2 * k], got[2 * k + 1]
            if raw and status == b"finished" and _row_status(status, meta, scope) == "finished":
                out[k] = ("finished", None, raw)
            else:
                slow.append(k)
        if slow:
            views = self.fetch_many([ids[k] for k in slow], scope)
            for k, v, raw in zip(slow, views, self.results_json(views, real_only)):
                out[k] = None if v is None else (v.status, v.error, raw)
        return out

    def live_workers(self) -> tuple[int, int]:
        """(workers listening on the queue with a live heartbeat, workers registered on
        it): idle or busy, last heartbeat within heartbeat_period_s + HEARTBEAT_GRACE_S."""
        keys = list(worker_keys(queue=self.queue, connection=self.redis))
        if not keys:
            return 0, 0
        with self.redis.pipeline(transaction=False) as pipe:
            for k in keys:
                pipe.hmget(k, "state", "last_heartbeat")
            rows = pipe.execute()
        window = heartbeat_period_s(self.settings) + HEARTBEAT_GRACE_S
        now = datetime.now(timezone.utc)
        live = 0
        for state, beat in rows:
            if state not in (b"idle", b"busy") or not beat:
                continue
            try:
                at = datetime.fromisoformat(beat.decode().replace("Z", "+00:00"))
            except ValueError:
                continue
            if at.tzinfo is None:
                at = at.replace(tzinfo=timezone.utc)
            if (now - at).total_seconds() <= window:
                live += 1
        return live, len(keys)

    def check_queue(self, adding: int = 1):
        if self.queue.count + adding > self.settings.max_queue:
            raise QueueFull()

    def _reusable(self, ids: list[str | None], scope: str) -> list[JobView | None]:
        """Existing jobs worth returning again: queued, running or finished. A key that
        names no job yet may belong to a concurrent submission between its claim and
        its enqueue: give it a moment before treating the key as stale."""
        real = [i for i in ids if i]
        views = dict(zip(real, self.fetch_many(real, scope))) if real else {}
        missing = [i for i in real if views[i] is None]
        end = time.monotonic() + 1.0
        while missing and time.monotonic() < end:
            time.sleep(0.005)
            again = self.fetch_many(missing, scope)
            for i, v in zip(missing, again):
                views[i] = v
            missing = [i for i, v in zip(missing, again) if v is None]
        out = []
        for i in ids:
            v = views.get(i) if i else None
            out.append(v if v is not None and v.status in ("queued", "running", "finished")
                       else None)
        return out

    def _job_data(self, job_id, payload, instance, scope, key, batch_id):
        """rq's data for one job. instance: a solver_core.payload.Instance, or any
        object with its data_hash(), seed, seed_derived, time_limit_s and the job's
        `kind`, `task` and `problem_name` (an estimation: routes/estimations.py)."""
        tl = float(instance.time_limit_s)
        kind = getattr(instance, "kind", "solve")
        name = getattr(instance, "problem_name", None) or instance.problem.name
        meta = {"scope": scope, "dedup": key, "problem": name, "kind": kind,
                "input_problem": (name if kind != "solve"
                                  else instance.relabelling.input_problem),
                "batch": batch_id, "progress": {"stage": "queued"}}
        retry = Retry(max=self.settings.retries) if self.settings.retries else None
        return Queue.prepare_data(
            getattr(instance, "task", SOLVE_TASK), args=(payload,),
            timeout=int(tl) + JOB_TIMEOUT_MARGIN_S,
            result_ttl=self.settings.result_ttl_s, failure_ttl=self.settings.result_ttl_s,
            ttl=None, job_id=job_id, meta=meta, retry=retry,
            description=f"{kind} {name}")

    def submit_many(self, items: list[tuple[dict, object]], scope: str,
                    batch_id: str | None = None) -> list[tuple[str, bool]]:
        """Queue (payload, Instance) pairs; returns (job id, deduplicated) per item.

        Identical items (same dedup key in this scope) share one job, within the call and
        with earlier queued, running or finished jobs; a failed or cancelled one is
        replaced by a new job.
        """
        keys = [dedup_key(inst) for _, inst in items]
        unique = list(dict.fromkeys(keys))
        existing = self.redis.mget([self.keys.dedup(scope, k) for k in unique])
        existing = [e.decode() if isinstance(e, bytes) else e for e in existing]
        reusable = self._reusable(existing, scope)
        job_of: dict[str, tuple[str, bool]] = {}
        to_create = []
        for k, v in zip(unique, reusable):
            if v is not None:
                job_of[k] = (v.id, True)
            else:
                to_create.append(k)
        if to_create:
            self.check_queue(len(to_create))
        first = {}
        for k, (payload, inst) in zip(keys, items):
            first.setdefault(k, (payload, inst))
        old_of = dict(zip(unique, existing))
        ttl = self.settings.result_ttl_s
        claims = [(k, new_id()) for k in to_create]
        winners = []
        for a in range(0, len(claims), CLAIMS_PER_CALL):
            part = claims[a:a + CLAIMS_PER_CALL]
            args = [ttl]
            for k, jid in part:
                args += [old_of[k] or "", jid]
            winners += self._claim_many(keys=[self.keys.dedup(scope, k) for k, _ in part],
                                        args=args)
        new = []
        for (k, jid), w in zip(claims, winners):
            w = w.decode() if isinstance(w, bytes) else w
            if w == jid:
                new.append((k, jid))
                job_of[k] = (jid, False)
            else:  # an identical submission running concurrently claimed the key first
                job_of[k] = (w, True)
        self._enqueue(new, first, scope, batch_id)
        seen = set()
        out = []
        for k in keys:
            jid, dedup = job_of[k]
            out.append((jid, dedup or k in seen))
            seen.add(k)
        return out

    async def asubmit_one(self, payload, instance, scope: str
                          ) -> tuple[JobView, bool] | None:
        """Queue one (payload, Instance) as submit_many does, in one round trip when no
        job holds its dedup key: the job's hash, the claim of the key and the push in
        one transaction (_CLAIM_PUSH). Returns (JobView, deduplicated): a new job's view
        as queued (no read back), or the queued, running or finished job that holds the
        key; None when the key kept changing hands (the caller may retry).
        On the event loop: rq builds the transaction on a pipeline of the blocking
        client, which sends nothing, and redis.asyncio sends its commands as they are
        (a trip through the thread pool cost ~0.2 ms of every POST /v1/solve, traced).
        The rare path, a key held by another job, reads that job in a thread."""
        expected = ""
        for _ in range(3):
            pipe, job = self._claim_push(payload, instance, scope, expected)
            with pipe:
                apipe = self.aredis.pipeline(transaction=True)
                for args, options in pipe.command_stack:
                    apipe.execute_command(*args, **options)
            reply = (await apipe.execute())[-1]
            got = self._claimed(job, reply)
            if not isinstance(got, _Held):
                return got
            if got.holder:
                [v] = await asyncio.to_thread(self._reusable, [got.holder], scope)
                if v is not None:
                    return v, True
            expected = got.holder  # failed, cancelled or gone: replace it
        return None

    def _claim_push(self, payload, instance, scope, expected):
        """A transaction pipeline (not sent) with rq's enqueue of a new job for instance,
        its push replaced by the claim of the dedup key (expected: its holder that may
        be replaced, "" for none), and the job."""
        key = dedup_key(instance)
        data = self._job_data(new_id(), payload, instance, scope, key, None)
        pipe = self.redis.pipeline()
        claims = _PushClaims(pipe, self.keys.dedup(scope, key), expected,
                             self.settings.result_ttl_s, self.settings.max_queue)
        [job] = self.queue.enqueue_many([data], pipeline=claims)
        if not claims.pushed:
            pipe.reset()
            raise RuntimeError("rq's enqueue pushed no job id: the claim did not run")
        return pipe, job

    def _claimed(self, job, reply):
        """What the claim's reply means: (JobView, False) for the job just queued, or
        _Held (the job id that holds the key, "" when gone); QueueFull when the queue is
        full."""
        kind, *rest = [x.decode() for x in reply]
        if kind == "claimed":
            return JobView(job.id, "queued", job.meta, _iso(job.created_at), None, None,
                           job.retries_left, None, job, 0), False
        if kind == "full":
            raise QueueFull()
        return _Held(rest[0])

    def _enqueue(self, new, first, scope, batch_id):
        """Queue the new jobs [(dedup key, job id)]: a batch's small items in chunk jobs
        (service/chunks.py), everything else as a job of its own."""
        if not new:
            return
        insts = [first[k][1] for k, _ in new]
        solo, groups = list(range(len(new))), []
        if batch_id is not None and len(new) > 1:
            solo, groups = chunks.plan(chunks.expected_seconds(self.redis, self.keys, insts),
                                       self.settings)
        datas = [self._job_data(new[i][1], *first[new[i][0]], scope, new[i][0], batch_id)
                 for i in solo]
        if not groups:
            self.queue.enqueue_many(datas)
            return
        with self.redis.pipeline() as pipe:
            chunk_datas = []
            for g in groups:
                cid = new_id()
                items = []
                for i in g:
                    k, jid = new[i]
                    d = self._job_data(jid, *first[k], scope, k, batch_id)
                    d.meta["chunk"] = cid
                    d.meta["estimate"] = chunks.estimate_key(insts[i])
                    items.append(d)
                chunks.save_items(self.queue, items, pipe, self.settings.result_ttl_s)
                chunk_datas.append(chunks.chunk_data(
                    self.queue, cid, [new[i][1] for i in g],
                    [float(insts[i].time_limit_s) for i in g], batch_id, self.settings,
                    JOB_TIMEOUT_MARGIN_S))
            # the items' hashes are written before their chunks can be dequeued
            self.queue.enqueue_many(datas + chunk_datas, pipeline=pipe)
            pipe.execute()

    def cancel(self, view: JobView) -> str:
        """Cancel a queued or running job; returns its status before. A queued job ends
        here (ended_at, stage "cancelled"); a running one is stopped by its worker,
        which records the same (worker/main.py). A running chunked batch item (a small
        solve, service/chunks.py) is not stopped: it finishes."""
        if view.meta.get("chunk"):
            if view.status == "queued":
                self.cancel_items([view])
            return view.status
        if view.status == "queued":
            try:
                view.job.cancel()
            except InvalidJobOperation:
                pass
            else:
                mark_cancelled(view.job)
        elif view.status == "running":
            try:
                send_stop_job_command(self.redis, view.id, serializer=JSONSerializer)
            except InvalidJobOperation:
                pass
        return view.status

    def cancel_items(self, views: list[JobView]) -> int:
        """Cancel queued chunked items in one round trip (chunks.CANCEL: only those still
        queued); returns how many were cancelled."""
        if not views:
            return 0
        ended = utcformat(datetime.now(timezone.utc))
        with self.redis.pipeline(transaction=False) as pipe:
            for v in views:
                meta = {**v.meta, "progress": {"stage": "cancelled"}}
                args = [ended, JSONSerializer.dumps(meta), self.settings.result_ttl_s]
                self._cancel_item(keys=[Job.key_for(v.id)], args=args, client=pipe)
            return sum(int(x) for x in pipe.execute())

    # -- waits (redis.asyncio: a waiting request holds no thread)
    async def status(self, job_id: str, scope: str) -> str | None:
        """The job's API status (None: no such job in this scope), from two hash fields."""
        status, meta = await self.aredis.hmget(Job.key_for(job_id), "status", "meta")
        st = _row_status(status, meta, scope)
        cid = _row_chunk(status, meta) if st in ("queued", "running") else None
        if cid:
            ended = chunk_outcome(_job_status(await self.aredis.hget(Job.key_for(cid),
                                                                     "status")))
            if ended:  # read the item again: its end is written before its chunk's
                status, meta = await self.aredis.hmget(Job.key_for(job_id), "status",
                                                       "meta")
                st = _row_status(status, meta, scope)
                st = ended[0] if st in ("queued", "running") else st
        return st

    async def wait(self, job_id: str, scope: str, timeout_s: float) -> None:
        """Until the job has ended or is gone, or timeout_s has passed. Blocks on the
        job's rq result stream (XREAD), so a finished job is seen at once; re-reads the
        status every 250 ms for endings that write no result (cancellation)."""
        if timeout_s <= 0:
            return
        end = time.monotonic() + timeout_s
        stream = Result.get_key(job_id)
        last = "0-0"  # results already read (a retried attempt leaves one) wake no one
        while True:
            if await self.status(job_id, scope) in (None, *ENDED):
                return
            left = end - time.monotonic()
            if left <= 0:
                return
            got = await self.aredis.xread({stream: last}, count=1,
                                          block=max(1, int(min(left, 0.25) * 1000)))
            if got:
                last = got[0][1][-1][0]

    async def wait_view(self, job_id: str, scope: str, timeout_s: float,
                        real_only: bool = False, new: bool = False
                        ) -> tuple[JobView | None, bytes | None]:
        """wait, then the job's view and its stored result bytes (result_json): (None,
        None) when there is no such job in this scope. Each step is one round trip: the
        XREAD on the job's result stream (blocking up to 250 ms) and, after it on the
        same connection, the job's hash, attempts and result, so the end is read as soon
        as the worker's transaction that writes it (status, result and stream entry
        together: worker/main.py) has woken the wait. new: a job just queued (no
        entry in its stream yet), so the first step blocks; else it reads first."""
        end = time.monotonic() + max(0.0, timeout_s)
        stream = Result.get_key(job_id)
        field = "real" if real_only else "full"
        last = "0-0"  # results already read (a retried attempt leaves one) wake no one
        block = new
        while True:
            left = end - time.monotonic()
            block = block and left > 0
            pipe = self.aredis.pipeline(transaction=False)
            if block:
                pipe.xread({stream: last}, count=1, block=max(1, int(min(left, 0.25) * 1000)))
            pipe.hgetall(Job.key_for(job_id))
            pipe.get(self.keys.attempts(job_id))
            pipe.hget(self.keys.result(job_id), field)
            got = await pipe.execute()
            if block:
                woke, got = got[0], got[1:]
                if woke:
                    last = woke[0][1][-1][0]
            raw, attempts, result = got
            view = self._raw_view(job_id, raw, attempts, scope)
            if view is _CHUNK_ITEM:  # its chunk's state decides: the general path
                await self.wait(job_id, scope, left)
                view = await asyncio.to_thread(self.fetch, job_id, scope)
                if view is None:
                    return None, None
                return view, await asyncio.to_thread(self.result_json, view, real_only)
            if view is None or view.status in ENDED or left <= 0:
                break
            block = True
        if view is None or view.status not in ("finished", "failed"):
            return view, None
        if result is None:  # a result kept in rq's return value (_rq_result)
            result = await asyncio.to_thread(_rq_result, view, real_only)
        return view, result

    def _raw_view(self, job_id: str, raw: dict, attempts, scope: str):
        """The view of a job from its hash as read (HGETALL), or None (no such job in
        this scope), or _CHUNK_ITEM: a chunked batch item not ended (its chunk's state
        needs reads of its own)."""
        if not raw:
            return None
        job = Job(job_id, connection=self.redis, serializer=JSONSerializer)
        job.restore(raw)
        if job.meta.get("scope") != scope:
            return None
        if _open_chunk(job) is not None:
            return _CHUNK_ITEM
        return self._view(job, scope, attempts)

    # -- batches
    def create_batch(self, items, scope) -> tuple[str, list[tuple[str, bool]]]:
        bid = new_id()
        jobs = self.submit_many(items, scope, batch_id=bid)
        ttl = self.settings.result_ttl_s
        with self.redis.pipeline() as pipe:
            pipe.hset(self.keys.batch(bid), mapping={
                "created_at": _iso(datetime.now(timezone.utc)), "size": len(jobs),
                "scope": scope})
            pipe.rpush(self.keys.batch_jobs(bid), *[j for j, _ in jobs])
            pipe.expire(self.keys.batch(bid), ttl)
            pipe.expire(self.keys.batch_jobs(bid), ttl)
            pipe.execute()
        return bid, jobs

    def batch(self, bid: str, scope: str) -> dict | None:
        if not valid_id(bid):
            return None
        meta = self.redis.hgetall(self.keys.batch(bid))
        if not meta or meta.get(b"scope", b"").decode() != scope:
            return None
        return {"id": bid, "created_at": meta[b"created_at"].decode(),
                "size": int(meta[b"size"])}

    def batch_job_ids(self, bid: str, start: int = 0, stop: int = -1) -> list[str]:
        return [j.decode() for j in self.redis.lrange(self.keys.batch_jobs(bid), start, stop)]

    def _rows(self, ids: list[str]) -> list:
        """(status, meta) raw fields of each job hash, in one round trip."""
        if not ids:
            return []
        with self.redis.pipeline(transaction=False) as pipe:
            for j in ids:
                pipe.hmget(Job.key_for(j), "status", "meta")
            return pipe.execute()

    def batch_counts(self, bid: str, scope: str) -> dict[str, int]:
        """The batch's items per API status. Items read as finished, failed or cancelled
        never change again (until their hash expires), so their states are kept per batch
        (ENDED_CACHE_S) and a poll reads only the items still open: a client polling a
        10,000-item batch every second made each poll read all 10,000 (~18 % of the
        API's time in an anchor batch, py-spy)."""
        counts = dict.fromkeys(("queued", "running", "finished", "failed", "cancelled"), 0)
        counts["expired"] = 0
        ids = self.batch_job_ids(bid)
        ended = self._ended_states(bid, scope)
        known = dict(ended)  # one snapshot: concurrent polls of the batch add to `ended`
        for st in known.values():
            counts[st] += 1
        todo = [k for k in range(len(ids)) if k not in known]
        # status and meta only: the payload and result stay in Redis
        for a in range(0, len(todo), 500):
            part = todo[a:a + 500]
            for k, (st, read) in zip(part, self._states([ids[k] for k in part], scope)):
                if read and st in _FINAL:
                    ended[k] = st
                counts[st or "expired"] += 1
        return counts

    def _ended_states(self, bid: str, scope: str) -> dict[int, str]:
        """The batch's cached {index: final state}, emptied every ENDED_CACHE_S (a hash
        expires result_ttl_s after its item ended: counts show it as expired at most
        that much later)."""
        now = time.monotonic()
        with self._ended_lock:
            got = self._ended.pop((bid, scope), None)
            if got is None or now - got[0] > ENDED_CACHE_S:
                got = (now, {})
            self._ended[(bid, scope)] = got  # most recently used last
            while len(self._ended) > ENDED_CACHE_BATCHES:
                self._ended.pop(next(iter(self._ended)))
            return got[1]

    def _states(self, ids: list[str], scope: str) -> list[tuple[str | None, bool]]:
        """(API status, read from the item itself) of each job (None: gone or not in
        this scope); a chunked item still queued or started whose chunk has ended has
        the status chunk_outcome gives it, not read from the item (False): its chunk's
        verdict is not cached as final."""
        rows = self._rows(ids)
        states = [(_row_status(status, meta, scope), True) for status, meta in rows]
        open_chunks = {k: _row_chunk(*row) for k, (row, (st, _)) in enumerate(zip(rows, states))
                       if st in ("queued", "running")}
        open_chunks = {k: c for k, c in open_chunks.items() if c}
        if open_chunks:
            cids = list(dict.fromkeys(open_chunks.values()))
            with self.redis.pipeline(transaction=False) as pipe:
                for c in cids:
                    pipe.hget(Job.key_for(c), "status")
                cstat = dict(zip(cids, map(_job_status, pipe.execute())))
            gone = {k: chunk_outcome(cstat[c]) for k, c in open_chunks.items()}
            gone = {k: e for k, e in gone.items() if e}
            # read those items again: an item's end is written before its chunk's
            again = self._rows([ids[k] for k in gone])
            for (k, e), row in zip(gone.items(), again):
                st = _row_status(*row, scope)
                states[k] = (e[0], False) if st in ("queued", "running") else (st, True)
        return states

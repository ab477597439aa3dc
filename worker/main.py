"""Worker entry point: `python -m worker [--burst]` (REDIS_URL must be set)."""

from __future__ import annotations

import argparse
import ctypes
import gc
import logging
import os
import signal
import sys
import threading
import time

log = logging.getLogger("trifocal.worker")


def warm(anchors: bool = True) -> dict:
    """Load the witness set and every start system and compile the kernels, so that the
    forked work horses inherit them (a cold horse would spend seconds per job); with
    anchors, the anchor sets and their kernels too (warm_anchors)."""
    import numpy as np

    from solver_core.geometry import synthetic_scene
    from solver_core.problems import PROBLEMS, REGISTRY, has_start_system
    from solver_core.start_systems import load_start_system
    from solver_core.witness_set import load_witness_set

    t0 = time.perf_counter()
    names = [p.name for p in PROBLEMS if has_start_system(p.name)]
    log.info("loading the witness set and %d start systems", len(names))
    load_witness_set()
    for name in names:
        load_start_system(name)
    t1 = time.perf_counter()
    log.info("loaded in %.1f s; warming up (compiling the kernels: one solve%s)", t1 - t0,
             ", one per anchor set" if anchors else "")
    # the job's own path once (validation, settings, optimal solve, output): every forked
    # horse starts from this process, so nothing it does first is paid again per job
    from solver_core.settings import get_settings
    from solver_core.solve import solve

    p = REGISTRY["1PPP+4PPL"]
    rng = np.random.default_rng(0)
    scene = synthetic_scene(rng)
    get_settings()
    payload = {"correspondences": [{"type": k, "views": [list(map(float, v)) for v in vs]}
                                   for k, vs in (scene.correspondence(k, rng) for k in p.kinds)]}
    # "optimal" by name: auto solves 1PPP+4PPL in closed form, and the tracker's kernels
    # (every other problem's path) must be warm; the closed form's are warm_anchors'
    res = solve(payload, method="optimal", threads=1)
    res.to_json()
    anchor_sets = warm_anchors() if anchors else 0
    t2 = time.perf_counter()
    info = {"start_systems": len(names), "anchor_sets": anchor_sets,
            "load_s": round(t1 - t0, 2), "warm_solve_s": round(t2 - t1, 2),
            "warm_status": res.status}
    log.info("warm in %.1f s (load %.1f s, first solve %.1f s): %s", t2 - t0, t1 - t0,
             t2 - t1, info)
    return info


def warm_anchors() -> int:
    """Load every stored anchor set and compile its kernels with one anchor solve each
    (random data compile the same code): a batch's chunks run them by the thousand, and
    a forked horse must not load them per chunk (the anchor method's 1PPP+4PPL is the
    closed form's physical mode: its kernel compiles here too). Then the closed form's
    complete kernels (method "elimination", auto's first step for 1PPP+4PPL and
    5PPL+1PLL): ~33 s to compile with an empty numba cache, 0.1 s from it. All of this:
    78 s with an empty cache, against 69 s before the physical mode was warmed here
    (one run each). Then the estimator's (warm_estimator). Returns the number of
    sets."""
    import numpy as np

    from solver_core.anchors import available_anchor_sets
    from solver_core.problems import REGISTRY
    from solver_core.solve import solve

    rng = np.random.default_rng(0)
    names = available_anchor_sets()
    for name in names:
        corr = [{"type": k, "views": [rng.standard_normal(3).tolist() for _ in range(3)]}
                for k in REGISTRY[name].kinds]
        solve({"correspondences": corr, "options": {"method": "anchor"}}).to_json()
    corr = [{"type": k, "views": [rng.standard_normal(3).tolist() for _ in range(3)]}
            for k in REGISTRY["1PPP+4PPL"].kinds]
    solve({"correspondences": corr, "options": {"method": "elimination"}}).to_json()
    warm_estimator()
    return len(names)


def warm_estimator() -> dict:
    """Compile the estimator's kernels (scoring, junctions, local optimisation by the
    bundle with points and lines, refine's line residuals) with two small estimations:
    points with lines, and lines alone (the junction samples). Without it the first
    estimation job of a fresh install compiles inside its own time limit. Measured:
    31 s with an empty numba cache after the rest of warm_anchors, 0.8 s from the
    cache. Returns their statuses by name."""
    from solver_core.estimation import estimate_request
    from solver_core.scenes import robust_instance

    opts = {"seed": 0, "min_iterations": 20, "max_iterations": 50, "time_limit_s": 120}
    out = {}
    for name, n_points, n_lines in (("mixed", 30, 10), ("lines", 0, 12)):
        req = robust_instance("forward", 0, 0, n_points, n_lines, 1.0, 0.0, opts).request
        out[name] = estimate_request(req).status
    return out


# the start of the log line that ends the background warm-up (bench/service.py waits for
# it before timing)
BACKGROUND_WARM_DONE = "anchor sets, the closed form and the estimator warm in"


def _warm_anchors_in_background():
    """A simple worker forks no horse: it listens once the complete solvers are warm and
    compiles the anchor, closed-form and estimator kernels meanwhile (~50 + 33 + 31 s on
    a fresh clone without numba's cache; an anchor, 1PPP+4PPL or estimation job arriving
    first waits for that compile, nothing else does)."""
    def run():
        t0 = time.perf_counter()
        try:
            n = warm_anchors()
        except Exception:  # a broken anchor set fails its jobs with the reason, not here
            log.exception("warming the anchor sets failed")
            return
        log.info(BACKGROUND_WARM_DONE + " %.1f s (%d sets)", time.perf_counter() - t0, n)
        _freeze_heap()

    threading.Thread(target=run, name="warm-anchors", daemon=True).start()


def _freeze_heap():
    """Collect once, then move everything alive (the warmed solver: ~140,000 objects) out
    of the garbage collector's reach (gc.freeze): a full collection of the warmed worker
    took 40-50 ms, and a job's allocations set one off now and then, inside some job's
    time. A forked horse then also leaves the parent's pages unwritten by the collector
    (the gc documentation's advice before fork)."""
    gc.collect()
    gc.freeze()


class _BoundedUnsubscribe:
    def unsubscribe(self):
        # redis-py ≥ 8.2's PubSubWorkerThread.stop() joins without a timeout while the
        # thread sleeps up to 60 s (rq's sleep_time): bound the wait.
        if self.pubsub_thread:
            self.pubsub.unsubscribe()
            try:
                self.pubsub_thread.stop(timeout=1)
            except TypeError:  # older redis-py: stop() does not join
                self.pubsub_thread.stop()
            self.pubsub_thread.join(timeout=1)
            self.pubsub.close()


class _CountAttempts:
    """Counts each start of a job (store.Keys.attempts) in the worker itself, before it
    forks: a horse that dies before the job function runs has still been an attempt. (A
    simple worker counts it in the transaction that starts the job: _OneTripPerStep.)"""

    trifocal_settings = None  # set by build_worker

    def _count_attempt(self, job, pipe):
        from service.store import Keys

        s = self.trifocal_settings
        key = Keys(s.key_prefix).attempts(job.id)
        pipe.incr(key)
        pipe.expire(key, s.result_ttl_s)

    def execute_job(self, job, queue):
        if not getattr(self, "_counts_at_start", False):  # see _OneTripPerStep
            with self.connection.pipeline() as pipe:
                self._count_attempt(job, pipe)
                pipe.execute()
        return super().execute_job(job, queue)

    def handle_job_failure(self, job, queue, started_job_registry=None, exc_string="",
                           execution=None):
        # a job stopped on request (DELETE of a running job): its horse was killed
        # mid-solve, so the worker records the end (rq marks it stopped, nothing more)
        if getattr(self, "_stopped_job_id", None) == job.id:
            from service.store import mark_cancelled

            try:
                job.refresh()  # the horse's meta (progress), not the dequeued copy
            except Exception:  # the job hash gone: rq's own handling reports it
                pass
            mark_cancelled(job)
            log.info("job %s cancelled while running", job.id)
        return super().handle_job_failure(job, queue, started_job_registry, exc_string,
                                          execution)

    def perform_job(self, job, queue, execution):
        # rq's horse exits with status 1 and no word when its own bookkeeping raises (a
        # lost Redis): the worker log keeps the traceback
        try:
            return super().perform_job(job, queue, execution)
        except BaseException:
            log.exception("job %s: the work horse failed outside the job", job.id)
            raise


class _PipelinedHeartbeat:
    """rq's heartbeat sends its three commands (last_heartbeat, the TTLs of the worker's
    key and of its executions) one round trip each: one pipeline instead."""

    def heartbeat(self, timeout=None, pipeline=None):
        if pipeline is not None:
            return super().heartbeat(timeout, pipeline=pipeline)
        with self.connection.pipeline(transaction=False) as pipe:
            super().heartbeat(timeout, pipeline=pipe)
            pipe.execute()


class _EndInOneTransaction:
    """A job's end in one transaction: what the job function hands over to be written at
    its end (worker.tasks.finish: meta, the result's bytes, counters) together with rq's
    own record of the success (status, result stream, registries, the worker's counts).
    rq wrote them in 5 round trips (the job's heartbeat, a WATCH and a read of its
    dependents, then its transaction) after the job's 2; the waiting API is woken by the
    result stream, so it now reads a job whose end is written whole. The service queues
    no job with dependencies (no depends_on), so rq's dependents step is left out; a job
    that repeats or is rate limited goes through rq's own handling."""

    def perform_job(self, job, queue, execution):
        job.trifocal_end = []  # filled by worker.tasks.finish during the job
        return super().perform_job(job, queue, execution)

    def handle_execution_ended(self, job, queue, heartbeat_ttl):
        from rq.job import JobStatus
        from rq.utils import now

        if job.get_status(refresh=False) == JobStatus.FAILED:
            return super().handle_execution_ended(job, queue, heartbeat_ttl)
        # a success: the job's save in handle_job_success writes both fields
        job.ended_at = now()
        job.last_heartbeat = job.ended_at

    def handle_job_failure(self, job, queue, started_job_registry=None, exc_string="",
                           execution=None):
        # an end handed over by the job is not written when rq fails the job after it
        if getattr(job, "trifocal_end", None):
            job.trifocal_end = []
        return super().handle_job_failure(job, queue, started_job_registry, exc_string,
                                          execution)

    def handle_job_success(self, job, queue, started_job_registry, execution):
        from rq.job import JobStatus
        from rq.rate_limit import release_slot

        writes = getattr(job, "trifocal_end", None) or []
        job.trifocal_end = []
        if (not isinstance(getattr(self, "executions", None), dict)  # rq < 3
                or getattr(job, "repeats_left", None) or getattr(job, "has_rate_limit", False)):
            if writes:
                with self.connection.pipeline() as pipe:
                    for write in writes:
                        write(pipe)
                    pipe.execute()
            return super().handle_job_success(job, queue, started_job_registry, execution)
        with self.connection.pipeline() as pipe:
            for write in writes:
                write(pipe)
            self.increment_successful_job_count(pipeline=pipe)
            self.increment_total_working_time(job.ended_at - job.started_at, pipe)
            result_ttl = job.get_result_ttl(self.default_result_ttl)
            if result_ttl != 0:
                job._handle_success(result_ttl, pipeline=pipe, worker_name=self.name,
                                    execution_id=execution.id,
                                    execution_started_at=execution.created_at,
                                    execution_ended_at=job.ended_at)
            job.cleanup(result_ttl, pipeline=pipe, remove_from_queue=False)
            job._status = JobStatus.FINISHED
            self.cleanup_execution(job, pipeline=pipe, execution=execution)
            pipe.execute()
        release_slot(job)
        log.info("job %s finished in %ss", job.id, job.ended_at - job.started_at)


class _SentTransaction:
    """A transaction pipeline sent now, its replies read later (read): what redis-py's
    Pipeline.execute does, in two halves, on a connection held in between."""

    def __init__(self, pipe):
        from redis.client import EMPTY_RESPONSE

        self._pool = pipe.connection_pool
        self._conn = self._pool.get_connection()
        cmds = [args for args, options in pipe.command_stack if EMPTY_RESPONSE not in options]
        self._n = len(cmds)
        try:
            self._conn.send_packed_command(
                self._conn.pack_commands([("MULTI",), *cmds, ("EXEC",)]))
        except BaseException:
            self._release(broken=True)
            raise
        pipe.reset()

    def _release(self, broken=False):
        conn, self._conn = self._conn, None
        if conn is not None:
            if broken:
                conn.disconnect()
            self._pool.release(conn)

    def read(self):
        from redis.exceptions import ExecAbortError, ResponseError

        conn, broken = self._conn, True
        if conn is None:
            return
        try:
            errors = []
            for _ in range(self._n + 1):  # MULTI's +OK, then a +QUEUED per command
                try:
                    conn.read_response()
                except ResponseError as e:
                    errors.append(e)
            try:
                replies = conn.read_response()  # EXEC
            except ExecAbortError:
                broken = False
                if errors:
                    raise errors[0] from None
                raise
            broken = False
            for r in [*errors, *(replies or ())]:
                if isinstance(r, Exception):
                    raise r
        finally:
            self._release(broken)


# A heartbeat written less than this long ago (with the same TTL) is not written again
# by a simple worker's loop (_OneTripPerStep): rq's loop beats 2-4 times between jobs.
_FRESH_BEAT_S = 1.0


class _OneTripPerStep:
    """A simple worker's bookkeeping in one round trip per step, where rq's loop spent
    about 20 per job (each a write, so an fsync with appendfsync always):
      - start: the attempt's count, the execution and its registries, the worker busy,
        the job started (status, started_at, heartbeat) and its first stage
        (worker.tasks.start_meta), in one transaction (rq: 3 round trips, and 1 for the
        count, 1 for the stage);
      - end: _EndInOneTransaction;
      - between jobs: the worker idle, its heartbeat and rq's suspension check in one
        pipeline (rq: the state twice, the heartbeat 4 times, the check), then the
        blocking dequeue.
    What is written, and in what order within each step, is rq's own; only the round
    trips are fewer. The start's transaction is sent before the job function runs and
    its reply read when the function has returned or raised (_SentTransaction): its
    round trip (0.6-0.9 ms of a small job, traced) overlaps the solve instead of
    preceding it. Redis applies it as soon as it reads it, whether or not this process
    lives to read the reply, so a worker killed mid-solve has still counted the attempt
    and marked the job started; every later write of the job on other connections
    (progress, the end) is sent after it."""

    _after_job = False     # the loop's next step (check_for_suspension) writes idle
    _beat_at = None        # monotonic time of the last default-TTL heartbeat written
    _idle_at = None        # ... of the last write of the idle state
    _prepared = None       # id of the job whose start prepare_execution wrote
    _start_sent = None     # its transaction, sent, the reply not read yet

    def _lean(self):
        # rq ≥ 3's bookkeeping (an execution per job, worker.executions); else rq's own
        return isinstance(getattr(self, "executions", None), dict)

    @property
    def _counts_at_start(self):  # prepare_execution counts the attempt (_CountAttempts)
        return self._lean()

    def heartbeat(self, timeout=None, pipeline=None):
        if pipeline is None and timeout is None:
            if self._after_job:
                return  # check_for_suspension beats next, with the idle state
            if self._beat_at is not None and time.monotonic() - self._beat_at < _FRESH_BEAT_S:
                return
        super().heartbeat(timeout, pipeline=pipeline)
        self._beat_at = time.monotonic() if timeout is None else None

    def set_state(self, state, pipeline=None):
        from rq.worker import WorkerStatus

        if pipeline is None and state == WorkerStatus.IDLE:
            if self._after_job or (self._state == state and self._idle_at is not None
                                   and time.monotonic() - self._idle_at < _FRESH_BEAT_S):
                self._state = state  # written by check_for_suspension's pipeline
                return
        super().set_state(state, pipeline=pipeline)
        self._idle_at = time.monotonic() if state == WorkerStatus.IDLE else None

    def check_for_suspension(self, burst):
        from rq.suspension import WORKERS_SUSPENDED
        from rq.worker import WorkerStatus

        after, self._after_job = self._after_job, False
        with self.connection.pipeline() as pipe:
            if after:
                self.set_state(WorkerStatus.IDLE, pipeline=pipe)
            self.heartbeat(pipeline=pipe)
            pipe.exists(WORKERS_SUSPENDED)
            suspended = pipe.execute()[-1]
        self._beat_at = time.monotonic()
        if suspended:
            return super().check_for_suspension(burst)

    def prepare_execution(self, job):
        if not self._lean():
            return super().prepare_execution(job)
        from rq import Queue
        from rq.executions import Execution
        from rq.utils import now
        from rq.worker import WorkerStatus

        from worker.tasks import start_meta

        ttl = self.get_heartbeat_ttl(job)
        with self.connection.pipeline() as pipe:
            self._count_attempt(job, pipe)
            # rq's prepare_execution
            execution = Execution.create(job, ttl, pipeline=pipe, worker_name=self.name)
            self.executions[execution.id] = execution
            self.set_state(WorkerStatus.BUSY, pipeline=pipe)
            # rq's prepare_job_execution
            self.heartbeat(ttl, pipeline=pipe)
            job.heartbeat(now(), ttl, pipeline=pipe)
            job.prepare_for_execution(self.name, pipeline=pipe)
            pipe.persist(job.key)
            if len(self.queues) == 1:
                pipe.lrem(Queue(job.origin, connection=self.connection).intermediate_queue_key,
                          1, job.id)
            if start_meta(job):
                pipe.hset(job.key, "meta", job.serializer.dumps(job.meta))
            self._start_sent = _SentTransaction(pipe)
        self._prepared = job.id
        return execution

    def _read_start(self):
        """The start transaction's reply (raises what it failed with); once per job."""
        sent, self._start_sent = self._start_sent, None
        if sent is not None:
            sent.read()

    def prepare_job_execution(self, job, remove_from_intermediate_queue=False):
        if self._prepared == job.id:  # written with the execution (prepare_execution)
            self._prepared = None
            return
        return super().prepare_job_execution(job, remove_from_intermediate_queue)

    def perform_job(self, job, queue, execution):
        if self._start_sent is not None:
            # the reply is read as the job function ends, before rq's handling of the
            # end (success, failure, a stop) writes anything
            perform = job.perform

            def perform_then_read_start():
                try:
                    return perform()
                finally:
                    self._read_start()

            job.perform = perform_then_read_start
        try:
            return super().perform_job(job, queue, execution)
        finally:
            self._read_start()  # perform never ran (rq failed the job before it)
            self._after_job = True


class _HeartbeatWhileSolving:
    """A SimpleWorker runs the job in its own thread and sends no heartbeat meanwhile
    (a forking worker beats while it waits for the horse): a thread beats instead, so
    that /readyz (store.live_workers) counts a worker busy with a long solve. One thread
    for the worker's life, beating while a job runs (a thread per job cost ~1.7 ms of
    every job to start and join)."""

    _solving = None  # threading.Event: set while a job runs

    def _start_beating(self):
        from redis.exceptions import RedisError
        from rq.utils import now, utcformat

        self._solving = threading.Event()

        def beat():
            while True:
                self._solving.wait()
                time.sleep(self.job_monitoring_interval)
                if not self._solving.is_set():
                    continue
                try:
                    self.connection.hset(self.key, "last_heartbeat", utcformat(now()))
                except RedisError:
                    pass  # the job's own Redis errors are the worker's to handle

        threading.Thread(target=beat, name="heartbeat", daemon=True).start()

    def execute_job(self, job, queue):
        if self._solving is None:
            self._start_beating()
        self._solving.set()
        try:
            return super().execute_job(job, queue)
        finally:
            self._solving.clear()


class _StopBetweenSteps:
    """A SimpleWorker has no horse to kill when rq asks it to stop the running job
    (DELETE of a running job): it sets worker.tasks.STOP instead, and the solve stops at
    its next progress call (StopJob); rq then records the job stopped and
    _CountAttempts.handle_job_failure records the end, as for a killed horse."""

    def execute_job(self, job, queue):
        from worker.tasks import STOP

        STOP.clear()
        try:
            return super().execute_job(job, queue)
        finally:
            STOP.clear()

    def kill_horse(self, sig=None):
        from worker.tasks import STOP

        STOP.set()
        log.info("job %s: stop requested; the solve stops at its next step",
                 getattr(self, "_stopped_job_id", None))


def _prctl():
    """libc's prctl, or None (not Linux); resolved in the worker, before any fork."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PR_SET_PDEATHSIG = 1


class _HorseDiesWithWorker:
    """A work horse gets SIGKILL when its worker dies (Linux PR_SET_PDEATHSIG). An
    orphaned horse has no one to enforce its time limit or send its heartbeats, and
    would go on solving a job that is run again elsewhere once it is found abandoned
    (at once under `trifocal serve`: recover_dead_worker)."""

    _prctl = None  # set by build_worker

    def main_work_horse(self, job, queue):
        if self._prctl is not None:
            self._prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
            if os.getppid() != self.pid:  # the worker died before the call
                os._exit(1)
        return super().main_work_horse(job, queue)


def _worker_class(mode: str):
    """fork: a work horse per job (isolation: a crash or a stop kills only the horse;
    costs a fork per job, 15 ms and more for a warmed worker). simple: jobs run in the
    worker process itself (no fork; a stop takes effect at the solve's next progress
    step, and a crash takes the worker, which `trifocal serve` respawns, retrying its
    job at once; elsewhere rq's maintenance retries it)."""
    from rq import SimpleWorker, Worker

    mixins = (_BoundedUnsubscribe, _CountAttempts)
    if mode == "simple":
        mixins += (_HeartbeatWhileSolving, _StopBetweenSteps, _OneTripPerStep)
    else:
        mixins += (_HorseDiesWithWorker,)
    mixins += (_EndInOneTransaction, _PipelinedHeartbeat)
    base = SimpleWorker if mode == "simple" else Worker
    return type(f"Trifocal{base.__name__}", (*mixins, base), {})


def build_worker(redis, settings, name=None):
    from rq import Queue
    from rq.serializers import JSONSerializer

    q = Queue(settings.queue, connection=redis, serializer=JSONSerializer)
    w = _worker_class(settings.worker_mode)(
        [q], connection=redis, serializer=JSONSerializer, name=name,
        job_monitoring_interval=settings.worker_monitoring_interval_s,
        maintenance_interval=settings.worker_maintenance_interval_s,
        # rq blocks on the queue for worker_ttl - 15 s between maintenance passes:
        # this keeps an idle worker's passes maintenance_interval apart
        worker_ttl=settings.worker_maintenance_interval_s + 16)
    w.trifocal_settings = settings
    w._prctl = _prctl()
    return w


def exit_words(returncode: int) -> str:
    """rq's words for a dead process ("waitpid returned N"), from Popen's returncode
    (-signal or the exit status): store._death turns them into the user's message."""
    status = -returncode if returncode < 0 else returncode << 8
    sig = f" (signal {-returncode})" if returncode < 0 else ""
    return f"waitpid returned {status}{sig}"


def recover_dead_worker(redis, settings, name: str, returncode: int) -> list[str]:
    """The jobs a worker named name was running when it died (its process exited with
    returncode, and its horse with it: _HorseDiesWithWorker), each retried at once, or
    failed with how the worker died when no retries are left: what rq's maintenance
    does once the job's heartbeat has expired (monitoring interval + 60 s), done as
    soon as `trifocal serve` has reaped the worker. The worker is then unregistered, so
    /readyz stops counting it. Returns the ids of the jobs retried or failed.

    Holds the started registry's cleanup lock, which rq's maintenance takes too, so a
    job is handled once; a job that is no longer running (it finished as the worker
    died) is left as it is."""
    from rq import Queue
    from rq.exceptions import NoSuchJobError
    from rq.executions import WORKER_EXECUTIONS_KEY_TEMPLATE, Execution
    from rq.job import Job, JobStatus
    from rq.registry import StartedJobRegistry
    from rq.serializers import JSONSerializer
    from rq.utils import now

    q = Queue(settings.queue, connection=redis, serializer=JSONSerializer)
    w = _worker_class(settings.worker_mode)([q], connection=redis, serializer=JSONSerializer,
                                            name=name, prepare_for_work=False)
    w.trifocal_settings = settings
    registry = StartedJobRegistry(q.name, connection=redis, serializer=JSONSerializer)
    lock = registry.cleanup_lock_key
    end = time.monotonic() + 10
    while not redis.set(lock, 1, nx=True, ex=300):  # a maintenance pass is running
        if time.monotonic() > end:
            break  # a lock left by a dead process: go on (its TTL is 300 s)
        time.sleep(0.05)
    handled = []
    exc_string = (f"Worker process terminated unexpectedly; {exit_words(returncode)}; "
                  "trifocal serve retried its job at once")
    try:
        for entry in redis.smembers(WORKER_EXECUTIONS_KEY_TEMPLATE.format(name)):
            composite = entry.decode()
            job_id, _, execution_id = composite.partition(":")
            if redis.zscore(registry.key, composite) is None:
                continue  # ended, or already handled
            try:
                job = Job.fetch(job_id, connection=redis, serializer=JSONSerializer)
            except NoSuchJobError:
                redis.zrem(registry.key, composite)
                continue
            execution = Execution(id=execution_id, job_id=job_id, connection=redis,
                                  worker_name=name)
            if job.get_status() != JobStatus.STARTED:
                with redis.pipeline() as pipe:
                    execution.delete(job=job, pipeline=pipe)
                    pipe.execute()
                continue
            job.ended_at = now()
            retry = job.should_retry
            w.handle_job_failure(job, Queue(job.origin, connection=redis,
                                            serializer=JSONSerializer),
                                 exc_string=exc_string, execution=execution)
            log.warning("job %s of dead worker %s (%s): %s", job.id, name,
                        exit_words(returncode),
                        f"requeued, {job.retries_left} retries left" if retry
                        else "failed, no retries left")
            handled.append(job.id)
        w.register_death()
    finally:
        redis.delete(lock)
    return handled


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worker", description=__doc__)
    ap.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    ap.add_argument("--name", default=None)
    ap.add_argument("--max-jobs", type=int, default=None)
    ap.add_argument("--no-warm", action="store_true", help="skip loading and compiling")
    args = ap.parse_args(argv)
    from service.store import redis_from_url
    from solver_core.settings import get_settings

    settings = get_settings()
    logging.basicConfig(level=settings.log_level,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not settings.redis_url:
        ap.error("REDIS_URL is not set")
    if not args.no_warm:
        simple = settings.worker_mode == "simple"
        warm(anchors=not simple)
        if simple:
            _warm_anchors_in_background()
    _freeze_heap()
    log.info("worker pid %d listening on queue %r (%s mode)", os.getpid(), settings.queue,
             settings.worker_mode)
    from redis.exceptions import ConnectionError, TimeoutError

    delay = 1.0
    while True:
        # rq quits on a Redis outage in the middle of its loop; the warmed process stays
        # and serves again once Redis is back (the job it held is retried by rq)
        try:
            w = build_worker(redis_from_url(settings.redis_url), settings, args.name)
            w.work(burst=args.burst, max_jobs=args.max_jobs, with_scheduler=False)
            return 0
        except (ConnectionError, TimeoutError) as e:
            if args.burst:
                raise
            log.warning("lost Redis (%s); reconnecting in %.0f s", e, delay)
            time.sleep(delay)
            delay = min(2 * delay, 10.0)

"""Worker entry point: `python -m worker [--burst]` (REDIS_URL must be set)."""

from __future__ import annotations

import argparse
import ctypes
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
    res = solve(payload, threads=1)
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
    a forked horse must not load them per chunk. Returns the number of sets."""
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
    return len(names)


def _warm_anchors_in_background():
    """A simple worker forks no horse: it listens once the complete solvers are warm and
    compiles the anchor kernels meanwhile (~50 s on a fresh clone without numba's cache;
    an anchor job arriving first waits for that compile, nothing else does)."""
    def run():
        t0 = time.perf_counter()
        try:
            n = warm_anchors()
        except Exception:  # a broken anchor set fails its jobs with the reason, not here
            log.exception("warming the anchor sets failed")
            return
        log.info("anchor sets warm in %.1f s (%d sets)", time.perf_counter() - t0, n)

    threading.Thread(target=run, name="warm-anchors", daemon=True).start()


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
    forks: a horse that dies before the job function runs has still been an attempt."""

    trifocal_settings = None  # set by build_worker

    def execute_job(self, job, queue):
        from service.store import Keys

        s = self.trifocal_settings
        key = Keys(s.key_prefix).attempts(job.id)
        with self.connection.pipeline() as pipe:
            pipe.incr(key)
            pipe.expire(key, s.result_ttl_s)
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
        mixins += (_HeartbeatWhileSolving, _StopBetweenSteps)
    else:
        mixins += (_HorseDiesWithWorker,)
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

"""/healthz, /readyz and /metrics tell the truth: only workers listening on the queue
with a live heartbeat count, and under `trifocal serve` both fail when the embedded
Redis is gone (app.state.redis_pid)."""

import warnings
from datetime import timedelta

import pytest
from fastapi.testclient import TestClient
from redis import Redis
from redis.backoff import NoBackoff
from redis.retry import Retry
from rq.utils import now, utcformat

from service.app import create_app
from service.store import HEARTBEAT_GRACE_S, heartbeat_period_s
from tests.svc.stack import free_port

pytestmark = pytest.mark.redis


def _app_client(settings, redis, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return TestClient(create_app(settings, redis, **kw), raise_server_exceptions=False)


@pytest.fixture
def registered(settings, redis):
    """A worker registered on the test's queue (as rq's work() does), idle, just beaten."""
    from worker.main import build_worker

    w = build_worker(redis, settings)
    w.register_birth()
    w.set_state("idle")
    w.heartbeat()
    yield w
    w.register_death()


def _beat_at(redis, w, seconds_ago):
    redis.hset(w.key, "last_heartbeat", utcformat(now() - timedelta(seconds=seconds_ago)))


def test_readyz_counts_only_live_listening_workers(client, settings, redis, registered):
    r = client.get("/readyz")
    assert r.status_code == 200 and r.json()["workers"] == 1, r.text
    window = heartbeat_period_s(settings) + HEARTBEAT_GRACE_S
    # killed: its key lives on for rq's TTL (worker_ttl + 60 s), its heartbeat stops
    _beat_at(redis, registered, window + 1)
    r = client.get("/readyz")
    assert r.status_code == 503 and "1 registered" in r.json()["detail"], r.text
    assert "trifocal_workers 0" in client.get("/metrics").text
    _beat_at(redis, registered, window - 2)
    assert client.get("/readyz").status_code == 200
    # registered but not listening (starting up, or suspended)
    for state in ("started", "suspended"):
        registered.set_state(state)
        assert client.get("/readyz").status_code == 503, state
    registered.set_state("busy")
    assert client.get("/readyz").json()["workers"] == 1
    assert "trifocal_workers 1" in client.get("/metrics").text


def test_a_worker_on_another_queue_does_not_count(client, settings, redis, registered):
    other = settings.model_copy(update={"queue": settings.queue + "-other"})
    with _app_client(other, redis) as c:
        r = c.get("/readyz")
    assert r.status_code == 503 and "0 registered" in r.json()["detail"], r.text


def test_health_fails_when_the_embedded_redis_is_gone(settings, redis, registered):
    pid = redis.info("server")["process_id"]
    with _app_client(settings, redis, redis_pid=pid) as c:
        assert c.get("/healthz").status_code == 200
        assert c.get("/readyz").status_code == 200
    # another server answers on the owned Redis's address (its socket was taken over)
    with _app_client(settings, redis, redis_pid=pid + 1) as c:
        for path in ("/healthz", "/readyz"):
            r = c.get(path)
            assert r.status_code == 503 and "is gone" in r.json()["detail"], (path, r.text)
    down = Redis(port=free_port(), socket_connect_timeout=1,  # nothing listens there
                 retry=Retry(NoBackoff(), 0))
    with _app_client(settings, down, redis_pid=pid) as c:
        for path in ("/healthz", "/readyz"):
            r = c.get(path)
            assert r.status_code == 503 and "does not answer" in r.json()["detail"], r.text
    # an external Redis: /healthz is the process alone, /readyz checks Redis
    with _app_client(settings, down) as c:
        assert c.get("/healthz").status_code == 200
        assert c.get("/readyz").status_code == 503


def test_a_simple_worker_beats_while_it_solves(settings, redis, monkeypatch):
    """SimpleWorker solves in its own thread and would not beat for a whole solve."""
    import time

    from rq import SimpleWorker

    from worker.main import build_worker

    settings.worker_mode = "simple"
    w = build_worker(redis, settings)
    w.register_birth()
    try:
        _beat_at(redis, w, 100)
        seen = []

        def slow_job(self, job, queue):
            time.sleep(settings.worker_monitoring_interval_s + 0.7)
            seen.append(redis.hget(w.key, "last_heartbeat").decode())

        monkeypatch.setattr(SimpleWorker, "execute_job", slow_job)
        from types import SimpleNamespace

        w.execute_job(SimpleNamespace(id="0" * 32), None)
        from rq.utils import utcparse

        assert (now() - utcparse(seen[0])).total_seconds() < 2
    finally:
        w.register_death()

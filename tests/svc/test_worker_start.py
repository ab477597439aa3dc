"""A simple worker's start transaction is sent before the job runs and its reply read
after (worker.main._SentTransaction): the writes land whether or not the reply is read,
errors inside it still raise, and the connection goes back to its pool."""

import time

import pytest
from redis.exceptions import ResponseError

from tests.svc.conftest import burst

pytestmark = pytest.mark.redis


def _in_use(redis):
    return len(redis.connection_pool._get_in_use_connections())


def test_sent_transaction_applies_before_its_reply_is_read(redis, settings):
    from worker.main import _SentTransaction

    key = f"{settings.key_prefix}:sent"
    before = _in_use(redis)
    with redis.pipeline() as pipe:
        pipe.hset(key, "a", "1")
        pipe.incr(key + ":n")
        sent = _SentTransaction(pipe)
    assert _in_use(redis) == before + 1  # held until read
    other = type(redis).from_url(settings.redis_url)
    end = time.monotonic() + 5
    while other.hget(key, "a") is None and time.monotonic() < end:
        time.sleep(0.001)
    assert other.hget(key, "a") == b"1" and other.get(key + ":n") == b"1"
    sent.read()
    sent.read()  # a second read is a no-op
    assert _in_use(redis) == before
    # the connection is sound: the next command on the pool is answered
    assert redis.incr(key + ":n") == 2


def test_sent_transaction_raises_an_error_from_inside_it(redis, settings):
    from worker.main import _SentTransaction

    key = f"{settings.key_prefix}:sent-list"
    redis.rpush(key, "x")
    before = _in_use(redis)
    with redis.pipeline() as pipe:
        pipe.set(key + ":ok", "1")
        pipe.hset(key, "f", "v")  # WRONGTYPE when EXEC runs it
        sent = _SentTransaction(pipe)
    with pytest.raises(ResponseError, match="WRONGTYPE"):
        sent.read()
    assert _in_use(redis) == before
    assert redis.get(key + ":ok") == b"1"  # Redis ran the rest, as a transaction does
    assert redis.ping()


def test_simple_worker_records_the_start_of_a_job(client, settings, redis, rng):
    """A job run by a simple worker (its start sent ahead of the solve) has one attempt,
    its started_at before its ended_at, its first stage written over, and a result."""
    from tests.svc.test_api import _instance

    settings.worker_mode = "simple"
    a, _ = _instance(rng)
    job = client.post("/v1/jobs", json=a).json()
    burst(settings, redis)
    j = client.get(f"/v1/jobs/{job['id']}").json()
    assert j["status"] == "finished" and j["result"]["n_solutions"] == 160
    assert j["attempts"] == 1
    assert j["started_at"] is not None and j["started_at"] <= j["ended_at"]
    assert j["progress"]["stage"] == "done"
    assert _in_use(redis) == 0  # the worker's pool (this client's) holds no connection

"""Fixtures for the API and worker tests: a real Redis, and keys of the test's own.

Redis: REDIS_URL when set (CI starts one), else a private redis-server started here on
a unix socket. Each test gets its own queue and key prefix (and the session its own rq
prefix), and only those keys are deleted afterwards: nothing else is ever flushed.
"""

import functools
import os
import subprocess
import sys
import uuid
import warnings
from pathlib import Path

import pytest
from redis import Redis

from service.config import get_settings
from service.serve import EmbeddedRedis

ROOT = Path(__file__).resolve().parents[2]
RQ_PREFIX = os.environ["RQ_KEY_PREFIX"]
SESSION = f"tftest-{uuid.uuid4().hex[:8]}"


def _delete(r: Redis, pattern: str):
    keys = list(r.scan_iter(match=pattern, count=1000))
    for i in range(0, len(keys), 500):
        r.delete(*keys[i:i + 500])


@pytest.fixture(scope="session")
def redis_url(tmp_path_factory):
    url = os.environ.get("REDIS_URL")
    server = None
    if not url:
        server = EmbeddedRedis(Path(tmp_path_factory.mktemp("redis")))
        url = server.start()
    r = Redis.from_url(url)
    r.ping()
    yield url
    _delete(r, f"{RQ_PREFIX}:*")
    _delete(r, f"{SESSION}*")
    if server is not None:
        server.stop()


@pytest.fixture
def settings(redis_url, monkeypatch):
    """Settings of a test: its own queue and key prefix, read from the environment as a
    worker process would (workers started by the test inherit it)."""
    tag = uuid.uuid4().hex[:8]
    monkeypatch.setenv("REDIS_URL", redis_url)
    monkeypatch.setenv("TRIFOCAL_KEY_PREFIX", f"{SESSION}-{tag}")
    monkeypatch.setenv("TRIFOCAL_QUEUE", f"{SESSION}-q-{tag}")
    monkeypatch.setenv("TRIFOCAL_WORKER_MONITORING_INTERVAL_S", "2")
    monkeypatch.setenv("TRIFOCAL_WORKER_MAINTENANCE_INTERVAL_S", "2")
    get_settings.cache_clear()
    yield get_settings()
    get_settings.cache_clear()


@pytest.fixture
def redis(settings):
    return Redis.from_url(settings.redis_url)


@pytest.fixture
def client(settings, redis):
    from fastapi.testclient import TestClient

    from service.app import create_app

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with TestClient(create_app(settings, redis), raise_server_exceptions=False) as c:
            yield c


@functools.cache
def _warm():
    """Load the witness set and compile the kernels in this process once, so that the
    work horses burst() forks inherit them, as a worker's do (`python -m worker` warms
    alike, with every start system): a job then pays only for its own solve."""
    import numpy as np

    from solver_core.solve import solve
    from solver_core.witness_set import load_witness_set
    from tests.svc.stack import instance

    load_witness_set()
    solve(instance(np.random.default_rng(0))[0], threads=1)


def burst(settings, redis):
    """Run every queued job to its end in this process (rq's forking worker)."""
    from worker.main import build_worker

    _warm()
    build_worker(redis, settings).work(burst=True, logging_level="WARNING")


def worker_process(extra_args=(), **popen):
    """A real `python -m worker` process with the test's environment."""
    return subprocess.Popen([sys.executable, "-m", "worker", *extra_args], cwd=ROOT,
                            env=dict(os.environ), **popen)


@pytest.fixture(scope="session")
def example5():
    import json

    return json.loads((ROOT / "examples" / "example5.json").read_text())

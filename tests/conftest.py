import os
import uuid
import zlib

# rq reads its key prefix once, at import: one prefix per test session, so that tests
# only ever create (and clean up) keys of their own, on whatever Redis REDIS_URL names.
os.environ.setdefault("RQ_KEY_PREFIX", f"rqtest-{uuid.uuid4().hex[:8]}")
# The test process is the only solver running: solves that pass no threads use every CPU
# it may (TRIFOCAL_THREADS' default, 1, is for workers that share a machine).
os.environ.setdefault("TRIFOCAL_THREADS", str(len(os.sched_getaffinity(0))))

import numpy as np
import pytest


@pytest.fixture
def rng(request):
    """One Generator per test, seeded by the test's name: a failure reruns identically."""
    return np.random.default_rng(zlib.crc32(request.node.name.encode()))

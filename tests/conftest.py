import zlib

import numpy as np
import pytest


@pytest.fixture
def rng(request):
    """One Generator per test, seeded by the test's name: a failure reruns identically."""
    return np.random.default_rng(zlib.crc32(request.node.name.encode()))

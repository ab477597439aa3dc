"""The stored pseudo-witness set of T_cal (degree 4912) and its certificates."""

import json
import subprocess
import sys

import numpy as np
import pytest

from solver_core.monodromy import trace_test
from solver_core.witness_set import (
    WitnessSet,
    load_witness_set,
    relative_residuals,
    verify_witness_set,
)


@pytest.fixture(scope="module")
def ws():
    return load_witness_set()


@pytest.fixture(scope="module")
def verified(ws):
    return verify_witness_set(ws)


def test_stored_set_verifies(verified):
    assert verified["ok"], verified
    assert verified["degree"] == 4912  # Theorem 20's degree, found by the computation
    assert verified["distinct"]
    assert verified["max_residual"] < 1e-10
    assert verified["trace_test_residual"] < 1e-8
    assert verified["degenerate_points"] == 0


def test_stored_set_records_its_provenance(ws):
    assert ws.points.shape == (4912, 14) and ws.L.shape == (11, 27)
    assert ws.trace_residual < 1e-8 and ws.paths > 4912
    assert isinstance(ws.seed, int) and ws.code_version
    assert ws.version == load_witness_set().version  # content hash is stable


def test_trace_test_fails_without_one_point(ws):
    rng = np.random.default_rng(ws.seed + 1)
    res, failed = trace_test(ws.system, ws.L, ws.points[:-1], rng, threads=2)
    assert failed == 0
    assert res > 1e-6


def test_points_satisfy_the_slice_and_are_physical_generic(ws):
    res = relative_residuals(ws.system, ws.L, ws.points)
    assert res.max() < 1e-10
    q2q2 = np.einsum("ij,ij->i", ws.points[:, 0:4], ws.points[:, 0:4])
    q3q3 = np.einsum("ij,ij->i", ws.points[:, 4:8], ws.points[:, 4:8])
    # a generic slice meets no non-physical locus: q·q bounded away from 0
    assert np.min(np.abs(q2q2) / np.sum(np.abs(ws.points[:, 0:4]) ** 2, axis=1)) > 1e-8
    assert np.min(np.abs(q3q3) / np.sum(np.abs(ws.points[:, 4:8]) ** 2, axis=1)) > 1e-8


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "solver_core.cli", *args],
                          capture_output=True, text=True, timeout=600)


def test_cli_verify_json():
    p = _cli("witness", "verify", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert {"degree", "distinct", "max_residual", "trace_test_residual"} <= set(out)
    assert out["degree"] == 4912 and out["distinct"] is True


def test_cli_verify_fails_on_an_incomplete_set(ws, tmp_path):
    bad = WitnessSet(ws.points[:-1], ws.L, ws.alpha, ws.beta, ws.gamma, ws.seed,
                     ws.code_version, ws.trace_residual, ws.paths, ws.seconds)
    path = bad.save(tmp_path / "incomplete.npz")
    p = _cli("witness", "verify", "--json", "--path", str(path))
    assert p.returncode == 1
    assert json.loads(p.stdout)["degree"] == 4911


@pytest.mark.slow
def test_build_from_the_seed_reproduces_the_stored_set(ws):
    """The stored file is the project's own output: same seed, same bytes (any threads)."""
    from solver_core.witness_set import build_witness_set

    built = build_witness_set(seed=ws.seed, threads=2)
    assert built.degree == 4912
    assert built.trace_residual < 1e-8
    assert built.version == ws.version

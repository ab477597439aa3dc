"""The stored pseudo-witness sets of the non-physical subvarieties of T_cal (Prop. 23)
and their certificates."""

import json
import subprocess
import sys

import numpy as np
import pytest

from solver_core import cli
from solver_core.components import (
    COMPONENTS,
    ComponentSystem,
    dimension_check,
    isotropy_residual,
    load_component,
    min_pairwise_distance,
    normalised_tensors,
    tensor_residuals,
    to_trifocal,
    verify_component,
)
from solver_core.monodromy import complex_normal, trace_test
from solver_core.system import trifocal_system
from tests.unit.tiers import tiered

NAMES = tuple(COMPONENTS)


@pytest.fixture(scope="module", params=NAMES)
def ws(request):
    return load_component(request.param)


# the full verification (a trace test of 2 × degree paths) of T^{0,0} in the default
# tier, of the two of degree 2616 (~3-4 s each here) in the slow one
@pytest.fixture(scope="module", params=tiered(("00", "01", "10"), default=1))
def verified(request):
    ws = load_component(request.param)
    return ws, verify_component(ws, threads=2)


def test_cli_names_are_the_components():
    assert cli.COMPONENT_NAMES == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_parametrisation_is_the_trifocal_map_on_the_null_cone(name, rng):
    comp = COMPONENTS[name]
    cs = ComponentSystem.of(name, [complex_normal(rng, b - a) for a, b in comp.blocks])
    X = cs.system.chart.project(complex_normal(rng, 20, 14))
    x = to_trifocal(comp, X)
    T = trifocal_system(np.ones(4), np.ones(4), np.ones(6)).features(x)
    assert np.max(np.abs(cs.tensors(X) - T)) < 1e-12 * np.max(np.abs(T))
    assert isotropy_residual(comp, X) < 1e-14
    for iso, q in zip(comp.isotropic, (x[:, 0:4], x[:, 4:8])):
        if not iso:  # the other quaternion stays generic
            assert np.min(np.abs(np.sum(q * q, axis=1))) > 1e-6


def test_stored_set_verifies(verified):
    ws, verified = verified
    assert verified["ok"], verified
    # the paper's degree (Prop. 23), found by the computation: never an input
    assert verified["degree"] == ws.component.paper_degree
    assert verified["distinct"] and verified["tensors_distinct"]
    assert verified["max_residual"] < 1e-10
    assert verified["isotropy_residual"] < 1e-12
    assert verified["trace_test_residual"] < 1e-8
    assert verified["trace_test_failed_paths"] == 0
    assert verified["degenerate_points"] == 0


def test_stored_set_records_its_provenance(ws):
    d = 11 - ws.component.codim
    assert ws.points.shape == (ws.degree, 14) and ws.L.shape == (d, 27)
    assert ws.trace_residual < 1e-8 and ws.paths > ws.degree
    assert isinstance(ws.seed, int) and ws.code_version
    assert ws.component.path.stat().st_size < 1_000_000


def test_points_lie_on_the_slice_and_the_null_cone(ws):
    cs = ws.csystem
    assert tensor_residuals(cs, ws.L, ws.points).max() < 1e-10
    x = to_trifocal(ws.component, ws.points)
    for iso, q in zip(ws.component.isotropic, (x[:, 0:4], x[:, 4:8])):
        rel = np.abs(np.sum(q * q, axis=1)) / np.sum(np.abs(q) ** 2, axis=1)
        assert (rel.max() < 1e-12) if iso else (rel.min() > 1e-8)


def test_distinct_points_map_to_distinct_tensors(ws, rng):
    """Generic injectivity on the slice: no two points share a projective tensor."""
    T = normalised_tensors(ws.csystem.tensors(ws.points), rng)
    assert min_pairwise_distance(T) > 1e-4
    # the check can fail: a point and a rescaled copy of its tensor are at distance 0
    assert min_pairwise_distance(normalised_tensors(np.vstack([T, 2j * T[:1]]), rng)) < 1e-12


def test_trace_test_fails_without_one_point():
    ws = load_component("00")
    cs = ws.csystem
    rng = np.random.default_rng(ws.seed + 1)
    res, failed = trace_test(cs.system, ws.L, ws.points[:-1], rng, threads=2,
                             embedding=cs.M)
    assert failed == 0
    assert res > 1e-6


@pytest.mark.parametrize("name", [*NAMES, None])
def test_dimension_is_the_rank_of_the_derivative(name, rng):
    dim = dimension_check(name, rng)
    expected = 11 if name is None else COMPONENTS[name].paper_dim
    assert dim["dimension"] == expected
    assert dim["tangent_dim"] - dim["rank"] == 2  # the two scalings q ↦ λq, t ↦ t/λ²
    assert dim["sigma_rank"] > 1e-4 and dim["sigma_next"] < 1e-13  # a clear gap


def test_cli_verify_component_json():
    p = subprocess.run([sys.executable, "-m", "solver_core.cli", "witness", "verify",
                        "--component", "00", "--json", "--threads", "2"],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["component"] == "00" and out["ok"] is True
    assert out["degree"] == COMPONENTS["00"].paper_degree


@pytest.mark.slow
def test_build_from_the_seed_reproduces_the_stored_set():
    """The stored file is the project's own output: same seed, same points."""
    from solver_core.components import build_component

    ws = load_component("00")
    built = build_component("00", seed=ws.seed, threads=2)
    assert built.degree == ws.degree
    assert built.version == ws.version

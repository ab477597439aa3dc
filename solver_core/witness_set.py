"""The pseudo-witness set of the calibrated trifocal variety (Theorem 20): build, store,
load, verify.

One versioned file holds the points (q2, q3, t2, t3 on the patches), the slice L, the
patches, the seed, the code version and the trace-test certificate; everything else
(problem solvers, start systems, the service) loads it through load_witness_set().
"""

import json
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from . import __version__
from .monodromy import PointSet, complex_normal, is_degenerate, monodromy_solve, trace_test
from .provenance import content_version
from .settings import solver_threads
from .system import trifocal_system
from .tolerances import DISTINCT_CHART_TOL, PATCH_TOL, TRACE_TOL, WITNESS_RESIDUAL_TOL
from .tracker import DEFAULT

FORMAT_VERSION = 1
DEFAULT_PATH = Path(__file__).parent / "data" / "witness_set.npz"
DEFAULT_SEED = 20261212


class PatchedPoints:
    """Solutions of the trifocal system on fixed patches α·q2 = 1, β·q3 = 1,
    γ·(t2, t3) = 1 (fields points, alpha, beta, gamma): the witness set and the start
    systems."""

    @property
    def degree(self):
        return len(self.points)

    @property
    def system(self):
        return trifocal_system(self.alpha, self.beta, self.gamma)


@dataclass
class WitnessSet(PatchedPoints):
    """Slice points of T_cal ∩ V(L) pulled back to (q2, q3, t2, t3) on the patches."""

    points: np.ndarray  # (degree, 14)
    L: np.ndarray  # (11, 27)
    alpha: np.ndarray  # patch α·q2 = 1
    beta: np.ndarray  # patch β·q3 = 1
    gamma: np.ndarray  # patch γ·(t2, t3) = 1
    seed: int
    code_version: str
    trace_residual: float
    paths: int
    seconds: float

    @cached_property
    def version(self):
        """Content hash: identifies exactly which points and slice produced an answer
        (hashed once per loaded set: ~2 ms, which every solve would pay)."""
        return content_version(FORMAT_VERSION,
                               (self.points, self.L, self.alpha, self.beta, self.gamma))

    def save(self, path=DEFAULT_PATH):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(format_version=FORMAT_VERSION, seed=self.seed,
                    code_version=self.code_version, trace_residual=self.trace_residual,
                    paths=self.paths, seconds=self.seconds, degree=self.degree)
        np.savez_compressed(path, points=self.points, L=self.L, alpha=self.alpha,
                            beta=self.beta, gamma=self.gamma, meta=json.dumps(meta))
        return path


_cache = {}


def load_witness_set(path=DEFAULT_PATH):
    """Load (once per process) the stored witness set."""
    path = Path(path)
    key = str(path.resolve())
    if key not in _cache:
        if not path.exists():
            raise FileNotFoundError(
                f"no witness set at {path}; build one with `trifocal witness build`")
        with np.load(path) as f:
            meta = json.loads(str(f["meta"]))
            if meta["format_version"] != FORMAT_VERSION:
                raise ValueError(f"{path}: format {meta['format_version']}, "
                                 f"expected {FORMAT_VERSION}")
            _cache[key] = WitnessSet(f["points"], f["L"], f["alpha"], f["beta"], f["gamma"],
                                     int(meta["seed"]), meta["code_version"],
                                     float(meta["trace_residual"]), int(meta["paths"]),
                                     float(meta["seconds"]))
    return _cache[key]


def build_witness_set(seed=DEFAULT_SEED, threads=None, progress=None, options=DEFAULT):
    """Monodromy from one random point until the trace test certifies completeness.

    The count is whatever the computation finds (4912 is the paper's degree, never an
    input). Raises RuntimeError if the trace test does not certify the set.
    """
    rng = np.random.default_rng(seed)
    alpha, beta, gamma = complex_normal(rng, 4), complex_normal(rng, 4), complex_normal(rng, 6)
    system = trifocal_system(alpha, beta, gamma)
    threads = threads or solver_threads()
    t0 = time.perf_counter()
    res = monodromy_solve(system, rng, options=options, threads=threads, progress=progress,
                          trace_tol=TRACE_TOL)
    seconds = time.perf_counter() - t0
    if not res.certified:
        raise RuntimeError(f"trace test did not certify {len(res.points)} points "
                           f"(residual {res.trace_residual:.2e})")
    ws = WitnessSet(res.points, res.L0, alpha, beta, gamma, seed, __version__,
                    res.trace_residual, res.paths, seconds)
    ws.build_stats = res
    return ws


def relative_residuals(system, L, X):
    """Backward error max_a |(LΦ)_a| / Σ_e |L_ae Φ_e| of each row of X."""
    phi = system.features(X)
    num = np.abs(phi @ L.T)
    den = np.abs(phi)[:, None, :] * np.abs(L)[None, :, :]
    return np.max(num / den.sum(axis=2), axis=1)


def verify_witness_set(ws, threads=None, seed=None, options=DEFAULT):
    """Recompute every certificate of a stored set. Returns a dict with 'ok'."""
    system = ws.system
    threads = threads or solver_threads()
    res = relative_residuals(system, ws.L, ws.points)
    n_distinct = len(PointSet(system.n, DISTINCT_CHART_TOL).add(ws.points))
    degenerate = int(np.sum(is_degenerate(system, ws.points)))
    patch = system.chart.residual(ws.points)
    rng = np.random.default_rng(ws.seed + 1 if seed is None else seed)
    t0 = time.perf_counter()
    trace_res, trace_failed = trace_test(system, ws.L, ws.points, rng, options, threads)
    out = {
        "degree": int(ws.degree),
        "distinct": bool(n_distinct == ws.degree),
        "max_residual": float(res.max()),
        "trace_test_residual": float(trace_res),
        "trace_test_failed_paths": int(trace_failed),
        "degenerate_points": degenerate,
        "patch_residual": float(patch),
        "seconds": round(time.perf_counter() - t0, 2),
        "witness_set": ws.version,
    }
    out["ok"] = bool(out["distinct"] and out["max_residual"] < WITNESS_RESIDUAL_TOL
                     and trace_res < TRACE_TOL and trace_failed == 0 and degenerate == 0
                     and patch < PATCH_TOL)
    return out

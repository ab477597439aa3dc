"""Start systems of the optimal solvers (DESIGN §7; the seed paper's closing remark).

For problem w: one generic complex instance p0 (canonical correspondences), solved by the
witness method, and its deg(w) solutions. Any instance p1 is then solved by tracking
only deg(w) paths of the same randomised system while the data moves p0 → p1:
every data vector follows v(s) = (1 − s)·γ·v0 + s·v1, so the Prop. 13 rows (trilinear
in the three views) and L(s) = randomiser · rows(s) are cubic in s.

This module stores and loads start systems and builds their data homotopies; building
and certifying them is solver_core.start_build.
"""

import itertools
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .geometry import constraint_rows, stacked_rows
from .problems import PROBLEMS, REGISTRY, START_SYSTEM_DIR, start_system_path
from .provenance import content_version
from .tolerances import START_LOAD_RESIDUAL
from .tracker import DATA, refine, track_polynomial
from .witness_set import PatchedPoints

FORMAT_VERSION = 1
DEFAULT_DIR = START_SYSTEM_DIR


def data_rows_polynomial(randomizer, corr0, corr1, gamma):
    """Coefficients C (4, 11, 27) of L(s) = randomiser · rows(v(s)), exact.

    Rows are trilinear in the views: with v(s) = a + s·b (a = γ·v0, b = v1 − γ·v0)
    the coefficient of s^k sums the rows with b in k of the three slots.
    """
    C = []
    for k in range(4):
        blocks = []
        for (kind, v0), (kind1, v1) in zip(corr0, corr1):
            assert kind == kind1
            a = [gamma * np.asarray(x, complex) for x in v0]
            b = [np.asarray(y, complex) - ax for y, ax in zip(v1, a)]
            acc = 0
            for S in itertools.combinations(range(3), k):
                views = tuple(b[i] if i in S else a[i] for i in range(3))
                acc = acc + constraint_rows(kind, views)
            blocks.append(acc)
        C.append(randomizer @ np.vstack(blocks))
    return np.array(C)


@dataclass
class StartSystem(PatchedPoints):
    """A solved generic complex instance of one problem, on fixed patches."""

    name: str
    data: np.ndarray  # (n_corr, 3, 3) complex: canonical views, canonical order
    points: np.ndarray  # (degree, 14) solutions of randomiser · rows(p0) · vec(T) = 0
    alpha: np.ndarray
    beta: np.ndarray
    gamma: np.ndarray
    seed: int
    code_version: str
    certificate: dict
    stored_version: str | None = None  # hash of the file's arrays, set by load

    @property
    def problem(self):
        return REGISTRY[self.name]

    def correspondences(self):
        return [(k, tuple(v)) for k, v in zip(self.problem.kinds, self.data)]

    @property
    def version(self):
        """Content hash of what is stored (points as complex64, as in the file)."""
        return self.stored_version or content_version(
            FORMAT_VERSION, (self.data, self.points.astype(np.complex64), self.alpha,
                             self.beta, self.gamma))

    def homotopy_to(self, corr1, gamma):
        """C (4, 11, 27) of the data homotopy p0 → corr1 (canonical order)."""
        return data_rows_polynomial(self.problem.randomizer(), self.correspondences(),
                                    corr1, gamma)

    def track_to(self, corr1, gamma, deadline=None, threads=1, options=DATA, paths=None,
                 progress=None):
        """Track the deg(w) start solutions (or those indexed by paths) to the instance
        corr1 (canonical order); progress as tracker.track's."""
        C = self.homotopy_to(corr1, gamma)
        C /= np.linalg.norm(C[0], axis=1, keepdims=True)[None]  # scale rows only
        X0 = self.points if paths is None else self.points[paths]
        return track_polynomial(self.system, C, X0, options, threads=threads,
                                deadline=deadline, progress=progress)

    def save(self, directory=DEFAULT_DIR):
        path = start_system_path(self.name, directory)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(format_version=FORMAT_VERSION, name=self.name, seed=self.seed,
                    code_version=self.code_version, certificate=self.certificate)
        # complex64 halves the file; load() polishes back to full precision by Newton
        np.savez_compressed(path, data=self.data, points=self.points.astype(np.complex64),
                            alpha=self.alpha, beta=self.beta, gamma=self.gamma,
                            meta=json.dumps(meta))
        return path


# The polish of load() (4 Newton steps on every start point) is most of a worker's start
# (4.3 s of 4.5 s for the 66 systems on a quiet core here): its result is kept in a
# cache, keyed by the stored arrays' hash and the source of the code that polishes.
POLISH_SOURCES = ("start_systems.py", "tracker.py", "system.py", "geometry.py",
                  "kinds.py", "tolerances.py")


def polish_cache_dir() -> Path:
    """$XDG_CACHE_HOME/trifocal/start_systems, else ~/.cache/trifocal/start_systems."""
    import os

    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "trifocal" / "start_systems"


@lru_cache(maxsize=1)
def _polish_code_version() -> str:
    import hashlib

    h = hashlib.sha256(np.__version__.encode())
    here = Path(__file__).parent
    for name in POLISH_SOURCES:
        try:
            h.update((here / name).read_bytes())
        except OSError:  # moved: the version still changes
            h.update(name.encode())
    return h.hexdigest()[:12]


def _polish_cache_path(ss) -> Path:
    return polish_cache_dir() / f"{ss.name}.{ss.stored_version}.{_polish_code_version()}.npy"


def _cached_polish(ss):
    """The polished points from the cache, or None. They must be the stored points to
    the stored precision (complex64), so a cache entry of other points is never used."""
    try:
        X = np.load(_polish_cache_path(ss), allow_pickle=False)
    except (OSError, ValueError):
        return None
    if X.shape != ss.points.shape or X.dtype != np.complex128 or not np.all(np.isfinite(X)):
        return None
    scale = np.maximum(np.abs(ss.points), 1.0)
    if not np.all(np.abs(X - ss.points) <= 1e-5 * scale):
        return None
    return X


def _store_polish(ss):
    import os
    import tempfile

    path = _polish_cache_path(ss)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.save(f, ss.points, allow_pickle=False)
        os.replace(tmp, path)  # atomic: a concurrent loader sees the whole file or none
    except OSError:
        pass  # no cache (read-only home): polish on every load


def _load(path, use_cache=True):
    with np.load(path) as f:
        meta = json.loads(str(f["meta"]))
        if meta["format_version"] != FORMAT_VERSION:
            raise ValueError(f"{path}: format {meta['format_version']}")
        ss = StartSystem(meta["name"], f["data"], f["points"].astype(np.complex128),
                         f["alpha"], f["beta"], f["gamma"], int(meta["seed"]),
                         meta["code_version"], meta["certificate"])
    ss.stored_version = ss.version  # before polishing changes the points' low bits
    X = _cached_polish(ss) if use_cache else None
    if X is not None:
        ss.points = X
        return ss
    ss.points, res = refine(ss.system, stacked_rows(ss.correspondences()), ss.points, iters=4)
    # a sanity check that points and data belong together (the certificate was made
    # at build time); ill-conditioned solutions polish to ~1e-12 only
    if not np.all(res < START_LOAD_RESIDUAL):
        raise ValueError(f"{path}: {int(np.sum(res >= START_LOAD_RESIDUAL))} start points "
                         "do not polish")
    if use_cache:
        _store_polish(ss)
    return ss


@lru_cache(maxsize=None)
def _load_cached(path_str, mtime):
    return _load(Path(path_str))


def load_start_system(name, directory=DEFAULT_DIR):
    """The stored start system of a canonical problem name, or None if not built."""
    path = start_system_path(name, directory)
    if not path.exists():
        return None
    return _load_cached(str(path.resolve()), path.stat().st_mtime_ns)


def available(directory=DEFAULT_DIR):
    """Names of the problems whose start systems are stored."""
    return [p.name for p in PROBLEMS if start_system_path(p.name, directory).exists()]

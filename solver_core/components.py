"""The non-physical subvarieties of T_cal (Definition/Proposition 23): pseudo-witness
sets by monodromy and the trace test, generic injectivity, and dimensions.

T^{0,1}, T^{1,0}, T^{0,0} are the closures of the images of the parametrisation
restricted to q2·q2 = 0, to q3·q3 = 0, and to both (names "01", "10", "00"; the paper
states degrees 2616, 2616, 1296 and dimensions 10, 10, 9).

A quaternion with q·q = 0 is a rank-1 2×2 matrix (DESIGN §3's quaternion ↔ 2×2
correspondence, det = q·q): [[a+ib, c+id], [−c+id, a−ib]] = u·vᵀ, u, v ∈ C², so q is
bilinear in (u, v) and, with one affine patch on u and one on v, the null cone is
parametrised one to one. vec(T) is then a polynomial in the coordinates (u, v or q, t2,
t3), written as M·Φ(x) for a vector Φ of monomials and a constant matrix M; the
monomial kernel tracks it (no kernel of its own) and monodromy takes M as its
embedding, so every slice — the witness slice, the loops' vertices, the trace test's
pencil — is a random linear form on vec(T), pulled back to the monomials. (Adding the
quadric as a fixed row of the trifocal kernel instead would need a kernel change and
a monodromy that leaves some rows in place.)
"""

import argparse
import json
import shlex
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.linalg import null_space, svd
from scipy.spatial import cKDTree

from . import __version__
from .monodromy import (
    PointSet,
    ambient,
    complex_normal,
    is_degenerate,
    monodromy_solve,
    trace_test,
)
from .provenance import content_version, provenance
from .settings import solver_threads
from .system import (
    KIND_MONOMIAL,
    KIND_TRIFOCAL,
    N_TRIFOCAL_FEATURES,
    Chart,
    System,
    residual_and_jacobian,
    rotation_into,
)
from .tolerances import (
    DISTINCT_CHART_TOL,
    PATCH_TOL,
    RANK_TOL,
    TRACE_TOL,
    WITNESS_RESIDUAL_TOL,
)
from .tracker import DEFAULT

FORMAT_VERSION = 1
DATA_DIR = Path(__file__).parent / "data" / "components"
DEFAULT_SEED = 20261223
# |q·q| / |q|² of a stored point's isotropic quaternion(s): rounding of the bilinear
# map u vᵀ → q only (it is 0 identically)
ISOTROPY_TOL = 1e-12


@dataclass(frozen=True)
class Component:
    """One subvariety: which of q2, q3 is isotropic, and the paper's statement."""

    name: str
    isotropic: tuple  # (q2·q2 = 0, q3·q3 = 0)
    paper_degree: int  # Definition/Proposition 23, for comparison only
    paper_dim: int

    @property
    def label(self):
        return f"T^{{{self.name[0]},{self.name[1]}}}"

    @property
    def blocks(self):
        """(start, stop) of each affine patch in the component's 14 coordinates: u, v
        (2 + 2) for an isotropic quaternion, q (4) otherwise, then (t2, t3) (6)."""
        out, start = [], 0
        for iso in self.isotropic:
            sizes = (2, 2) if iso else (4,)
            for size in sizes:
                out.append((start, start + size))
                start += size
        out.append((start, start + 6))
        return tuple(out)

    @property
    def codim(self):
        return sum(self.isotropic)

    @property
    def path(self):
        return DATA_DIR / f"T{self.name}.npz"


COMPONENTS = {c.name: c for c in (Component("01", (True, False), 2616, 10),
                                  Component("10", (False, True), 2616, 10),
                                  Component("00", (True, True), 1296, 9))}


# ----------------------------------------------------------------------------------
# the parametrisation: vec(T) = M · monomials(x)


class _Poly:
    """A polynomial in 14 variables as {exponent tuple: coefficient} (exact here: the
    coefficients are ±1, ±i, ±2, ±1/2 and their products)."""

    def __init__(self, terms):
        self.terms = {e: c for e, c in terms.items() if c != 0}

    @classmethod
    def var(cls, j, n=14):
        return cls({tuple(int(v == j) for v in range(n)): 1.0 + 0j})

    def __add__(self, other):
        out = dict(self.terms)
        for e, c in other.terms.items():
            out[e] = out.get(e, 0) + c
        return _Poly(out)

    def __neg__(self):
        return _Poly({e: -c for e, c in self.terms.items()})

    def __sub__(self, other):
        return self + (-other)

    def __mul__(self, other):
        if not isinstance(other, _Poly):
            return _Poly({e: c * other for e, c in self.terms.items()})
        out = {}
        for e1, c1 in self.terms.items():
            for e2, c2 in other.terms.items():
                e = tuple(a + b for a, b in zip(e1, e2))
                out[e] = out.get(e, 0) + c1 * c2
        return _Poly(out)

    __rmul__ = __mul__


def null_quaternion(u, v):
    """q with [[a+ib, c+id], [−c+id, a−ib]] = u vᵀ (so q·q = det = 0), for arrays
    whose last axis has length 2 (numbers or _Poly objects)."""
    p, m = u[..., 0] * v[..., 0], u[..., 1] * v[..., 1]  # a + ib, a − ib
    r, s = u[..., 0] * v[..., 1], u[..., 1] * v[..., 0]  # c + id, −c + id
    return np.stack([(p + m) * 0.5, (p - m) * -0.5j, (r - s) * 0.5, (r + s) * -0.5j],
                    axis=-1)


def _quaternions(comp, x):
    """(q2, q3, t2, t3) of component coordinates x (..., 14), numbers or _Poly."""
    q = []
    for iso, start in zip(comp.isotropic, (0, 4)):
        q.append(null_quaternion(x[..., start:start + 2], x[..., start + 2:start + 4])
                 if iso else x[..., start:start + 4])
    return q[0], q[1], x[..., 8:11], x[..., 11:14]


def to_trifocal(comp, X):
    """Points in the component's coordinates → (q2, q3, t2, t3) ∈ C^14 (unnormalised)."""
    return np.concatenate(_quaternions(comp, np.asarray(X, np.complex128)), axis=-1)


@lru_cache(maxsize=None)
def parametrisation(name):
    """(E, M): vec(T)(x) = M · (Π_v x_v^E[e, v])_e for the component's coordinates x.

    Expanded exactly (T[i,j,k] = R2[j,i]·t3[k] − t2[j]·R3[k,i], rotation_into's
    formulas on polynomials); the monomials in lexicographic order of exponents.
    """
    comp = COMPONENTS[name]
    x = np.empty(14, object)
    x[:] = [_Poly.var(j) for j in range(14)]
    q2, q3, t2, t3 = _quaternions(comp, x)
    R2 = np.empty((3, 3), object)
    R3 = np.empty((3, 3), object)
    rotation_into.py_func(*q2, R2)
    rotation_into.py_func(*q3, R3)
    T = [R2[j, i] * t3[k] - t2[j] * R3[k, i]
         for i in range(3) for j in range(3) for k in range(3)]
    monomials = sorted({e for p in T for e in p.terms})
    col = {e: c for c, e in enumerate(monomials)}
    M = np.zeros((N_TRIFOCAL_FEATURES, len(monomials)), np.complex128)
    for r, p in enumerate(T):
        for e, c in p.terms.items():
            M[r, col[e]] = c
    E = np.array(monomials, np.int64)
    E.setflags(write=False)
    M.setflags(write=False)
    return E, M


@dataclass(frozen=True)
class ComponentSystem:
    """The monomial system of one component on its patches, and M (vec T = M·Φ)."""

    component: Component
    patches: tuple  # one coefficient vector per block of component.blocks
    system: System
    M: np.ndarray

    @classmethod
    def of(cls, name, patches):
        comp = COMPONENTS[name]
        E, M = parametrisation(name)
        blocks = [(a, b, np.asarray(c, np.complex128))
                  for (a, b), c in zip(comp.blocks, patches)]
        chart = Chart.patches(14, blocks)
        system = System(KIND_MONOMIAL, E.shape[0], chart, E)
        return cls(comp, tuple(c for _, _, c in blocks), system, M)

    def tensors(self, X):
        """vec(T) (27) of component points X."""
        return ambient(self.system, np.atleast_2d(X), self.M)


# ----------------------------------------------------------------------------------
# the stored pseudo-witness sets


@dataclass
class ComponentWitnessSet:
    """Slice points of T^{..} ∩ V(L) in the component's coordinates on its patches; L
    are forms on vec(T)."""

    name: str
    points: np.ndarray  # (degree, 14)
    L: np.ndarray  # (10 or 9, 27)
    patches: tuple
    seed: int
    code_version: str
    trace_residual: float
    paths: int
    failed: int
    loops: int
    seconds: float

    @property
    def degree(self):
        return len(self.points)

    @property
    def component(self):
        return COMPONENTS[self.name]

    @property
    def csystem(self):
        return ComponentSystem.of(self.name, self.patches)

    @property
    def version(self):
        return content_version(FORMAT_VERSION, (self.points, self.L, *self.patches))

    def save(self, path=None):
        path = Path(path or self.component.path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(format_version=FORMAT_VERSION, component=self.name, seed=self.seed,
                    code_version=self.code_version, trace_residual=self.trace_residual,
                    paths=self.paths, failed=self.failed, loops=self.loops,
                    seconds=self.seconds, degree=self.degree)
        np.savez_compressed(path, points=self.points, L=self.L,
                            patches=np.concatenate(self.patches), meta=json.dumps(meta))
        return path


def load_component(name=None, path=None):
    """The stored set of component name (or the file at path)."""
    if path is None:
        path = COMPONENTS[name].path
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no component witness set at {path}; build one with "
                                f"`trifocal witness build --component {name}`")
    with np.load(path) as f:
        meta = json.loads(str(f["meta"]))
        if meta["format_version"] != FORMAT_VERSION:
            raise ValueError(f"{path}: format {meta['format_version']}, "
                             f"expected {FORMAT_VERSION}")
        comp = COMPONENTS[meta["component"]]
        if name is not None and comp.name != name:
            raise ValueError(f"{path} holds component {comp.name}, not {name}")
        flat = f["patches"]
        patches = tuple(flat[a:b] for a, b in comp.blocks)  # blocks tile 0..14
        return ComponentWitnessSet(comp.name, f["points"], f["L"], patches,
                                   int(meta["seed"]), meta["code_version"],
                                   float(meta["trace_residual"]), int(meta["paths"]),
                                   int(meta["failed"]), int(meta["loops"]),
                                   float(meta["seconds"]))


def build_component(name, seed=DEFAULT_SEED, threads=None, progress=None, options=DEFAULT):
    """Monodromy on the component from one random point until the trace test (forms on
    vec(T)) certifies the set; the count is what the computation finds. Raises
    RuntimeError if it is not certified."""
    comp = COMPONENTS[name]
    rng = np.random.default_rng(seed)
    patches = tuple(complex_normal(rng, b - a) for a, b in comp.blocks)
    cs = ComponentSystem.of(name, patches)
    threads = threads or solver_threads()
    t0 = time.perf_counter()
    res = monodromy_solve(cs.system, rng, options=options, threads=threads,
                          progress=progress, trace_tol=TRACE_TOL, embedding=cs.M)
    seconds = time.perf_counter() - t0
    if not res.certified:
        raise RuntimeError(f"{comp.label}: trace test did not certify {len(res.points)} "
                           f"points (residual {res.trace_residual:.2e})")
    return ComponentWitnessSet(name, res.points, res.L0, cs.patches, seed, __version__,
                               res.trace_residual, res.paths, res.failed, res.loops,
                               seconds)


# ----------------------------------------------------------------------------------
# checks


def tensor_residuals(cs, L, X):
    """Backward error max_a |(L·T)_a| / Σ_e |L_ae T_e| of each point's tensor T."""
    T = cs.tensors(X)
    num = np.abs(T @ L.T)
    den = np.abs(T)[:, None, :] * np.abs(L)[None, :, :]
    return np.max(num / den.sum(axis=2), axis=1)


def isotropy_residual(comp, X):
    """max |q·q| / |q|² over the points' isotropic quaternions (0 on the component)."""
    x = to_trifocal(comp, X)
    r = 0.0
    for iso, sl in zip(comp.isotropic, (slice(0, 4), slice(4, 8))):
        if iso:
            q = x[:, sl]
            r = max(r, float(np.max(np.abs(np.sum(q * q, axis=1))
                                    / np.sum(np.abs(q) ** 2, axis=1))))
    return r


def normalised_tensors(T, rng):
    """Each tensor as a point of projective space: unit norm, ℓ(T) real positive for
    one random form ℓ (a representative that does not depend on T's scale)."""
    ell = complex_normal(rng, T.shape[1])
    z = T @ ell
    return T / np.linalg.norm(T, axis=1)[:, None] * (np.conj(z) / np.abs(z))[:, None]


def min_pairwise_distance(Y):
    """Smallest ‖y_a − y_b‖ over distinct rows of a complex array."""
    tree = cKDTree(np.hstack([Y.real, Y.imag]))
    dist, _ = tree.query(np.hstack([Y.real, Y.imag]), k=2)
    return float(np.min(dist[:, 1]))


def dimension_check(name, rng):
    """Rank of dΦ at a random point of the restricted locus {q·q = 0} ⊂ C^14.

    The derivative of x = (q2, q3, t2, t3) ↦ vec(T) on the tangent space of the locus
    (13 or 12 dimensions, no patches); its rank is the dimension of the affine cone
    over the image, so dim = rank − 1 (the two scalings q2 → λq2, t3 → t3/λ² and
    q3 → μq3, t2 → t2/μ² are its kernel). name None: the whole of T_cal.
    """
    iso = (False, False) if name is None else COMPONENTS[name].isotropic
    if name is None:
        x = complex_normal(rng, 14)
    else:
        cs = ComponentSystem.of(name, [complex_normal(rng, b - a)
                                       for a, b in COMPONENTS[name].blocks])
        x = to_trifocal(cs.component, cs.system.chart.project(complex_normal(rng, 14)))
    phi = np.zeros(27, np.complex128)
    F = np.zeros(27, np.complex128)
    J = np.zeros((27, 14), np.complex128)
    work = np.zeros(27 * 14 + 200, np.complex128)
    residual_and_jacobian(KIND_TRIFOCAL, np.zeros((0, 0), np.int64),
                          np.eye(27, dtype=np.complex128), x, phi, F, J, work)
    rows = []
    for flag, start in zip(iso, (0, 4)):
        if flag:
            g = np.zeros(14, np.complex128)
            g[start:start + 4] = 2 * x[start:start + 4]
            rows.append(g)
    B = null_space(np.array(rows)) if rows else np.eye(14)
    s = svd(J @ B, compute_uv=False)
    rank = int(np.sum(s > RANK_TOL * s[0]))
    return {"tangent_dim": int(B.shape[1]), "rank": rank, "dimension": rank - 1,
            "sigma_rank": float(s[rank - 1] / s[0]),
            "sigma_next": float(s[rank] / s[0]) if rank < len(s) else 0.0,
            "singular_values": [float(v / s[0]) for v in s]}


def verify_component(ws, threads=None, seed=None, options=DEFAULT):
    """Recompute every certificate of a stored set. Returns a dict with 'ok'.

    Points distinct on the chart; tensors distinct as projective points (generic
    injectivity of the restricted map on the slice); residuals on vec(T); the
    isotropy constraint; the trace test on a fresh pencil (seed: ws.seed + 1).
    """
    cs = ws.csystem
    threads = threads or solver_threads()
    rng = np.random.default_rng(ws.seed + 1 if seed is None else seed)
    res = tensor_residuals(cs, ws.L, ws.points)
    n_distinct = len(PointSet(14, DISTINCT_CHART_TOL).add(ws.points))
    Tn = normalised_tensors(cs.tensors(ws.points), rng)
    tensor_gap = min_pairwise_distance(Tn)
    t0 = time.perf_counter()
    trace_res, trace_failed = trace_test(cs.system, ws.L, ws.points, rng, options,
                                         threads, embedding=cs.M)
    out = {
        "component": ws.name,
        "degree": int(ws.degree),
        "distinct": bool(n_distinct == ws.degree),
        "min_tensor_distance": tensor_gap,
        "tensors_distinct": bool(tensor_gap > DISTINCT_CHART_TOL),
        "max_residual": float(res.max()),
        "isotropy_residual": isotropy_residual(ws.component, ws.points),
        "trace_test_residual": float(trace_res),
        "trace_test_failed_paths": int(trace_failed),
        "degenerate_points": int(np.sum(is_degenerate(cs.system, ws.points,
                                                      embedding=cs.M))),
        "patch_residual": float(cs.system.chart.residual(ws.points)),
        "seconds": round(time.perf_counter() - t0, 2),
        "witness_set": ws.version,
    }
    out["ok"] = bool(out["distinct"] and out["tensors_distinct"]
                     and out["max_residual"] < WITNESS_RESIDUAL_TOL
                     and out["isotropy_residual"] < ISOTROPY_TOL
                     and trace_res < TRACE_TOL and trace_failed == 0
                     and out["degenerate_points"] == 0 and out["patch_residual"] < PATCH_TOL)
    return out


# ----------------------------------------------------------------------------------
# the report: results/prop23.md and .json


def report(build=False, threads=None, seed=DEFAULT_SEED):
    """Rows of the Proposition 23 table (building and saving each set when build)."""
    rows = []
    for name, comp in COMPONENTS.items():
        if build:
            ws = build_component(name, seed=seed, threads=threads)
            ws.save()
        else:
            ws = load_component(name)
        v = verify_component(ws, threads=threads)
        dim = dimension_check(name, np.random.default_rng(ws.seed + 2))
        rows.append({"component": name, "label": comp.label,
                     "constraint": " and ".join(q for q, iso in
                                                zip(("q2·q2 = 0", "q3·q3 = 0"),
                                                    comp.isotropic) if iso),
                     "paper_dimension": comp.paper_dim, "paper_degree": comp.paper_degree,
                     **dim,
                     "degree": ws.degree, "build_trace_residual": ws.trace_residual,
                     "loops": ws.loops, "paths": ws.paths, "failed_paths": ws.failed,
                     "build_seconds": round(ws.seconds, 1), "seed": ws.seed, **v})
    main_dim = dimension_check(None, np.random.default_rng(seed + 2))
    return rows, main_dim


def markdown(rows, main_dim, prov):
    lines = [
        "# Definition/Proposition 23: the non-physical subvarieties of T_cal", "",
        "Pseudo-witness sets of T^{0,1} (q2·q2 = 0), T^{1,0} (q3·q3 = 0) and T^{0,0} "
        "(both): monodromy from one random point, completeness by the trace test on a "
        "pencil of forms on vec(T); an isotropic quaternion is parametrised as u vᵀ "
        "(solver_core/components.py). Dimension: rank of dΦ on the tangent space of "
        "{q·q = 0} ⊂ C^14 at a random point, minus 1 (the cone); σ are relative to σ1. "
        "Injectivity: the smallest distance between two points' tensors, each "
        "normalised as a projective point (unit norm, fixed phase).", "",
        f"Machine: {prov['machine']['arch']}, {prov['machine']['cpus']} cores, Python "
        f"{prov['machine']['python']}, shared with other jobs ({prov['date']}). Commit: "
        f"`{prov['commit']}`. Command: `{prov['command']}`.", "",
        "| component | constraint | dimension (rank − 1) | σ_rank / σ_next | degree found "
        "(paper) | trace residual (build / verify) | min tensor distance | max residual "
        "| loops / paths / failed | build s | verify s | seed | stored set |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['constraint']} | {r['dimension']} ({r['rank']} of "
            f"{r['tangent_dim']}; paper {r['paper_dimension']}) | "
            f"{r['sigma_rank']:.1e} / {r['sigma_next']:.1e} | {r['degree']} "
            f"({r['paper_degree']}) | {r['build_trace_residual']:.1e} / "
            f"{r['trace_test_residual']:.1e} | {r['min_tensor_distance']:.2e} | "
            f"{r['max_residual']:.1e} | {r['loops']} / {r['paths']} / {r['failed_paths']} | "
            f"{r['build_seconds']} | {r['seconds']} | {r['seed']} | `{r['witness_set']}` |")
    lines += ["", f"Control, T_cal itself: rank {main_dim['rank']} of "
              f"{main_dim['tangent_dim']}, dimension {main_dim['dimension']} "
              f"(σ_rank {main_dim['sigma_rank']:.1e}, σ_next {main_dim['sigma_next']:.1e}).",
              "", "Every row verified: "
              + ", ".join(f"{r['label']} {'ok' if r['ok'] else 'FAILED'}" for r in rows)
              + " (`trifocal witness verify --component NAME`).", ""]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m solver_core.components",
                                description="Proposition 23 table")
    p.add_argument("--build", action="store_true",
                   help="rebuild the three sets (and overwrite the packaged files)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default=None, help="write OUT.md and OUT.json")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = p.parse_args(argv)
    rows, main_dim = report(args.build, args.threads)
    prov = provenance()
    prov["command"] = shlex.join(["python", "-m", "solver_core.components", *argv])
    md = markdown(rows, main_dim, prov)
    print(md)
    if args.out:
        Path(args.out + ".md").write_text(md)
        Path(args.out + ".json").write_text(json.dumps(
            {"provenance": prov, "rows": rows, "t_cal_dimension": main_dim}, indent=1) + "\n")
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())

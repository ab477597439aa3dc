"""The endpoint filters of DESIGN §6: which endpoints of a tracking run are solutions.

Applied in order to the endpoints that reached s = 1:
  1. in L_special: every stacked row (not only the randomised 11) to L_SPECIAL_TOL,
     then Gauss–Newton on all rows (isolated exact solutions sharpen to ~1e-16);
  2. physical: neither quaternion isotropic beyond the endpoint's accuracy;
  3. tight: the Theorem 8 residual ≤ TIGHT_TOL at a regular endpoint;
  4. distinct: configurations compared modulo the sign of t (fixed by the normal form).
Then finish_solutions fixes the sign of real translations by cheirality and adds the
checks that only warn (collinear centres, epipoles). Tolerances: solver_core.tolerances.
"""

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .cameras import (
    centre_ratios,
    cheirality_many,
    epipole_warnings,
    is_real,
    normal_forms,
    reference_camera,
    tight_residuals,
)
from .monodromy import PointSet
from .result import Solution, solution_keys
from .tolerances import (
    BOTH_ISOTROPIC_TOL,
    CENTRES_TOL,
    DISTINCT_TOL,
    L_SPECIAL_TOL,
    PHYSICAL_ERROR,
    PHYSICAL_TOL,
    SOLUTION_COND_MAX,
    TIGHT_TOL,
)
from .tracker import Code, refine

STAGES = ("endpoints", "in_L_special", "physical", "tight", "distinct")
# codes of paths that reached s = 1 (a singular or inaccurate endpoint may still be a
# solution the refinement sharpens)
REACHED = (Code.SUCCESS, Code.SINGULAR_ENDPOINT, Code.ACCURACY_LIMIT)
STOPPED_BY_DEADLINE = (Code.TIME_LIMIT, Code.NOT_STARTED)


def empty_stages():
    return dict.fromkeys(STAGES, 0)


@dataclass
class Filtered:
    """What the filters keep of one tracking run."""

    solutions: list  # distinct certified Solutions, each with the path that found it
    stages: dict  # how many endpoints passed each filter
    timed_out: int  # paths stopped by the deadline
    failed: int  # paths that did not reach s = 1
    candidates: list  # the certified solutions before the distinct filter
    singular_near_solutions: int = 0  # tight residual, but at a singular endpoint

    def duplicate_paths(self):
        """Paths whose solution another path also reached (one of them jumped); only
        the optimal method's retrack needs them, so they are found on demand."""
        return duplicate_paths(self.candidates)


def isotropy(q):
    """|q·q| / |q|² per row: 0 on the non-physical locus, 1 for a real quaternion."""
    return np.abs(np.einsum("ij,ij->i", q, q)) / np.einsum("ij,ij->i", q, q.conj()).real


def physical_mask(X, cond):
    """Endpoints that are physical: neither quaternion isotropic beyond its error.

    A regular point of a non-physical locus (q2·q2 = 0 or q3·q3 = 0) has q·q = 0 to
    within its forward error, condition × PHYSICAL_ERROR, while a genuine solution of
    real data can sit as close as 1e-8 to such a locus (rotation entries ~1e8) and be
    well conditioned. Points of the T ≡ 0 family (both quaternions isotropic) stall at
    q·q/|q|² ≈ 1e-9..1e-6 with any condition estimate: both isotropic within
    BOTH_ISOTROPIC_TOL is non-physical.
    """
    cond = np.minimum(np.asarray(cond, float), SOLUTION_COND_MAX)  # beyond: dropped as singular
    thr = np.maximum(PHYSICAL_TOL, PHYSICAL_ERROR * cond)
    i2, i3 = isotropy(X[:, 0:4]), isotropy(X[:, 4:8])
    return (np.minimum(i2, i3) > thr) & (np.maximum(i2, i3) > BOTH_ISOTROPIC_TOL)


def filter_endpoints(system, rows, corr, r, paths=None):
    """The filters of DESIGN §6 on a TrackResult r of the square system `system`, for
    the stacked rows `rows` of the canonical correspondences `corr`. paths[i] is the
    path (start point) index of r's row i (default: i), recorded in each Solution."""
    reached = np.isin(r.codes, REACHED)
    timed_out = int(np.sum(np.isin(r.codes, STOPPED_BY_DEADLINE)))
    failed = int(np.sum(~reached))
    X = r.x[reached]
    cond = r.condition[reached]
    path = (np.arange(len(r.codes)) if paths is None else np.asarray(paths))[reached]
    stages = empty_stages()
    stages["endpoints"] = int(len(X))

    # 1. in L_special: every stacked row, relative to the sizes of row and tensor
    phi = system.features(X)
    rn = np.linalg.norm(rows, axis=1)
    res_rows = np.abs(phi @ rows.T) / (rn[None, :] * np.linalg.norm(phi, axis=1)[:, None])
    keep = res_rows.max(axis=1) <= L_SPECIAL_TOL
    X, cond, path = X[keep], cond[keep], path[keep]
    stages["in_L_special"] = int(len(X))
    # Gauss–Newton on all stacked rows: isolated exact solutions sharpen to ~1e-16
    X, _ = refine(system, rows, X, iters=4)

    # 2. physical: neither quaternion isotropic, beyond the endpoint's accuracy
    keep = physical_mask(X, cond)
    X, cond, path = X[keep], cond[keep], path[keep]
    stages["physical"] = int(len(X))

    # 3. tight Theorem 8 checks on the normalised configurations
    if len(X):
        R2s, R3s, ts = normal_forms(X)
        res = tight_residuals(corr, R2s, R3s, ts)
    else:
        res = np.zeros(0)
    # a solution is a regular endpoint: spurious near-solutions (tight residual
    # 1e-13..1e-11 even after refinement, on excess components of L_special when
    # #PPP > 0) all sat at singular endpoints (condition ≥ 1e12)
    ok = (res <= TIGHT_TOL) & (cond <= SOLUTION_COND_MAX)
    singular_near = int(np.sum((res <= TIGHT_TOL) & ~ok))
    sols = [Solution(R2s[i], R3s[i], ts[i, :3], ts[i, 3:], is_real(R2s[i], R3s[i], ts[i]),
                     float(res[i]), x=X[i], path=int(path[i])) for i in np.flatnonzero(ok)]
    stages["tight"] = len(sols)

    # 4. distinct (modulo the translation sign, fixed in the normal form)
    candidates = sols
    if sols:
        keys = solution_keys(sols)
        keep = PointSet(keys.shape[1], DISTINCT_TOL).add_mask(keys)
        sols = [s for s, k in zip(sols, keep) if k]
    stages["distinct"] = len(sols)
    return Filtered(sols, stages, timed_out, failed, candidates, singular_near)


def merge_solutions(a, b):
    """a plus the solutions of b that are not in a (same DISTINCT_TOL as the filter);
    a and b are each distinct already (filter_endpoints' last stage)."""
    if not b or not a:  # nothing to compare: skip the tree (10 ms at 272 solutions)
        return list(a) + list(b)
    ps = PointSet(24, DISTINCT_TOL)
    if a:
        ps.add(solution_keys(a))
    new = ps.add_mask(solution_keys(b))
    return list(a) + [s for s, k in zip(b, new) if k]


def duplicate_paths(sols, tol=DISTINCT_TOL):
    """Paths whose solution coincides with another path's (one of them jumped)."""
    if len(sols) < 2:
        return []
    keys = solution_keys(sols)
    scale = np.maximum(1.0, np.abs(keys).max(axis=1))
    tree = cKDTree(np.hstack([keys.real, keys.imag]))
    dup = set()
    for i, j in tree.query_pairs(r=2 * tol * scale.max(), p=np.inf):
        if np.max(np.abs(keys[i] - keys[j])) <= tol * max(scale[i], scale[j]):
            dup.update((sols[i].path, sols[j].path))
    return sorted(dup)


def cheirality_signs(R2, R3, t2, t3, corr):
    """The sign of N real translations by cheirality (cameras.cheirality_many; a view's
    data (3,) for all or (N, 3), as cameras.tight_residuals): (t2, t3 negated where
    more points are behind than in front, cheiral (N,): True when every triangulated
    point is in front, None where no correspondence has two point views)."""
    A = reference_camera(len(R2), float)
    B = np.concatenate([R2, t2[:, :, None]], axis=2)
    C = np.concatenate([R3, t3[:, :, None]], axis=2)
    front, back, total = cheirality_many(A, B, C, corr)
    # negating t keeps every image and reverses every depth
    sign = np.where((total > 0) & (back > front), -1.0, 1.0)[:, None]
    cheiral = [bool(max(f, b) == n) if n else None for f, b, n in zip(front, back, total)]
    return sign * t2, sign * t3, cheiral


def finish_real(R2, R3, t2, t3, corr):
    """finish_solutions on N real configurations as arrays: (t2, t3 with the sign
    cheirality picks, cheiral per row, warnings per row)."""
    t2, t3, cheiral = cheirality_signs(R2, R3, t2, t3, corr)
    return t2, t3, cheiral, _warnings(R2, R3, np.concatenate([t2, t3], axis=1), corr)


def _warnings(R2, R3, t, corr):
    ratios = centre_ratios(R2, R3, t)
    epi = epipole_warnings(R2, R3, t, corr)
    out = []
    for ratio, w in zip(ratios, epi):
        if ratio < CENTRES_TOL:
            w = [f"centres nearly collinear (σ3/σ1 = {ratio:.1e}): Theorem 8's "
                 "equations may not cut out the multi-view variety", *w]
        out.append(w)
    return out


def finish_solutions(sols, corr):
    """Sign of real translations by cheirality, then the checks that only warn."""
    real = [s for s in sols if s.real]
    if real:
        t2, t3, cheiral = cheirality_signs(
            np.array([s.R2.real for s in real]), np.array([s.R3.real for s in real]),
            np.array([s.t2.real for s in real]), np.array([s.t3.real for s in real]), corr)
        for s, a, b, c in zip(real, t2, t3, cheiral):
            s.R2, s.R3, s.t2, s.t3 = s.R2.real, s.R3.real, a, b
            if c is not None:
                s.cheiral = c
    if not sols:
        return
    R2 = np.array([s.R2 for s in sols], complex)
    R3 = np.array([s.R3 for s in sols], complex)
    t = np.array([np.concatenate([s.t2, s.t3]) for s in sols], complex)
    for s, w in zip(sols, _warnings(R2, R3, t, corr)):
        s.warnings.extend(w)

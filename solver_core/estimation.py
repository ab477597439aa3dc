"""Robust estimation of three calibrated cameras from many noisy point and line tracks
with outliers: LO-RANSAC over the anchor problems' minimal samples, MSAC scoring, and
a final robust refinement (solver_core.refine).

The loop (one process, one thread, seeded: the same request and seed give the same
answer unless the time limit cuts it short):

1. Samples. Each batch of BATCH samples is drawn for one of the request's problems
   (round robin over options.problems, by default the first applicable of
   estimation_input.PREFERENCE: 3PPP+1PPL for points, 3PPP+1LLL with 3 points and a
   line, then 1PPP+4LLL, then 5LLL+1PLL). Tracks within a sample are distinct. Line-
   heavy data (estimation_input.uses_junctions: fewer than 10 point tracks and
   options.junctions "auto", or junctions true) add junction tracks to the point
   tracks samples draw from: where two line tracks' image lines meet in all three
   views (solver_core.junctions), a point track if the two 3D lines meet, an outlier
   otherwise. Samples of 3PPP+1PPL from them replace the line problems, whose anchor
   solvers succeed on 0.3-8 % of samples with one try (their detour sets; < 1 %
   before), and with problems ["5LLL+1PLL"] and no junctions the same 40-segment scenes
   came within 2° on 7 / 2 / 1 of 10 (object / forward / sideways) against 7 / 4 / 2
   with junctions (bench/estimate.py, 2026-12-25): measured on bench/estimate.py's
   line-heavy scenes (40 segments, 25 % wrong, 1 px), 5-60 % of junction tracks (median
   28 %) were consistent with the true cameras in forward and sideways scenes, 3-12 % in
   object scenes. A junction only proposes models: scores, local optimisation and the
   refinement use the request's own tracks. options.problems may name a point problem
   that only junction tracks make applicable (3PPP+1PPL from segments alone).
2. Minimal solves. solver "anchor" (and "auto"): one real path per anchor tried
   (options.anchor_tries, default 1: per correct solution the cheapest,
   results/anchor.md), all samples of a batch in one kernel call; a configuration is
   kept only when every stacked row vanishes, the tight check passes and the sample's
   points are in front of the cameras (the kernels check cheirality before anything
   is scored). solver "optimal": the problem's complete solver, every real solution
   with its points in front. solver "elimination" (and "auto" and "anchor" for
   1PPP+4PPL, as solve()'s anchor method): the
   closed form (solver_core.elimination), exact on every sample, of whose ~5 physical
   solutions only the one nearest the sample's own third-view points is scored. It is
   not auto's default for points: at the default min_iterations both draw the same
   samples, and the closed form's ~120 µs a sample cost more than the anchor solver's
   ~65 µs; with half the tracks wrong, five tracks per sample also need more samples
   than four (bench/estimate.py, 6 scenes a cell, 200 points (+50 lines), 0 and 50 %
   outliers: medians 0.10-0.26 s against 0.11-0.21 s, the same AUC to 0.001 in 11 of 12
   cells). Fallback rule of "auto": when fewer than FALLBACK_RATE of
   the last FALLBACK_WINDOW anchor samples returned any configuration, the next batch
   also solves one sample with the optimal solver (and the window restarts).
3. Scoring: MSAC, Σ min(e², τ_s²) over all tracks, e² the track's squared pixel error
   (solver_core.scoring: the worst of its three views; behind a camera: +inf), at the
   sampling threshold τ_s = SAMPLE_THRESHOLD_FACTOR × threshold_px. A minimal model
   from noisy tracks is off by a few pixels on the other tracks (4 tracks, 3 views:
   1 px of noise moves it by degrees), so at τ itself a near-correct model scores like
   a chance fit; measured with 1 px noise, 200 points, 400 samples, the share of
   samples whose model local optimisation turns into the true pose rose from 4 % to
   15 % (forward, sideways) and from 16 % to 26 % (object) at 2τ.
4. Local optimisation: every minimal model that scores better than every earlier
   minimal model is refined (robust least squares, loss scale τ, LO_NFEV evaluations)
   on its inliers at τ_s and rescored, repeated while that adds inliers (at most
   LO_ROUNDS); the result becomes the best model when its score is lower. (Comparing
   minimal models with the best's local optimisation instead, as the first version
   did, let a wrong basin win: on small objects far away, the depth-reversed
   configuration fits every inlier within τ_s, and once locally optimised no noisy
   minimal model of the true one beat it: 8 of 180 point scenes ended 64-173° off.)
5. Stopping, as PoseLib's RANSAC: after at least min_iterations samples, once
   k = log(1 − success_prob) / log(1 − q) samples have been drawn, or at
   max_iterations, or at the time limit. q is the chance that one sample gives the
   model: the mean over the problems drawn of ŝ Π ε^m, ε the best model's inlier
   fraction of points and lines, m the sample's tracks of each kind, and ŝ the
   minimal solver's success rate on all-inlier samples, estimated as it runs: among
   the samples whose tracks are all inliers of the best model, those whose model had
   at least HIT_SHARE of its inliers, with a Beta prior of mean 0.2 (SUCCESS_PRIOR).
   (Measured as above: a model with ≥ 30 % of the best model's inliers became the
   true pose under local optimisation in 65-86 % of cases, and these hits were as
   frequent as the samples that did: 34 / 24 %, 10.5 / 11 %, 11 / 15 %.) Where the
   point samples draw from junction tracks, ŝ of a point problem is fixed at
   JUNCTION_SOLVER_SUCCESS instead: a wrong model fits many junctions, and the running
   estimate let the rule stop at its minimum on wrong answers (bench/estimate.py's
   line-heavy cells, 120 scenes: 67 → 72 within 2°, the forward and sideways cells'
   median time 0.24-0.42 s → 1.6-2.7 s; the object cells ran to max_iterations before).
6. Final refinement: robust least squares (loss scale τ, REFINE_NFEV evaluations,
   restarted from where it stopped while that lowers the cost, at most
   REFINE_RESTARTS times) over the best model's inliers at τ_s, a fixed set, so that
   its initial and final costs compare (the final is never higher: refine's guarantee). The reported
   inliers and score are at τ = threshold_px, from the final cameras.
7. A model counts only when at least MIN_SUPPORT tracks beyond its sample's are inliers
   (within τ_s); otherwise the status is no_model, with the best support in warnings.
BLAS runs on one thread inside (threadpoolctl): the refinement's small SVDs ran 15×
slower when OpenBLAS threads competed for two busy cores.

Output cameras are in the user's view order: A = [I|0], B = [R_B | t_B] with
|t_B| = 1 (the scale of the reconstruction), C = [R_C | t_C].
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import __version__
from .blas import one_blas_thread
from .estimation_input import (
    CLOSED_FORM,
    ESTIMATION_PROBLEMS,
    EstimationInput,
    applicable_problems,
    parse_estimation,
    parse_estimation_json,
    pooled_points,
    uses_junctions,
)
from .real_checks import camera_array
from .refine import (
    Refinement,
    Tracks,
    normal_form,
    optimal_structure,
    refine,
    residuals_of,
)
from .scoring import errors as track_errors

__all__ = ["EstimationResult", "estimate", "estimate_request", "tracks_of"]

BATCH = 32
SAMPLE_THRESHOLD_FACTOR = 2.0
HIT_SHARE = 0.3
FALLBACK_WINDOW = 256
FALLBACK_RATE = 0.02
LO_NFEV = 20
LO_ROUNDS = 2
# Levenberg–Marquardt steps of a local optimisation (solver_core.bundle: 14-35 steps
# converged from cameras ~1° off)
LO_BUNDLE_STEPS = 40
# ... used when the inliers hold at least this many points; line-only inliers go through
# refine (bench/estimate.py's line-heavy cells, 10 scenes each, with the bundle for
# them too: AUC@10 0.585 / 0.545 / 0.510 against 0.655 / 0.500 / 0.574 in the forward
# and sideways cells; the mixed cells the same or +0.001)
BUNDLE_MIN_POINTS = 10
REFINE_NFEV = 200
REFINE_RESTARTS = 3
# a model must be confirmed by this many tracks beyond its own sample's (a minimal
# sample fits itself exactly: on random pixels the best model had 4 inliers, its own)
MIN_SUPPORT = 5
SUCCESS_PRIOR = (1.0, 4.0)  # Beta(a, b) pseudo counts of hits and misses: mean 0.2
# ŝ of a point problem whose samples draw from junction tracks (module doc, 5): fixed,
# not estimated as it runs. A wrong model fits many junctions (lines constrain little),
# and the samples all-inlier to it keep giving models with ≥ HIT_SHARE of its inliers:
# the running estimate was 0.24-0.43 at three wrong answers of bench/estimate_lines.py's
# 100-segment scenes, which stopped after 512-1536 samples. Measured there and at 40
# segments: an all-inlier junction sample gives a model within 10° in 1.3-6.7 % of
# samples (medians a family), and local optimisation takes 15-72 % of those within 2°:
# 0.2-2 % a sample; this is the top of that range
JUNCTION_SOLVER_SUCCESS = 0.02


@dataclass
class EstimationResult:
    status: str  # "ok" (a model) | "no_model"
    cameras: np.ndarray | None  # (3, 3, 4)
    inliers_points: np.ndarray
    inliers_lines: np.ndarray
    score: float
    iterations: int
    samples: dict
    refinement: dict | None
    rms_px: list | None
    stats: dict
    versions: dict
    stopped: str  # "converged" | "max_iterations" | "time_limit" | "no_model"
    warnings: list = field(default_factory=list)

    @property
    def n_inliers(self):
        return {"points": int(self.inliers_points.sum()), "lines": int(self.inliers_lines.sum())}

    def to_dict(self):
        cams = None if self.cameras is None else [np.round(P, 15).tolist()
                                                  for P in self.cameras]
        return {
            "status": self.status,
            "cameras": cams,
            "inliers": {"points": self.inliers_points.tolist(),
                        "lines": self.inliers_lines.tolist()},
            "n_inliers": self.n_inliers,
            "score": self.score,
            "iterations": self.iterations,
            "samples": self.samples,
            "refinement": self.refinement,
            "rms_px": self.rms_px,
            "stopped": self.stopped,
            "warnings": self.warnings,
            "stats": self.stats,
            "versions": self.versions,
        }


# ----------------------------------------------------------------------------------
# data


def tracks_of(inp: EstimationInput) -> Tracks:
    """A request's tracks as scoring and refinement take them: pixels, K, calibrated
    points (z = 1) and unit calibrated lines (Kᵀ l)."""
    x = _calibrated(inp.K, inp.points)
    l = np.einsum("vji,mvj->mvi", inp.K, inp.lines)
    l = l / np.linalg.norm(l, axis=-1, keepdims=True)
    return Tracks(np.ascontiguousarray(inp.K), np.ascontiguousarray(inp.points),
                  np.ascontiguousarray(x), np.ascontiguousarray(inp.segments),
                  np.ascontiguousarray(l))


def _calibrated(K, px):
    """Pixel point tracks (N, 3, 2) as calibrated points (N, 3, 3), z = 1."""
    h = np.concatenate([px, np.ones(px.shape[:2] + (1,))], axis=-1)
    x = np.einsum("vij,nvj->nvi", np.linalg.inv(K), h)
    return x / x[..., 2:3]


def _draw(rng, n, m, count):
    """(count, m) indices into range(n), distinct within each row."""
    if m == 0:
        return np.zeros((count, 0), np.int64)
    idx = rng.integers(0, n, (count, m))
    while True:
        s = np.sort(idx, axis=1)
        dup = np.any(s[:, 1:] == s[:, :-1], axis=1) if m > 1 else np.zeros(count, bool)
        if not dup.any():
            return idx
        idx[dup] = rng.integers(0, n, (int(dup.sum()), m))


# ----------------------------------------------------------------------------------
# minimal solvers on samples


def _anchor_models(aset, x, l, ip, il, tries):
    """Hypotheses (H, 3, 3, 4) and their sample index (H,), one per sample at most, of
    samples ip of the point tracks x (calibrated) and il of the line tracks l."""
    from .anchors import LAYOUTS, normalise, solve_normalised

    lay = LAYOUTS[aset.problem]
    pts = x[ip] if lay.n_points else np.zeros((len(ip), 0, 3, 3))
    lns = l[il] if lay.n_lines else np.zeros((len(il), 0, 3, 3))
    nd, Q, perm = normalise(lay, pts, lns)
    sols = solve_normalised(aset, nd, Q, perm, tries=tries)
    ok = np.flatnonzero(sols.ok)
    cams = camera_array(sols.R2[ok], sols.t2[ok], sols.R3[ok], sols.t3[ok])
    if not lay.n_points:  # no point to fix the sign of t: score both (scoring's cheirality)
        mirror = cams.copy()
        mirror[:, :, :, 3] *= -1
        cams, ok = np.concatenate([cams, mirror]), np.concatenate([ok, ok])
    return cams, ok


def _elimination_models(x, ip):
    """1PPP+4PPL in closed form (solver_core.elimination) on samples of five point
    tracks: the first is the PPP track; the others give their third-view point as a
    line through it, horizontal and vertical in turn, so that C is constrained in both
    image directions. Of the real solutions with the five points in front of all three
    cameras, per sample the one whose reprojections of those four points come
    nearest to them (the sample's own data decide among its ~5 solutions, so that one
    model per sample is scored, not all): hypotheses (H, 3, 3, 4), sample index (H,)."""
    from .elimination import physical_solutions

    x = x[ip]  # (S, 5, 3, 3)
    pc = x[:, 1:, 2]  # (S, 4, 3) third-view points of the PPL tracks
    lc = np.zeros_like(pc)
    # horizontal through (u, v, 1): (0, 1, −v); vertical: (1, 0, −u)
    lc[:, 0::2, 1], lc[:, 0::2, 2] = 1.0, -pc[:, 0::2, 1] / pc[:, 0::2, 2]
    lc[:, 1::2, 0], lc[:, 1::2, 2] = 1.0, -pc[:, 1::2, 0] / pc[:, 1::2, 2]
    # unpolished: scoring judges them, and the polish doubled the cost (bench/elimination.py)
    cams, own, gap = physical_solutions(x[:, :, 0], x[:, :, 1], x[:, 0, 2], lc,
                                        pc / pc[..., 2:3], polish=False)
    if not len(own):
        return cams, own
    order = np.lexsort((gap, own))  # by sample, then gap: the first of each sample
    first = order[np.r_[True, own[order][1:] != own[order][:-1]]]
    return cams[first], own[first]


def _canonical_sample(problem, x, l):
    """A sample's tracks as the problem's canonical (kind, views) correspondences."""
    n_p, n_l = ESTIMATION_PROBLEMS[problem]
    corr = []
    for i in range(n_p):
        # the PPL tracks: 3PPP+1PPL's last point track, 1PPP+4PPL's all but the first
        is_ppl = (i == n_p - 1) if problem == "3PPP+1PPL" else (problem == "1PPP+4PPL" and i > 0)
        if is_ppl:
            # a line through the third view's point: the horizontal one
            corr.append(("PPL", (x[i, 0], x[i, 1], np.cross(x[i, 2], [1.0, 0.0, 0.0]))))
        else:
            corr.append(("PPP", tuple(x[i])))
    for i in range(n_l):
        if problem == "5LLL+1PLL" and i == n_l - 1:
            a, b, c = l[i, 0]
            corr.append(("PLL", (np.array([-a * c, -b * c, a * a + b * b]), l[i, 1], l[i, 2])))
        else:
            corr.append(("LLL", tuple(l[i])))
    return corr


def _optimal_models(problem, x, l, ip, il, seed, deadline):
    """Every real solution with its sample's points in front, of each sample."""
    from .problems import REGISTRY
    from .solve import solve_canonical

    cams, owner = [], []
    for s in range(len(ip)):
        left = deadline - time.monotonic()
        if left <= 0:
            break
        corr = _canonical_sample(problem, x[ip[s]], l[il[s]])
        res = solve_canonical(REGISTRY[problem], corr, seed=seed + s, method="optimal",
                              time_limit_s=left, real_only=True)
        for sol in res.solutions:
            if sol.real and sol.cheiral is not False:
                c = camera_array(sol.R2[None], sol.t2[None], sol.R3[None], sol.t3[None])[0]
                cams.append(c)
                owner.append(s)
                if sol.cheiral is None:  # no point decides the sign of t: score both
                    c = c.copy()
                    c[:, :, 3] *= -1
                    cams.append(c)
                    owner.append(s)
    if not cams:
        return np.zeros((0, 3, 3, 4)), np.zeros(0, np.int64)
    return np.array(cams), np.array(owner, np.int64)


# ----------------------------------------------------------------------------------
# the point tracks samples draw from


@dataclass
class _PointPool:
    """The point tracks that point samples draw from: the request's own (the first
    n_own), then junction tracks (solver_core.junctions) when the request has too few
    (module doc, 1). Scoring and refinement see only the request's own tracks."""

    x: np.ndarray  # (P, 3, 3) calibrated
    px: np.ndarray  # (P, 3, 2) pixels
    n_own: int

    @property
    def used(self):
        return len(self.x) > self.n_own

    def _junction_errors(self, cams, data):
        return track_errors(cams[None], data.K, self.x[self.n_own:], self.px[self.n_own:],
                            data.l[:0], data.seg[:0])[0]

    def inliers(self, best, data, tau2):
        """The best model's inliers among the pool (own points: its inlier mask)."""
        own = best.inliers[:self.n_own]
        if not self.used:
            return own
        return np.concatenate([own, self._junction_errors(best.cams, data) < tau2])

    def stats(self, cams, data, tau2):
        out = {"used": self.used, "tracks": int(len(self.x) - self.n_own)}
        if self.used and cams is not None:
            out["inliers"] = int(np.sum(self._junction_errors(cams, data) < tau2))
        return out


def _point_pool(data, opt):
    """Own point tracks, plus junction tracks where options.junctions says so
    (estimation_input.uses_junctions)."""
    from .junctions import junction_tracks

    N = len(data.x)
    own = _PointPool(data.x, data.px, N)
    if not uses_junctions(opt["junctions"], opt["problems"], N) or len(data.l) < 2:
        return own
    jpx, _ = junction_tracks(data.seg)
    if pooled_points(N, len(jpx)) == N:
        return own
    return _PointPool(np.ascontiguousarray(np.concatenate([data.x, _calibrated(data.K, jpx)])),
                      np.ascontiguousarray(np.concatenate([data.px, jpx])), N)


# ----------------------------------------------------------------------------------
# RANSAC


class _Best:
    def __init__(self, n_features):
        self.score = math.inf
        self.raw_score = math.inf  # the best minimal model's, before local optimisation
        self.cams = None
        self.inliers = np.zeros(n_features, bool)


def _msac(E, tau2):
    return np.minimum(E, tau2).sum(axis=1)


def _local_optimisation(cams, data, tau, loss, nfev, rounds, scale):
    """(cams, score, errors, refinement) after refining on the inliers within tau
    (loss scale `scale`) while that lowers the MSAC score at tau."""
    tau2 = tau * tau
    E = track_errors(cams[None], data.K, data.x, data.px, data.l, data.seg)[0]
    score = float(np.minimum(E, tau2).sum())
    first = None
    for _ in range(rounds):
        inl = E < tau2
        N = len(data.x)
        if inl.sum() < 6:
            break
        sub = data.subset(inl[:N], inl[N:])
        if loss == "cauchy" and len(sub.px) >= BUNDLE_MIN_POINTS:
            r = _bundle(cams, sub, scale)
        else:
            r = refine(cams, sub, loss=loss, scale=scale, max_nfev=nfev)
        first = first or r
        E2 = track_errors(r.cams[None], data.K, data.x, data.px, data.l, data.seg)[0]
        s2 = float(np.minimum(E2, tau2).sum())
        if not s2 < score:
            break
        grew = (E2 < tau2).sum() > inl.sum()
        cams, E, score = r.cams, E2, s2
        if not grew:
            break
    return cams, score, E, first


def _bundle(cams, tracks, scale):
    """Local optimisation with the default loss: solver_core.bundle's Levenberg–Marquardt
    (structure as variables, eliminated by its Schur complement) from the linear
    structure, as a refine.Refinement. Measured from cameras ~1° off, back to back in
    one process: 150 points 1.3 ms against refine's 7-32 ms at the same minimum (cost
    within 0.02 %); 150 points and 40 lines 6-8 ms against 21-35 ms, at a cost as low
    or lower (refine's 400 evaluations ran out on 4 of 6 scenes)."""
    from .bundle import refine_bundle

    out, c0, c1, steps, _ = refine_bundle(cams, tracks, scale, LO_BUNDLE_STEPS)
    return Refinement(out, c0, c1, int(steps), 0, "bundle adjustment")


def _iterations_needed(best, pool_in, data, problems, success, prob, junctions=False):
    """pool_in: the best model's inliers among the point tracks samples draw from;
    junctions: that pool holds junction tracks (ŝ of a point problem is then
    JUNCTION_SOLVER_SUCCESS)."""
    N = len(data.x)
    if best.cams is None:
        return math.inf
    eps_p = pool_in.mean() if len(pool_in) else 1.0
    eps_l = best.inliers[N:].mean() if len(data.l) else 1.0
    q = 0.0
    for p in problems:
        mp, ml = ESTIMATION_PROBLEMS[p]
        hits, trials = success[p]
        s = (hits + SUCCESS_PRIOR[0]) / (trials + SUCCESS_PRIOR[0] + SUCCESS_PRIOR[1])
        if junctions and mp:
            s = JUNCTION_SOLVER_SUCCESS
        q += s * eps_p ** mp * eps_l ** ml
    q /= len(problems)
    if q <= 0:
        return math.inf
    if q >= 1:
        return 0
    return math.log(1 - prob) / math.log1p(-q)


def run_ransac(inp: EstimationInput, progress=None) -> EstimationResult:
    with one_blas_thread():
        return _run_ransac(inp, progress)


def _run_ransac(inp: EstimationInput, progress=None) -> EstimationResult:
    t0 = time.perf_counter()
    opt = inp.options
    deadline = time.monotonic() + opt["time_limit_s"]
    data = tracks_of(inp)
    N, M = len(data.x), len(data.l)
    tau = float(opt["threshold_px"])
    tau2 = tau * tau
    tau_s = SAMPLE_THRESHOLD_FACTOR * tau
    tau_s2 = tau_s * tau_s
    rng = np.random.default_rng(opt["seed"])
    pool = _point_pool(data, opt)
    problems = opt["problems"] or applicable_problems(len(pool.x), M)[:1]
    NP = len(pool.x)
    solver = opt["solver"]
    samples = {p: 0 for p in problems}
    success = {p: [0, 0] for p in problems}
    counts = {"anchor_samples": 0, "anchor_models": 0, "optimal_samples": 0,
              "optimal_models": 0, "elimination_samples": 0, "elimination_models": 0,
              "fallbacks": 0, "lo_runs": 0, "new_best": 0}
    versions = {"trifocal": __version__, "anchor_sets": {}}
    window = []  # per anchor sample: returned a configuration
    best = _Best(N + M)
    pool_in = np.zeros(NP, bool)
    it, k_needed, stopped = 0, math.inf, "max_iterations"
    min_it, max_it = opt["min_iterations"], opt["max_iterations"]
    batch_no = 0
    while it < max_it:
        if it >= min_it and it >= k_needed:
            stopped = "converged"
            break
        if time.monotonic() >= deadline:
            stopped = "time_limit"
            break
        p = problems[batch_no % len(problems)]
        batch_no += 1
        B = min(BATCH, max_it - it)
        mp, ml = ESTIMATION_PROBLEMS[p]
        ip, il = _draw(rng, NP, mp, B), _draw(rng, M, ml, B)
        hyps, owners = [], []
        if p in CLOSED_FORM and solver in ("elimination", "auto", "anchor"):
            cams, own = _elimination_models(pool.x, ip)
            counts["elimination_samples"] += B
            counts["elimination_models"] += len(own)
            hyps.append(cams)
            owners.append(own)
        elif solver in ("anchor", "auto"):
            from .anchors import load_anchor_set

            aset = load_anchor_set(p)
            if aset is None:
                raise RuntimeError(f"no anchor set stored for {p}")
            versions["anchor_sets"][p] = aset.version
            cams, own = _anchor_models(aset, pool.x, data.l, ip, il, opt["anchor_tries"])
            got = np.zeros(B, bool)
            got[own] = True
            window.extend(got.tolist())
            counts["anchor_samples"] += B
            counts["anchor_models"] += len(own)
            hyps.append(cams)
            owners.append(own)
            if solver == "auto" and len(window) >= FALLBACK_WINDOW:
                if np.mean(window[-FALLBACK_WINDOW:]) < FALLBACK_RATE:
                    c2, o2 = _optimal_models(p, pool.x, data.l, ip[:1], il[:1],
                                             opt["seed"] + it, deadline)
                    counts["fallbacks"] += 1
                    counts["optimal_samples"] += 1
                    counts["optimal_models"] += len(c2)
                    hyps.append(c2)
                    owners.append(o2)
                    window.clear()
        else:
            cams, own = _optimal_models(p, pool.x, data.l, ip, il, opt["seed"] + it,
                                        deadline)
            counts["optimal_samples"] += B
            counts["optimal_models"] += len(own)
            hyps.append(cams)
            owners.append(own)
        it += B
        samples[p] += B
        cams = np.concatenate(hyps) if hyps else np.zeros((0, 3, 3, 4))
        own = np.concatenate(owners) if owners else np.zeros(0, np.int64)
        if len(cams):
            E = track_errors(cams, data.K, data.x, data.px, data.l, data.seg)
            scores = _msac(E, tau_s2)
            h = int(np.argmin(scores))
            # a minimal model is compared with the best minimal model so far, not with
            # the best's local optimisation (module doc, 4)
            if scores[h] < best.raw_score:
                best.raw_score = float(scores[h])
                c, s, e, r = cams[h], float(scores[h]), E[h], None
                if opt["refine"]:
                    counts["lo_runs"] += 1
                    c, s, e, r = _local_optimisation(c, data, tau_s, opt["loss"], LO_NFEV,
                                                     LO_ROUNDS, tau)
                if s < best.score:
                    counts["new_best"] += 1
                    best.cams, best.score, best.inliers = c, s, e < tau_s2
                    pool_in = pool.inliers(best, data, tau_s2)
            # the solver's success on all-inlier samples (module doc, 5)
            n_best = best.inliers.sum()
            all_in = pool_in[ip].all(axis=1) & best.inliers[N + il].all(axis=1)
            model_inl = np.zeros(B)
            np.maximum.at(model_inl, own, (E < tau_s2).sum(axis=1))
            success[p][0] += int(np.sum(all_in & (model_inl >= HIT_SHARE * n_best)))
            success[p][1] += int(np.sum(all_in))
        else:
            n_best = best.inliers.sum()
            if best.cams is not None:
                all_in = pool_in[ip].all(axis=1) & best.inliers[N + il].all(axis=1)
                success[p][1] += int(np.sum(all_in))
        k_needed = _iterations_needed(best, pool_in, data, problems, success,
                                      opt["success_prob"], pool.used)
        if progress is not None:
            progress(it, min(max(k_needed, min_it), max_it), int(best.inliers.sum()))
    if it >= max_it and it >= min_it and it >= k_needed:
        stopped = "converged"

    warnings = []
    refinement, rms = None, None
    support = int(best.inliers.sum())
    need = max(sum(ESTIMATION_PROBLEMS[p]) for p in problems) + MIN_SUPPORT
    if best.cams is not None and support < need:
        warnings.append(f"the best model had {support} inliers within {tau_s:g} px, fewer "
                        f"than its sample plus {MIN_SUPPORT} ({need}): not a model the data "
                        "confirm")
        best.cams = None
    if best.cams is None:
        status, stopped = "no_model", "no_model"
        warnings.append(f"no minimal sample gave a confirmed model in {it} samples")
        cams_out = None
        inl = np.zeros(N + M, bool)
        score = None
    else:
        status = "ok"
        cams_out = normal_form(best.cams)
        E = track_errors(cams_out[None], data.K, data.x, data.px, data.l, data.seg)[0]
        inl = E < tau2
        score = float(np.minimum(E, tau2).sum())
        if opt["refine"]:
            # one robust least squares on a fixed set, the best model's inliers at τ_s:
            # its cost is comparable before and after (and never higher after)
            E0 = track_errors(cams_out[None], data.K, data.x, data.px, data.l, data.seg)[0]
            sel = E0 < tau_s2
            tracks = data.subset(sel[:N], sel[N:])
            r = refine(cams_out, tracks, loss=opt["loss"], scale=tau, max_nfev=REFINE_NFEV)
            first, evaluations = r, r.iterations
            # restarted from where it stopped while that still lowers the cost: the trust
            # region's xtol test can end it early (bench/estimate.py: 2-7 of 20 mixed
            # scenes above the optimum's cost, reached again by a restart)
            for _ in range(REFINE_RESTARTS):
                again = refine(r.cams, tracks, loss=opt["loss"], scale=tau,
                               max_nfev=REFINE_NFEV)
                evaluations += again.iterations
                if not again.final_cost < r.final_cost * (1 - 1e-9):
                    break
                r = again
            cams_out = normal_form(r.cams)
            refinement = {**r.to_dict(), "initial_cost": first.initial_cost,
                          "iterations": evaluations, "tracks": int(sel.sum()),
                          "loss": opt["loss"], "scale_px": tau}
            E = track_errors(cams_out[None], data.K, data.x, data.px, data.l, data.seg)[0]
            inl = E < tau2
            score = float(np.minimum(E, tau2).sum())
        rms = _rms_per_view(cams_out, data, inl)
        if stopped == "time_limit":
            warnings.append(f"time limit of {opt['time_limit_s']:g} s reached after {it} "
                            "samples: the model may not be the best")
        elif stopped == "max_iterations":
            warnings.append(f"max_iterations ({max_it}) reached before the confidence "
                            f"{opt['success_prob']} (needed about {k_needed:.0f} samples)")
    hits = {p: {"all_inlier_samples": success[p][1], "models_from_them": success[p][0]}
            for p in problems}
    stats = {"seconds": round(time.perf_counter() - t0, 4), "seed": opt["seed"],
             "threshold_px": tau, "solver": solver, "problems": problems,
             "iterations_needed": None if not math.isfinite(k_needed) else
             int(math.ceil(k_needed)), **counts, "solver_success": hits,
             "junctions": pool.stats(cams_out, data, tau2)}
    return EstimationResult(status=status, cameras=cams_out, inliers_points=inl[:N].copy(),
                            inliers_lines=inl[N:].copy(),
                            score=None if score is None else float(score),
                            iterations=it, samples=samples, refinement=refinement,
                            rms_px=rms, stats=stats, versions=versions, stopped=stopped,
                            warnings=warnings)


def _rms_per_view(cams, data, inl):
    """Per view: √(mean squared pixel distance) over the inlier tracks' observations (a
    point's reprojection distance, a line's two endpoint distances), with each track's
    optimal 3D feature for the cameras (refine.optimal_structure)."""
    N = len(data.x)
    tr = data.subset(inl[:N], inl[N:])
    if len(tr) == 0:
        return None
    X, P0, D = optimal_structure(cams, tr)
    r = residuals_of(cams, tr, X, P0, D)
    rp = r[:6 * len(X)].reshape(len(X), 3, 2)
    rl = r[6 * len(X):].reshape(len(P0), 3, 2)
    out = []
    for v in range(3):
        sq = np.concatenate([np.sum(rp[:, v] ** 2, axis=1), rl[:, v].ravel() ** 2])
        out.append(round(float(np.sqrt(sq.sum() / (len(X) + 2 * len(P0)))), 6))
    return out


# ----------------------------------------------------------------------------------
# entry points


def estimate(points=None, lines=None, intrinsics=None, options=None, progress=None):
    """Three calibrated cameras from pixel tracks (module doc). points: N×3×2; lines:
    M×3 segments [x1, y1, x2, y2] or homogeneous [a, b, c]; intrinsics: [K_A, K_B, K_C]
    or None (calibrated coordinates); options as the request's. Raises
    payload.InputError for invalid input."""
    def plain(a):
        return a.tolist() if isinstance(a, np.ndarray) else a

    obj = {"points": plain(points), "lines": plain(lines),
           "intrinsics": None if intrinsics is None else [plain(K) for K in intrinsics],
           "options": options}
    return run_ransac(parse_estimation(obj), progress=progress)


def estimate_request(request, progress=None):
    """An estimation request (dict, JSON text or EstimationInput) → EstimationResult."""
    if isinstance(request, EstimationInput):
        inp = request
    elif isinstance(request, (str, bytes)):
        inp = parse_estimation_json(request)
    else:
        inp = parse_estimation(request)
    return run_ransac(inp, progress=progress)

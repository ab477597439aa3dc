"""Robust estimation (solver_core.estimation: LO-RANSAC over the anchor problems, MSAC,
final robust refinement) on synthetic scenes with noise and outliers, against PoseLib's
two-view + absolute-pose pipeline on the same point data.

Cells (scenes from solver_core.scenes.robust_instance, noise --noise px per coordinate;
a wrong match keeps its view A and takes views B and C of another feature):
- points: --points points, families × outlier fractions (--outliers);
- mixed: --points points + --lines lines, families × outlier fractions;
- line-heavy: 2 points + L lines and 0 points + L lines for each L of --heavy-lines
  (default 40 and 100: at 40 the noise floor itself is under 2° on only 30-90 % of the
  scenes, at 100 on 80-100 %), at --heavy-outliers, --heavy-count scenes per family,
  each with time_limit_s = --heavy-time-limit (these often run to the limit).
Scene i of a cell is robust_instance(family, --seed, i, ...) and its RANSAC seed is i:
every number here can be re-run scene by scene.

Per cell: median / p95 of the largest rotation error (B, C) and of the largest
translation-direction error (B, C) in degrees; AUC at 5/10/20° of the pose error
max(rotation, translation) (the area under its recall curve up to the threshold,
divided by the threshold; a failure counts as an infinite error); the fraction of
scenes with pose error < 2°; median / p95 seconds (wall clock of estimate_request,
parsing included) and iterations (minimal samples); refinement violations (final cost
> initial cost: must be 0); inlier precision and recall against the true outlier masks
(points and lines; recall is below 1 even for a perfect model: an inlier with 1 px
noise per coordinate exceeds 2 px in its worst view often). Medians and p95 are order
statistics (the value at or above the quantile), so that failures (∞) stay ∞.

Against the truth, per scene: the noise floor, refine (solver_core.refine.refine, the
estimator's loss, scale and evaluation budget) from the TRUE cameras over the true
inlier tracks (with 0 % outliers: all tracks); its pose error is what the noise alone
leaves, and the ratio ours / floor (median, p95) says how close the estimate came.
"Missed": the floor's cameras have a lower MSAC score at the threshold than ours, so
RANSAC stopped without reaching the true pose's basin. "Above floor cost": our
cameras' robust cost over the true inliers is higher than the floor's; "restart
reaches floor": the same refinement restarted from our cameras gets down to it (the
estimate stopped short of the optimum rather than at another minimum).

Baseline (points only, also on the mixed cells' points): PoseLib
estimate_relative_pose for A-B (max_epipolar_error = threshold), linear two-view
triangulation of its inliers (in front of both cameras), estimate_absolute_pose for C
(max_reproj_error = threshold), PoseLib's other options at their defaults (min 1000,
max 100000 iterations, success_prob 0.9999), RANSAC seed i. PoseLib's t_B is unit and
the triangulated points carry that scale, so C is in the same frame; errors are
translation directions, as for ours. Without PoseLib installed (pip install
'trifocal[bench]'), the baseline is skipped and the output says so.

Reproducibility: one scene of each of the points and mixed kinds estimated twice with
the same seed; the cameras must be identical (the script exits 1 otherwise).

One thread (BLAS, numba and PoseLib). The machine may be shared: quote medians.

  python bench/estimate.py --out results/estimate.json --markdown results/estimate.md
  python bench/estimate.py --count 3 --heavy-count 1          # a quick check
  python bench/estimate.py --options '{"min_iterations": 1000}'  # other estimator options
"""

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import copy  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

# every module the estimator imports lazily (the optimal fallback), now: one snapshot of
# the sources for the whole run, whatever changes on disk meanwhile
import solver_core.anchors  # noqa: E402, F401
import solver_core.problems  # noqa: E402, F401
import solver_core.solve  # noqa: E402, F401
from solver_core.estimation import estimate_request, tracks_of  # noqa: E402
from solver_core.estimation_input import parse_estimation  # noqa: E402
from solver_core.provenance import commit as git_commit  # noqa: E402
from solver_core.refine import refine  # noqa: E402
from solver_core.scenes import pose_errors_deg, robust_instance  # noqa: E402
from solver_core.scoring import errors as track_errors  # noqa: E402

try:
    import poselib
except ImportError:  # the baseline is optional (the bench extra)
    poselib = None

AUC_THRESHOLDS = (5.0, 10.0, 20.0)
GOOD_DEG = 2.0
REFINE_NFEV = 200  # the estimator's final refinement budget (estimation.REFINE_NFEV)
REL_TOL = 1e-3  # relative cost / score difference that counts as higher or lower
SOURCES = ("solver_core/estimation.py", "solver_core/estimation_input.py",
           "solver_core/refine.py", "solver_core/scoring.py", "solver_core/scenes.py",
           "solver_core/anchors.py", "solver_core/solve.py", "solver_core/tracker.py",
           "solver_core/start_systems.py")


# ----------------------------------------------------------------------------------
# metrics


def pose_auc(errors, thresholds=AUC_THRESHOLDS):
    """AUC of the recall curve of errors (inf = failure) up to each threshold, / t."""
    e = np.sort(np.asarray(errors, float))
    n = len(e)
    if n == 0:
        return [None for _ in thresholds]
    recall = np.arange(1, n + 1) / n
    e = np.concatenate([[0.0], e])
    recall = np.concatenate([[0.0], recall])
    out = []
    for t in thresholds:
        last = int(np.searchsorted(e, t))
        x = np.concatenate([e[:last], [t]])
        y = np.concatenate([recall[:last], [recall[last - 1]]])
        out.append(float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2) / t))
    return out


def _num(x, digits=4):
    """A JSON number, None for a non-finite one (an infinite error: a failure)."""
    if x is None:
        return None
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def _q(values, q):
    v = np.asarray([np.inf if x is None else x for x in values], float)
    return _num(np.quantile(v, q, method="higher")) if len(v) else None


def _inf(x):
    return np.inf if x is None else x


def _errors(cams, scene):
    """Our error summary of cameras (3, 3, 4) or None (a failure)."""
    if cams is None:
        return {"rot": None, "trans": None, "pose": None, "detail": None}
    e = pose_errors_deg(np.asarray(cams), scene)
    rot = max(e["rotation_B"], e["rotation_C"])
    tr = max(e["translation_B"], e["translation_C"])
    return {"rot": _num(rot), "trans": _num(tr), "pose": _num(max(rot, tr)),
            "detail": {k: _num(v) for k, v in e.items()}}


def _camera_gap_deg(c1, c2):
    """Largest rotation / translation-direction angle between two camera triples."""
    worst = 0.0
    for v in (1, 2):
        R1, R2 = c1[v][:, :3], c2[v][:, :3]
        c = np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1)
        t1, t2 = c1[v][:, 3], c2[v][:, 3]
        ct = np.clip(t1 @ t2 / (np.linalg.norm(t1) * np.linalg.norm(t2)), -1, 1)
        worst = max(worst, math.degrees(math.acos(c)), math.degrees(math.acos(ct)))
    return worst


def _precision_recall(pred, outlier):
    pred = np.asarray(pred, bool)
    true = ~np.asarray(outlier, bool)
    if len(pred) == 0:
        return None, None
    tp = int(np.sum(pred & true))
    prec = tp / int(pred.sum()) if pred.any() else None
    rec = tp / int(true.sum()) if true.any() else None
    return _num(prec), _num(rec)


# ----------------------------------------------------------------------------------
# ours


def run_ours(inst):
    req = copy.deepcopy(inst.request)
    t0 = time.perf_counter()
    res = estimate_request(req)
    secs = time.perf_counter() - t0
    row = {"status": res.status, "stopped": res.stopped, "seconds": round(secs, 4),
           "estimator_seconds": res.stats.get("seconds"), "iterations": res.iterations,
           "fallbacks": res.stats.get("fallbacks"),
           "anchor_models": res.stats.get("anchor_models"),
           "problems": res.stats.get("problems"), "rms_px": res.rms_px,
           "score": res.score,
           "n_inliers": int(res.inliers_points.sum() + res.inliers_lines.sum())}
    row.update(_errors(res.cameras, inst.scene))
    ref = res.refinement
    if ref is not None:
        row["refine_initial"] = ref["initial_cost"]
        row["refine_final"] = ref["final_cost"]
        row["refine_violation"] = bool(ref["final_cost"] > ref["initial_cost"])
    row["precision_points"], row["recall_points"] = _precision_recall(
        res.inliers_points, inst.outlier_points)
    row["precision_lines"], row["recall_lines"] = _precision_recall(
        res.inliers_lines, inst.outlier_lines)
    return row, res


def truth_reference(inst, threshold, res):
    """The floor: refine (the estimator's loss, scale and budget) from the TRUE cameras
    over the true inlier tracks; its pose error is what the noise leaves (with 0 %
    outliers, all tracks). Also: the MSAC score at the threshold of the floor's cameras
    against ours (lower: RANSAC missed the true pose's basin), and the same refinement
    restarted from our cameras (does ours sit at the optimum, or did it stop short)."""
    inp = parse_estimation(copy.deepcopy(inst.request))
    data = tracks_of(inp)
    tracks = data.subset(~inst.outlier_points, ~inst.outlier_lines)
    true = np.stack(inst.scene.cams)
    t0 = time.perf_counter()
    r = refine(true, tracks, loss=inp.options["loss"], scale=threshold, max_nfev=REFINE_NFEV)
    e = _errors(r.cams, inst.scene)
    E = track_errors(r.cams[None], data.K, data.x, data.px, data.l, data.seg)[0]
    out = {"rot": e["rot"], "trans": e["trans"], "pose": e["pose"],
           "seconds": round(time.perf_counter() - t0, 4), "cost": r.final_cost,
           "refine_violation": bool(r.final_cost > r.initial_cost),
           "score": float(np.minimum(E, threshold * threshold).sum())}
    if res.cameras is None:
        out["missed"] = True
        return out
    out["missed"] = bool(out["score"] < res.score * (1 - REL_TOL))
    out["gap_to_ours_deg"] = _num(_camera_gap_deg(np.asarray(res.cameras), r.cams), 6)
    rs = refine(np.asarray(res.cameras), tracks, loss=inp.options["loss"], scale=threshold,
                max_nfev=REFINE_NFEV)
    e = _errors(rs.cams, inst.scene)
    out["ours_cost"] = rs.initial_cost
    out["restart"] = {"cost": rs.final_cost, "pose": e["pose"], "evaluations": rs.iterations,
                      "reaches_floor": bool(rs.final_cost <= r.final_cost * (1 + REL_TOL))}
    out["ours_above_floor_cost"] = bool(rs.initial_cost > r.final_cost * (1 + REL_TOL))
    return out


# ----------------------------------------------------------------------------------
# PoseLib baseline


def _poselib_camera(K, size):
    w, h = size
    return {"model": "PINHOLE", "width": int(w), "height": int(h),
            "params": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])]}


def _triangulate(xa, xb, R, t):
    """Linear (DLT) triangulation of calibrated points xa, xb (n, 2) from A = [I|0] and
    B = [R|t]; (X (n, 3), in front of both)."""
    PA = np.hstack([np.eye(3), np.zeros((3, 1))])
    PB = np.hstack([R, t[:, None]])
    n = len(xa)
    A = np.empty((n, 4, 4))
    A[:, 0] = xa[:, :1] * PA[2] - PA[0]
    A[:, 1] = xa[:, 1:2] * PA[2] - PA[1]
    A[:, 2] = xb[:, :1] * PB[2] - PB[0]
    A[:, 3] = xb[:, 1:2] * PB[2] - PB[1]
    _, _, Vt = np.linalg.svd(A)
    Xh = Vt[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        X = Xh[:, :3] / Xh[:, 3:]
    zb = X @ R[2] + t[2]
    front = np.isfinite(X).all(axis=1) & (X[:, 2] > 0) & (zb > 0)
    return X, front


def run_poselib(inst, threshold, seed):
    """PoseLib's A-B relative pose, triangulation, C's absolute pose, on the points."""
    px = np.asarray(inst.request["points"], float)
    K = np.asarray(inst.request["intrinsics"], float)
    size = inst.scene.image_size
    cams = [_poselib_camera(K[v], size) for v in range(3)]
    row = {"status": "failed"}
    t0 = time.perf_counter()
    pose_ab, info_ab = poselib.estimate_relative_pose(
        px[:, 0], px[:, 1], cams[0], cams[1],
        {"max_epipolar_error": threshold, "seed": int(seed)}, {})
    inl_ab = np.asarray(info_ab["inliers"], bool)
    R_B, t_B = np.asarray(pose_ab.R), np.asarray(pose_ab.t)
    Kinv = np.linalg.inv(K)
    h = np.concatenate([px, np.ones(px.shape[:2] + (1,))], axis=-1)
    x = np.einsum("vij,nvj->nvi", Kinv, h)
    x = x[..., :2] / x[..., 2:3]
    X, front = _triangulate(x[:, 0], x[:, 1], R_B, t_B)
    use = inl_ab & front
    final = np.zeros(len(px), bool)
    cams_out = None
    if int(use.sum()) >= 4 and np.linalg.norm(t_B) > 0:
        idx = np.flatnonzero(use)
        pose_c, info_c = poselib.estimate_absolute_pose(
            px[idx, 2], X[idx], cams[2], {"max_reproj_error": threshold, "seed": int(seed)},
            {})
        inl_c = np.asarray(info_c["inliers"], bool)
        if inl_c.any():
            final[idx[inl_c]] = True
            cams_out = np.zeros((3, 3, 4))
            cams_out[0, :, :3] = np.eye(3)
            cams_out[1] = np.hstack([R_B, t_B[:, None]])
            cams_out[2] = np.hstack([np.asarray(pose_c.R), np.asarray(pose_c.t)[:, None]])
            row["status"] = "ok"
            row["iterations_C"] = int(info_c["iterations"])
    row["seconds"] = round(time.perf_counter() - t0, 4)
    row["iterations_AB"] = int(info_ab["iterations"])
    row.update(_errors(cams_out, inst.scene))
    row["precision_points"], row["recall_points"] = _precision_recall(
        final, inst.outlier_points)
    return row


# ----------------------------------------------------------------------------------
# cells


def cells(a):
    fams = [f for f in a.families.split(",") if f]
    outl = [float(o) for o in a.outliers.split(",") if o]
    out = []
    for kind, n_p, n_l in (("points", a.points, 0), ("mixed", a.points, a.lines)):
        for o in outl:
            for f in fams:
                out.append({"kind": kind, "family": f, "n_points": n_p, "n_lines": n_l,
                            "outliers": o, "count": a.count, "time_limit_s": a.time_limit})
    hfams = [f for f in a.heavy_families.split(",") if f]
    for n_l in (int(n) for n in str(a.heavy_lines).split(",") if n):
        for kind, n_p in (("lines+2pts", 2), ("lines", 0)):
            for f in hfams:
                out.append({"kind": kind, "family": f, "n_points": n_p,
                            "n_lines": n_l, "outliers": a.heavy_outliers,
                            "count": a.heavy_count, "time_limit_s": a.heavy_time_limit})
    return [c for c in out if c["count"] > 0]


def summarise(rows, key, with_floor):
    """A cell's aggregate of the per-scene rows' `key` (ours / poselib)."""
    rs = [r[key] for r in rows if key in r]
    if not rs:
        return None
    pose = [_inf(r["pose"]) for r in rs]
    auc = pose_auc(pose)
    s = {"scenes": len(rs), "ok": sum(r["status"] == "ok" for r in rs),
         "auc5": _num(auc[0]), "auc10": _num(auc[1]), "auc20": _num(auc[2]),
         "frac_below_2deg": _num(np.mean(np.asarray(pose) < GOOD_DEG)),
         "rot_median": _q([r["rot"] for r in rs], 0.5),
         "rot_p95": _q([r["rot"] for r in rs], 0.95),
         "trans_median": _q([r["trans"] for r in rs], 0.5),
         "trans_p95": _q([r["trans"] for r in rs], 0.95),
         "seconds_median": _q([r["seconds"] for r in rs], 0.5),
         "seconds_p95": _q([r["seconds"] for r in rs], 0.95)}
    if key == "ours":
        s["iterations_median"] = _q([r["iterations"] for r in rs], 0.5)
        s["iterations_p95"] = _q([r["iterations"] for r in rs], 0.95)
        s["refine_violations"] = sum(bool(r.get("refine_violation")) for r in rs)
        s["refined"] = sum("refine_violation" in r for r in rs)
        s["stopped"] = {k: sum(r["stopped"] == k for r in rs)
                        for k in sorted({r["stopped"] for r in rs})}
        s["fallbacks_total"] = sum(r.get("fallbacks") or 0 for r in rs)
    for m in ("precision_points", "recall_points", "precision_lines", "recall_lines"):
        v = [r.get(m) for r in rs if r.get(m) is not None]
        if v:
            s[m + "_median"] = _num(np.median(v))
    if with_floor and key == "ours":
        fl = [r["floor"] for r in rows if "floor" in r]
        if fl:
            ratio = [(_inf(r["ours"]["pose"]) / f["pose"]) if f["pose"] else None
                     for r, f in zip(rows, fl)]
            s["floor"] = {"frac_below_2deg": _num(np.mean([_inf(f["pose"]) < GOOD_DEG
                                                           for f in fl])),
                          "pose_median": _q([f["pose"] for f in fl], 0.5),
                          "pose_p95": _q([f["pose"] for f in fl], 0.95),
                          "ratio_median": _q(ratio, 0.5), "ratio_p95": _q(ratio, 0.95),
                          "gap_median_deg": _q([f.get("gap_to_ours_deg") for f in fl], 0.5),
                          "gap_max_deg": _q([f.get("gap_to_ours_deg") for f in fl], 1.0),
                          "refine_violations": sum(f["refine_violation"] for f in fl),
                          "ours_above_floor_cost": sum(bool(f.get("ours_above_floor_cost"))
                                                       for f in fl),
                          "restart_reaches_floor": sum(
                              bool(f.get("ours_above_floor_cost")
                                   and f["restart"]["reaches_floor"]) for f in fl),
                          "missed": sum(f["missed"] for f in fl),
                          "restart_pose_median": _q([f["restart"]["pose"] for f in fl
                                                     if "restart" in f], 0.5)}
    return s


def run_cell(c, a):
    rows = []
    for i in range(c["count"]):
        opts = {"threshold_px": a.threshold, "seed": i, "time_limit_s": c["time_limit_s"],
                **json.loads(a.options)}
        inst = robust_instance(c["family"], a.seed, i, c["n_points"], c["n_lines"],
                               noise_px=a.noise, outlier_fraction=c["outliers"], options=opts)
        ours, res = run_ours(inst)
        row = {"index": i, "ransac_seed": i,
               "outlier_points": int(inst.outlier_points.sum()),
               "outlier_lines": int(inst.outlier_lines.sum()), "ours": ours}
        row["floor"] = truth_reference(inst, a.threshold, res)
        if poselib is not None and a.poselib and c["n_points"] >= 5:
            row["poselib"] = run_poselib(inst, a.threshold, i)
        rows.append(row)
        msg = {"cell": f"{c['kind']}/{c['family']}/{c['outliers']:g}", "i": i,
               "pose": ours["pose"], "s": ours["seconds"], "it": ours["iterations"],
               "stopped": ours["stopped"]}
        if "poselib" in row:
            msg["poselib_pose"] = row["poselib"]["pose"]
        print(json.dumps(msg), file=sys.stderr, flush=True)
    out = dict(c)
    out["ours"] = summarise(rows, "ours", True)
    out["poselib"] = summarise(rows, "poselib", False)
    out["rows"] = rows
    return out


def reproducibility(a):
    """Estimate one scene of each kind twice with the same seed: identical cameras."""
    out = []
    for kind, n_p, n_l in (("points", a.points, 0), ("mixed", a.points, a.lines)):
        inst = robust_instance("forward", a.seed, 0, n_p, n_l, noise_px=a.noise,
                               outlier_fraction=0.5,
                               options={"threshold_px": a.threshold, "seed": 7,
                                        "time_limit_s": 600})
        r1 = estimate_request(copy.deepcopy(inst.request))
        r2 = estimate_request(copy.deepcopy(inst.request))
        same = (r1.cameras is not None and r2.cameras is not None
                and np.array_equal(r1.cameras, r2.cameras)
                and np.array_equal(r1.inliers_points, r2.inliers_points)
                and np.array_equal(r1.inliers_lines, r2.inliers_lines)
                and r1.iterations == r2.iterations)
        out.append({"kind": kind, "family": "forward", "index": 0, "outliers": 0.5,
                    "ransac_seed": 7, "identical": bool(same),
                    "iterations": [r1.iterations, r2.iterations],
                    "stopped": [r1.stopped, r2.stopped]})
    return out


def warm_up(a):
    """Load the anchor sets and compile the kernels before anything is timed."""
    for n_p, n_l in ((50, 0), (50, 10), (2, 12), (0, 12)):
        inst = robust_instance("object", a.seed + 1, 0, n_p, n_l, noise_px=a.noise,
                               options={"seed": 0, "max_iterations": 64,
                                        "min_iterations": 0, "time_limit_s": 30})
        estimate_request(inst.request)
        if n_p < 5:  # the optimal solver: the fallback of the line-heavy cells
            req = copy.deepcopy(inst.request)
            req["options"].update(solver="optimal", max_iterations=1)
            estimate_request(req)
        if poselib is not None and n_p >= 5:
            run_poselib(inst, a.threshold, 0)


def sources():
    """Content hash of the estimator's sources and whether git tracks them (the commit
    alone may not hold them while they are being written)."""
    root = os.path.join(os.path.dirname(__file__), "..")
    out = {}
    for p in SOURCES:
        path = os.path.join(root, p)
        if not os.path.exists(path):
            continue
        tracked = subprocess.run(["git", "ls-files", "--error-unmatch", p], cwd=root,
                                 capture_output=True).returncode == 0
        with open(path, "rb") as f:
            out[p] = {"sha256": hashlib.sha256(f.read()).hexdigest()[:12],
                      "tracked": tracked}
    return out


# ----------------------------------------------------------------------------------
# targets and markdown


def targets(result):
    cs = result["cells"]
    t = {}
    pts = [c for c in cs if c["kind"] == "points" and c["poselib"]]
    if pts:
        t["points_auc10_vs_poselib"] = [
            {"family": c["family"], "outliers": c["outliers"], "ours": c["ours"]["auc10"],
             "poselib": c["poselib"]["auc10"],
             "pass": c["ours"]["auc10"] >= c["poselib"]["auc10"] - 0.02} for c in pts]
    t["points_median_s_at_50"] = [
        {"family": c["family"], "seconds_median": c["ours"]["seconds_median"],
         "pass": c["ours"]["seconds_median"] is not None
         and c["ours"]["seconds_median"] <= 1.0}
        for c in cs if c["kind"] == "points" and c["outliers"] == 0.5]
    # the floor's own fraction says whether a cell's data allow the target at all: the
    # true cameras refined over the true inliers (the best any estimator can return)
    t["below_2deg_at_25_mixed_and_line_heavy"] = [
        {"kind": c["kind"], "family": c["family"], "n_lines": c["n_lines"],
         "frac_below_2deg": c["ours"]["frac_below_2deg"],
         "floor_frac_below_2deg": (c["ours"].get("floor") or {}).get("frac_below_2deg"),
         "pass": c["ours"]["frac_below_2deg"] >= 0.9}
        for c in cs if c["kind"] != "points" and c["outliers"] == 0.25]
    t["refine_violations"] = sum(c["ours"]["refine_violations"] for c in cs)
    t["reproducible"] = all(r["identical"] for r in result["reproducibility"])
    return t


def _f(x, fmt="{:.3f}"):
    return "∞" if x is None else fmt.format(x)


def _kind(c):
    """A cell's kind with its line count where line-heavy cells come in several."""
    return f"{c['kind']} {c['n_lines']}l" if c["kind"].startswith("lines") else c["kind"]


def _pass(items):
    return f"{sum(i['pass'] for i in items)}/{len(items)} cells pass"


def markdown(result):
    p = result["provenance"]
    at_start = result.get("commit_at_start")
    commit = p.get("commit")
    if at_start and at_start != commit:
        commit = f"{at_start} (sources imported at the start; {commit} when it ended)"
    again = result.get("resummarised")
    if again:
        commit = f"{commit} (summaries recomputed from its rows at {again['commit']})"
    L = ["# Robust estimation: synthetic scenes with noise and outliers", "",
         f"Commit {commit}, `{p.get('command')}`, {p.get('date')}, "
         f"{p.get('machine')}, one thread, {result['total_seconds']:.0f} s in all. "
         f"Scene seed {result['seed']} (scene i of a cell: robust_instance(family, "
         f"{result['seed']}, i, ...), RANSAC seed i), noise {result['noise_px']:g} px, "
         f"threshold {result['threshold_px']:g} px, other estimator options "
         f"{result.get('extra_options') or 'at their defaults'}. Errors in degrees; pose error = "
         "max(rotation, translation direction) over B and C; AUC of the pose error's "
         "recall curve up to 5/10/20°, a failure counting as ∞. Seconds: wall clock of "
         "estimate_request on a shared 2-core machine (noisy: read medians).",
         ""]
    heavy = result.get("heavy_cells_provenance")
    if heavy:  # the line-heavy cells from a later run (--count 0) merged into this one
        L += [f"Line-heavy cells from a later run: commit {heavy.get('commit')}, "
              f"`{heavy.get('command')}`, {heavy.get('date')}: {heavy.get('note', '')}.", ""]
    if result["poselib_version"] is None:
        L += [f"**PoseLib baseline skipped**: {result['poselib_note']}", ""]
    else:
        L += [f"PoseLib {result['poselib_version']}: estimate_relative_pose A-B "
              f"(max_epipolar_error {result['threshold_px']:g} px), linear triangulation "
              "of its inliers, estimate_absolute_pose C (max_reproj_error "
              f"{result['threshold_px']:g} px), on the same points (mixed cells: the "
              "points only); other options at PoseLib's defaults.", ""]
    src = result.get("sources", {})
    untracked = [k for k, v in src.items() if not v["tracked"]]
    if untracked:
        L += ["Sources not yet in the commit when this ran (content hashes in the JSON): "
              + ", ".join(f"`{k}`" for k in untracked) + ".", ""]
    L += ["## Accuracy", "",
          "| cell | family | outliers | scenes | ok | AUC@5 | AUC@10 | AUC@20 | < 2° | "
          "rot med / p95 | trans med / p95 | missed | PoseLib AUC@5 / @10 / @20 | "
          "PoseLib < 2° | PoseLib rot / trans med |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in result["cells"]:
        o, b = c["ours"], c["poselib"]
        pl = ("—", "—", "—")
        if b:
            pl = (f"{_f(b['auc5'])} / {_f(b['auc10'])} / {_f(b['auc20'])}",
                  _f(b["frac_below_2deg"], "{:.2f}"),
                  f"{_f(b['rot_median'])} / {_f(b['trans_median'])}")
        L.append(f"| {c['kind']} ({c['n_points']}p {c['n_lines']}l) | {c['family']} | "
                 f"{c['outliers']:g} | {o['scenes']} | {o['ok']} | {_f(o['auc5'])} | "
                 f"{_f(o['auc10'])} | {_f(o['auc20'])} | "
                 f"{_f(o['frac_below_2deg'], '{:.2f}')} | "
                 f"{_f(o['rot_median'])} / {_f(o['rot_p95'])} | "
                 f"{_f(o['trans_median'])} / {_f(o['trans_p95'])} | "
                 f"{o['floor']['missed'] if o.get('floor') else '—'} | {pl[0]} | {pl[1]} | "
                 f"{pl[2]} |")
    L += ["", "## Time, iterations, inliers, refinement", "",
          "| cell | family | outliers | s med / p95 | PoseLib s med / p95 | "
          "iterations med / p95 | stopped | fallbacks | refine violations | "
          "precision / recall points | precision / recall lines | PoseLib prec / rec |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in result["cells"]:
        o, b = c["ours"], c["poselib"]
        pls = f"{_f(b['seconds_median'])} / {_f(b['seconds_p95'])}" if b else "—"
        plr = (f"{_f(b.get('precision_points_median'))} / "
               f"{_f(b.get('recall_points_median'))}") if b else "—"
        stopped = ", ".join(f"{k} {v}" for k, v in o["stopped"].items())
        pr_p = (f"{_f(o.get('precision_points_median'))} / "
                f"{_f(o.get('recall_points_median'))}") if c["n_points"] else "—"
        pr_l = (f"{_f(o.get('precision_lines_median'))} / "
                f"{_f(o.get('recall_lines_median'))}") if c["n_lines"] else "—"
        L.append(f"| {_kind(c)} | {c['family']} | {c['outliers']:g} | "
                 f"{_f(o['seconds_median'])} / {_f(o['seconds_p95'])} | {pls} | "
                 f"{_f(o['iterations_median'], '{:.0f}')} / "
                 f"{_f(o['iterations_p95'], '{:.0f}')} | {stopped} | "
                 f"{o['fallbacks_total']} | {o['refine_violations']}/{o['refined']} | "
                 f"{pr_p} | {pr_l} | {plr} |")
    L += ["", "## Against the truth: noise floor, search and refinement", "",
          "Floor: refine from the true cameras over the true inlier tracks (the "
          "estimator's loss, scale and evaluation budget); its pose error is what the "
          "noise leaves (0 % outliers: all tracks). Ratio: our pose error / the floor's, "
          "per scene. Gap: the largest angle between our cameras and the floor's. "
          "Missed: scenes where the floor's cameras have a lower MSAC score at the "
          f"threshold than ours (by > {REL_TOL:g} relative; a failure counts): RANSAC "
          "stopped without the true pose's basin. Above floor: our cameras' robust cost "
          "over the true inliers exceeds the floor's (the estimate is not at the "
          "optimum); restart reaches it: the same refinement run again from our "
          "cameras gets down to the floor's cost.", "",
          "| cell | family | outliers | ours pose med | floor pose med / p95 | "
          "< 2° ours / floor | ratio med / p95 | gap med / max ° | missed | "
          "above floor cost | restart reaches floor | floor refine violations |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in result["cells"]:
        f = c["ours"].get("floor")
        if not f:
            continue
        pose_med = _q([r["ours"]["pose"] for r in c["rows"]], 0.5)
        n = len(c["rows"])
        L.append(f"| {_kind(c)} | {c['family']} | {c['outliers']:g} | {_f(pose_med)} | "
                 f"{_f(f['pose_median'])} / {_f(f['pose_p95'])} | "
                 f"{_f(c['ours']['frac_below_2deg'], '{:.2f}')} / "
                 f"{_f(f.get('frac_below_2deg'), '{:.2f}')} | "
                 f"{_f(f['ratio_median'], '{:.2f}')} / {_f(f['ratio_p95'], '{:.2f}')} | "
                 f"{_f(f['gap_median_deg'], '{:.4f}')} / "
                 f"{_f(f['gap_max_deg'], '{:.4f}')} | {f['missed']}/{n} | "
                 f"{f['ours_above_floor_cost']}/{n} | "
                 f"{f['restart_reaches_floor']}/{f['ours_above_floor_cost']} | "
                 f"{f['refine_violations']} |")
    bad = [(c, r) for c in result["cells"] for r in c["rows"]
           if c["n_points"] >= 5 and (r["ours"]["pose"] is None or r["ours"]["pose"] > 5)]
    if bad:
        L += ["", "## Point and mixed scenes with pose error > 5°", "",
              "Score: MSAC at the threshold (lower is better), ours against the floor's "
              "cameras; inliers: ours (points + lines) against the true inliers.", "",
              "| cell | family | outliers | scene | pose error | rot / trans | iterations | "
              "score ours / floor | inliers ours / true | recall points | PoseLib pose |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        for c, r in bad:
            o, fl = r["ours"], r["floor"]
            n_true = (c["n_points"] - r["outlier_points"]) + (c["n_lines"] - r["outlier_lines"])
            pl = r.get("poselib", {}).get("pose") if "poselib" in r else None
            L.append(f"| {c['kind']} | {c['family']} | {c['outliers']:g} | {r['index']} | "
                     f"{_f(o['pose'], '{:.1f}')} | {_f(o['rot'], '{:.1f}')} / "
                     f"{_f(o['trans'], '{:.1f}')} | {o['iterations']} | "
                     f"{_f(o.get('score'), '{:.0f}')} / {_f(fl['score'], '{:.0f}')} | "
                     f"{o.get('n_inliers', '—')} / {n_true} | "
                     f"{_f(o['recall_points'], '{:.2f}')} | "
                     f"{_f(pl, '{:.1f}') if 'poselib' in r else '—'} |")
    t = result["targets"]
    L += ["", "## Targets (issue 13)", ""]
    if "points_auc10_vs_poselib" in t:
        L.append("- Points: AUC@10 ≥ PoseLib's − 0.02: "
                 + _pass(t["points_auc10_vs_poselib"]) + " ("
                 + "; ".join(f"{i['family']} {i['outliers']:g}: {_f(i['ours'])} vs "
                             f"{_f(i['poselib'])}" for i in t["points_auc10_vs_poselib"])
                 + ").")
    if t["points_median_s_at_50"]:
        L.append("- Points, 50 % outliers, median ≤ 1 s: " + _pass(t["points_median_s_at_50"])
                 + " (" + "; ".join(f"{i['family']} {_f(i['seconds_median'])} s"
                                    for i in t["points_median_s_at_50"]) + ").")
    if t["below_2deg_at_25_mixed_and_line_heavy"]:
        items = t["below_2deg_at_25_mixed_and_line_heavy"]
        L.append("- Mixed and line-heavy, 25 % outliers, < 2° on ≥ 90 %: " + _pass(items)
                 + " (ours / the floor's: "
                 + "; ".join(f"{_kind(i)} {i['family']} {_f(i['frac_below_2deg'], '{:.2f}')}"
                             f" / {_f(i.get('floor_frac_below_2deg'), '{:.2f}')}"
                             for i in items) + ").")
        short = [i for i in items if (i.get("floor_frac_below_2deg") or 0) < 0.9]
        if short:
            L.append(f"  In {len(short)} of these cells the floor itself (the true cameras "
                     "refined over the true inliers) is under 2° on fewer than 90 % of "
                     "scenes: there the data allow no estimator to pass.")
    L.append(f"- Refinement never raises the cost: {t['refine_violations']} violations.")
    L.append("- Same seed, same answer: " + ("yes" if t["reproducible"] else "**NO**") + " ("
             + "; ".join(f"{r['kind']}: {'identical' if r['identical'] else 'DIFFERENT'}"
                         for r in result["reproducibility"]) + ").")
    return "\n".join(L) + "\n"


def main():
    ap = parser(__doc__, count=20, seed=2026, noise=1.0, threshold=2.0,
                families="object,forward,sideways", outliers="0,0.25,0.5", points=200,
                lines=50, time_limit=20.0, heavy_count=10,
                heavy_families="object,forward,sideways", heavy_lines="40,100",
                heavy_outliers=0.25, heavy_time_limit=20.0, poselib=1, options="{}",
                markdown="")
    ap.add_argument("--from-json", default="",
                    help="re-summarise the per-scene rows of an earlier --out file (no "
                         "estimation runs) and write --markdown from them")
    a = ap.parse_args()
    if a.from_json:
        with open(a.from_json) as f:
            result = json.load(f)
        for c in result["cells"]:
            c["ours"] = summarise(c["rows"], "ours", True)
            c["poselib"] = summarise(c["rows"], "poselib", False)
        result["targets"] = targets(result)
        # the rows and their provenance are the earlier run's; only the summaries are new
        result["resummarised"] = {"commit": git_commit(),
                                  "command": "python bench/estimate.py --from-json "
                                             f"{a.from_json}"}
        if a.out:
            with open(a.out, "w") as f:
                json.dump(result, f, indent=1)
        if a.markdown:
            with open(a.markdown, "w") as f:
                f.write(markdown(result))
        print(json.dumps(result["targets"], indent=1))
        return
    t_start = time.perf_counter()
    # the commit when the sources were imported (emit records the one at the end: other
    # work may land meanwhile)
    result = {"commit_at_start": git_commit(), "seed": a.seed, "noise_px": a.noise,
              "threshold_px": a.threshold,
              "count": a.count, "heavy_count": a.heavy_count,
              "extra_options": json.loads(a.options),
              "poselib_version": getattr(poselib, "__version__", None) if a.poselib else None,
              "poselib_note": None, "sources": sources()}
    if poselib is None:
        result["poselib_note"] = ("poselib is not installed (pip install 'trifocal[bench]'); "
                                  "no baseline was run")
    elif not a.poselib:
        result["poselib_note"] = "--poselib 0: no baseline was run"
    print(f"poselib: {result['poselib_version'] or result['poselib_note']}", file=sys.stderr)
    warm_up(a)
    result["reproducibility"] = reproducibility(a)
    result["cells"] = [run_cell(c, a) for c in cells(a)]
    result["targets"] = targets(result)
    result["total_seconds"] = round(time.perf_counter() - t_start, 1)
    emit(result, a.out, a.markdown, markdown)
    if not result["targets"]["reproducible"]:
        sys.exit(1)


if __name__ == "__main__":
    main()

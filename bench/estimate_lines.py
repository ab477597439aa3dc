"""Why line-heavy estimation misses: each miss of bench/estimate.py's line-only cells
classified, and the junction samples' minimal models measured.

Per scene (robust_instance(family, --seed, i, 0, --lines, --noise, --outliers), RANSAC
seed i, as bench/estimate.py's line-only cells), the estimator's answer against
bench/estimate.py's noise floor (truth_reference: the estimator's refinement from the
true cameras over the true inlier tracks). A scene is
- ok: the answer is within 2° (pose error max(rotation, translation direction));
- floor: the floor itself is ≥ 2° off (the data cannot give 2°);
- search: the floor's cameras score lower than the answer (MSAC at threshold_px:
  bench/estimate.py's "missed"), so the estimator never reached the true pose's basin;
- objective: otherwise: the wrong answer scores no worse than the floor, and no
  search can fix it.

Junction samples, per scene: the junction tracks (solver_core.junctions) within the
sampling threshold of the true cameras are drawn 4 at a time (--samples all-inlier
samples, seeded) and solved as 3PPP+1PPL by the anchor solver; reported: the share of
samples with a model, the share within 2 / 5 / 10°, and of the models within 10° (at
most 40) how many local optimisation turns into a pose within 2°: with the request's
tracks only (what the estimator does) and with the inlier junction tracks added as
points.

    python bench/estimate_lines.py --out results/estimate_lines.json \\
        --markdown results/estimate_lines.md
"""

import os
import sys
import time

# one thread: BLAS threads spinning beside the tracker distort the seconds
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402
from estimate import GOOD_DEG, truth_reference  # noqa: E402

from solver_core.anchors import load_anchor_set  # noqa: E402
from solver_core.estimation import (  # noqa: E402
    LO_NFEV,
    LO_ROUNDS,
    SAMPLE_THRESHOLD_FACTOR,
    _anchor_models,
    _calibrated,
    _local_optimisation,
    estimate_request,
    tracks_of,
)
from solver_core.estimation_input import parse_estimation  # noqa: E402
from solver_core.junctions import junction_tracks  # noqa: E402
from solver_core.refine import Tracks, normal_form  # noqa: E402
from solver_core.scenes import pose_errors_deg, robust_instance  # noqa: E402
from solver_core.scoring import errors as track_errors  # noqa: E402

FAMILIES = ("object", "forward", "sideways")


def _err(cams, scene):
    return float(pose_errors_deg(cams, scene)["max"])


def junction_models(aset, data, scene, P, tau_s, tau, n_samples, seed):
    jpx, _ = junction_tracks(data.seg)
    out = {"junctions": int(len(jpx))}
    if len(jpx) < 4:
        return {**out, "truth_inliers": 0}
    jx = np.ascontiguousarray(_calibrated(data.K, jpx))
    E = track_errors(P[None], data.K, jx, jpx, data.l[:0], data.seg[:0])[0]
    inl = np.flatnonzero(E < tau_s * tau_s)
    out["truth_inliers"] = int(len(inl))
    if len(inl) < 4:
        return out
    rng = np.random.default_rng(seed)
    ip = np.array([rng.choice(inl, 4, replace=False) for _ in range(n_samples)])
    cams, _ = _anchor_models(aset, jx, data.l, ip, np.zeros((n_samples, 0), np.int64), 1)
    errs = np.array([_err(c, scene) for c in cams])
    out.update({"samples": n_samples, "models": int(len(cams)),
                **{f"within_{d}deg": round(float(np.sum(errs < d)) / n_samples, 4)
                   for d in (2, 5, 10)}})
    near = np.flatnonzero(errs < 10)[:40]
    aug = Tracks(data.K, np.ascontiguousarray(np.concatenate([data.px, jpx[inl]])),
                 np.ascontiguousarray(np.concatenate([data.x, jx[inl]])), data.seg, data.l)
    own = sum(_err(_local_optimisation(cams[k].copy(), data, tau_s, "cauchy", LO_NFEV,
                                       LO_ROUNDS, tau)[0], scene) < 2 for k in near)
    withj = sum(_err(_local_optimisation(cams[k].copy(), aug, tau_s, "cauchy", LO_NFEV,
                                         LO_ROUNDS, tau)[0], scene) < 2 for k in near)
    out.update({"near_models": int(len(near)), "lo_to_2deg_own_tracks": int(own),
                "lo_to_2deg_with_junctions": int(withj)})
    return out


def scene_row(aset, family, seed, i, a):
    inst = robust_instance(family, seed, i, 0, a.lines, a.noise, a.outliers,
                           options={"seed": i, "threshold_px": a.threshold})
    t0 = time.perf_counter()
    res = estimate_request(inst.request)
    secs = time.perf_counter() - t0
    floor = truth_reference(inst, a.threshold, res)
    err = _err(res.cameras, inst.scene) if res.cameras is not None else float("inf")
    if err < GOOD_DEG:
        verdict = "ok"
    elif floor["pose"] >= GOOD_DEG:
        verdict = "floor"
    elif floor["missed"]:
        verdict = "search"
    else:
        verdict = "objective"
    row = {"family": family, "scene": i, "verdict": verdict, "error_deg": round(err, 3),
           "floor_error_deg": round(floor["pose"], 3),
           "score": None if res.score is None else round(res.score, 2),
           "floor_score": round(floor["score"], 2), "iterations": res.iterations,
           "stopped": res.stopped, "seconds": round(secs, 3),
           "junctions_used": res.stats["junctions"]}
    data = tracks_of(parse_estimation(inst.request))
    tau = a.threshold
    row["junction_samples"] = junction_models(
        aset, data, inst.scene, normal_form(np.stack(inst.scene.cams)),
        SAMPLE_THRESHOLD_FACTOR * tau, tau, a.samples, 1000 + i)
    return row


def summarise(rows):
    out = {}
    for fam in FAMILIES:
        rs = [r for r in rows if r["family"] == fam]
        if not rs:
            continue
        js = [r["junction_samples"] for r in rs if "within_2deg" in r["junction_samples"]]
        near = sum(j["near_models"] for j in js)
        out[fam] = {
            "scenes": len(rs),
            **{v: sum(r["verdict"] == v for r in rs)
               for v in ("ok", "floor", "objective", "search")},
            "junction_truth_inlier_share_median": round(float(np.median(
                [r["junction_samples"]["truth_inliers"] / max(1, r["junction_samples"]
                                                               ["junctions"]) for r in rs])), 3),
            **{f"sample_within_{d}deg_median": round(float(np.median(
                [j[f"within_{d}deg"] for j in js])), 4) if js else None for d in (2, 5, 10)},
            "near_models": near,
            "lo_to_2deg_own_tracks": sum(j["lo_to_2deg_own_tracks"] for j in js),
            "lo_to_2deg_with_junctions": sum(j["lo_to_2deg_with_junctions"] for j in js),
        }
    return out


def markdown(result):
    p = result["provenance"]
    a = result["options"]
    lines = [
        "# Line-heavy estimation: why it misses",
        "",
        f"Commit {p['commit']}, `{p['command']}`, {p['date']}, {p['machine']}. "
        f"{a['count']} scenes per family, 0 points and {a['lines']} segments, "
        f"{a['noise']} px noise, {int(100 * a['outliers'])} % wrong matches, threshold "
        f"{a['threshold']} px (scene i: robust_instance(family, {a['seed']}, i, ...), RANSAC "
        "seed i: bench/estimate.py's line-only cells). Verdicts and columns: the "
        "docstring of bench/estimate_lines.py.",
        "",
        "| family | scenes | ok | floor | objective | search | junction inliers (median share) "
        "| all-inlier junction samples within 2 / 5 / 10° (median) | models < 10° turned "
        "< 2° by LO: own tracks / with junctions |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for fam, s in result["summary"].items():
        w = " / ".join("—" if s[f"sample_within_{d}deg_median"] is None
                       else f"{100 * s[f'sample_within_{d}deg_median']:.1f} %"
                       for d in (2, 5, 10))
        lines.append(f"| {fam} | {s['scenes']} | {s['ok']} | {s['floor']} | {s['objective']} "
                     f"| {s['search']} | {s['junction_truth_inlier_share_median']:.2f} | {w} | "
                     f"{s['lo_to_2deg_own_tracks']} / {s['lo_to_2deg_with_junctions']} of "
                     f"{s['near_models']} |")
    lines += ["", "| family | scene | verdict | error ° | floor error ° | score | floor score "
              "| iterations | stopped | s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["scenes"]:
        lines.append(f"| {r['family']} | {r['scene']} | {r['verdict']} | {r['error_deg']} | "
                     f"{r['floor_error_deg']} | {r['score']} | {r['floor_score']} | "
                     f"{r['iterations']} | {r['stopped']} | {r['seconds']} |")
    return "\n".join(lines) + "\n"


def main():
    ap = parser(__doc__, count=10, lines=40, noise=1.0, outliers=0.25, threshold=2.0,
                seed=2026, samples=3000)
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    ap.add_argument("--markdown", default=None, help="also write the tables here")
    a = ap.parse_args()
    aset = load_anchor_set("3PPP+1PPL")
    rows = []
    for fam in a.families:
        for i in range(a.count):
            rows.append(scene_row(aset, fam, a.seed, i, a))
            r = rows[-1]
            print(f"{fam} {i}: {r['verdict']} {r['error_deg']}° (floor {r['floor_error_deg']}°)"
                  f" score {r['score']} / {r['floor_score']}", file=sys.stderr, flush=True)
    opts = {k: getattr(a, k) for k in ("count", "lines", "noise", "outliers", "threshold",
                                        "seed", "samples")}
    emit({"options": opts, "summary": summarise(rows), "scenes": rows}, a.out, a.markdown,
         markdown)


if __name__ == "__main__":
    main()

"""What limits an anchor set on held-out scenes: its coverage or its selector.

Per problem and scene family, on held-out noiseless scenes (the seed of bench/anchor.py,
so the same scenes as its rows): every stored anchor's path is tracked to every scene
(anchor_build.reach: the path succeeds and ends on the scene's true configuration), and

  - coverage: the share of scenes that some anchor reaches (what a perfect selector
    would solve with tries = 1);
  - anchors per scene: how many reach a scene, on average;
  - per selector (mlp, vote, cover): the share of scenes whose first (top 1) or one of
    whose first three (top 3) chosen anchors reaches it; bench/anchor.py's success with
    tries 1 and 3 is this, less the few endpoints that fail its later checks.

The gap between coverage and the top-1 share is what a better selector could gain; a
low coverage says the set or the formulation must change instead.

  python bench/anchor_coverage.py --out results/anchor_coverage.json \\
      --markdown results/anchor_coverage.md
"""

import json
import os
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from common import emit, parser  # noqa: E402

from solver_core import anchors as an  # noqa: E402
from solver_core.anchor_build import reach  # noqa: E402
from solver_core.scenes import FAMILIES, SHIFTED_FAMILIES  # noqa: E402


def reached_matrix(aset, S, threads):
    """(scenes, anchors) bool: anchor a's path reaches scene s's true configuration."""
    A = aset.n_anchors
    pairs = np.stack(np.meshgrid(np.arange(A), np.arange(len(S)), indexing="xy"),
                     axis=-1).reshape(-1, 2).astype(np.int64)  # scene-major
    hit = reach(aset.problem, (aset.data, aset.x, aset.chart), S, pairs, threads,
                form=aset.formulation)
    return hit.reshape(len(S), A)


def selector_shares(aset, S, H):
    """{selector: {"top1", "top3"}} of the scenes (rows of H) reached by the chosen
    anchors."""
    out = {}
    for sel in an.SELECTORS:
        if sel == "mlp" and not aset.selector:
            continue
        order = aset.ranked_anchors(S.data, 3, sel)
        top1 = H[np.arange(len(H)), order[:, 0]]
        top3 = np.array([H[i, order[i][order[i] >= 0]].any() for i in range(len(H))])
        out[sel] = {"top1": round(float(top1.mean()), 4), "top3": round(float(top3.mean()), 4)}
    return out


def run(problems, families, count, seed, threads, anchor_dir=None):
    rows = []
    for problem in problems:
        aset = an.load_anchor_set(problem, anchor_dir or an.ANCHOR_DIR)
        if aset is None:
            print(f"{problem}: no anchor set stored", file=sys.stderr)
            continue
        built_for = set(aset.meta.get("families", FAMILIES))
        for fam in families:
            t0 = time.perf_counter()
            S = an.scene_samples(problem, (fam,), count, seed=seed)
            H = reached_matrix(aset, S, threads)
            row = {"problem": problem, "family": fam, "built_for": fam in built_for,
                   "scenes": len(S), "anchors": aset.n_anchors,
                   "formulation": aset.meta.get("formulation"),
                   "selector_scenes": aset.meta.get("selector_scenes",
                                                    aset.meta.get("train_scenes")),
                   "coverage": round(float(H.any(axis=1).mean()), 4),
                   "anchors_per_scene": round(float(H.sum(axis=1).mean()), 3),
                   "pair_rate": round(float(H.mean()), 5),
                   "selectors": selector_shares(aset, S, H),
                   "seconds": round(time.perf_counter() - t0, 1)}
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    return rows


def markdown(result):
    p = result["provenance"]
    L = ["# Anchor sets: coverage against selection (held-out scenes)", "",
         f"Commit {p['commit']}, `{p['command']}`, {p['date']}, {p['machine']}. "
         f"{result['count_per_family']} noiseless held-out scenes per family (seed "
         f"{result['seed']}: bench/anchor.py's scenes). Every stored anchor tracked to "
         "every scene. Coverage: some anchor reaches the scene's true configuration; "
         "top 1 / top 3: one of the selector's first one / three choices does. "
         "`wide` was never built from.", "",
         "| problem | family | anchors | selector scenes | coverage | anchors per scene "
         "| mlp top 1 | mlp top 3 | vote top 1 | cover top 1 |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        s = r["selectors"]

        def g(sel, k, s=s):
            return f"{s[sel][k]:.3f}" if sel in s else "—"

        fam = r["family"] + ("" if r["built_for"] else " (shifted)")
        L.append(f"| {r['problem']} | {fam} | {r['anchors']} | {r['selector_scenes']} | "
                 f"{r['coverage']:.3f} | {r['anchors_per_scene']:.2f} | {g('mlp', 'top1')} | "
                 f"{g('mlp', 'top3')} | {g('vote', 'top1')} | {g('cover', 'top1')} |")
    for note in result.get("notes", []):  # rows merged in from later runs say so here
        L += ["", note]
    return "\n".join(L) + "\n"


def main():
    ap = parser(__doc__, count=120, seed=8128, threads=2,
                problems=",".join(an.ANCHOR_PROBLEMS),
                families=",".join(FAMILIES + SHIFTED_FAMILIES), markdown="", anchor_dir="")
    a = ap.parse_args()
    problems = [p for p in a.problems.split(",") if p]
    families = [f for f in a.families.split(",") if f]
    result = {"seed": a.seed, "count_per_family": a.count,
              "anchor_dir": a.anchor_dir or None,
              "rows": run(problems, families, a.count, a.seed, a.threads, a.anchor_dir)}
    emit(result, a.out, a.markdown, markdown)


if __name__ == "__main__":
    main()

"""Building and verifying anchor sets (solver_core.anchors), after Hruby et al.:

1. candidates: synthetic scenes of the built-for families (solver_core.scenes), each
   one minimal sample with its true configuration: an anchor costs nothing to make;
2. connectivity: candidate i covers candidate j when one real path from i reaches j's
   true configuration. Far pairs almost never connect, so each j is tried from its
   `neighbours` nearest candidates in feature space, not from all;
3. selection: a greedy cover picks the candidate covering most uncovered ones until
   max_anchors or a gain below min_gain;
4. labels: fresh training scenes are tracked from their nearest anchors; the anchors
   that reach each are its label, which the selector's neighbours vote with.

Everything is seeded; the stages are saved to a partial file as they finish, so an
interrupted build resumes where it stopped.
"""

import copy
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from . import anchors as an
from .provenance import commit
from .scenes import FAMILIES


@dataclass(frozen=True)
class BuildOptions:
    seed: int = 2026
    candidates: int = 400  # candidate scenes per family
    neighbours: int = 0  # candidates tried as anchors of each (0: all; anchors that
    # cover many scenes, far ones too, are what the greedy cover needs)
    max_anchors: int = 400
    min_gain: int = 2  # stop the greedy cover when an anchor adds fewer scenes
    train: int = 2000  # labelled training scenes per family
    label_anchors: int = 0  # anchors tracked for each training scene (0: all)
    # more labelled scenes per family for the MLP selector's training only, not stored
    # (the vote selector's tree and the package keep the `train` ones): the selector,
    # not coverage, is what limits success (3PPP+1PPL: some anchor reaches 77-90 % of
    # held-out scenes, the top-1 choice 20-29 % with 7200 training scenes, 27-33 % with
    # 25,200)
    selector_train: int = 0
    # the MLP's hidden width and epochs (SelectorOptions). On 3PPP+1LLL's 155,400
    # scenes 256 / 120 reached 16.4 % top-1 on 450 validation scenes against 14.0 %
    # (256 / 60: 15.6 %, 128 / 120: 14.0 %), but on bench/anchor.py's held-out scenes
    # 18.0 / 17.3 / 11.0 % (object / forward / sideways) against 21.3 / 18.7 / 12.7 %:
    # no shape is better beyond the noise, and every packaged set has 128 / 60
    selector_hidden: int = 128
    selector_epochs: int = 60
    tol: float = 1e-6  # "reaches the true configuration": every entry within this
    threads: int = 2

    def selector_options(self):
        return SelectorOptions(hidden=self.selector_hidden, epochs=self.selector_epochs)


def reach(problem, anchors, targets, pairs, threads=2, options=None, tol=1e-6,
          progress=None, form=None):
    """Per (anchor, target) pair: whether the anchor's path reaches the target's true
    configuration. anchors: (data, x, chart) arrays in formulation form (default: the
    problem's build one); targets: SceneSamples; pairs: (P, 2) int indices."""
    data, x, chart = anchors
    hit = np.zeros(len(pairs), bool)
    truth = an.cams_join(*targets.truth_frame)
    bounds = [(lo, min(lo + 2000, len(pairs))) for lo in range(0, len(pairs), 2000)]

    def run(lo_hi):
        lo, hi = lo_hi
        cams, ok = an.track_pairs_cams(problem, targets.data, data, x, chart, pairs[lo:hi],
                                       options, form)
        same = an.same_configuration(*an.cams_split(cams),
                                     an.cams_split(truth[pairs[lo:hi, 1]]), tol)
        hit[lo:hi] = ok & same
        return hi - lo

    with ThreadPoolExecutor(max(1, threads)) as pool:
        for n in pool.map(run, bounds):
            if progress:
                progress(n)
    return hit


def greedy_cover(n_candidates, pairs, hit, max_anchors, min_gain):
    """Anchors (candidate indices, in order) and the scenes each covers; a candidate
    always covers itself."""
    covers = [set([i]) for i in range(n_candidates)]
    for (i, j), h in zip(pairs, hit):
        if h:
            covers[i].add(int(j))
    covered = np.zeros(n_candidates, bool)
    chosen, gains = [], []
    gain = np.array([len(c) for c in covers])
    while len(chosen) < max_anchors:
        best = int(np.argmax(gain))
        if gain[best] < min_gain:
            break
        chosen.append(best)
        gains.append(int(gain[best]))
        new = [j for j in covers[best] if not covered[j]]
        covered[new] = True
        newset = set(new)
        for i in range(n_candidates):  # lazy: recompute only where the cover overlaps
            if gain[i] > 0 and covers[i] & newset:
                gain[i] = sum(1 for j in covers[i] if not covered[j])
        gain[best] = -1
    return chosen, gains, covered


def _nearest_pairs(tree, features, k, exclude_self):
    """(anchor, target) pairs: each target with its k nearest (k ≤ 0: all)."""
    if k <= 0:
        i, j = np.meshgrid(np.arange(tree.n), np.arange(len(features)), indexing="ij")
        pairs = np.stack([i.ravel(), j.ravel()], axis=1)
        return pairs[pairs[:, 0] != pairs[:, 1]] if exclude_self else pairs
    k = min(k + (1 if exclude_self else 0), tree.n)
    _, idx = tree.query(features, k=k)
    idx = np.asarray(idx).reshape(len(features), k)
    rows = []
    for j in range(len(features)):
        for i in idx[j]:
            if exclude_self and i == j:
                continue
            rows.append((int(i), j))
    return np.array(rows, np.int64).reshape(-1, 2)


def _options_key(o, problem):
    """What a partial file's stages depend on (resuming with other options would mix
    two builds)."""
    d = asdict(o)
    d.pop("threads")
    return repr((sorted(d.items()), an.formulation(problem), an.detour_meta(problem),
                 an.HOMOTOPY_ROWS, sorted(asdict(an.tracker_options(problem)).items())))


def build_anchor_set(problem, options=BuildOptions(), partial=None, progress=None):
    """Build the AnchorSet of one problem (module doc). progress(stage, n_done, n_total)
    is called as paths finish; partial: a path to save/resume the stages."""
    t0 = time.perf_counter()
    o = options
    state = {}
    if partial is not None and Path(partial).exists():
        with np.load(partial, allow_pickle=False) as f:
            state = {k: f[k] for k in f.files}
        if str(state.get("options", np.array(""))) != _options_key(o, problem):
            state = {}  # another build's stages (options or formulation changed)

    def save():
        if partial is not None:
            Path(partial).parent.mkdir(parents=True, exist_ok=True)
            np.savez(partial, options=np.array(_options_key(o, problem)),
                     **{k: v for k, v in state.items() if k != "options"})

    cand = an.scene_samples(problem, FAMILIES, o.candidates, seed=o.seed, start=0)
    mask = an.feature_mask(cand.data)
    feats = an.selector_features(cand.data, mask)
    tree = cKDTree(feats)
    if "conn_pairs" not in state:
        pairs = _nearest_pairs(tree, feats, o.neighbours, exclude_self=True)
        cx, cchart = cand.start_points()
        hit = reach(problem, (cand.data, cx, cchart), cand, pairs, o.threads, tol=o.tol,
                    progress=progress and (lambda n: progress("connectivity", n, len(pairs))))
        state.update(conn_pairs=pairs, conn_hit=hit)
        save()
    pairs, hit = state["conn_pairs"], state["conn_hit"]
    chosen, gains, covered = greedy_cover(len(cand), pairs, hit, o.max_anchors, o.min_gain)
    anchors = cand.subset(chosen)
    x, chart = anchors.start_points()

    # labels: fresh training scenes from their nearest anchors
    train = an.scene_samples(problem, FAMILIES, o.train, seed=o.seed, start=o.candidates)
    tfeats = an.selector_features(train.data, mask)
    if "label_pairs" not in state:
        atree = cKDTree(an.selector_features(anchors.data, mask))
        lp = _nearest_pairs(atree, tfeats, o.label_anchors, exclude_self=False)
        lhit = reach(problem, (anchors.data, x, chart), train, lp, o.threads, tol=o.tol,
                     progress=progress and (lambda n: progress("labels", n, len(lp))))
        state.update(label_pairs=lp, label_hit=lhit)
        save()
    lp, lhit = state["label_pairs"], state["label_hit"]
    # the candidates are training scenes too, labelled by the chosen anchors
    index = {c: a for a, c in enumerate(chosen)}
    labels_c = [[] for _ in range(len(cand))]
    for a, c in enumerate(chosen):
        labels_c[c].append(a)
    for (i, j), h in zip(pairs, hit):
        if h and int(i) in index:
            labels_c[j].append(index[int(i)])
    labels_t = [[] for _ in range(len(train))]
    for (a, j), h in zip(lp, lhit):
        if h:
            labels_t[j].append(int(a))
    labels = labels_c + labels_t
    width = max(1, max(len(lab) for lab in labels))
    L = -np.ones((len(labels), width), np.int16)
    for r, lab in enumerate(labels):
        L[r, :len(lab)] = lab
    all_feats = np.vstack([feats, tfeats]).astype(np.float32)
    cover_count = np.bincount(L[L >= 0].astype(np.int64), minlength=len(chosen))
    meta = {
        "problem": problem,
        "build_options": asdict(o),
        "homotopy_rows": an.HOMOTOPY_ROWS,
        "formulation": an.formulation(problem),
        "detour": an.detour_meta(problem),
        "tracker_options": asdict(an.tracker_options(problem)),
        "families": list(FAMILIES),
        "n_anchors": len(chosen),
        "candidates": len(cand),
        "connectivity_pairs": int(len(pairs)),
        "connectivity_rate": float(np.mean(hit)),
        "candidates_covered": float(np.mean(covered)),
        "greedy_gains": gains,
        "train_scenes": int(len(all_feats)),
        "train_labelled": float(np.mean(L[:, 0] >= 0)),
        "label_pairs": int(len(lp)),
        "label_rate": float(np.mean(lhit)),
        "cover_order": [int(a) for a in np.argsort(-cover_count, kind="stable")],
        "seconds": round(time.perf_counter() - t0, 1),
        "code_version": commit(),
    }
    aset = an.AnchorSet(problem, anchors.data, x, chart, all_feats, L, mask, meta)
    extra = _selector_scenes(aset, o, state, save, progress)
    if progress:
        progress("selector", 0, 1)
    train_selector(aset, o.selector_options(), extra=extra)
    aset.meta["seconds"] = round(time.perf_counter() - t0, 1)
    return aset


def _selector_scenes(aset, o, state, save, progress):
    """The build's selector-only scenes (o.selector_train per family, after the
    candidates and the training scenes), each tracked from every anchor: (features,
    reached (M, n_anchors)) for train_selector, or None; records their counts in meta.
    state["selector_hit"] holds the paths' results once tracked (save() keeps them)."""
    if not o.selector_train:
        return None
    problem, mask = aset.problem, aset.feature_mask
    more = an.scene_samples(problem, FAMILIES, o.selector_train, seed=o.seed,
                            start=o.candidates + o.train)
    if "selector_hit" not in state:
        sp = _nearest_pairs(cKDTree(an.selector_features(aset.data, mask)),
                            an.selector_features(more.data, mask), 0, False)
        sh = reach(problem, (aset.data, aset.x, aset.chart), more, sp, o.threads, tol=o.tol,
                   progress=progress and (lambda n: progress("selector labels", n, len(sp))),
                   form=aset.formulation)
        state.update(selector_hit=sh)
        save()
    # all pairs, anchor-major: (anchors, scenes) → per scene, the anchors reaching it
    Y = state["selector_hit"].reshape(aset.n_anchors, len(more)).T
    L = aset.train_labels
    aset.meta["selector_scenes"] = int(len(aset.train_features) + len(more))
    aset.meta["selector_labelled"] = float(np.mean(np.concatenate(
        [L[:, 0] >= 0, Y.any(axis=1)])))
    return an.selector_features(more.data, mask), Y


def retrain_selector(aset, selector_train, threads=2, partial=None, progress=None,
                     hidden=None, epochs=None):
    """Train a built set's MLP selector again with selector_train labelled scenes per
    family beyond its training scenes (the build's last stage, on its stored anchors):
    the set a build with that --selector-train (and hidden, epochs: the MLP's, default
    the set's own) gives, without tracking connectivity and labels again. partial: a
    path to keep the tracked paths in (resumable)."""
    t0 = time.perf_counter()
    built = aset.version
    # a new set (the loaded one may be load_anchor_set's cached object), whose version
    # is computed once its selector is trained
    aset = replace(aset, meta=copy.deepcopy(aset.meta), selector=None, _tree=None)
    given = {"selector_train": selector_train, "threads": threads,
             "selector_hidden": hidden, "selector_epochs": epochs}
    o = BuildOptions(**{**aset.meta["build_options"],
                        **{k: v for k, v in given.items() if v is not None}})
    key = repr((built, selector_train, aset.formulation, an.detour_meta(
        aset.problem, aset.formulation)))
    state = {}
    if partial is not None and Path(partial).exists():
        with np.load(partial, allow_pickle=False) as f:
            if str(f["key"]) == key:
                state = {"selector_hit": f["selector_hit"]}

    def save():
        if partial is not None:
            Path(partial).parent.mkdir(parents=True, exist_ok=True)
            np.savez(partial, key=np.array(key), selector_hit=state["selector_hit"])

    extra = _selector_scenes(aset, o, state, save, progress)
    if progress:
        progress("selector", 0, 1)
    train_selector(aset, o.selector_options(), extra=extra)
    aset.meta["build_options"].update(selector_train=selector_train,
                                      selector_hidden=o.selector_hidden,
                                      selector_epochs=o.selector_epochs)
    aset.meta["selector_retrained"] = {"seconds": round(time.perf_counter() - t0, 1),
                                       "code_version": commit()}
    return aset


def verify_anchor_set(aset, count=200, seed=7, tries=an.DEFAULT_TRIES):
    """Checks of a stored set: every anchor's start solves its own data (stacked rows
    ≤ ROW_TOL), and on held-out scenes (never anchors or training scenes: another seed)
    the success rate per family. Returns a dict with ok."""
    from .geometry import trifocal_tensor
    from .real_tracker import stacked_rows_into

    kinds = an.kind_codes(aset.problem)
    rows = np.zeros((an.REGISTRY[aset.problem].n_rows, 27))
    # every anchor's start is its configuration: its tensor satisfies its stacked rows
    idx = np.arange(aset.n_anchors)
    cams, ok = an.track_pairs_cams(aset.problem, aset.data, aset.data, aset.x, aset.chart,
                                   np.stack([idx, idx], 1), form=aset.formulation)
    worst = 0.0 if ok.all() else np.inf
    for i, (R2, t2, R3, t3) in enumerate(zip(*an.cams_split(cams))):
        stacked_rows_into(kinds, aset.data[i], rows)
        T = trifocal_tensor(R2, t2, R3, t3).reshape(27)
        r = np.abs(rows @ T).max() / (np.abs(rows).sum(axis=1).max() * np.abs(T).max())
        worst = max(worst, float(r))
    per_family = {}
    for fam in FAMILIES:
        S = an.scene_samples(aset.problem, (fam,), count, seed=seed + 1_000_003)
        sol = an.solve_normalised(aset, S.data, S.Q, S.perm, tries=tries)
        hitm = sol.ok & an.same_configuration(sol.R2, sol.t2, sol.R3, sol.t3, S.truth, 1e-6)
        per_family[fam] = {"samples": count, "success": float(np.mean(hitm)),
                           "returned": float(np.mean(sol.ok)),
                           "other_solution": int(np.sum(sol.ok & ~hitm))}
    ok = worst <= an.ROW_TOL and all(v["success"] > 0 for v in per_family.values())
    return {"problem": aset.problem, "ok": bool(ok), "anchors": aset.n_anchors,
            "anchor_start_residual": worst, "held_out": per_family, "version": aset.version}


@dataclass(frozen=True)
class SelectorOptions:
    """The MLP selector's training (numpy, seeded; evaluated in numpy at run time)."""

    hidden: int = 128
    epochs: int = 60
    batch: int = 128
    learning_rate: float = 2e-3
    seed: int = 7


def train_selector(aset, options=SelectorOptions(), extra=None):
    """Fit the MLP selector to the set's labelled training scenes (and extra: (features
    (M, f), reached (M, n_anchors) bool) of scenes not stored): features → for each
    anchor, the probability that its path reaches the scene's true configuration
    (two ReLU layers, sigmoid outputs, binary cross-entropy, Adam). Stores the weights
    in aset.selector (anchors.AnchorSet.ranked_anchors "mlp") and returns the final
    training loss."""
    o = options
    X = aset.train_features.astype(np.float64)
    A = aset.n_anchors
    Y = np.zeros((len(X), A))
    for r, lab in enumerate(aset.train_labels.astype(np.int64)):
        Y[r, lab[lab >= 0]] = 1.0
    if extra is not None:
        X = np.vstack([X, np.asarray(extra[0], np.float64)])
        Y = np.vstack([Y, np.asarray(extra[1], np.float64)])
    mu, sd = X.mean(axis=0), X.std(axis=0) + 1e-9
    Xn = (X - mu) / sd
    rng = np.random.default_rng(o.seed)
    f = Xn.shape[1]
    W = [rng.standard_normal((f, o.hidden)) * np.sqrt(2 / f), np.zeros(o.hidden),
         rng.standard_normal((o.hidden, o.hidden)) * np.sqrt(2 / o.hidden),
         np.zeros(o.hidden), rng.standard_normal((o.hidden, A)) * np.sqrt(1 / o.hidden),
         np.zeros(A)]
    m1 = [np.zeros_like(w) for w in W]
    m2 = [np.zeros_like(w) for w in W]
    t = 0
    loss = np.inf
    for _ in range(o.epochs):
        order = rng.permutation(len(Xn))
        total = 0.0
        for lo in range(0, len(order), o.batch):
            j = order[lo:lo + o.batch]
            x, y = Xn[j], Y[j]
            h1 = np.maximum(x @ W[0] + W[1], 0)
            h2 = np.maximum(h1 @ W[2] + W[3], 0)
            z = h2 @ W[4] + W[5]
            p = 1 / (1 + np.exp(-z))
            total += float(np.sum(np.logaddexp(0, z) - y * z))
            g3 = (p - y) / len(j)
            g2 = (g3 @ W[4].T) * (h2 > 0)
            g1 = (g2 @ W[2].T) * (h1 > 0)
            grads = [x.T @ g1, g1.sum(0), h1.T @ g2, g2.sum(0), h2.T @ g3, g3.sum(0)]
            t += 1
            for k, g in enumerate(grads):
                m1[k] = 0.9 * m1[k] + 0.1 * g
                m2[k] = 0.999 * m2[k] + 0.001 * g * g
                W[k] -= o.learning_rate * (m1[k] / (1 - 0.9 ** t)) / (
                    np.sqrt(m2[k] / (1 - 0.999 ** t)) + 1e-8)
        loss = total / (len(Xn) * A)
    aset.selector = {"mu": mu, "sd": sd, **{f"w{k}": w for k, w in enumerate(W)}}
    aset.meta["selector_training"] = {**asdict(o), "final_loss": round(loss, 6)}
    return loss

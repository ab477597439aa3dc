"""Anchor solvers: the one real configuration a RANSAC sample needs, by tracking one real
path from a learned anchor (Hruby, Duff, Leykin, Pajdla, CVPR 2022; DESIGN §7's data
homotopy without γ, in real arithmetic: solver_core.real_tracker).

A minimal sample is point tracks (a point in each view) and line tracks (a line in each
view), turned into a problem's correspondences by a fixed rule (LAYOUTS). Before
anything else the sample is normalised: each view v is rotated by Q_v (a rotation of a
calibrated camera about its centre changes no geometry) so that its first feature's
direction p sits on the optical axis and the second feature's direction d lies in the
half-plane y = 0, x > 0. Similar geometry then gives similar numbers, which is what
lets a few hundred anchors cover a scene distribution. A configuration (R2, t2, R3, t3)
of the original data is (Q2 R2 Q1ᵀ, Q2 t2, Q3 R3 Q1ᵀ, Q3 t3) of the normalised data.

The features of a sample (what the selector compares) are its normalised data without
the entries the normalisation fixed. An AnchorSet holds the anchors (normalised data,
real solution, patches) and the selector's labelled training scenes: for each, its
features and the anchors whose path reaches its true configuration. The selector
ranks anchors by a small MLP trained on those labels (or by votes of the nearest
training scenes, scipy's cKDTree). What a path tracks is the set's formulation
(FORMULATIONS: depths, pose or tensor), recorded with the set.

Building (connectivity, greedy cover, labels) is solver_core.anchor_build.
"""

import json
import os
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from .geometry import quaternion_to_rotation, rotation_to_quaternion
from .problems import REGISTRY
from .provenance import content_version
from .real_tracker import (
    KIND_CODES,
    N_SAMPLE_INFO,
    chart_of,
    solve_samples,
)
from .tolerances import TIGHT_TOL

ANCHOR_DIR = Path(__file__).parent / "data" / "anchors"
FORMAT_VERSION = 1
# relative residual of the stacked (unrandomised) rows an endpoint must reach: true
# solutions polish to ~1e-15, a path that ended on a solution of the randomised system
# only (w1 > 0 adds such solutions) sits at ~1e-3 or above
ROW_TOL = 1e-10
DEFAULT_TRIES = 3  # anchors tried per sample before giving up
NEIGHBOURS = 16  # training scenes that vote for anchors
SELECTORS = ("mlp", "cover", "vote")
# measured on held-out scenes (results/anchor.md, 3PPP+1PPL, one try): the MLP's first
# anchor reached the truth 1.5-4.8x as often as the cover order's (object 25.3 % vs
# 6.3 %); the neighbours' votes stayed within 4 points of the cover order
DEFAULT_SELECTOR = "mlp"


@dataclass(frozen=True)
class Layout:
    """How point and line tracks become a problem's correspondences (canonical order).

    points_as: the kind of each point track (PPP, or PPL: the third view's point
    (u, v) is replaced by the line x = u through it in the normalised third view, whose
    normal (1, 0, −u) moves linearly with the data, so the straight line between two
    samples' data does not sweep the line's direction around).
    lines_as: the kind of each line track (LLL, or PLL: the first view's line gives its
    point nearest the optical axis of the normalised first view).
    """

    problem: str
    points_as: tuple
    lines_as: tuple

    @property
    def n_points(self):
        return len(self.points_as)

    @property
    def n_lines(self):
        return len(self.lines_as)

    @property
    def kinds(self):
        return tuple(self.points_as) + tuple(self.lines_as)


LAYOUTS = {
    "3PPP+1PPL": Layout("3PPP+1PPL", ("PPP",) * 3 + ("PPL",), ()),
    "1PPP+4PPL": Layout("1PPP+4PPL", ("PPP",) + ("PPL",) * 4, ()),
    "3PPP+1LLL": Layout("3PPP+1LLL", ("PPP",) * 3, ("LLL",)),
    "1PPP+4LLL": Layout("1PPP+4LLL", ("PPP",), ("LLL",) * 4),
    "5LLL+1PLL": Layout("5LLL+1PLL", (), ("LLL",) * 5 + ("PLL",)),
}
ANCHOR_PROBLEMS = tuple(LAYOUTS)

for _lay in LAYOUTS.values():  # the canonical order the problem's rows expect
    assert REGISTRY[_lay.problem].kinds == _lay.kinds, _lay


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _foot(l, p):
    """Direction of the point of line l (unit normal) nearest the direction p."""
    return _unit(p - np.sum(p * l, axis=-1, keepdims=True) * l)


def _rotation_to_axis(c):
    """The smallest rotations (..., 3, 3) taking unit directions c (..., 3) to e_z."""
    z = np.array([0.0, 0.0, 1.0])
    k = np.cross(c, z)
    sn = np.linalg.norm(k, axis=-1)
    cs = c[..., 2]
    K = np.zeros(c.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -k[..., 2], k[..., 1], -k[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    f = np.where(sn > 1e-15, (1 - cs) / np.where(sn > 1e-15, sn * sn, 1.0), 0.5)
    return np.eye(3) + K + f[..., None, None] * (K @ K)


def _rotation_about_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(theta.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    R[..., 2, 2] = 1.0
    return R


def normalise(layout, points, lines, reorder=True, frame=None, with_frame=False):
    """Minimal samples of tracks → (data, Q, perm), the canonical form of module doc:

    - each view is rotated so that the centroid of its features (points; a line by its
      point nearest the axis) is on the optical axis;
    - the feature farthest from its view's centroid (over all views), f*, is rotated
      onto the +x axis in every view;
    - with reorder, the views are ordered: the view where f* is farthest becomes the
      third, of the other two the one where it is farther the second (every view of a
      track sample holds the same kinds of feature, so any order is the same problem),
      and the other features of f*'s kind are ordered by their angle about the axis in
      the third view; f* takes the layout's distinguished place (the PPL point of
      3PPP+1PPL, the PPP point of 1PPP+4PPL, the PLL line of 5LLL+1PLL, last
      otherwise).

    points: (S, n_points, 3, 3) homogeneous calibrated points per (original) view;
    lines: (S, n_lines, 3, 3) line normals. Returns data (S, n_corr, 3, 3) unit vectors
    in canonical view order, Q (S, 3, 3, 3) the rotation of each canonical view and
    perm (S, 3): canonical view k is the user's view perm[:, k].

    frame: a with_frame=True result's frame (Q, perm, point order, line order) to apply
    instead of choosing one (the same samples with noise, in the noise-free frame).
    """
    S = points.shape[0] if layout.n_points else lines.shape[0]
    pts = _unit(np.asarray(points, float).reshape(S, layout.n_points, 3, 3))
    lns = _unit(np.asarray(lines, float).reshape(S, layout.n_lines, 3, 3))
    e_z = np.array([0.0, 0.0, 1.0])
    # orientation features: the points if there are two, else points and lines (a
    # line placed by its point nearest the optical axis)
    is_line = np.array([False] * layout.n_points
                       + [True] * (layout.n_lines if layout.n_points < 2 else 0))

    def placed(Qv):
        P = np.einsum("svij,snvj->snvi", Qv, pts)
        if layout.n_points >= 2:
            return P
        return np.concatenate([P, _foot(np.einsum("svij,snvj->snvi", Qv, lns), e_z)], 1)

    eye = np.broadcast_to(np.eye(3), (S, 3, 3, 3))
    c = _unit(placed(eye).sum(axis=1))  # (S, 3 views, 3)
    Q1 = _rotation_to_axis(c)
    P1 = placed(Q1)
    P1 = P1 * np.where(P1[..., 2:3] < 0, -1.0, 1.0)
    radius = np.hypot(P1[..., 0], P1[..., 1]) / P1[..., 2]  # (S, n, 3)
    flat = radius.reshape(S, -1).argmax(axis=1)
    f_star, v_star = np.divmod(flat, 3)
    ar = np.arange(S)
    theta = np.arctan2(P1[ar, f_star, :, 1], P1[ar, f_star, :, 0])  # (S, 3)
    Q = _rotation_about_z(-theta) @ Q1
    if frame is not None:
        Q, perm = frame[0], frame[1]
    elif reorder:
        perm = np.empty((S, 3), np.int64)
        perm[:, 2] = v_star
        others = np.array([[1, 2], [0, 2], [0, 1]])[v_star]
        r_o = radius[ar[:, None], f_star[:, None], others]
        first_is_b = r_o[:, 0] >= r_o[:, 1]
        perm[:, 1] = np.where(first_is_b, others[:, 0], others[:, 1])
        perm[:, 0] = np.where(first_is_b, others[:, 1], others[:, 0])
    else:
        perm = np.tile(np.arange(3), (S, 1))
    if frame is None:
        Q = np.take_along_axis(Q, perm[:, :, None, None], axis=1)
    pts = np.take_along_axis(pts, perm[:, None, :, None], axis=2)
    lns = np.take_along_axis(lns, perm[:, None, :, None], axis=2)
    pts = np.einsum("svij,snvj->snvi", Q, pts)
    lns = np.einsum("svij,snvj->snvi", Q, lns)
    order = (np.tile(np.arange(layout.n_points), (S, 1)),
             np.tile(np.arange(layout.n_lines), (S, 1)))
    if frame is not None:
        order = frame[2], frame[3]
    elif reorder:
        order = _feature_order(layout, pts, lns, f_star, is_line)
    if reorder or frame is not None:
        pts = np.take_along_axis(pts, order[0][:, :, None, None], axis=1)
        lns = np.take_along_axis(lns, order[1][:, :, None, None], axis=1)
    data = np.empty((S, len(layout.kinds), 3, 3))
    for c, kind in enumerate(layout.points_as):
        data[:, c] = pts[:, c]
        if kind == "PPL":  # the line through the third view's point along y
            x = pts[:, c, 2]
            u = x[:, 0] / x[:, 2]
            data[:, c, 2] = _unit(np.stack([np.ones_like(u), 0 * u, -u], axis=-1))
    for c, kind in enumerate(layout.lines_as):
        data[:, layout.n_points + c] = lns[:, c]
        if kind == "PLL":  # the first view's line → its point nearest the axis
            data[:, layout.n_points + c, 0] = _foot(lns[:, c, 0], e_z)
    if with_frame:
        return _orient(data, layout.kinds), Q, perm, (Q, perm, order[0], order[1])
    return _orient(data, layout.kinds), Q, perm


# where the distinguished feature f* goes among its kind's tracks
_STAR_FIRST = {"1PPP+4PPL"}


def _feature_order(layout, pts, lns, f_star, is_line):
    """(point order (S, n_points), line order (S, n_lines)): the tracks of f*'s kind
    by angle about the axis in the third view, f* first or last (normalise)."""
    S = pts.shape[0]
    ar = np.arange(S)
    orders = []
    for group, n, offset, group_is_line in ((pts, layout.n_points, 0, False),
                                            (lns, layout.n_lines, layout.n_points, True)):
        if n == 0:
            orders.append(np.zeros((S, 0), np.int64))
            continue
        d3 = _foot(group[:, :, 2], np.array([0.0, 0, 1])) if group_is_line else group[:, :, 2]
        ang = np.mod(np.arctan2(d3[..., 1], d3[..., 0]), 2 * np.pi)
        local = f_star - offset
        mine = (local >= 0) & (local < n) & (is_line[np.clip(f_star, 0, len(is_line) - 1)]
                                            == group_is_line)
        key = ang.copy()
        star = np.where(mine, local, -1)
        big = -1.0 if layout.problem in _STAR_FIRST else 10.0
        key[ar[mine], star[mine]] = big
        orders.append(np.argsort(key, axis=1))
    return orders


def _orient(data, kinds):
    """Canonical signs: points with z > 0, lines with z ≥ 0 (the selector's features
    must not see an arbitrary sign; the tracker aligns signs per anchor anyway)."""
    for c in range(len(kinds)):
        for v in range(3):
            sign = np.where(data[:, c, v, 2] < 0, -1.0, 1.0)
            data[:, c, v] *= sign[:, None]
    return data


def feature_mask(data):
    """Entries of the flat normalised data (S, n_corr, 3, 3) that vary: the selector's
    features drop those the normalisation fixed (constant ones only dilute distances)."""
    flat = data.reshape(data.shape[0], -1)
    return np.ptp(flat, axis=0) > 1e-9


def _cameras(R2, t2, R3, t3):
    """(S, 3, 3, 4) cameras [I|0], [R2|t2], [R3|t3]."""
    S = R2.shape[0]
    P = np.zeros((S, 3, 3, 4))
    P[:, 0, :, :3] = np.eye(3)
    P[:, 1, :, :3], P[:, 1, :, 3] = R2, t2
    P[:, 2, :, :3], P[:, 2, :, 3] = R3, t3
    return P


def _normal_form(P, ref):
    """Cameras P (S, 3, 3, 4) moved so that view ref (S,) is [I|0] (a rigid motion of
    space), as (R, t) of all views with |t| = 1 over the two others."""
    S = P.shape[0]
    ar = np.arange(S)
    Rr, tr = P[ar, ref, :, :3], P[ar, ref, :, 3]
    H = np.zeros((S, 4, 4))
    H[:, :3, :3] = np.swapaxes(Rr, 1, 2)
    H[:, :3, 3] = -np.einsum("sji,sj->si", Rr, tr)
    H[:, 3, 3] = 1.0
    P = np.einsum("svij,sjk->svik", P, H)
    return P


def _unit_t(P):
    t = P[:, :, :, 3]
    n = np.linalg.norm(t.reshape(len(P), -1), axis=1)
    P = P.copy()
    P[:, :, :, 3] /= n[:, None, None]
    return P


def solution_in_frame(Q, perm, R2, t2, R3, t3):
    """Configurations of the user's data (S samples, user's A = [I|0]) → the canonical
    frames' (canonical view order, rotations Q), with |(t2, t3)| = 1."""
    P = _cameras(R2, t2, R3, t3)
    P = np.take_along_axis(P, perm[:, :, None, None], axis=1)
    P = _normal_form(P, np.zeros(len(P), np.int64))
    Q0 = np.zeros((len(P), 4, 4))
    Q0[:, :3, :3] = np.swapaxes(Q[:, 0], 1, 2)
    Q0[:, 3, 3] = 1.0
    P = _unit_t(np.einsum("svij,svjk,skl->svil", Q, P, Q0))
    return P[:, 1, :, :3], P[:, 1, :, 3], P[:, 2, :, :3], P[:, 2, :, 3]


def solution_from_frame(Q, perm, R2n, t2n, R3n, t3n):
    """The inverse of solution_in_frame: canonical-frame configurations → the user's
    views (user's A = [I|0], |(t2, t3)| = 1)."""
    P = _cameras(R2n, t2n, R3n, t3n)
    Q0 = np.zeros((len(P), 4, 4))
    Q0[:, :3, :3] = Q[:, 0]
    Q0[:, 3, 3] = 1.0
    P = np.einsum("svji,svjk,skl->svil", Q, P, Q0)
    inv = np.argsort(perm, axis=1)
    P = np.take_along_axis(P, inv[:, :, None, None], axis=1)
    P = _unit_t(_normal_form(P, np.zeros(len(P), np.int64)))
    return P[:, 1, :, :3], P[:, 1, :, 3], P[:, 2, :, :3], P[:, 2, :, 3]


def start_point(R2, t2, R3, t3):
    """The real start x = (q2, q3, t2, t3), |q| = 1, |t| = 1, and its chart."""
    q2 = rotation_to_quaternion(R2)
    q3 = rotation_to_quaternion(R3)
    t = np.concatenate([t2, t3])
    x = np.concatenate([q2, q3, t / np.linalg.norm(t)])
    return x, chart_of(x)


def endpoint_cameras(x):
    """(R2, t2, R3, t3) of real endpoints x (S, 14) (normal form, |t| = 1)."""
    q2, q3 = x[:, 0:4], x[:, 4:8]
    n2 = np.sum(q2 * q2, axis=1)
    n3 = np.sum(q3 * q3, axis=1)
    R2 = quaternion_to_rotation(q2) / n2[:, None, None]
    R3 = quaternion_to_rotation(q3) / n3[:, None, None]
    t = np.concatenate([x[:, 8:11] / n2[:, None], x[:, 11:14] / n3[:, None]], axis=1)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return R2, t[:, :3], R3, t[:, 3:]


# The rows the real homotopy tracks: "randomised" (11 fixed real combinations, a square
# system) or "stacked" (every row, Gauss–Newton: no solutions of the randomised system
# that are not genuine, so none can cross the genuine path; measured ~2.3× the cost
# per path for a few points more connectivity on 3PPP+1PPL).
HOMOTOPY_ROWS = "randomised"


def homotopy_rows(problem_name, rows=None):
    """The (m, k) matrix applied to the k stacked rows in the anchor homotopies."""
    if (rows or HOMOTOPY_ROWS) == "stacked":
        return np.eye(REGISTRY[problem_name].n_rows)
    return real_randomizer(problem_name)


def kind_codes(problem_name):
    return np.array([KIND_CODES[k] for k in LAYOUTS[problem_name].kinds], np.int64)


def selector_features(data, mask):
    """The selector's feature vectors of normalised data (the entries in mask)."""
    return np.ascontiguousarray(data.reshape(data.shape[0], -1)[:, mask], np.float64)


def real_randomizer(problem_name):
    """The fixed real 11 × k randomiser of a problem's anchor homotopies (seeded by the
    name, as the complex one)."""
    import zlib

    p = REGISTRY[problem_name]
    rng = np.random.default_rng(zlib.crc32(("trifocal-real-randomizer:" + problem_name)
                                           .encode()))
    return rng.standard_normal((11, p.n_rows)) / np.sqrt(p.n_rows)


# ----------------------------------------------------------------------------------
# formulations: what the real path tracks, per problem

# "depths": solver_core.depth_tracker (3PPP+1PPL: congruence of the four points in the
# three camera frames; 12 unknowns, no non-configuration solutions but mirror images);
# "triangle": solver_core.triangle_tracker (3PPP+1LLL: the three points' depths and two
# points of the line on A's rays, the rigid motions from the congruent triangles; 10
# unknowns, no mirror images);
# "pose": solver_core.pose_tracker (rotations, translations and one depth per point
# track, two per line track; no real solutions but configurations up to cheirality);
# "detour": the pose rows along a complex path around the real folds
# (pose_tracker.track_pose_detour: through the midpoint of the data, moved off the reals
# by i·κ·r); an endpoint counts only when it is real;
# "tensor": solver_core.real_tracker (the rows of Prop. 13 on T, randomised).
# A new build uses FORMULATIONS; a stored set tracks with the one it was built with
# (AnchorSet.formulation, from its meta). Measured on 3000 random pairs of 120 scenes
# (40 a family; reach = the path ends on the target's truth), pose against tensor:
# 1PPP+4PPL 2.2 % vs 1.0 %, 3PPP+1LLL 1.5 % vs 1.3 %, 1PPP+4LLL 0.8 % vs 0.7 %,
# 5LLL+1PLL 0.7 % vs 0.9 %; 3PPP+1PPL pose 3.0 % vs depths 2.9 % (3.7× the time per path).
# Detour against pose (2000-3000 same-family pairs of 120 scenes, seed 4242):
# 1PPP+4LLL 1.9 % vs 0.0 %, 5LLL+1PLL 1.55 % vs 0.05 % (5× the time per path),
# 3PPP+1LLL 5.0 % vs 1.9 % (3.2× the time per path: no gain per reached target).
# Triangle against pose, 3PPP+1LLL (2100 same-family pairs of 120 scenes, seed 4242, one
# run): 1.7 % vs 2.1 % reached, 82 vs 182 µs a path
FORMULATIONS = {"3PPP+1PPL": "depths", "1PPP+4PPL": "pose", "3PPP+1LLL": "triangle",
                "1PPP+4LLL": "detour", "5LLL+1PLL": "detour"}
FORMULATION_NAMES = ("depths", "triangle", "pose", "detour", "tensor")
POSE_FORMULATIONS = ("pose", "detour")  # pose_tracker's rows


def detour_of(problem, form):
    """(κ, r) of pose_tracker's paths in formulation form: κ = 0 (real paths) but for
    "detour"."""
    from . import pose_tracker as pt

    r = pt.detour_direction(len(LAYOUTS[problem].kinds))
    return (pt.DETOUR_KAPPA if form == "detour" else 0.0), r


def formulation(problem):
    """The formulation a new anchor set of problem is built with."""
    return FORMULATIONS.get(problem, "tensor")


def detour_meta(problem, form=None):
    """What a set built in formulation form records of its paths' detour (None: real
    paths): the tracker's κ and the seed of its direction."""
    form = form or formulation(problem)
    if form != "detour":
        return None
    from . import pose_tracker as pt

    return {"kappa": pt.DETOUR_KAPPA, "seed": pt.DETOUR_SEED}


def tracker_options(problem, form=None):
    """The real tracker's options of a formulation (default: problem's build
    formulation): the loose tracker of the reference for all (on held-out pairs it
    connected 2.2× as many on 3PPP+1PPL in depths and 4× on 1PPP+4PPL on the tensor
    rows, at half the cost per connection)."""
    form = form or formulation(problem)
    if form == "depths":
        from .depth_tracker import LOOSE

        return LOOSE
    if form == "triangle":
        from .triangle_tracker import LOOSE as LOOSE_TRIANGLE

        return LOOSE_TRIANGLE
    if form in POSE_FORMULATIONS:
        from .pose_tracker import LOOSE as LOOSE_POSE

        return LOOSE_POSE
    from .real_tracker import LOOSE_REAL

    return LOOSE_REAL


def start_points(problem, data, truth_frame, form=None):
    """(x (S, n), chart (S, 3, 11)) of configurations (normalised frames) on their data:
    anchor starts. n = 14 (tensor), 12 (depths) or pose_tracker's count (pose); the
    chart is the tensor's only."""
    S = len(data)
    form = form or formulation(problem)
    if form == "depths":
        from .depth_tracker import start_depths

        z = np.array([start_depths(data[i], *(a[i] for a in truth_frame)) for i in range(S)])
        return z, np.zeros((S, 3, 11))
    if form == "triangle":
        from .triangle_tracker import start_triangle

        z = np.array([start_triangle(data[i], *(a[i] for a in truth_frame))
                      for i in range(S)])
        return z, np.zeros((S, 3, 11))
    if form in POSE_FORMULATIONS:
        from .pose_tracker import start_pose

        kinds = kind_codes(problem)
        z = np.array([start_pose(kinds, data[i], *(a[i] for a in truth_frame))
                      for i in range(S)])
        return z, np.zeros((S, 3, 11))
    xs, charts = zip(*(start_point(*(a[i] for a in truth_frame)) for i in range(S)))
    return np.array(xs), np.array(charts)


def cams_split(cams):
    """(R2, t2, R3, t3) of configurations stored as rows of 24 (cams_join)."""
    return (cams[:, :9].reshape(-1, 3, 3), cams[:, 9:12], cams[:, 12:21].reshape(-1, 3, 3),
            cams[:, 21:24])


def cams_join(R2, t2, R3, t3):
    """Configurations as rows of 24: R2 (9), t2, R3 (9), t3."""
    return np.concatenate([R2.reshape(-1, 9), t2, R3.reshape(-1, 9), t3], axis=1)


def track_pairs_cams(problem, targets, anchor_data, anchor_x, anchor_chart, pairs,
                     options=None, form=None):
    """One path per (anchor, target) pair: (cams (P, 24) = R2, t2, R3, t3 in the
    normalised frames, reached (P,) bool: the path succeeded and its endpoint is a
    configuration). form: the anchors' formulation (default: the problem's build one)."""
    form = form or formulation(problem)
    options = options or tracker_options(problem, form)
    targets = np.ascontiguousarray(targets)
    pairs = np.ascontiguousarray(pairs, np.int64)
    out = np.zeros((len(pairs), 24))
    codes = np.zeros(len(pairs), np.int64)
    if form in POSE_FORMULATIONS:
        from .pose_tracker import track_pairs_pose

        track_pairs_pose(kind_codes(problem), targets, anchor_data, anchor_x, pairs,
                         options.vector(), *detour_of(problem, form), out, codes)
        ok = codes == 0
        out[~ok] = cams_join(*endpoint_cameras(NO_SOLUTION_X[None]))
        return out, ok
    if form == "depths":
        from .depth_tracker import track_pairs_depths

        track_pairs_depths(targets, anchor_data, anchor_x, pairs, options.vector(), out,
                           codes)
        ok = codes == 0
        out[~ok] = cams_join(*endpoint_cameras(NO_SOLUTION_X[None]))
        return out, ok
    if form == "triangle":
        from .triangle_tracker import euler_only, track_pairs_triangle

        track_pairs_triangle(targets, anchor_data, anchor_x, pairs, euler_only(options),
                             out, codes)
        ok = codes == 0
        out[~ok] = cams_join(*endpoint_cameras(NO_SOLUTION_X[None]))
        return out, ok
    from .real_tracker import track_pairs

    x = np.zeros((len(pairs), 14))
    track_pairs(homotopy_rows(problem), kind_codes(problem), targets, anchor_data,
                anchor_x, anchor_chart, pairs, options.vector(), x, codes)
    ok = codes == 0
    return cams_join(*endpoint_cameras(np.where(ok[:, None], x, NO_SOLUTION_X))), ok


def solve_samples_cams(problem, targets, anchor_data, anchor_x, anchor_chart, order,
                       options=None, form=None):
    """Per sample, the first anchor of order whose path ends on a configuration that
    passes the checks: (cams (S, 24) normalised frames, info (S, N_SAMPLE_INFO)).
    form: the anchors' formulation (default: the problem's build one)."""
    form = form or formulation(problem)
    options = options or tracker_options(problem, form)
    targets = np.ascontiguousarray(targets)
    order = np.ascontiguousarray(order, np.int64)
    S = len(targets)
    info = np.zeros((S, N_SAMPLE_INFO))
    if form in POSE_FORMULATIONS:
        from .pose_tracker import solve_samples_pose

        cams = np.zeros((S, 24))
        solve_samples_pose(kind_codes(problem), targets, anchor_data, anchor_x, order,
                           options.vector(), *detour_of(problem, form), TIGHT_TOL, cams,
                           info)
        ok = info[:, 1] >= 0
        cams[~ok] = cams_join(*endpoint_cameras(NO_SOLUTION_X[None]))
        return cams, info
    if form == "depths":
        from .depth_tracker import solve_samples_depths

        cams = np.zeros((S, 24))
        solve_samples_depths(kind_codes(problem), targets, anchor_data, anchor_x, order,
                             options.vector(), TIGHT_TOL, cams, info)
        ok = info[:, 1] >= 0
        cams[~ok] = cams_join(*endpoint_cameras(NO_SOLUTION_X[None]))
        return cams, info
    if form == "triangle":
        from .triangle_tracker import euler_only, solve_samples_triangle

        cams = np.zeros((S, 24))
        solve_samples_triangle(kind_codes(problem), targets, anchor_data, anchor_x, order,
                               euler_only(options), TIGHT_TOL, cams, info)
        ok = info[:, 1] >= 0
        cams[~ok] = cams_join(*endpoint_cameras(NO_SOLUTION_X[None]))
        return cams, info
    cams = np.zeros((S, 24))
    solve_samples(homotopy_rows(problem), kind_codes(problem), targets, anchor_data,
                  anchor_x, anchor_chart, order, options.vector(), ROW_TOL, TIGHT_TOL, cams,
                  info)
    ok = info[:, 1] >= 0
    cams[~ok] = cams_join(*endpoint_cameras(NO_SOLUTION_X[None]))
    return cams, info


# ----------------------------------------------------------------------------------
# anchor sets


@dataclass
class AnchorSet:
    """Anchors of one problem and the selector's labelled training scenes."""

    problem: str
    data: np.ndarray  # (A, n_corr, 3, 3) normalised anchor data
    x: np.ndarray  # (A, n) real solutions (start_points, in the set's formulation)
    chart: np.ndarray  # (A, 3, 11) chart arrays (real_tracker.chart_of)
    train_features: np.ndarray  # (T, f) float32
    train_labels: np.ndarray  # (T, L) int16: anchors reaching each scene, -1 padded
    feature_mask: np.ndarray  # (n_corr·9,) bool: entries of the flat data kept
    meta: dict
    selector: dict | None = None  # the MLP's weights (anchor_build.train_selector)
    _tree: object = None

    @property
    def layout(self):
        return LAYOUTS[self.problem]

    @property
    def kinds(self):
        return kind_codes(self.problem)

    @property
    def formulation(self):
        """What its anchors' paths track (FORMULATIONS): the one it was built with."""
        return self.meta.get("formulation", "tensor")

    @property
    def n_anchors(self):
        return len(self.x)

    @cached_property
    def version(self):
        """Content hash of the set as stored (_stored_arrays: a set just built hashes as
        it will load), its selector's weights included: two sets with the same anchors
        and another selector try other anchors (computed once: the arrays are not
        changed)."""
        st = self._stored_arrays()
        weights = [st[f"selector_{k}"] for k in sorted(self.selector or {})]
        return content_version(FORMAT_VERSION, (st["data"], st["x"], st["train_features"],
                                                st["train_labels"], *weights))

    def _stored_arrays(self) -> dict:
        """The arrays as save() writes them and load_anchor_set reads them back: the
        training features and selector weights in float32, the labels in int16."""
        return {"data": self.data, "x": self.x, "chart": self.chart,
                "train_features": self.train_features.astype(np.float32),
                "train_labels": self.train_labels.astype(np.int16),
                "feature_mask": self.feature_mask,
                **{f"selector_{k}": np.asarray(v).astype(np.float32)
                   for k, v in (self.selector or {}).items()}}

    def feature_vectors(self, data):
        return selector_features(data, self.feature_mask)

    @property
    def tree(self):
        if self._tree is None:
            self._tree = cKDTree(self.train_features.astype(np.float64))
        return self._tree

    def ranked_anchors(self, data, tries=DEFAULT_TRIES, selector=None,
                       neighbours=NEIGHBOURS):
        """(S, tries) anchors to try per sample (−1 pads), best first.

        selector "mlp": the MLP's scores (anchor_build.train_selector); "vote": votes of
        the nearest labelled training scenes (cKDTree), each neighbour's weighted by
        1/(1 + rank), then the cover order; "cover": the greedy cover's order, the
        anchors that reach most training scenes first (no per-sample work).
        DEFAULT_SELECTOR says which the benchmark found best.
        """
        selector = selector or (DEFAULT_SELECTOR if self.selector else "cover")
        cover = np.asarray(self.meta.get("cover_order", range(self.n_anchors)), np.int64)
        tries = min(tries, self.n_anchors)
        if selector == "cover":
            return np.tile(cover[:tries], (len(data), 1))
        if selector == "mlp":
            if not self.selector:
                raise ValueError(f"{self.problem}: this anchor set has no MLP selector")
            score = self.mlp_scores(data)
            top = np.argpartition(-score, tries - 1, axis=1)[:, :tries]
            rank = np.argsort(-np.take_along_axis(score, top, axis=1), axis=1)
            return np.take_along_axis(top, rank, axis=1)
        if selector != "vote":
            raise ValueError(f"unknown selector {selector!r}: one of {SELECTORS}")
        f = self.feature_vectors(data)
        nn = min(neighbours, len(self.train_features))
        _, idx = self.tree.query(f, k=nn)
        idx = np.asarray(idx).reshape(len(f), nn)
        return _vote(idx, self.train_labels.astype(np.int64), self.n_anchors, tries, cover)

    def mlp_scores(self, data):
        """(S, A) the MLP selector's logits: how likely each anchor's path reaches the
        sample's configuration."""
        w = self.selector
        x = ((self.feature_vectors(data) - w["mu"]) / w["sd"]).astype(w["w0"].dtype)
        h = np.maximum(x @ w["w0"] + w["w1"], 0)
        h = np.maximum(h @ w["w2"] + w["w3"], 0)
        return h @ w["w4"] + w["w5"]

    def save(self, directory=ANCHOR_DIR):
        path = Path(directory) / f"{self.problem}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **self._stored_arrays(),
                            meta=json.dumps({"format_version": FORMAT_VERSION, **self.meta}))
        return path


@njit(cache=True)
def _vote(idx, labels, n_anchors, tries, fallback):
    S, nn = idx.shape
    out = -np.ones((S, tries), np.int64)
    score = np.zeros(n_anchors)
    for s in range(S):
        score[:] = 0.0
        for r in range(nn):
            w = 1.0 / (1.0 + r)
            row = labels[idx[s, r]]
            for j in range(row.shape[0]):
                a = row[j]
                if a < 0:
                    break
                score[a] += w
        for t in range(tries):
            best = -1
            bs = 0.0
            for a in range(n_anchors):
                if score[a] > bs:
                    bs = score[a]
                    best = a
            if best < 0:  # no neighbour votes left: the anchors covering most scenes
                for a in fallback:
                    used = False
                    for u in range(t):
                        if out[s, u] == a:
                            used = True
                    if not used:
                        best = a
                        break
            if best < 0:
                break
            out[s, t] = best
            score[best] = -1.0
    return out


def anchor_path(problem, directory=ANCHOR_DIR):
    return Path(directory) / f"{problem}.npz"


def load_anchor_set(problem, directory=ANCHOR_DIR):
    """The stored AnchorSet of a problem, or None if not built."""
    path = os.path.abspath(anchor_path(problem, directory))
    try:  # one stat a call (exists(), resolve() and stat(): ~27 µs a solve; this ~3 µs)
        mtime = os.stat(path).st_mtime_ns
    except FileNotFoundError:
        return None
    return _load_cached(path, mtime)


@lru_cache(maxsize=None)
def _load_cached(path_str, mtime):
    with np.load(path_str) as f:
        meta = json.loads(str(f["meta"]))
        if meta.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{path_str}: anchor format {meta.get('format_version')}")
        form = meta.get("formulation", "tensor")
        if form == "detour" and meta.get("detour") != detour_meta(meta["problem"], form):
            # its labels say which anchor reaches which scene along that detour
            raise ValueError(f"{path_str}: built with the detour {meta.get('detour')}, "
                             f"this code tracks {detour_meta(meta['problem'], form)}: "
                             "rebuild it (trifocal anchors build)")
        sel = {k[len("selector_"):]: f[k] for k in f.files if k.startswith("selector_")}
        return AnchorSet(meta["problem"], f["data"], f["x"], f["chart"],
                         f["train_features"], f["train_labels"], f["feature_mask"], meta,
                         sel or None)


def available_anchor_sets(directory=ANCHOR_DIR):
    return [p for p in ANCHOR_PROBLEMS if anchor_path(p, directory).exists()]


# ----------------------------------------------------------------------------------
# solving samples


@dataclass
class SampleSolutions:
    """What solve_normalised returns per sample: the configuration (normalised frames
    and original frames), the anchor that reached it, and what was tried."""

    ok: np.ndarray  # (S,) bool
    cams: np.ndarray  # (S, 24) R2, t2, R3, t3 in the normalised frames
    R2: np.ndarray
    t2: np.ndarray
    R3: np.ndarray
    t3: np.ndarray
    info: np.ndarray  # (S, N_SAMPLE_INFO) as real_tracker.solve_samples

    @property
    def tries(self):
        return self.info[:, 0].astype(int)


def solve_normalised(aset, data, Q, perm, tries=DEFAULT_TRIES, options=None,
                     order=None):
    """Solve normalised samples data (S, n_corr, 3, 3) with frames Q (S, 3, 3, 3) and
    view orders perm (S, 3) (normalise): the first anchor path per sample whose endpoint
    passes the checks, mapped back to the user's views."""
    if order is None:
        order = aset.ranked_anchors(data, tries)
    cams, info = solve_samples_cams(aset.problem, data, aset.data, aset.x, aset.chart,
                                    order, options, aset.formulation)
    ok = info[:, 1] >= 0
    R2, t2, R3, t3 = solution_from_frame(Q, perm, *cams_split(cams))
    return SampleSolutions(ok, cams, R2, t2, R3, t3, info)


# the endpoint of samples without a solution (R = I, t = e_x): never reported as one
NO_SOLUTION_X = np.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0.0])
NO_SOLUTION_X[8] = 1.0


# ----------------------------------------------------------------------------------
# samples of synthetic scenes (builder, benchmark, tests)


@dataclass
class SceneSamples:
    """Minimal samples of synthetic scenes, normalised, with their true configurations
    (original frames: R2, t2, R3, t3 with |(t2, t3)| = 1)."""

    problem: str
    families: np.ndarray  # (S,) family name of each sample
    data: np.ndarray  # (S, n_corr, 3, 3) normalised
    Q: np.ndarray  # (S, 3, 3, 3)
    perm: np.ndarray  # (S, 3) user's view of each canonical view
    truth: tuple  # (R2, t2, R3, t3) arrays, original frames
    truth_frame: tuple  # ... in the normalised frames
    seed: int

    def __len__(self):
        return len(self.families)

    def start_points(self):
        """(x, chart) of the true solutions (start_points): anchor candidates."""
        return start_points(self.problem, self.data, self.truth_frame)

    def subset(self, idx):
        idx = np.asarray(idx)
        return SceneSamples(self.problem, self.families[idx], self.data[idx], self.Q[idx],
                            self.perm[idx], tuple(a[idx] for a in self.truth),
                            tuple(a[idx] for a in self.truth_frame), self.seed)


def scene_samples(problem, families, count, seed, start=0, noise_px=0.0):
    """count samples per family: scene i of family f is scenes.scene_rng(seed, f, i)'s,
    one minimal sample of tracks per scene; pixel noise of std noise_px from a separate
    generator, so that the scenes and tracks do not depend on the noise.

    With noise, truth is the noisy instance's own solution that continues the true
    configuration (one real path from the noise-free sample, in its frame, to the noisy
    one): what an exact minimal solver can at best return (1 px moves it by degrees);
    samples where that path fails have truth_defined False. exact_truth is the scene's.
    """
    from . import scenes

    lay = LAYOUTS[problem]
    fam, px_pts, px_seg, scs, truth = [], [], [], [], []
    for f in families:
        for i in range(start, start + count):
            rng = scenes.scene_rng(seed, f, i)
            sc = scenes.sample_scene(f, rng)
            X = sc.sample_points(lay.n_points, rng) if lay.n_points else None
            Sg = sc.sample_segments(lay.n_lines, rng) if lay.n_lines else None
            px_pts.append(sc.project_points(X) if X is not None else None)
            px_seg.append(sc.project_segments(Sg) if Sg is not None else None)
            fam.append(f)
            scs.append(sc)
            truth.append(sc.normalised)
    truth = tuple(np.array(a) for a in zip(*truth))

    def calibrated(noise_rngs):
        P = np.zeros((len(fam), lay.n_points, 3, 3))
        L = np.zeros((len(fam), lay.n_lines, 3, 3))
        for n, sc in enumerate(scs):
            for v in range(3):
                if lay.n_points:
                    px = px_pts[n][:, v]
                    if noise_rngs:
                        px = px + noise_rngs[n].normal(0.0, noise_px, px.shape)
                    P[n, :, v] = sc.calibrate_points(px, v)
                if lay.n_lines:
                    sg = px_seg[n][:, v]
                    if noise_rngs:
                        sg = sg + noise_rngs[n].normal(0.0, noise_px, sg.shape)
                    L[n, :, v] = sc.calibrate_lines(sg, v)
        return P, L

    P0, L0 = calibrated(None)
    data0, Q0, perm0, frame0 = normalise(lay, P0, L0, with_frame=True)
    frame_truth = solution_in_frame(Q0, perm0, *truth)
    samples = SceneSamples(problem, np.array(fam), data0, Q0, perm0, truth, frame_truth,
                           seed)
    samples.exact_truth = truth
    samples.truth_defined = np.ones(len(fam), bool)
    if noise_px <= 0:
        return samples
    rngs = [scenes.scene_rng(seed, fam[n], start + n % count, "noise")
            for n in range(len(fam))]
    P, L = calibrated(rngs)
    data, Q, perm = normalise(lay, P, L)
    data_in0, _, _ = normalise(lay, P, L, frame=frame0)
    x0, chart0 = samples.start_points()
    pairs = np.stack([np.arange(len(fam))] * 2, axis=1)
    cams, ok = track_pairs_cams(problem, data_in0, data0, x0, chart0, pairs)
    from .real_tracker import polish_configuration

    # the sample's own frame makes its own instance (the PPL line of 3PPP+1PPL is drawn
    # in it): polish the continuation onto that one, from its image in that frame
    own = cams_join(*solution_in_frame(Q, perm, *solution_from_frame(Q0, perm0,
                                                                      *cams_split(cams))))
    for n in np.flatnonzero(ok):
        res = polish_configuration(kind_codes(problem), np.ascontiguousarray(data[n]), own[n],
                                   4)
        ok[n] = res <= ROW_TOL
    noisy_truth = solution_from_frame(Q, perm, *cams_split(own))
    noisy = SceneSamples(problem, np.array(fam), data, Q, perm, noisy_truth,
                         solution_in_frame(Q, perm, *noisy_truth), seed)
    noisy.exact_truth = truth
    noisy.truth_defined = ok
    return noisy


def same_configuration(R2, t2, R3, t3, truth, tol):
    """Per sample: the configuration equals truth (R2, t2, R3, t3; t up to sign) with
    every entry within tol (noiseless) — the benchmark's and the builder's test."""
    tR2, tt2, tR3, tt3 = truth
    dR = np.maximum(np.abs(R2 - tR2).max(axis=(1, 2)), np.abs(R3 - tR3).max(axis=(1, 2)))
    t = np.concatenate([t2, t3], axis=1)
    tt = np.concatenate([tt2, tt3], axis=1)
    dt = np.minimum(np.abs(t - tt).max(axis=1), np.abs(t + tt).max(axis=1))
    return np.maximum(dR, dt) <= tol


def rotation_errors_deg(R2, t2, R3, t3, truth):
    """Per sample: the largest of the two rotation errors and the two translation
    direction errors (t up to one common sign), in degrees (the noisy test: ≤ 1°)."""
    tR2, tt2, tR3, tt3 = truth

    def rot(Ra, Rb):
        c = (np.einsum("sij,sij->s", Ra, Rb) - 1) / 2
        return np.degrees(np.arccos(np.clip(c, -1, 1)))

    def ang(a, b, sign):
        a = a / np.linalg.norm(a, axis=1, keepdims=True)
        b = b / np.linalg.norm(b, axis=1, keepdims=True)
        return np.degrees(np.arccos(np.clip(sign * np.sum(a * b, axis=1), -1, 1)))

    t = np.concatenate([t2, t3], axis=1)
    tt = np.concatenate([tt2, tt3], axis=1)
    sign = np.where(np.sum(t * tt, axis=1) < 0, -1.0, 1.0)
    return np.max([rot(R2, tR2), rot(R3, tR3), ang(t2, tt2, sign), ang(t3, tt3, sign)],
                  axis=0)


# ----------------------------------------------------------------------------------
# the API's entry: one instance given as correspondences


def normalise_correspondences(problem, corr):
    """A user's instance (canonical (kind, views) correspondences of an anchor
    problem, calibrated) → (data (1, n_corr, 3, 3), Q (1, 3, 3, 3), perm (1, 3),
    order): normalise_many of one instance; order[c] is the user's correspondence at
    canonical position c."""
    data, Q, perm, order = normalise_many(problem, [corr])
    return data, Q, perm, [int(c) for c in order[0]]


def normalise_many(problem, corrs):
    """N instances of an anchor problem (each canonical (kind, views) correspondences,
    calibrated) → (data (N, n_corr, 3, 3), Q (N, 3, 3, 3), perm (N, 3), order (N,
    n_corr)): the frames of normalise without reordering views (the kinds fix them);
    the tracks of each kind are ordered by angle in the third view, the farthest
    feature last, as the layouts' samples. A line takes part by its point nearest the
    axis. order[n, c] is instance n's correspondence at canonical position c."""
    lay = LAYOUTS[problem]
    kinds = [k for k, _ in corrs[0]] if corrs else list(lay.kinds)
    for corr in corrs:
        if tuple(k for k, _ in corr) != lay.kinds:
            raise ValueError(f"{problem}: expected kinds {lay.kinds}, "
                             f"got {tuple(k for k, _ in corr)}")
    N = len(corrs)
    V = _unit(np.array([[[np.asarray(v, float) for v in views] for _, views in corr]
                        for corr in corrs]).reshape(N, len(kinds), 3, 3))
    is_line = np.array([[f == "L" for f in k] for k in kinds])  # (n_corr, 3)
    e_z = np.array([0.0, 0.0, 1.0])

    def placed(Qv):
        P = np.einsum("nvij,ncvj->ncvi", Qv, V)
        P = np.where(is_line[None, :, :, None], _foot(P, e_z), P)
        return P * np.where(P[..., 2:3] < 0, -1.0, 1.0)

    P0 = placed(np.broadcast_to(np.eye(3), (N, 3, 3, 3)))
    Q1 = _rotation_to_axis(_unit(P0.sum(axis=1)))  # (N, 3, 3, 3)
    P1 = placed(Q1)
    radius = np.hypot(P1[..., 0], P1[..., 1]) / P1[..., 2]  # (N, n_corr, 3)
    f_star = np.argmax(radius.max(axis=2), axis=1)
    ar = np.arange(N)
    theta = np.arctan2(P1[ar, f_star, :, 1], P1[ar, f_star, :, 0])  # (N, 3)
    Q = _rotation_about_z(-theta) @ Q1
    P = placed(Q)
    key = np.mod(np.arctan2(P[:, :, 2, 1], P[:, :, 2, 0]), 2 * np.pi)
    key[ar, f_star] = -1.0 if problem in _STAR_FIRST else 10.0
    order = np.zeros((N, len(kinds)), int)
    pos = 0
    for k in dict.fromkeys(kinds):
        idx = np.array([c for c in range(len(kinds)) if kinds[c] == k])
        order[:, pos:pos + len(idx)] = idx[np.argsort(key[:, idx], axis=1, kind="stable")]
        pos += len(idx)
    data = np.einsum("nvij,ncvj->ncvi", Q, V)[ar[:, None], order]
    return _orient(data, lay.kinds), Q, np.broadcast_to(np.arange(3), (N, 3)).copy(), order


def solve_correspondences(problem, corr, tries=DEFAULT_TRIES, options=None,
                          directory=ANCHOR_DIR):
    """Anchor solve of one instance: the real configurations reached (at most one per
    anchor tried, each passing the stacked rows and cheirality), in the user's view
    order of corr (canonical: A = [I|0]), and stats. None if the problem has no
    anchor set."""
    out = solve_correspondences_many(problem, [corr], tries, options, directory)
    return None if out is None else out[0]


def solve_correspondences_many(problem, corrs, tries=DEFAULT_TRIES, options=None,
                               directory=ANCHOR_DIR):
    """solve_correspondences of N instances of one problem in one kernel call: per
    instance (solutions [(R2, t2, R3, t3, anchor)], stats). None if the problem has no
    anchor set."""
    aset = load_anchor_set(problem, directory)
    if aset is None:
        return None
    stats = {"anchor_set": aset.version, "anchors": aset.n_anchors}
    if not corrs:
        return []
    data, Q, perm, _ = normalise_many(problem, corrs)
    ranked = aset.ranked_anchors(data, tries)  # (N, tries), −1 past the last
    live = np.cumprod(ranked >= 0, axis=1).astype(bool)
    # every ranked anchor's path (all real solutions reached), in one call: each
    # sample repeated once per anchor, each copy with its own anchor
    rows, cols = np.nonzero(live)
    out = [([], {"anchors_tried": int(live[n].sum()), **stats}) for n in range(len(corrs))]
    if len(rows):
        r = solve_normalised(aset, data[rows], Q[rows], perm[rows], tries=1,
                             options=options, order=ranked[rows, cols][:, None])
        for j in np.flatnonzero(r.ok):
            out[rows[j]][0].append((r.R2[j], r.t2[j], r.R3[j], r.t3[j], int(r.info[j, 1])))
    for sols, st in out:
        st["anchors_reached"] = len(sols)
    return out

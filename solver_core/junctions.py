"""Junction point tracks: where two line tracks meet, in each of the three views.

Two 3D lines that meet (edges at a corner, lines on one facade or on the road) project
to image lines that meet at the projection of their common point, in every view: the
intersections of the two tracks' image lines are a point track. Lines that do not meet
in 3D give image intersections that are no projection of one point: outliers, as wrong
matches are. The estimator draws point samples from these tracks when a request has
too few point tracks of its own (line-heavy data: corridors, facades), and scores and
refines on the request's own tracks only (solver_core.estimation).

A pair is kept only where its junction is well defined and plausible in every view:
- the two segments cross at an angle of at least MIN_ANGLE_DEG (near-parallel lines
  meet far away, where a pixel of noise moves the point a lot);
- the junction lies within (1 + REACH) half-lengths of each segment's midpoint (lines
  that meet in 3D mostly do so near their observed segments; distant intersections are
  mostly of lines that do not meet).
Measured on the line-heavy scenes of bench/estimate.py (40 segments, 25 % wrong
matches, 1 px noise): 25-260 junction tracks a scene, of which 5-60 % (median 28 %, 24
scenes) are consistent with the true cameras within 2 px in forward and sideways scenes
(facades, road), and 3-12 % (12 scenes) in object scenes (segments in free space).
Junctions on both segments in every view are genuine more often (100 segments: 61-81 %
against 40-48 % beyond 1.25 half-lengths in forward and sideways scenes, 25-39 % against
11-21 % in object scenes), but a pool of those alone (REACH 0) found fewer poses: 22 and
11 of 30 scenes a size within 2° against 24 and 13 (100 and 40 segments, 25 % wrong,
1 px, the junction stopping rule of solver_core.estimation); REACH 0.5: 21 and 14.

The lines considered are at most MAX_LINES (the longest), so that the pairs stay
O(MAX_LINES²). Pure numpy; no numba.
"""

from __future__ import annotations

import numpy as np

MIN_ANGLE_DEG = 20.0
REACH = 1.0
MAX_LINES = 400

__all__ = ["MAX_LINES", "MIN_ANGLE_DEG", "REACH", "junction_tracks"]


def junction_tracks(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Junction tracks of segment tracks (M, 3, 2, 2) (pixels: two endpoints per view):
    (points (P, 3, 2) pixels, pairs (P, 2) the line tracks each comes from)."""
    seg = np.asarray(segments, float)
    M = len(seg)
    if M < 2:
        return np.zeros((0, 3, 2)), np.zeros((0, 2), np.int64)
    d = seg[:, :, 1] - seg[:, :, 0]
    length = np.linalg.norm(d, axis=-1)  # (M, 3)
    use = np.arange(M)
    if M > MAX_LINES:  # the longest in their shortest view
        use = np.sort(np.argsort(-length.min(axis=1), kind="stable")[:MAX_LINES])
    seg, d, length = seg[use], d[use], length[use]
    h = np.concatenate([seg, np.ones(seg.shape[:-1] + (1,))], axis=-1)
    lines = np.cross(h[:, :, 0], h[:, :, 1])  # (m, 3, 3) homogeneous image lines
    unit = d / np.maximum(length, 1e-300)[..., None]
    mid = 0.5 * (seg[:, :, 0] + seg[:, :, 1])
    i, j = np.triu_indices(len(seg), 1)
    X = np.cross(lines[i], lines[j])  # (P, 3, 3)
    w = X[..., 2]
    scale = np.linalg.norm(X[..., :2], axis=-1)
    ok = np.all(np.abs(w) > 1e-12 * np.maximum(scale, 1e-300), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = X[..., :2] / w[..., None]
        near_i = np.linalg.norm(p - mid[i], axis=-1) / (0.5 * length[i])
        near_j = np.linalg.norm(p - mid[j], axis=-1) / (0.5 * length[j])
    cos = np.abs(np.sum(unit[i] * unit[j], axis=-1))
    ok &= np.all(cos < np.cos(np.radians(MIN_ANGLE_DEG)), axis=1)
    ok &= np.all((near_i < 1 + REACH) & (near_j < 1 + REACH), axis=1)
    ok &= np.all(np.isfinite(p), axis=(1, 2))
    pairs = np.stack([use[i[ok]], use[j[ok]]], axis=1).astype(np.int64)
    return np.ascontiguousarray(p[ok]), pairs

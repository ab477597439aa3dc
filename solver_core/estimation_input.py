"""Validation of an estimation request (decoded JSON) into an EstimationInput.

Input (README, "Robust estimation"; pinned):
    {"points": [[[x, y], [x, y], [x, y]], ...],
     "lines": [[[x1, y1, x2, y2], [...], [...]], ...]   # or [[a, b, c], [a, b, c], [a, b, c]]
     "intrinsics": null | [K_A, K_B, K_C],
     "options": {"threshold_px", "seed", "success_prob", "min_iterations",
                 "max_iterations", "time_limit_s", "solver", "problems", "refine",
                 "anchor_tries", "loss", "junctions"}}

Points are pixel tracks in views A, B, C; a line is one segment per view (two
endpoints, as line detectors give) or a homogeneous pixel line a x + b y + c = 0.
`intrinsics` null means the coordinates are calibrated already (K = I), and then
threshold_px is in those units. Every malformed input gives payload.InputError with
one {"loc", "msg"} per problem (at most MAX_ERRORS), never another exception.

This module imports neither numba nor the kernels: the API validates with it.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from . import problems
from .payload import InputError
from .payload import json_type as _what
from .settings import Settings, get_settings

__all__ = [
    "DEFAULT_OPTIONS",
    "CLOSED_FORM",
    "ESTIMATION_PROBLEMS",
    "JUNCTION_POINTS_BELOW",
    "MAX_FEATURES",
    "SOLVERS",
    "EstimationInput",
    "applicable_problems",
    "parse_estimation",
    "parse_estimation_json",
    "pooled_points",
    "uses_junctions",
]

# the minimal problems RANSAC draws samples for: (point tracks, line tracks) per sample
ESTIMATION_PROBLEMS = {
    "3PPP+1PPL": (4, 0),
    "1PPP+4PPL": (5, 0),
    "3PPP+1LLL": (3, 1),
    "1PPP+4LLL": (1, 4),
    "5LLL+1PLL": (0, 6),
}
# the default choice, best first: measured anchor success per path (results/anchor.md)
# falls from 30-42 % (3PPP+1PPL) to 13-14 % (3PPP+1LLL, 1000 scenes a family) and 0.3-8 %
# (line-only problems)
PREFERENCE = ("3PPP+1PPL", "3PPP+1LLL", "1PPP+4LLL", "5LLL+1PLL", "1PPP+4PPL")
SOLVERS = ("anchor", "optimal", "elimination", "auto")
# the estimation problems with the closed form's physical mode (elimination
# .physical_solutions, problems.PHYSICAL_CLOSED_FORM): "elimination" names it, "auto" and
# "anchor" prefer it to the problem's anchors
CLOSED_FORM = tuple(p for p in ESTIMATION_PROBLEMS if p in problems.PHYSICAL_CLOSED_FORM)
LOSSES = ("cauchy", "huber", "soft_l1", "linear")
MAX_FEATURES = 100_000
MAX_ERRORS = 20
MAX_ITERATIONS = 10_000_000
# a degenerate segment: endpoints closer than this (in pixels) in some view
MIN_SEGMENT_PX = 1e-6

DEFAULT_OPTIONS = {
    "threshold_px": 2.0,
    "seed": 0,
    "success_prob": 0.9999,
    "min_iterations": 500,  # measured: 100 let the stopping rule end 1 of 9 hard scenes early
    "max_iterations": 20_000,
    "time_limit_s": None,  # settings.time_limit_s
    "solver": "auto",
    "problems": None,  # PREFERENCE's first applicable
    "refine": True,
    "anchor_tries": 1,
    "loss": "cauchy",
    "junctions": "auto",  # junction tracks from line pairs as samples (estimation doc, 1)
}
JUNCTIONS = ("auto", True, False)
# junction tracks (solver_core.junctions) join the point tracks samples draw from when a
# request has fewer point tracks than this (options.junctions "auto"; uses_junctions)
JUNCTION_POINTS_BELOW = 10
_TOP_KEYS = ("points", "lines", "intrinsics", "options")


@dataclass(frozen=True)
class EstimationInput:
    """A validated request: pixel data as float arrays (read-only)."""

    points: np.ndarray  # (N, 3, 2) pixels
    segments: np.ndarray  # (M, 3, 2, 2) endpoints per view (synthesised for infinite lines)
    lines: np.ndarray  # (M, 3, 3) homogeneous pixel lines, unit (a, b)
    line_is_segment: np.ndarray  # (M, 3) bool: given as a segment
    K: np.ndarray  # (3, 3, 3); identity when intrinsics were null
    calibrated_input: bool  # intrinsics were null
    options: dict
    data_hash: str

    @property
    def n_points(self):
        return len(self.points)

    @property
    def n_lines(self):
        return len(self.lines)


def applicable_problems(n_points: int, n_lines: int) -> list[str]:
    """The estimation problems a data mix can draw samples for, in PREFERENCE order."""
    return [p for p in PREFERENCE
            if n_points >= ESTIMATION_PROBLEMS[p][0] and n_lines >= ESTIMATION_PROBLEMS[p][1]]


def uses_junctions(junctions, problems, n_points: int) -> bool:
    """Whether samples also draw from junction tracks: options.junctions true, or "auto"
    with fewer than JUNCTION_POINTS_BELOW point tracks when options.problems is unset or
    names a problem that needs more point tracks than the request has of its own (3PPP+1PPL
    from 40 segments and no points)."""
    if junctions is True:
        return True
    if junctions != "auto" or n_points >= JUNCTION_POINTS_BELOW:
        return False
    return not problems or any(ESTIMATION_PROBLEMS[p][0] > n_points for p in problems)


def pooled_points(n_points: int, n_junctions: int) -> int:
    """How many point tracks samples draw from when junctions are used: junction tracks
    join only when, with the request's own, they are enough for 3PPP+1PPL."""
    joined = n_points + n_junctions
    return joined if n_junctions and joined >= ESTIMATION_PROBLEMS["3PPP+1PPL"][0] \
        else n_points


# ----------------------------------------------------------------------------------


class _Errors(list):
    def add(self, loc, msg):
        if len(self) < MAX_ERRORS:
            self.append({"loc": loc, "msg": msg})


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _as_array(obj, tail: tuple[int, ...]):
    """obj as a float array of shape (n, *tail) when it is exactly that (fast path)."""
    try:
        a = np.asarray(obj, dtype=float)
    except (ValueError, TypeError, OverflowError):
        return None
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail:
        return None
    # np.asarray turns JSON true/false into 1.0/0.0: they are not coordinates, and
    # the element walk names them (one pass over the leaves, ~30 ms per 100k tracks)
    if any(type(v) is bool for track in obj for view in track for v in view):
        return None
    return a


def _vector_errors(v, n, loc, errs, what):
    if not isinstance(v, (list, tuple)):
        errs.add(loc, f"expected {what}, got {_what(v)}")
        return False
    if len(v) != n:
        errs.add(loc, f"expected {what}, got {len(v)} numbers")
        return False
    for j, e in enumerate(v):
        if not _is_number(e):
            errs.add(loc, f"entry {j} is {_what(e)}, not a number")
            return False
        try:
            if not math.isfinite(float(e)):
                errs.add(loc, f"non-finite entry {j}: {e}")
                return False
        except OverflowError:
            errs.add(loc, f"entry {j} does not fit a float64")
            return False
    return True


def _is_track(track, loc, errs) -> bool:
    """A track is a list of 3 views (A, B, C); otherwise say so at loc."""
    if isinstance(track, (list, tuple)) and len(track) == 3:
        return True
    got = f"{len(track)} views" if isinstance(track, (list, tuple)) else _what(track)
    errs.add(loc, f"expected a track of 3 views (A, B, C), got {got}")
    return False


def _tracks_list(obj, key, errs):
    if obj is None:
        return []
    if not isinstance(obj, (list, tuple)):
        errs.add(key, f"expected a list of tracks, got {_what(obj)}")
        return None
    if len(obj) > MAX_FEATURES:
        errs.add(key, f"too many tracks: {len(obj)} > {MAX_FEATURES}")
        return None
    return obj


def _points(obj, errs):
    obj = _tracks_list(obj, "points", errs)
    if obj is None:
        return None
    if not obj:
        return np.zeros((0, 3, 2))
    a = _as_array(obj, (3, 2))
    if a is not None and np.all(np.isfinite(a)):
        return a
    n_before = len(errs)
    for i, track in enumerate(obj):
        loc = f"points[{i}]"
        if not _is_track(track, loc, errs):
            continue
        for v, x in enumerate(track):
            _vector_errors(x, 2, f"{loc}[{v}]", errs, "a pixel point [x, y]")
        if len(errs) >= MAX_ERRORS:
            break
    if len(errs) == n_before:  # every element valid but the array failed: overflow
        errs.add("points", "entries out of range for float64")
    return None


def _lines(obj, errs, K):
    """(segments (M, 3, 2, 2), lines (M, 3, 3), is_segment (M, 3)) or None."""
    obj = _tracks_list(obj, "lines", errs)
    if obj is None:
        return None
    M = len(obj)
    seg = np.zeros((M, 3, 2, 2))
    hom = np.zeros((M, 3, 3))
    is_seg = np.zeros((M, 3), bool)
    a4 = _as_array(obj, (3, 4)) if M else None
    a3 = _as_array(obj, (3, 3)) if M and a4 is None else None
    if a4 is not None and np.all(np.isfinite(a4)):
        seg[:] = a4.reshape(M, 3, 2, 2)
        is_seg[:] = True
    elif a3 is not None and np.all(np.isfinite(a3)):
        hom[:] = a3
    else:
        for i, track in enumerate(obj):
            loc = f"lines[{i}]"
            if not _is_track(track, loc, errs):
                continue
            for v, x in enumerate(track):
                vl = f"{loc}[{v}]"
                if isinstance(x, (list, tuple)) and len(x) == 4:
                    if _vector_errors(x, 4, vl, errs, "a segment [x1, y1, x2, y2]"):
                        seg[i, v] = np.asarray(x, float).reshape(2, 2)
                        is_seg[i, v] = True
                elif isinstance(x, (list, tuple)) and len(x) == 3:
                    if _vector_errors(x, 3, vl, errs, "a line [a, b, c]"):
                        hom[i, v] = np.asarray(x, float)
                else:
                    errs.add(vl, "expected a segment [x1, y1, x2, y2] or a homogeneous "
                                 f"line [a, b, c], got {_what(x)}")
            if len(errs) >= MAX_ERRORS:
                return None
        if errs:
            return None
    # segments → lines; infinite lines → synthetic endpoints (module doc of estimate)
    with np.errstate(all="ignore"):
        e1 = np.concatenate([seg[..., 0, :], np.ones((M, 3, 1))], axis=-1)
        e2 = np.concatenate([seg[..., 1, :], np.ones((M, 3, 1))], axis=-1)
        from_seg = np.cross(e1, e2)
        length = np.linalg.norm(seg[..., 1, :] - seg[..., 0, :], axis=-1)
        hom = np.where(is_seg[..., None], from_seg, hom)
        normal = np.hypot(hom[..., 0], hom[..., 1])
    bad_seg = is_seg & ~(length >= MIN_SEGMENT_PX)
    bad_line = ~is_seg & ~(normal > 1e-12 * np.max(np.abs(hom), axis=-1))
    for i, v in zip(*np.nonzero(bad_seg | bad_line)):
        if bad_seg[i, v]:
            errs.add(f"lines[{i}][{v}]", "degenerate segment: its two endpoints coincide")
        else:
            errs.add(f"lines[{i}][{v}]", "degenerate line: (a, b) = 0 is the line at "
                                         "infinity, or the vector is zero")
    if errs:
        return None
    hom = hom / normal[..., None]
    # infinite lines: the point nearest the principal point, ± HALF_LENGTH_F focal lengths
    for i, v in zip(*np.nonzero(~is_seg)):
        c = K[v, :2, 2]
        n = hom[i, v, :2]
        foot = c - (n @ c + hom[i, v, 2]) * n
        d = np.array([-n[1], n[0]]) * INFINITE_LINE_HALF_LENGTH_F * K[v, 0, 0]
        seg[i, v] = [foot - d, foot + d]
    return seg, hom, is_seg


# an infinite line is scored and refined like a segment of ±0.05 focal lengths (±50 px at
# f = 1000) about its point nearest the principal point: the distance of those two points
# to the reprojected line (README, "Robust estimation")
INFINITE_LINE_HALF_LENGTH_F = 0.05


def _intrinsics(obj, errs):
    if obj is None:
        return np.broadcast_to(np.eye(3), (3, 3, 3)).copy(), True
    if not isinstance(obj, (list, tuple)) or len(obj) != 3:
        errs.add("intrinsics", f"expected null or 3 matrices [K_A, K_B, K_C], got {_what(obj)}")
        return None, False
    Ks = np.zeros((3, 3, 3))
    for v, Kv in enumerate(obj):
        loc = f"intrinsics[{v}]"
        if not isinstance(Kv, (list, tuple)) or len(Kv) != 3:
            errs.add(loc, f"expected a 3x3 matrix, got {_what(Kv)}")
            continue
        ok = all(_vector_errors(row, 3, f"{loc}[{r}]", errs, "a row of 3 numbers")
                 for r, row in enumerate(Kv))
        if not ok:
            continue
        K = np.asarray(Kv, float)
        if K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] == 0:
            errs.add(loc, "expected a camera matrix with last row (0, 0, k), k != 0")
            continue
        K = K / K[2, 2]
        with np.errstate(all="ignore"):
            cond = np.linalg.cond(K)
        if not np.isfinite(cond) or cond > 1e12:
            errs.add(loc, f"singular (condition number {cond:.3g})")
            continue
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            errs.add(loc, "focal lengths K[0][0] and K[1][1] must be positive")
            continue
        Ks[v] = K
    return (None, False) if errs else (Ks, False)


def _int_option(obj, key, lo, hi, errs):
    x = obj.get(key)
    if isinstance(x, bool) or not isinstance(x, int):
        errs.add(f"options.{key}", f"expected an integer, got {_what(x)}")
        return None
    if not lo <= x <= hi:
        errs.add(f"options.{key}", f"out of range: need {lo} <= {key} <= {hi}")
        return None
    return int(x)


def _float_option(obj, key, lo, hi, errs, lo_open=True, hi_open=False):
    x = obj.get(key)
    if not _is_number(x) or not math.isfinite(float(x)):
        errs.add(f"options.{key}", f"expected a finite number, got {_what(x)}")
        return None
    x = float(x)
    if (x <= lo if lo_open else x < lo) or (x >= hi if hi_open else x > hi):
        lb = "<" if lo_open else "<="
        hb = "<" if hi_open else "<="
        errs.add(f"options.{key}", f"out of range: need {lo:g} {lb} {key} {hb} {hi:g}")
        return None
    return x


def _options(obj, errs, settings: Settings, n_points, n_lines, junction_count,
             lines_valid):
    """junction_count(): how many junction tracks the request's segments give (computed
    only when a named problem needs more point tracks than the request has, and only
    for valid lines: invalid ones have their own errors)."""
    out = dict(DEFAULT_OPTIONS)
    out["time_limit_s"] = settings.time_limit_s
    if obj is None:
        obj = {}
    if not isinstance(obj, dict):
        errs.add("options", f"expected an object, got {_what(obj)}")
        return out
    for k in obj:
        if k not in DEFAULT_OPTIONS:
            errs.add(f"options.{str(k)[:40]}", "unknown option; known: "
                     + ", ".join(DEFAULT_OPTIONS))
    given = {k: v for k, v in obj.items() if v is not None}
    if "threshold_px" in given:
        out["threshold_px"] = _float_option(given, "threshold_px", 0, 1e4, errs)
    if "seed" in given:
        out["seed"] = _int_option(given, "seed", 0, 2**63 - 1, errs)
    if "success_prob" in given:
        out["success_prob"] = _float_option(given, "success_prob", 0, 1, errs, hi_open=True)
    for key in ("min_iterations", "max_iterations"):
        if key in given:
            out[key] = _int_option(given, key, 0 if key == "min_iterations" else 1,
                                   MAX_ITERATIONS, errs)
    if (out["min_iterations"] is not None and out["max_iterations"] is not None
            and out["min_iterations"] > out["max_iterations"]):
        errs.add("options.min_iterations", "must not exceed options.max_iterations "
                 f"({out['min_iterations']} > {out['max_iterations']})")
    if "time_limit_s" in given:
        out["time_limit_s"] = _float_option(given, "time_limit_s", 0,
                                            settings.max_time_limit_s, errs)
    if "solver" in given:
        s = given["solver"]
        if s not in SOLVERS:
            shown = repr(s[:40]) if isinstance(s, str) else _what(s)
            errs.add("options.solver",
                     f"unknown solver {shown}: expected one of {', '.join(SOLVERS)}")
        else:
            out["solver"] = s
    if "loss" in given:
        s = given["loss"]
        if s not in LOSSES:
            errs.add("options.loss", f"unknown loss: expected one of {', '.join(LOSSES)}")
        else:
            out["loss"] = s
    if "refine" in given:
        if not isinstance(given["refine"], bool):
            errs.add("options.refine", f"expected a boolean, got {_what(given['refine'])}")
        else:
            out["refine"] = given["refine"]
    if "anchor_tries" in given:
        out["anchor_tries"] = _int_option(given, "anchor_tries", 1, 64, errs)
    if "junctions" in given:
        j = given["junctions"]
        if not (j == "auto" or isinstance(j, bool)):
            errs.add("options.junctions", 'expected "auto", true or false, got '
                     + (repr(j[:40]) if isinstance(j, str) else _what(j)))
        else:
            out["junctions"] = j
    if "problems" in given:
        ps = given["problems"]
        if not isinstance(ps, (list, tuple)) or not ps or len(ps) > len(ESTIMATION_PROBLEMS):
            errs.add("options.problems", "expected a non-empty list of problem names, "
                     "some of " + ", ".join(ESTIMATION_PROBLEMS))
        else:
            names = []
            for i, p in enumerate(ps):
                if p not in ESTIMATION_PROBLEMS:
                    errs.add(f"options.problems[{i}]", "unknown estimation problem: one of "
                             + ", ".join(ESTIMATION_PROBLEMS))
                    continue
                need_p, need_l = ESTIMATION_PROBLEMS[p]
                if n_lines < need_l or (n_points < need_p and not uses_junctions(
                        out["junctions"], [p], n_points)):
                    errs.add(f"options.problems[{i}]",
                             f"{p} needs {need_p} point and {need_l} line tracks per sample; "
                             f"the request has {n_points} and {n_lines}"
                             + ("; options.junctions is false" if n_points < need_p
                                and n_lines >= 2 and out["junctions"] is False else ""))
                    continue
                if n_points < need_p and lines_valid and \
                        pooled_points(n_points, junction_count()) < need_p:
                    errs.add(f"options.problems[{i}]",
                             f"{p} needs {need_p} point tracks per sample; the request has "
                             f"{n_points} and its segments give {junction_count()} junction "
                             "tracks (where two line tracks meet in all three views)")
                    continue
                if p not in names:
                    names.append(p)
            out["problems"] = names
    if out["solver"] == "elimination":
        if out["problems"]:
            other = [p for p in out["problems"] if p not in CLOSED_FORM]
            if other:
                errs.add("options.solver", f"the elimination solver solves only "
                         f"{', '.join(CLOSED_FORM)}; options.problems has {', '.join(other)}")
        elif n_points < ESTIMATION_PROBLEMS[CLOSED_FORM[0]][0]:
            errs.add("options.solver", f"the elimination solver solves "
                     f"{CLOSED_FORM[0]}, which needs {ESTIMATION_PROBLEMS[CLOSED_FORM[0]][0]} "
                     f"point tracks per sample; the request has {n_points}")
        else:
            out["problems"] = [CLOSED_FORM[0]]
    return out


def parse_estimation(obj, settings: Settings | None = None) -> EstimationInput:
    """Validate a decoded request; InputError lists every problem found (≤ MAX_ERRORS)."""
    settings = settings or get_settings()
    errs = _Errors()
    if not isinstance(obj, dict):
        raise InputError([{"loc": "body", "msg": f"expected a JSON object, got {_what(obj)}"}])
    for k in obj:
        if k not in _TOP_KEYS:
            errs.add(str(k)[:40], "unknown key; expected " + ", ".join(_TOP_KEYS))
    n_pts = len(obj["points"]) if isinstance(obj.get("points"), (list, tuple)) else 0
    n_lns = len(obj["lines"]) if isinstance(obj.get("lines"), (list, tuple)) else 0
    if n_pts + n_lns > MAX_FEATURES:
        errs.add("points", f"too many features: {n_pts} points + {n_lns} lines > "
                 f"{MAX_FEATURES} per request")
        raise InputError(errs)
    K, calibrated = _intrinsics(obj.get("intrinsics"), errs)
    points = _points(obj.get("points"), errs)
    lines = _lines(obj.get("lines"), errs, K) if K is not None else None
    counted = []

    def junction_count():
        if not counted:
            from .junctions import junction_tracks

            counted.append(len(junction_tracks(lines[0])[0]))
        return counted[0]

    options = _options(obj.get("options"), errs, settings, n_pts, n_lns, junction_count,
                       lines is not None)
    if not errs and not applicable_problems(n_pts, n_lns):
        # the sampler's rule (estimation._point_pool): junction tracks may make one so
        juncs = n_lns >= 2 and uses_junctions(options["junctions"], options["problems"],
                                              n_pts)
        if not (juncs and applicable_problems(pooled_points(n_pts, junction_count()),
                                              n_lns)):
            errs.add("points" if n_pts >= n_lns else "lines",
                     f"too few features for any minimal problem: {n_pts} point and {n_lns} "
                     "line tracks; a sample needs 4 points, or 3 points and 1 line, or 1 "
                     "point and 4 lines, or 6 lines"
                     + (f" (its segments give {junction_count()} junction tracks)"
                        if juncs else ""))
    if errs:
        raise InputError(errs)
    segments, hom, is_seg = lines
    canon = json.dumps({"points": points.tolist(), "segments": segments.tolist(),
                        "K": K.tolist(), "options": options}, sort_keys=True)
    digest = hashlib.sha256(canon.encode()).hexdigest()
    arrays = [points, segments, hom, is_seg, K]
    for a in arrays:
        a.setflags(write=False)
    return EstimationInput(points, segments, hom, is_seg, K, calibrated, options, digest)


def parse_estimation_json(text, settings: Settings | None = None) -> EstimationInput:
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise InputError([{"loc": "body", "msg": f"invalid JSON: {str(e)[:200]}"}]) from None
    return parse_estimation(obj, settings)

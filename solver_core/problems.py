"""The minimal problems of three calibrated views: the one registry everything reads
(Kileel, Theorem 6; conventions of DESIGN.md section 1).

A problem is a weight vector w = (#PPP, #PPL, #PLP, #LLL, #PLL) with
3 w1 + 2 w2 + 2 w3 + 2 w4 + w5 = 11 and w2 >= w3; Theorem 6 lists all 66 with their
degrees. A user's correspondences may use any of the eight kinds in any view order;
relabel() finds the view order that turns them into one of the 66.
"""

from __future__ import annotations

import functools
import operator
import re
import zlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from solver_core.kinds import ALL_KINDS, CODIM, DOF, KINDS5, ROWS_PER_KIND

__all__ = [
    "ALL_KINDS",
    "KINDS5",
    "PROBLEMS",
    "REGISTRY",
    "Problem",
    "ProblemError",
    "Relabelling",
    "input_problem_name",
    "parse_problem_name",
    "problem_name",
    "relabel",
]



class ProblemError(ValueError):
    """A set of kinds or a problem name that names no solvable problem; the message
    says what to change."""


@dataclass(frozen=True)
class Problem:
    """One row of Theorem 6: weights (#PPP, #PPL, #PLP, #LLL, #PLL) and the degree (number
    of complex configurations for generic data)."""

    weights: tuple[int, int, int, int, int]
    degree: int

    def __post_init__(self):
        try:
            w = tuple(operator.index(c) for c in self.weights)
        except TypeError:
            w = ()
        if len(w) != 5 or min(w) < 0:
            raise ValueError(f"Problem: weights must be 5 nonnegative ints, got {self.weights!r}")
        # Normalise a list argument so that equality and hashing work on tuples.
        object.__setattr__(self, "weights", w)

    @property
    def name(self) -> str:
        """Canonical name, e.g. "1PPP+4PPL"."""
        return problem_name(self.weights)

    @property
    def n_rows(self) -> int:
        """Number of stacked Prop. 13 rows (9 per PPP, 3 per PPL/PLP/LLL, 1 per PLL)."""
        return sum(ROWS_PER_KIND[k] * c for k, c in zip(KINDS5, self.weights, strict=True))

    @property
    def kinds(self) -> tuple[str, ...]:
        """One kind per correspondence, in canonical (KINDS5) order."""
        return tuple(k for k, c in zip(KINDS5, self.weights, strict=True) for _ in range(c))

    def randomizer(self) -> np.ndarray:
        """The fixed random complex (11, n_rows) matrix of this problem (DESIGN §4),
        read-only; the same for every instance, process and machine."""
        return _randomizer(self.name, self.n_rows)


@functools.lru_cache(maxsize=None)
def _randomizer(name: str, n_rows: int) -> np.ndarray:
    """(N(0,1) + i N(0,1)) / sqrt(2) entries from a generator seeded by the name."""
    rng = np.random.default_rng(zlib.crc32(("trifocal-randomizer:" + name).encode()))
    re_part = rng.standard_normal((DOF, n_rows))
    im_part = rng.standard_normal((DOF, n_rows))
    m = (re_part + 1j * im_part) / np.sqrt(2.0)
    # Cached and shared: nobody may change it in place.
    m.setflags(write=False)
    return m


def problem_name(weights) -> str:
    """Canonical name of a weight vector: nonzero counts in KINDS5 order, "1PPP+4PPL"."""
    w = tuple(weights)
    if len(w) != 5:
        raise ValueError(f"problem_name: expected 5 weights, got {len(w)}")
    return _joined_name(w)


@functools.lru_cache(maxsize=1024)
def _joined_name(w: tuple) -> str:
    # cached: a batch's API request names each item's problem several times
    return "+".join(f"{c}{k}" for k, c in zip(KINDS5, w, strict=True) if c)


def _codim_sum(counts) -> int:
    return sum(CODIM[k] * c for k, c in counts.items())


def _count_text(counts) -> str:
    """ "1 PPP (codim 3), 3 PPL (codim 2)" in ALL_KINDS order, for error messages."""
    return ", ".join(f"{counts[k]} {k} (codim {CODIM[k]})" for k in ALL_KINDS if counts.get(k))


# Theorem 6, in the paper's row order: (#PPP, #PPL, #PLP, #LLL, #PLL, degree).
_TABLE = (
    (3, 1, 0, 0, 0, 272),
    (3, 0, 0, 1, 0, 216),
    (3, 0, 0, 0, 2, 448),
    (2, 2, 0, 0, 1, 424),
    (2, 1, 1, 0, 1, 528),
    (2, 1, 0, 1, 1, 424),
    (2, 1, 0, 0, 3, 736),
    (2, 0, 0, 2, 1, 304),
    (2, 0, 0, 1, 3, 648),
    (2, 0, 0, 0, 5, 1072),
    (1, 4, 0, 0, 0, 160),
    (1, 3, 1, 0, 0, 520),
    (1, 3, 0, 1, 0, 360),
    (1, 3, 0, 0, 2, 520),
    (1, 2, 2, 0, 0, 672),
    (1, 2, 1, 1, 0, 552),
    (1, 2, 1, 0, 2, 912),
    (1, 2, 0, 2, 0, 408),
    (1, 2, 0, 1, 2, 704),
    (1, 2, 0, 0, 4, 1040),
    (1, 1, 1, 2, 0, 496),
    (1, 1, 1, 1, 2, 896),
    (1, 1, 1, 0, 4, 1344),
    (1, 1, 0, 3, 0, 368),
    (1, 1, 0, 2, 2, 736),
    (1, 1, 0, 1, 4, 1184),
    (1, 1, 0, 0, 6, 1672),
    (1, 0, 0, 4, 0, 360),
    (1, 0, 0, 3, 2, 696),
    (1, 0, 0, 2, 4, 1176),
    (1, 0, 0, 1, 6, 1680),
    (1, 0, 0, 0, 8, 2272),
    (0, 5, 0, 0, 1, 160),
    (0, 4, 1, 0, 1, 616),
    (0, 4, 0, 1, 1, 456),
    (0, 4, 0, 0, 3, 616),
    (0, 3, 2, 0, 1, 1152),
    (0, 3, 1, 1, 1, 880),
    (0, 3, 1, 0, 3, 1280),
    (0, 3, 0, 2, 1, 672),
    (0, 3, 0, 1, 3, 1008),
    (0, 3, 0, 0, 5, 1408),
    (0, 2, 2, 1, 1, 1168),
    (0, 2, 2, 0, 3, 1680),
    (0, 2, 1, 2, 1, 1032),
    (0, 2, 1, 1, 3, 1520),
    (0, 2, 1, 0, 5, 2072),
    (0, 2, 0, 3, 1, 800),
    (0, 2, 0, 2, 3, 1296),
    (0, 2, 0, 1, 5, 1848),
    (0, 2, 0, 0, 7, 2464),
    (0, 1, 1, 3, 1, 1016),
    (0, 1, 1, 2, 3, 1552),
    (0, 1, 1, 1, 5, 2144),
    (0, 1, 1, 0, 7, 2800),
    (0, 1, 0, 4, 1, 912),
    (0, 1, 0, 3, 3, 1456),
    (0, 1, 0, 2, 5, 2088),
    (0, 1, 0, 1, 7, 2808),
    (0, 1, 0, 0, 9, 3592),
    (0, 0, 0, 5, 1, 920),
    (0, 0, 0, 4, 3, 1464),
    (0, 0, 0, 3, 5, 2176),
    (0, 0, 0, 2, 7, 3024),
    (0, 0, 0, 1, 9, 3936),
    (0, 0, 0, 0, 11, 4912),
)

PROBLEMS: tuple[Problem, ...] = tuple(Problem(tuple(r[:5]), r[5]) for r in _TABLE)
REGISTRY: dict[str, Problem] = {p.name: p for p in PROBLEMS}
_BY_WEIGHTS: dict[tuple[int, ...], Problem] = {p.weights: p for p in PROBLEMS}

# A transcription slip would silently drop or duplicate a problem: fail at import instead.
assert len(PROBLEMS) == 66 and len(REGISTRY) == 66 and len(_BY_WEIGHTS) == 66


_TERM = re.compile(r"^\s*(\d+)\s*([A-Za-z]+)\s*$")


def parse_problem_name(name: str) -> Problem:
    """The Problem a canonical name such as "1PPP+4PPL" denotes (terms in any order,
    spaces around "+" and lower-case kinds tolerated); ProblemError says what is wrong."""
    if not isinstance(name, str) or not name.strip():
        raise ProblemError(f"empty problem name {name!r}: expected e.g. '1PPP+4PPL'")
    counts: dict[str, int] = {}
    for term in name.split("+"):
        m = _TERM.match(term)
        if not m:
            raise ProblemError(
                f"bad term {term.strip()!r} in problem name {name!r}: "
                "expected a count followed by a kind, e.g. '4PPL'"
            )
        count, kind = int(m.group(1)), m.group(2).upper()
        if kind not in CODIM:
            raise ProblemError(
                f"unknown kind {m.group(2)!r} in problem name {name!r}: "
                f"expected one of {', '.join(KINDS5)}"
            )
        if kind not in KINDS5:
            # LPP, LPL, LLP only occur before relabelling: the names of the 66 never use them.
            raise ProblemError(
                f"kind {kind} does not occur in canonical problem names (only "
                f"{', '.join(KINDS5)}): relabel the views so that view A is a point in every "
                "non-LLL correspondence (see relabel)"
            )
        if kind in counts:
            raise ProblemError(f"repeated kind {kind} in problem name {name!r}")
        if count == 0:
            raise ProblemError(f"zero count for {kind} in problem name {name!r}: omit the term")
        counts[kind] = count
    weights = tuple(counts.get(k, 0) for k in KINDS5)
    total = _codim_sum(counts)
    if total != DOF:
        raise ProblemError(
            f"{name.strip()!r} is not minimal: the codimensions add up to {total}, not {DOF} "
            f"({_count_text(counts)})"
        )
    if weights[1] < weights[2]:
        swapped = (weights[0], weights[2], weights[1], weights[3], weights[4])
        raise ProblemError(
            f"{name.strip()!r} is not one of the 66 canonical problems: it has more PLP than "
            f"PPL; swap views B and C, the canonical name is {problem_name(swapped)!r}"
        )
    p = _BY_WEIGHTS.get(weights)
    if p is None:  # pragma: no cover - the 66 are exactly the minimal w with w2 >= w3
        raise ProblemError(f"{name.strip()!r} is not one of the 66 problems of Theorem 6")
    return p


def _check_kinds(kinds) -> list[str]:
    """kinds as a list of valid kind strings, or ProblemError (empty list, unknown kind)."""
    kinds = list(kinds)
    if not kinds:
        raise ProblemError("no correspondences: a minimal problem needs at least one")
    for i, k in enumerate(kinds):
        if not isinstance(k, str) or k not in CODIM:
            raise ProblemError(
                f"unknown kind {k!r} (correspondence {i}): expected one of {', '.join(ALL_KINDS)}"
            )
    return kinds


def input_problem_name(kinds) -> str:
    """Name of a user's list of kinds as given (any of the eight, before relabelling):
    counts in ALL_KINDS order, e.g. "1PPP+3LPP+1LPL"."""
    counts = Counter(_check_kinds(kinds))
    return "+".join(f"{counts[k]}{k}" for k in ALL_KINDS if counts[k])


@dataclass(frozen=True)
class Relabelling:
    """How a user's correspondences map onto a canonical problem.

    view_order[k] is the user view that plays canonical view k (view_order[0] is the
    reference view, which gets [I | 0]); canonical_kinds[i] is the kind of the user's
    correspondence i read in that view order.
    """

    view_order: tuple[int, int, int]
    canonical_kinds: tuple[str, ...]
    problem: Problem
    input_problem: str


def relabel(kinds) -> Relabelling:
    """The view order that turns the user's kinds (3-letter strings over {P, L}, one
    letter per user view) into one of the 66 problems (DESIGN §1), or ProblemError.
    Cached per sequence of kinds (a batch's items mostly share one)."""
    kinds = tuple(kinds)
    if all(type(k) is str for k in kinds):
        return _relabel_cached(kinds)
    return _relabel(kinds)  # ProblemError naming the bad kind


@functools.lru_cache(maxsize=4096)
def _relabel_cached(kinds: tuple) -> Relabelling:
    return _relabel(kinds)


def _relabel(kinds) -> Relabelling:
    kinds = _check_kinds(kinds)
    counts = Counter(kinds)
    total = _codim_sum(counts)
    if total != DOF:
        raise ProblemError(
            f"not minimal: the codimensions add up to {total}, not {DOF} ({_count_text(counts)})"
        )
    # LLL constrains T from any reference view; every other kind needs a point there.
    others = [k for k in kinds if k != "LLL"]
    for r in range(3):
        if all(k[r] == "P" for k in others):
            break
    else:
        raise ProblemError(
            "no view is a point in every non-LLL correspondence, so no view can be the "
            f"reference view and the set {input_problem_name(kinds)} is not covered by the "
            "trifocal formulation of the 66 problems"
        )
    u, v = (j for j in range(3) if j != r)
    canon = [k[r] + k[u] + k[v] for k in kinds]
    c = Counter(canon)
    if c["PLP"] > c["PPL"]:
        # Swapping views B and C exchanges PPL and PLP and fixes the other kinds.
        u, v = v, u
        canon = [k[r] + k[u] + k[v] for k in kinds]
        c = Counter(canon)
    weights = tuple(c[k] for k in KINDS5)
    p = _BY_WEIGHTS.get(weights)
    if p is None or sum(weights) != len(kinds):  # pragma: no cover - impossible, see DESIGN §1
        raise ProblemError(f"internal: relabelled weights {weights} are not one of the 66 problems")
    return Relabelling((r, u, v), tuple(canon), p, input_problem_name(kinds))


# Stored start systems of the optimal solvers (built by `trifocal starts build`). Here,
# not in start_systems.py, so that the service can list them without importing numba.
START_SYSTEM_DIR = Path(__file__).parent / "data" / "start_systems"


def start_system_path(name: str, directory=START_SYSTEM_DIR) -> Path:
    """Where the start system of the problem `name` is stored."""
    return Path(directory) / f"{name}.npz"


def has_start_system(name: str, directory=START_SYSTEM_DIR) -> bool:
    """Whether the optimal method can solve problem `name` (its start system is stored)."""
    return start_system_path(name, directory).exists()


# `auto` uses the optimal method up to this degree: above it, deg(w) data-homotopy paths
# (~2 ms each) cost more than the 4912 witness paths (~6 s). results/solve.md: median
# speedup 1.03 at degree 3024, 0.82 / 0.88 / 0.65 at 3592 / 3936 / 4912
AUTO_OPTIMAL_MAX_DEGREE = 3300


# the problems solved in closed form (solver_core.elimination; the only two of the 66
# whose A-B pair is a five-point problem and whose C then has six linear conditions):
# `auto` tries that first (~20-30 ms with the filters, against 0.3-0.6 s for 160 paths,
# results/elimination.md) and goes on to the tracked ladder only when solutions are
# missing. The one list: payload, elimination and the estimator read it.
CLOSED_FORM = ("1PPP+4PPL", "5PPL+1PLL")
# ... of which these have the closed form's physical mode (elimination.physical_solutions:
# real solutions with every point in front, ~0.2-0.5 ms): the anchor method and the
# estimator use it instead of learned anchors (it returns every physical solution; the
# 1PPP+4PPL anchor set reached the true one on 7-14 % of held-out samples)
PHYSICAL_CLOSED_FORM = ("1PPP+4PPL",)


def auto_method(problem: Problem, directory=START_SYSTEM_DIR) -> str:
    """The method `auto` picks first for a problem: "elimination", "optimal" or
    "witness" (the ladder's fallbacks are solve.py's)."""
    if problem.name in CLOSED_FORM:
        return "elimination"
    if problem.degree <= AUTO_OPTIMAL_MAX_DEGREE and has_start_system(problem.name, directory):
        return "optimal"
    return "witness"

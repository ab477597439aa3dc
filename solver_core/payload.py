"""Validation and normalisation of the solve input (decoded JSON) into an Instance.

Input: {"correspondences": [{"type": "PPL", "views": [[x, y, w], [x, y], [a, b, c]]}, ...],
        "intrinsics": null | [K_A, K_B, K_C],
        "options": {"method": ..., "seed": ..., "real_only": ..., "time_limit_s": ...,
                    "anchor_tries": ..., "certify": ...}}
Views are in the user's order; relabelling onto one of the 66 problems is recorded in the
Instance, never applied to the stored views. Every malformed input gives InputError,
with one {"loc", "msg"} per problem found, never any other exception.

The default and the largest time limit are settings (TRIFOCAL_TIME_LIMIT_S,
TRIFOCAL_MAX_TIME_LIMIT_S), read when a payload is validated.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from solver_core.problems import ALL_KINDS, CLOSED_FORM, ProblemError, Relabelling, relabel
from solver_core.settings import Settings, get_settings

__all__ = [
    "ANCHOR_PROBLEMS",
    "DEFAULT_ANCHOR_TRIES",
    "MAX_ANCHOR_TRIES",
    "ELIMINATION_PROBLEMS",
    "METHODS",
    "MAX_CORRESPONDENCES",
    "InputError",
    "json_type",
    "Instance",
    "anchor_method_errors",
    "elimination_method_errors",
    "option_override_errors",
    "parse_payload",
    "parse_payload_json",
]

METHODS = ("auto", "optimal", "witness", "anchor", "elimination")
# the problems with a closed-form solver: the registry's (problems.CLOSED_FORM)
ELIMINATION_PROBLEMS = CLOSED_FORM

# The anchor method (solver_core.anchors): the problems with an anchor layout and the
# anchors tried per instance. The same values as solver_core.anchors' ANCHOR_PROBLEMS and
# DEFAULT_TRIES, kept here because that module imports numba and the API, which
# validates with this one, must not (tests/unit/test_anchor_method.py checks they agree).
ANCHOR_PROBLEMS = ("3PPP+1PPL", "1PPP+4PPL", "3PPP+1LLL", "1PPP+4LLL", "5LLL+1PLL")
DEFAULT_ANCHOR_TRIES = 3
MAX_ANCHOR_TRIES = 64

# Each correspondence has codimension >= 1 and a minimal set sums to 11.
MAX_CORRESPONDENCES = 11

# K with a larger condition number is singular for double-precision purposes.
_MAX_COND = 1e12

_TOP_KEYS = ("correspondences", "intrinsics", "options")
_ITEM_KEYS = ("type", "views")
_OPTION_KEYS = ("method", "seed", "real_only", "time_limit_s", "anchor_tries", "certify")


class InputError(ValueError):
    """Invalid input; errors is a list of {"loc": str, "msg": str}, one per problem found."""

    def __init__(self, errors):
        self.errors = [{"loc": str(e["loc"]), "msg": str(e["msg"])} for e in errors]
        super().__init__("; ".join(f"{e['loc']}: {e['msg']}" for e in self.errors))


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Instance:
    """One validated solve request.

    views[i] holds correspondence i's three 3-vectors in the USER's view order: float64,
    calibrated (K^-1 x for points, K^T l for lines) and scaled so that the entry of
    largest magnitude is +-1. Arrays are read-only.
    """

    kinds: tuple[str, ...]
    views: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    relabelling: Relabelling
    method: str
    seed: int
    seed_derived: bool
    real_only: bool
    time_limit_s: float
    intrinsics: tuple | None
    anchor_tries: int = DEFAULT_ANCHOR_TRIES  # anchors tried by the anchor method
    certify: bool = False  # interval certificates of the solutions (solver_core.certify)
    # data_hash() without certify, as parse_payload computed it for the seed (the
    # service's dedup key reads it again for every item). Not an init field: replace()
    # (solve's method= and seed= overrides) makes an instance without it, which
    # computes it anew.
    hash_uncertified: str | None = field(default=None, init=False, repr=False)

    @property
    def problem(self):
        """The canonical Problem (one of the 66)."""
        return self.relabelling.problem

    @property
    def view_order(self) -> tuple[int, int, int]:
        """view_order[k] = user view used as canonical view k."""
        return self.relabelling.view_order

    def canonical_correspondences(self) -> list:
        """[(canonical_kind, (v_ref, v_u, v_v))] in the user's correspondence order, each
        view triple reordered by view_order."""
        o = self.view_order
        return [
            (ck, (v[o[0]], v[o[1]], v[o[2]]))
            for ck, v in zip(self.relabelling.canonical_kinds, self.views, strict=True)
        ]

    def data_hash(self) -> str:
        """Hex sha256 of the solve-relevant data (kinds, normalised views, method,
        real_only, time_limit_s, anchor_tries for the anchor method, certify when set),
        not the seed: job identity. The default seed is derived from the same hash
        without certify, so a certified solve certifies the answer of the uncertified one."""
        if not self.certify and self.hash_uncertified is not None:
            return self.hash_uncertified
        return _data_hash(self.kinds, self.views, self.method, self.real_only, self.time_limit_s,
                          self.anchor_tries, self.certify)


def _data_hash(kinds, views, method, real_only, time_limit_s,
               anchor_tries=DEFAULT_ANCHOR_TRIES, certify=False, blob=None) -> str:
    """blob: the views' bytes when known (parse_payload's fast path: its rows, in order,
    are every vector's float64 bytes, one tobytes instead of one per vector)."""
    h = hashlib.sha256(_hash_head(tuple(kinds), method, bool(real_only), float(time_limit_s),
                                  int(anchor_tries), bool(certify)))
    # Every vector has 3 entries and len(kinds) is in the header: fixed framing.
    h.update(blob if blob is not None else
             b"".join(np.ascontiguousarray(v, dtype="<f8").tobytes()
                      for triple in views for v in triple))
    return h.hexdigest()


@functools.lru_cache(maxsize=1024)
def _hash_head(kinds, method, real_only, time_limit_s, anchor_tries, certify) -> bytes:
    """The framing and header bytes _data_hash starts with (cached: a batch's items
    mostly share them)."""
    head = {
        "kinds": list(kinds),
        "method": method,
        "real_only": bool(real_only),
        # float.hex is exact: 60 and 60.0 hash alike, 60.000000001 does not.
        "time_limit_s": float(time_limit_s).hex(),
    }
    if method == "anchor":
        # only the anchor method reads it: the other methods' hashes (and derived seeds)
        # are those of payloads without the option
        head["anchor_tries"] = int(anchor_tries)
    if certify:  # only when set: the hashes of payloads without it are unchanged
        head["certify"] = True
    return (b"trifocal-data-v1\0"
            + json.dumps(head, sort_keys=True, separators=(",", ":")).encode() + b"\0")


# ----------------------------------------------------------------------------------
# Small validators (each appends to errs and returns None on failure)
# ----------------------------------------------------------------------------------


def json_type(x) -> str:
    """JSON-ish name of a value's type, for messages (never its repr: it may be huge)."""
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, (int, float)):
        return "a number"
    if isinstance(x, str):
        return "a string"
    if isinstance(x, (list, tuple)):
        return "a list"
    if isinstance(x, dict):
        return "an object"
    return f"a {type(x).__name__}"


def _short(s: str, n: int = 40) -> str:
    return repr(s if len(s) <= n else s[:n] + "...")


def _key_loc(prefix: str, key) -> str:
    name = key if isinstance(key, str) else f"<{json_type(key)} key>"
    if isinstance(name, str) and len(name) > 40:
        name = name[:40] + "..."
    return f"{prefix}.{name}" if prefix else name


def _number(x, where: str, loc: str, errs: list):
    """x as a finite float, or None after recording why not."""
    # bool is an int subclass in Python, but true/false are not coordinates.
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        errs.append({"loc": loc, "msg": f"{where} is {json_type(x)}, not a number"})
        return None
    try:
        f = float(x)
    except OverflowError:
        errs.append({"loc": loc, "msg": f"number out of range: {where} does not fit a float64"})
        return None
    if not math.isfinite(f):
        errs.append({"loc": loc, "msg": f"non-finite entry: {where} is {f}"})
        return None
    # -0.0 + 0.0 == +0.0: equal data must give equal bytes for the hash.
    return f + 0.0


def _vector(x, letter: str | None, loc: str, errs: list):
    """A view's entry as a normalised float64 3-vector, or None. letter is "P", "L" or
    None (unknown type: only the checks common to both are made)."""
    if not isinstance(x, (list, tuple)):
        errs.append({"loc": loc, "msg": f"expected a list of numbers, got {json_type(x)}"})
        return None
    n = len(x)
    ok = True
    if letter == "L" and n != 3:
        errs.append({"loc": loc, "msg": f"wrong length: a line has 3 entries, got {n}"})
        ok = False
    elif letter != "L" and n not in (2, 3):
        errs.append({"loc": loc, "msg": f"wrong length: a point has 2 or 3 entries, got {n}"})
        ok = False
    if n > 3:
        # Do not walk an arbitrarily long list: its length is already wrong.
        return None
    if ok and all(type(e) is float and -math.inf < e < math.inf for e in x):
        vals = [e + 0.0 for e in x]  # finite floats (most data): _number's checks pass
    else:
        vals = [_number(e, f"entry {j}", loc, errs) for j, e in enumerate(x)]
        if not ok or any(v is None for v in vals):
            return None
    if n == 2:
        vals.append(1.0)  # a 2-vector is an affine point (x, y), w = 1
    m = max(abs(v) for v in vals)
    if m == 0.0:
        errs.append({"loc": loc, "msg": "zero vector (a homogeneous vector must be nonzero)"})
        return None
    # divided by the largest magnitude: that entry becomes +-1 exactly, no overflow
    # (every quotient is <= 1), a positive divisor keeps orientation; -0.0 becomes 0.0.
    # Plain floats: numpy cost ~5 µs a vector for the same IEEE divisions.
    return np.array([v / m + 0.0 for v in vals])


# Valid intrinsics already seen, by their entries (a batch's items and views mostly
# share one K: its validation, an SVD for the condition number, cost ~0.1 ms a K).
_VALID_INTRINSICS: dict = {}
_VALID_INTRINSICS_MAX = 1024


def _matrix_key(x):
    """x's entries as a hashable key when x is 3 lists of 3 ints or floats, else None."""
    if type(x) is not list or len(x) != 3:
        return None
    key = []
    for row in x:
        if type(row) is not list or len(row) != 3 or \
                not all(type(e) is float or type(e) is int for e in row):
            return None
        key.append(tuple(row))
    return tuple(key)


def _intrinsic(x, loc: str, errs: list):
    """_intrinsic_checked, remembered for valid matrices (errors are never cached: an
    invalid K is checked again and named at its own loc). The cached arrays are
    read-only and shared."""
    key = _matrix_key(x)
    got = None if key is None else _VALID_INTRINSICS.get(key)
    if got is not None:
        return got
    got = _intrinsic_checked(x, loc, errs)
    if got is not None and key is not None and len(_VALID_INTRINSICS) < _VALID_INTRINSICS_MAX:
        got[1].setflags(write=False)
        _VALID_INTRINSICS[key] = got
    return got


def _intrinsic_checked(x, loc: str, errs: list):
    """(K as float64, K scaled to max |entry| 1) or None; rejects (numerically) singular K."""
    if not isinstance(x, (list, tuple)) or len(x) != 3:
        got = f"{len(x)} rows" if isinstance(x, (list, tuple)) else json_type(x)
        errs.append({"loc": loc, "msg": f"expected a 3x3 matrix (3 rows of 3 numbers), got {got}"})
        return None
    rows = []
    bad = False
    for i, row in enumerate(x):
        if not isinstance(row, (list, tuple)) or len(row) != 3:
            got = f"{len(row)} entries" if isinstance(row, (list, tuple)) else json_type(row)
            errs.append({"loc": loc, "msg": f"row {i}: expected 3 numbers, got {got}"})
            bad = True
            continue
        vals = [_number(e, f"row {i} entry {j}", loc, errs) for j, e in enumerate(row)]
        bad = bad or any(v is None for v in vals)
        rows.append(vals)
    if bad:
        return None
    K = np.array(rows, dtype=np.float64)
    m = float(np.max(np.abs(K)))
    if m == 0.0:
        errs.append({"loc": loc, "msg": "singular (the zero matrix)"})
        return None
    # Scaling changes neither the condition number nor the homogeneous K^-1 x, K^T l,
    # and keeps the SVD and the solves clear of overflow for entries near 1e308.
    Ks = K / m
    try:
        with np.errstate(all="ignore"):
            cond = float(np.linalg.cond(Ks))
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        cond = math.inf
    if not math.isfinite(cond) or cond > _MAX_COND:
        errs.append({"loc": loc, "msg": f"singular (condition number {cond:.3g} > {_MAX_COND:g})"})
        return None
    return _ro(K), Ks


def _calibrate(v: np.ndarray, letter: str, Ks: np.ndarray, loc: str, errs: list):
    """K^-1 v for a point, K^T v for a line, re-normalised; None if it cannot be formed.
    Called inside _parse's np.errstate (overflow and NaN raise). Scaled as _vector
    scales, in plain floats."""
    try:
        w = np.linalg.solve(Ks, v) if letter == "P" else Ks.T @ v
    except (np.linalg.LinAlgError, FloatingPointError):
        w = None
    vals = None if w is None else w.tolist()
    if vals is None or not all(math.isfinite(e) for e in vals) or not any(vals):
        errs.append({"loc": loc, "msg": "the intrinsics cannot be applied to this vector"})
        return None
    m = max(abs(e) for e in vals)
    return np.array([e / m + 0.0 for e in vals])


# ----------------------------------------------------------------------------------
# Sections of the payload
# ----------------------------------------------------------------------------------


def _correspondences(obj, errs: list):
    """(kinds, raw normalised views, block) with None entries where invalid, or None if
    the list itself is unusable. block: the read-only (3n, 3) array whose rows are the
    views, in order (the fast path), else None."""
    loc = "correspondences"
    if not isinstance(obj, (list, tuple)):
        errs.append({"loc": loc,
                     "msg": f"expected a list of correspondences, got {json_type(obj)}"})
        return None
    if not obj:
        errs.append({"loc": loc, "msg": "empty: a minimal problem needs correspondences"})
        return None
    if len(obj) > MAX_CORRESPONDENCES:
        errs.append(
            {
                "loc": loc,
                "msg": f"too many correspondences: {len(obj)} > {MAX_CORRESPONDENCES} "
                f"(a minimal problem has at most {MAX_CORRESPONDENCES})",
            }
        )
        return None
    fast = _well_formed_views(obj)
    if fast is not None:
        return fast
    kinds, views = [], []
    for i, item in enumerate(obj):
        iloc = f"{loc}[{i}]"
        kinds.append(None)
        views.append(None)
        if not isinstance(item, dict):
            errs.append(
                {
                    "loc": iloc,
                    "msg": "expected an object with keys 'type' and 'views', got "
                           f"{json_type(item)}",
                }
            )
            continue
        for k in item:
            if k not in _ITEM_KEYS:
                errs.append({"loc": _key_loc(iloc, k), "msg": "unknown field"})
        kind = None
        if "type" not in item:
            errs.append({"loc": f"{iloc}.type", "msg": "required field missing"})
        elif not isinstance(item["type"], str):
            errs.append(
                {"loc": f"{iloc}.type", "msg": f"expected a string, got {json_type(item['type'])}"}
            )
        elif item["type"] not in ALL_KINDS:
            t = item["type"]
            hint = " (kinds are upper case)" if t.upper() in ALL_KINDS else ""
            errs.append(
                {
                    "loc": f"{iloc}.type",
                    "msg": f"unknown type {_short(t)}: expected one of "
                    f"{', '.join(ALL_KINDS)}{hint}",
                }
            )
        else:
            kind = item["type"]
        kinds[i] = kind
        vloc = f"{iloc}.views"
        if "views" not in item:
            errs.append({"loc": vloc, "msg": "required field missing"})
            continue
        vs = item["views"]
        if not isinstance(vs, (list, tuple)):
            errs.append({"loc": vloc, "msg": f"expected a list of 3 vectors, got {json_type(vs)}"})
            continue
        if len(vs) != 3:
            errs.append({"loc": vloc, "msg": f"expected 3 vectors (one per view), got {len(vs)}"})
            continue
        triple = tuple(
            _vector(vs[j], kind[j] if kind else None, f"{vloc}[{j}]", errs) for j in range(3)
        )
        if kind is not None and all(v is not None for v in triple):
            views[i] = triple
    return kinds, views, None


_KIND_SET = frozenset(ALL_KINDS)
_ITEM_KEY_SET = frozenset(_ITEM_KEYS)


def _well_formed_views(obj):
    """_correspondences' answer for a list that needs no error message: dicts of exactly
    a known type and three finite float vectors of the right lengths. Their vectors
    are normalised in one numpy call, the same IEEE divisions as _vector's (equal
    bytes, equal hashes); None when anything is unusual, and the element-wise path
    names it (cProfile, 2500 batch items: _vector was half of their validation)."""
    kinds, rows = [], []
    for item in obj:
        if type(item) is not dict or item.keys() != _ITEM_KEY_SET:
            return None
        kind, vs = item["type"], item["views"]
        if type(kind) is not str or kind not in _KIND_SET or type(vs) is not list \
                or len(vs) != 3:
            return None
        for letter, x in zip(kind, vs):
            if type(x) is not list:
                return None
            n = len(x)
            if n == 3:
                rows.append(x)
            elif n == 2 and letter == "P":
                rows.append([x[0], x[1], 1.0])  # an affine point (x, y), w = 1
            else:
                return None
        kinds.append(kind)
    if {type(e) for x in rows for e in x} != {float}:  # ints, bools, nulls: element-wise
        return None
    a = np.array(rows, dtype=np.float64)
    m = np.abs(a).max(axis=1, keepdims=True)
    if not np.isfinite(a).all() or not (m > 0.0).all():
        return None
    a = a / m + 0.0
    a.setflags(write=False)  # and so every row view of it
    return kinds, [(a[3 * i], a[3 * i + 1], a[3 * i + 2]) for i in range(len(kinds))], a


def _intrinsics(obj, errs: list):
    """None, or ((K_A, K_B, K_C) as given, their scaled copies); "bad" if invalid."""
    if obj is None:
        return None
    if not isinstance(obj, (list, tuple)) or len(obj) != 3:
        got = f"{len(obj)} matrices" if isinstance(obj, (list, tuple)) else json_type(obj)
        errs.append(
            {
                "loc": "intrinsics",
                "msg": f"expected null or a list of 3 matrices (K_A, K_B, K_C), got {got}",
            }
        )
        return "bad"
    ks = [_intrinsic(k, f"intrinsics[{i}]", errs) for i, k in enumerate(obj)]
    if any(k is None for k in ks):
        return "bad"
    return tuple(k[0] for k in ks), tuple(k[1] for k in ks)


def _options(obj, errs: list, settings: Settings) -> dict:
    """Validated options (None where a given value was invalid); absent or null -> default."""
    out = {"method": "auto", "seed": None, "real_only": False,
           "time_limit_s": settings.time_limit_s, "anchor_tries": DEFAULT_ANCHOR_TRIES,
           "certify": False}
    if obj is None:
        return out
    if not isinstance(obj, dict):
        errs.append({"loc": "options", "msg": f"expected an object, got {json_type(obj)}"})
        return out
    for k in obj:
        if k not in _OPTION_KEYS:
            errs.append({"loc": _key_loc("options", k), "msg": "unknown option"})
    m = obj.get("method")
    if m is not None:
        if not isinstance(m, str) or m not in METHODS:
            shown = _short(m) if isinstance(m, str) else json_type(m)
            errs.append(
                {
                    "loc": "options.method",
                    "msg": f"unknown method {shown}: expected one of {', '.join(METHODS)}",
                }
            )
        else:
            out["method"] = m
    s = obj.get("seed")
    if s is not None:
        if isinstance(s, bool) or not isinstance(s, int):
            errs.append({"loc": "options.seed", "msg": f"expected an integer, got {json_type(s)}"})
        elif not 0 <= s < 2**63:
            errs.append({"loc": "options.seed", "msg": "out of range: need 0 <= seed < 2**63"})
        else:
            out["seed"] = int(s)
    r = obj.get("real_only")
    if r is not None:
        if not isinstance(r, bool):
            errs.append({"loc": "options.real_only",
                         "msg": f"expected a boolean, got {json_type(r)}"})
        else:
            out["real_only"] = r
    t = obj.get("time_limit_s")
    if t is not None:
        tl = _number(t, "time_limit_s", "options.time_limit_s", errs)
        if tl is not None:
            top = settings.max_time_limit_s
            if not 0 < tl <= top:
                errs.append(
                    {"loc": "options.time_limit_s",
                     "msg": f"out of range: need 0 < time_limit_s <= {top:g}"}
                )
            else:
                out["time_limit_s"] = tl
    a = obj.get("anchor_tries")
    if a is not None:
        if isinstance(a, bool) or not isinstance(a, int):
            errs.append({"loc": "options.anchor_tries",
                         "msg": f"expected an integer, got {json_type(a)}"})
        elif not 1 <= a <= MAX_ANCHOR_TRIES:
            errs.append({"loc": "options.anchor_tries",
                         "msg": f"out of range: need 1 <= anchor_tries <= {MAX_ANCHOR_TRIES}"})
        else:
            out["anchor_tries"] = int(a)
    c = obj.get("certify")
    if c is not None:
        if not isinstance(c, bool):
            errs.append({"loc": "options.certify",
                         "msg": f"expected a boolean (true: interval certificates of the "
                                f"solutions), got {json_type(c)}"})
        else:
            out["certify"] = c
    return out


def certify_anchor_error() -> dict:
    """The error of options.certify with the anchor method."""
    return {"loc": "options.certify",
            "msg": "certificates need the chart points of the ladder's methods ('auto', "
                   "'optimal', 'witness'); the anchor method has none"}


def option_override_errors(settings: Settings | None = None, **overrides) -> list:
    """[{"loc", "msg"}] for options given as keyword arguments (solve(payload,
    method=..., seed=...)), checked as the payload's options are, with the same
    messages; loc is the argument's name. None means not given."""
    given = {k: v for k, v in overrides.items() if v is not None}
    errs: list = []
    _options(given, errs, settings or get_settings())
    return [{**e, "loc": e["loc"].removeprefix("options.")} for e in errs]


def anchor_method_errors(problem_name: str) -> list:
    """[{"loc", "msg"}] refusing the anchor method for a problem without an anchor layout
    (empty when it has one). Whether its anchor set is stored is the solver's check."""
    if problem_name in ANCHOR_PROBLEMS:
        return []
    return [{"loc": "options.method",
             "msg": f"the anchor method has no anchor set for {problem_name}: anchor sets "
                    f"exist for {', '.join(ANCHOR_PROBLEMS)} only; use 'auto', 'optimal' "
                    "or 'witness'"}]


def elimination_method_errors(problem_name: str) -> list:
    """[{"loc", "msg"}] refusing the elimination method for a problem without a closed
    form (empty when it has one)."""
    if problem_name in ELIMINATION_PROBLEMS:
        return []
    return [{"loc": "options.method",
             "msg": f"the elimination method has no closed form for {problem_name}: it "
                    f"solves {', '.join(ELIMINATION_PROBLEMS)} only; use 'auto', "
                    "'optimal' or 'witness'"}]


# ----------------------------------------------------------------------------------
# Entry points
# ----------------------------------------------------------------------------------


def parse_payload(obj, settings: Settings | None = None) -> Instance:
    """The Instance a decoded JSON payload describes, or InputError listing every problem
    found (all correspondence errors at once). Raises nothing else for any input.

    settings: the default and largest time limit (default: get_settings())."""
    settings = settings or get_settings()  # a bad environment is no input error
    try:
        return _parse(obj, settings)
    except InputError:
        raise
    except Exception as e:  # pragma: no cover - a validator bug must still read as an input error
        msg = f"could not validate input ({type(e).__name__})"
        raise InputError([{"loc": "body", "msg": msg}]) from e


def _parse(obj, settings: Settings) -> Instance:
    if not isinstance(obj, dict):
        raise InputError([{"loc": "body", "msg": f"expected a JSON object, got {json_type(obj)}"}])
    errs: list = []
    for k in obj:
        if k not in _TOP_KEYS:
            errs.append({"loc": _key_loc("", k), "msg": "unknown field"})
    corr = None
    if "correspondences" not in obj:
        errs.append({"loc": "correspondences", "msg": "required field missing"})
    else:
        n_before = len(errs)
        corr = _correspondences(obj["correspondences"], errs)
        if len(errs) > n_before:
            corr = None
    intr = _intrinsics(obj.get("intrinsics"), errs)
    opts = _options(obj.get("options"), errs, settings)

    relab = None
    views = None
    if corr is not None:
        kinds, raw, block = corr
        try:
            relab = relabel(kinds)
        except ProblemError as e:
            errs.append({"loc": "correspondences", "msg": str(e)})
        if relab is not None and opts["method"] == "anchor":
            # the payload's numbers are JSON reals: no complex data can reach here
            errs.extend(anchor_method_errors(relab.problem.name))
            if opts["certify"]:
                errs.append(certify_anchor_error())
        if relab is not None and opts["method"] == "elimination":
            errs.extend(elimination_method_errors(relab.problem.name))
        if intr is None:
            views = raw
        elif not isinstance(intr, str):  # "bad": errors already recorded
            Ks = intr[1]
            views = []
            # one errstate for all vectors (entering one per vector cost ~2 µs each).
            # Underflow is harmless (tiny entries round to 0); overflow and NaN are not.
            with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
                for i, (kind, triple) in enumerate(zip(kinds, raw, strict=True)):
                    views.append(tuple(
                        _calibrate(v, kind[j], Ks[j], f"correspondences[{i}].views[{j}]",
                                   errs)
                        for j, v in enumerate(triple)))
    if errs:
        raise InputError(errs)

    kinds = tuple(kinds)
    if views is raw and block is not None:  # rows of one read-only array, in order
        views, blob = tuple(raw), block.tobytes()
    else:
        views, blob = tuple(tuple(_ro(v) for v in triple) for triple in views), None
    # the seed from the hash without certify: certifying does not change the solve
    h = _data_hash(kinds, views, opts["method"], opts["real_only"], opts["time_limit_s"],
                   opts["anchor_tries"], blob=blob)
    seed_derived = opts["seed"] is None
    seed = int(h[:16], 16) & (2**63 - 1) if seed_derived else opts["seed"]
    inst = Instance(
        kinds=kinds,
        views=views,
        relabelling=relab,
        method=opts["method"],
        seed=seed,
        seed_derived=seed_derived,
        real_only=opts["real_only"],
        time_limit_s=opts["time_limit_s"],
        intrinsics=None if intr is None else intr[0],
        anchor_tries=opts["anchor_tries"],
        certify=opts["certify"],
    )
    object.__setattr__(inst, "hash_uncertified", h)  # frozen: set once, here
    return inst


def parse_payload_json(text, settings: Settings | None = None) -> Instance:
    """parse_payload(json.loads(text)); undecodable text is InputError at loc "body"."""
    if not isinstance(text, (str, bytes, bytearray)):
        raise InputError(
            [{"loc": "body", "msg": f"invalid JSON: expected text, got {json_type(text)}"}]
        )
    try:
        obj = json.loads(text)
    except RecursionError:
        raise InputError([{"loc": "body", "msg": "invalid JSON: nested too deeply"}]) from None
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError, too many int digits
        raise InputError([{"loc": "body", "msg": f"invalid JSON: {e}"}]) from None
    return parse_payload(obj, settings)

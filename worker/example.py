"""The worked example of openapi/API.md: Example 5 solved by the job function, as the
document shows it.

    python -m worker.example           solve, write openapi/examples/example5_result.json
    python -m worker.example --check   solve, exit 1 if the committed file differs

Run it when the solver's output changes, then `python -m service.openapi_export`. The
service never solves: it only reads the committed file. The live worker's result is
compared with it in tests/svc/test_worker.py (comparable(): what a solve certifies;
tracker statistics, timings and residuals may differ between CPUs and are left out).
"""

from __future__ import annotations

import copy
import json
import math
import sys
from pathlib import Path

from service.api_reference import dumps
from service.openapi_export import EXAMPLE_FILE, RESULT_FILE, ROOT, generator_parser

CAMERA_DIGITS = 6
# How the solve went, not what it found: differs between CPUs (BLAS kernels, which paths
# end where at the level of rounding errors).
_VOLATILE = ("stats", "residual", "in_L_special")


def _ceil_pow10(x: float) -> float:
    if not x or not math.isfinite(x) or x <= 0:
        return x
    return float(f"1e{math.ceil(math.log10(x) - 1e-12)}")


def _round_nested(v, digits: int):
    if isinstance(v, float):
        return round(v, digits) + 0.0  # + 0.0: no "-0.0"
    if isinstance(v, list):
        return [_round_nested(x, digits) for x in v]
    return v


def _rounded(s: dict) -> dict:
    s = dict(s)
    s["cameras"] = _round_nested(s["cameras"], CAMERA_DIGITS)
    if s.get("cameras_imag") is not None:
        s["cameras_imag"] = _round_nested(s["cameras_imag"], CAMERA_DIGITS)
    s["residual"] = _ceil_pow10(s["residual"])
    return s


def _round_seconds(v):
    """Timings (any "seconds" key) to 0.1 s: they vary from run to run."""
    if isinstance(v, dict):
        return {k: round(x, 1) if k == "seconds" and isinstance(x, float)
                else _round_seconds(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_round_seconds(x) for x in v]
    return v


def shown_result(result: dict) -> dict:
    """The result as API.md shows it: one real and one complex solution, rounded, the
    others elided (in their place, a string saying how many), timings to 0.1 s.

    The server lists real solutions first, each group by residual; residuals ~1e-16 are
    rounding noise, so that order (unlike the set) may differ between machines. The
    solution shown of each group is therefore the first by its rounded cameras."""
    r = json.loads(json.dumps(result))
    shown = []
    for real in (True, False):
        group = [_rounded(s) for s in r["solutions"] if bool(s["real"]) == real]
        if not group:
            continue
        shown.append(min(group, key=lambda s: (s["cameras"], s["cameras_imag"] or [])))
        if len(group) > 1:
            shown.append(f"... {len(group) - 1} more {'real' if real else 'complex'} "
                         f"solution{'s' if len(group) > 2 else ''} (left out of this "
                         "document)")
    r["solutions"] = shown
    r["stats"] = _round_seconds(r.get("stats", {}))
    return r


def comparable(shown: dict) -> dict:
    """A shown result without what differs between machines (_VOLATILE, at any depth):
    what two solves of the example must agree on."""
    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in _VOLATILE}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    return strip(copy.deepcopy(shown))


def solve_example(root: Path = ROOT) -> dict:
    """The stored result of the example: the payload as the API passes it to a worker
    (SolveRequest, then its dump), run through the job function."""
    from service.schemas import SolveRequest
    from worker.tasks import solve_job

    text = (root / EXAMPLE_FILE).read_text(encoding="utf-8")
    payload = SolveRequest.model_validate_json(text).model_dump(exclude_none=True)
    return solve_job(payload)["result"]


def main(argv=None) -> int:
    args = generator_parser("worker.example", __doc__,
                            "write nothing; exit 1 if the committed result differs"
                            ).parse_args(argv)
    shown = shown_result(solve_example(args.root))
    path = args.root / RESULT_FILE
    if args.check:
        committed = json.loads(path.read_text(encoding="utf-8"))
        if comparable(committed) != comparable(shown):
            print(f"{RESULT_FILE} differs from a solve: run `python -m worker.example`",
                  file=sys.stderr)
            return 1
        print(f"{RESULT_FILE} agrees with a solve")
        return 0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dumps(shown) + "\n", encoding="utf-8")
    print(f"wrote {RESULT_FILE}; now run `python -m service.openapi_export`")
    return 0


if __name__ == "__main__":
    sys.exit(main())

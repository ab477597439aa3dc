"""What the routers share to answer: documented problem+json responses, bodies sent as
they are, results reduced to their real solutions."""

from __future__ import annotations

import json

from fastapi import Response

from .errors import PROBLEM_JSON
from .schemas import ProblemDetails

# The largest ?cursor= of a paged list (far above any stored list's length): a cursor
# reaches Redis as an LRANGE index, which must fit in 64 signed bits.
MAX_CURSOR = 2**31 - 1

_DESCRIPTIONS = {401: "API key missing or invalid", 404: "unknown, expired or not yours",
                 409: "conflicts with the job's state", 413: "request body too large",
                 415: "the body is not JSON (Content-Type: application/json)",
                 422: "invalid input (each element named in errors)",
                 429: "queue full (Retry-After)", 503: "Redis unavailable (Retry-After)"}


def error_responses(*codes: int) -> dict:
    """OpenAPI responses for problem+json errors (what the handlers in errors.py send)."""
    ref = {"schema": {"$ref": "#/components/schemas/ProblemDetails"}}
    return {c: {"model": ProblemDetails, "description": _DESCRIPTIONS.get(c, "error"),
                "content": {PROBLEM_JSON: ref}} for c in codes}


def only_real(result: dict | None, real_only: bool) -> dict | None:
    """The result with its complex solutions left out when real_only (counts kept)."""
    if result is None or not real_only:
        return result
    return {**result, "solutions": [s for s in result["solutions"] if s["real"]]}


def raw_json(content, status_code=200, headers=None) -> Response:
    """Send a body that holds a solve result as it is: the result is the worker's JSON
    already, and re-validating it against the response model costs ~15 ms for 160
    solutions (the model still documents it)."""
    return Response(json.dumps(content, separators=(",", ":")).encode(), status_code,
                    headers, media_type="application/json")

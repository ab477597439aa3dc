"""What the routers share to answer: documented problem+json responses, bodies with
stored results sent as they are."""

from __future__ import annotations

import json
import secrets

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


class Raw:
    """JSON bytes to send as they are inside a raw_json body (a stored result)."""

    __slots__ = ("data",)

    def __init__(self, data: bytes):
        self.data = data


def raw_or_none(data: bytes | None) -> Raw | None:
    return None if data is None else Raw(data)


def raw_json(content, status_code=200, headers=None) -> Response:
    """Send a body that holds solve results as they are: each Raw value is the worker's
    JSON bytes, spliced in without being parsed or encoded again (re-encoding and
    re-validating a result of 160 solutions cost ~15 ms; the response model still
    documents it)."""
    raws: list[bytes] = []
    nonce = secrets.token_hex(8)

    def placeholder(o):
        if isinstance(o, Raw):
            raws.append(o.data)
            return f"{nonce}:{len(raws) - 1}"
        raise TypeError(f"{type(o).__name__} is not JSON serialisable")

    body = json.dumps(content, separators=(",", ":"), default=placeholder).encode()
    if raws:
        # each placeholder is "<nonce>:<index>": split at its opening, then the index
        # ends at the next quote (bytes.split: a regex of the fresh nonce was compiled
        # anew per response, ~40 µs against ~2 µs)
        first, *rest = body.split(b'"' + nonce.encode() + b":")
        out = [first]
        for part in rest:
            index, tail = part.split(b'"', 1)
            out += (raws[int(index)], tail)
        body = b"".join(out)
    return Response(body, status_code, headers, media_type="application/json")

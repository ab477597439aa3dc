"""RFC 9457 problem details for every error the API returns (application/problem+json).

No handler ever puts a traceback, an internal path or a Redis address in a response.
"""

from __future__ import annotations

import logging
import re

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import RedisError
from redis.exceptions import TimeoutError as RedisTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException

from solver_core.payload import InputError

from .store import QueueFull

log = logging.getLogger("trifocal.service")

PROBLEM_JSON = "application/problem+json"
_TITLES = {400: "Bad request", 401: "Unauthorized", 404: "Not found", 405: "Method not allowed",
           409: "Conflict", 413: "Request body too large", 415: "Unsupported media type",
           422: "Invalid input", 429: "Too many queued jobs", 500: "Internal error",
           503: "Service unavailable"}


class ApiError(Exception):
    def __init__(self, status: int, detail: str, headers: dict | None = None,
                 errors: list | None = None):
        self.status, self.detail, self.headers, self.errors = status, detail, headers, errors


class BodyTooLarge(Exception):
    """A request body above the limit (middleware.BodyLimit counts it as it arrives)."""

    def __init__(self, limit: int):
        self.limit = limit
        self.detail = f"request body above {limit} bytes"
        super().__init__(self.detail)


def problem(status: int, detail: str | None, request: Request | None = None,
            errors: list | None = None, headers: dict | None = None) -> JSONResponse:
    body = {"type": "about:blank", "title": _TITLES.get(status, "Error"), "status": status,
            "detail": detail}
    if request is not None:
        body["instance"] = request.url.path
    if errors:
        body["errors"] = errors
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def loc_text(loc) -> str:
    """("body", "correspondences", 3, "views", 2) → "correspondences[3].views[2]"."""
    out = ""
    for part in loc:
        if part == "body" and not out:
            continue
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("function-after", "function-before") or "[" in str(part):
            continue  # pydantic's validator / union-member tags, not fields
        else:
            out += f".{part}" if out else str(part)
    return out or "body"


def _pydantic_errors(exc: RequestValidationError) -> list[dict]:
    errs = []
    for e in exc.errors():
        loc = [p for p in e.get("loc", ()) if not (isinstance(p, str) and p in (
            "float", "int", "list[float]", "constrained-float", "nullable"))]
        msg = e.get("msg", "invalid")
        if e.get("type") == "json_invalid":  # loc is ("body", character position)
            pos = loc[-1] if loc and isinstance(loc[-1], int) else None
            msg = "invalid JSON: " + str(e.get("ctx", {}).get("error", "cannot decode"))
            msg += f" (at character {pos})" if pos is not None else ""
            loc = ["body"]
        errs.append({"loc": loc_text(loc), "msg": msg})
    # a union (value | null) reports each member; keep one message per element
    seen, unique = set(), []
    for e in errs:
        if (e["loc"], e["msg"]) not in seen:
            seen.add((e["loc"], e["msg"]))
            unique.append(e)
    return unique


def _body_read_error(cause: BaseException, request: Request):
    """The response for a body FastAPI could not read or decode, from the cause of its
    bare 400 "There was an error parsing the body" (FastAPI reports only a
    JSONDecodeError as a validation error; 400 is in no operation's OpenAPI responses
    and names no element). None: keep the 400.

    - BodyTooLarge, raised by the BodyLimit middleware while a chunked body (no
      Content-Length) is read: 413, as for a declared length;
    - RecursionError (arrays nested thousands deep), UnicodeDecodeError (not UTF-8),
      ValueError (an integer of more than 4300 digits): 422 at loc "body", as
      solver_core.payload.parse_payload_json reports them.
    """
    if isinstance(cause, BodyTooLarge):
        return problem(413, cause.detail, request)
    if isinstance(cause, RecursionError):
        msg = "invalid JSON: nested too deeply"
    elif isinstance(cause, UnicodeDecodeError):
        msg = "invalid JSON: the body is not UTF-8 text"
    elif isinstance(cause, ValueError):  # never str(cause): it may name internals
        msg = ("invalid JSON: an integer with too many digits" if "digits" in str(cause)
               else "invalid JSON: cannot decode the body")
    else:
        return None
    return problem(422, f"body: {msg}", request, [{"loc": "body", "msg": msg}])


_ORDER = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


def allowed_methods(app: FastAPI, path: str) -> list[str]:
    """Every method of the documented resource at path (GET brings HEAD), from the
    OpenAPI paths: Starlette's 405 names only the first route that matched the path, so
    GET /v1/jobs/{id} hid its DELETE."""
    table = getattr(app.state, "methods_by_path", None)
    if table is None:
        table = []
        for template, ops in app.openapi().get("paths", {}).items():
            pattern = re.compile("^" + re.sub(r"\\\{[^/]+?\\\}", "[^/]+",
                                              re.escape(template)) + "$")
            methods = {m.upper() for m in ops if m.upper() in _ORDER}
            if "GET" in methods:
                methods.add("HEAD")
            table.append((pattern, methods))
        app.state.methods_by_path = table
    found = set()
    for pattern, methods in table:
        if pattern.match(path):
            found |= methods
    return [m for m in _ORDER if m in found]


def install(app: FastAPI):
    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errs = _pydantic_errors(exc)
        detail = "; ".join(f"{e['loc']}: {e['msg']}" for e in errs[:5])
        return problem(422, detail, request, errs)

    @app.exception_handler(InputError)
    async def _input(request: Request, exc: InputError):
        detail = "; ".join(f"{e['loc']}: {e['msg']}" for e in exc.errors[:5])
        return problem(422, detail, request, exc.errors)

    @app.exception_handler(ApiError)
    async def _api(request: Request, exc: ApiError):
        return problem(exc.status, exc.detail, request, exc.errors, exc.headers)

    @app.exception_handler(QueueFull)
    async def _full(request: Request, exc: QueueFull):
        return problem(429, "the queue is full; retry later", request,
                       headers={"Retry-After": "30"})

    @app.exception_handler(RedisError)
    async def _redis(request: Request, exc: RedisError):
        # only an outage is a 503 (connection refused or lost, timeout, an AOF still
        # loading): a command Redis refused is a bug here, not a reason to retry
        if isinstance(exc, (RedisConnectionError, RedisTimeoutError)):
            log.warning("redis unavailable on %s: %s", request.url.path, exc)
            return problem(503, "the job store (Redis) is unavailable; retry later", request,
                           headers={"Retry-After": "5"})
        log.error("redis command error on %s", request.url.path, exc_info=exc)
        return problem(500, "internal error; it has been logged", request)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 400 and exc.__cause__ is not None:
            mapped = _body_read_error(exc.__cause__, request)
            if mapped is not None:
                return mapped
        headers = exc.headers
        if exc.status_code == 405:
            allowed = allowed_methods(request.app, request.url.path)
            if allowed:
                headers = {**(headers or {}), "Allow": ", ".join(allowed)}
                return problem(405, f"{request.method} is not allowed here; the resource "
                                    f"allows {', '.join(allowed)}", request, headers=headers)
        return problem(exc.status_code, str(exc.detail), request, headers=headers)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception):
        log.exception("unhandled error on %s", request.url.path)
        return problem(500, "internal error; it has been logged", request)

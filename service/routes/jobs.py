import json
import time
from typing import Annotated

from fastapi import APIRouter, Query, Response

from solver_core.payload import InputError, parse_payload

from ..deps import ScopeDep, SettingsDep, StoreDep
from ..errors import ApiError
from ..schemas import JobPublic, ProblemDetails, SolutionsPage, SolveRequest

router = APIRouter(tags=["jobs"])

PROBLEM = "application/problem+json"
_DESCRIPTIONS = {401: "API key missing or invalid", 404: "unknown, expired or not yours",
                 409: "conflicts with the job's state", 413: "request body too large",
                 422: "invalid input (each element named in errors)",
                 429: "queue full (Retry-After)", 503: "Redis unavailable (Retry-After)"}


def _errors(*codes):
    """OpenAPI responses for problem+json errors (what the handlers in errors.py send)."""
    ref = {"schema": {"$ref": "#/components/schemas/ProblemDetails"}}
    return {c: {"model": ProblemDetails, "description": _DESCRIPTIONS.get(c, "error"),
                "content": {PROBLEM: ref}} for c in codes}


def validate(body: SolveRequest, settings, loc: str = ""):
    """(payload dict for the worker, Instance); InputError naming the element."""
    payload = body.model_dump(exclude_none=True)
    try:
        inst = parse_payload(payload)
    except InputError as e:
        raise InputError([{"loc": loc + x["loc"], "msg": x["msg"]} for x in e.errors]) from None
    if inst.time_limit_s > settings.max_time_limit_s:
        raise InputError([{"loc": loc + "options.time_limit_s",
                           "msg": f"out of range: this server allows at most "
                                  f"{settings.max_time_limit_s:g} s"}])
    return payload, inst


def filtered(result: dict | None, real_only: bool) -> dict | None:
    if result is None or not real_only:
        return result
    return {**result, "solutions": [s for s in result["solutions"] if s["real"]]}


def raw_json(content, status_code=200, headers=None) -> Response:
    """Send a body that holds a solve result as it is: the result is the worker's JSON
    already, and re-validating it against the response model costs ~15 ms for 160
    solutions (the model still documents it)."""
    return Response(json.dumps(content, separators=(",", ":")).encode(), status_code,
                    headers, media_type="application/json")


def submit_one(store, payload, inst, scope):
    """(JobView, deduplicated). A concurrent identical submission may have claimed the
    job id a moment before enqueueing it: wait for it briefly, and claim anew if its
    submitter died in between (the key then names no job)."""
    for _ in range(2):
        [(job_id, dedup)] = store.submit_many([(payload, inst)], scope)
        end = time.monotonic() + 2.0
        while True:
            v = store.fetch(job_id, scope)
            if v is not None:
                return v, dedup
            if time.monotonic() > end:
                break
            time.sleep(0.005)
    raise ApiError(503, "could not queue the job; retry", headers={"Retry-After": "1"})


def _get(store, job_id, scope):
    v = store.fetch(job_id, scope)
    if v is None:
        raise ApiError(404, f"no job {job_id[:64]!r} (unknown, expired, or not yours)")
    return v


@router.post("/v1/jobs", operation_id="create_job", status_code=202, response_model=JobPublic,
             responses={200: {"model": JobPublic, "description": "an identical job exists"},
                        **_errors(401, 413, 422, 429, 503)})
def create_job(body: SolveRequest, store: StoreDep, settings: SettingsDep, scope: ScopeDep,
               response: Response):
    """Queue one instance. An identical earlier job (same data and options) that is
    queued, running or finished is returned instead (200, `deduplicated: true`)."""
    payload, inst = validate(body, settings)
    v, dedup = submit_one(store, payload, inst, scope)
    response.headers["Location"] = f"/v1/jobs/{v.id}"
    if dedup:
        response.status_code = 200
    return v.public(deduplicated=dedup)


@router.get("/v1/jobs/{job_id}", operation_id="get_job", response_model=JobPublic,
            responses=_errors(401, 404, 422, 503))
def get_job(job_id: str, store: StoreDep, scope: ScopeDep,
            result: Annotated[bool, Query(description="include the result")] = True,
            real_only: Annotated[bool, Query(description="only real solutions")] = False):
    """Status, timestamps, attempts, progress; the result once finished (for large
    results use real_only or /solutions)."""
    v = _get(store, job_id, scope)
    return raw_json(v.public(result=filtered(store.result(v), real_only) if result else None))


@router.delete("/v1/jobs/{job_id}", operation_id="cancel_job", response_model=JobPublic,
               responses=_errors(401, 404, 409, 422, 503))
def cancel_job(job_id: str, store: StoreDep, scope: ScopeDep):
    """Cancel a queued or running job (a running solve is stopped). Cancelling a
    cancelled job is a no-op; a finished or failed one is a 409."""
    v = _get(store, job_id, scope)
    if v.status in ("finished", "failed"):
        raise ApiError(409, f"job {job_id} has already ended ({v.status})")
    store.cancel(v)
    v = store.wait(job_id, scope, 2.0 if v.status == "running" else 0.0) or v
    return v.public()


@router.get("/v1/jobs/{job_id}/solutions", operation_id="list_solutions",
            response_model=SolutionsPage, responses=_errors(401, 404, 409, 422, 503))
def list_solutions(job_id: str, store: StoreDep, scope: ScopeDep,
                   cursor: Annotated[int, Query(ge=0, description="from a previous page")] = 0,
                   limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                   real_only: bool = False):
    """The solutions of a finished job, a page at a time (real ones first)."""
    v = _get(store, job_id, scope)
    res = filtered(store.result(v), real_only)
    if res is None:
        raise ApiError(409, f"job {job_id} has no result ({v.status})")
    sols = res["solutions"]
    page = sols[cursor:cursor + limit]
    nxt = cursor + limit if cursor + limit < len(sols) else None
    return raw_json({"job_id": job_id, "n_solutions": res["n_solutions"],
                     "n_real": res["n_real"], "solutions": page,
                     "next_cursor": None if nxt is None else str(nxt)})


@router.post("/v1/solve", operation_id="solve", response_model=JobPublic,
             responses={202: {"model": JobPublic, "description": "not finished in time"},
                        **_errors(401, 404, 413, 422, 429, 503)})
def solve(body: SolveRequest, store: StoreDep, settings: SettingsDep, scope: ScopeDep,
          response: Response,
          wait_s: Annotated[float | None, Query(ge=0, description="default 10 s")] = None,
          real_only: bool = False):
    """Queue one instance and wait for it up to wait_s: 200 with the result, or 202 with
    the job to poll (as POST /v1/jobs)."""
    payload, inst = validate(body, settings)
    wait = settings.solve_wait_s if wait_s is None else min(wait_s, settings.max_solve_wait_s)
    v, dedup = submit_one(store, payload, inst, scope)
    job_id = v.id
    response.headers["Location"] = f"/v1/jobs/{job_id}"
    v = store.wait(job_id, scope, wait)
    if v is None:
        raise ApiError(404, f"job {job_id} expired")
    if v.status in ("queued", "running"):
        response.status_code = 202
        return v.public(deduplicated=dedup)
    return raw_json(v.public(result=filtered(store.result(v), real_only), deduplicated=dedup),
                    headers={"Location": f"/v1/jobs/{job_id}"})

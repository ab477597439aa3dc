import json
from typing import Annotated

from fastapi import APIRouter, Query, Response
from starlette.concurrency import run_in_threadpool

from ..deps import ScopeDep, SettingsDep, StoreDep
from ..errors import ApiError
from ..json_body import ValidatedJsonRoute
from ..responses import MAX_CURSOR, error_responses, raw_json, raw_or_none
from ..schemas import JobPublic, SolutionsPage, SolveRequest
from ..store import JobView, Store

router = APIRouter(tags=["jobs"], route_class=ValidatedJsonRoute)

# The operations that wait or submit (create, cancel, solve) are async: a wait and a
# submit run on redis.asyncio and hold no thread; their other rq calls go to the
# thread pool.


async def submit_one(store: Store, payload, inst, scope) -> tuple[JobView, bool]:
    """(JobView, deduplicated): Store.asubmit_one, once more if the job's dedup key kept
    changing hands (concurrent identical submissions)."""
    for _ in range(2):
        got = await store.asubmit_one(payload, inst, scope)
        if got is not None:
            return got
    raise ApiError(503, "could not queue the job; retry", headers={"Retry-After": "1"})


def _get(store: Store, job_id: str, scope: str) -> JobView:
    v = store.fetch(job_id, scope)
    if v is None:
        raise ApiError(404, f"no job {job_id[:64]!r} (unknown, expired, or not yours)")
    return v


@router.post("/v1/jobs", operation_id="create_job", status_code=202, response_model=JobPublic,
             responses={200: {"model": JobPublic, "description": "an identical job exists"},
                        **error_responses(401, 413, 415, 422, 429, 503)})
async def create_job(body: SolveRequest, store: StoreDep, settings: SettingsDep,
                     scope: ScopeDep, response: Response):
    """Queue one instance. An identical earlier job (same data and options) that is
    queued, running or finished is returned instead (200, `deduplicated: true`)."""
    payload, inst = body.to_instance(settings)
    v, dedup = await submit_one(store, payload, inst, scope)
    response.headers["Location"] = f"/v1/jobs/{v.id}"
    if dedup:
        response.status_code = 200
    return v.public(deduplicated=dedup)


@router.get("/v1/jobs/{job_id}", operation_id="get_job", response_model=JobPublic,
            responses=error_responses(401, 404, 422, 503))
def get_job(job_id: str, store: StoreDep, scope: ScopeDep,
            result: Annotated[bool, Query(description="include the result")] = True,
            real_only: Annotated[bool, Query(description="only real solutions")] = False):
    """Status, timestamps, attempts, progress; the result once finished (for large
    results use real_only or /solutions)."""
    v = _get(store, job_id, scope)
    return raw_json(v.public(result=raw_or_none(store.result_json(v, real_only))
                             if result else None))


def _cancel(store: Store, job_id: str, scope: str, get, noun: str) -> JobView:
    v = get(store, job_id, scope)
    if v.status in ("finished", "failed"):
        raise ApiError(409, f"{noun} {job_id} has already ended ({v.status})")
    store.cancel(v)
    return v


async def cancel_and_report(store: Store, job_id: str, scope: str, get=None,
                            noun: str = "job") -> dict:
    """Cancel a queued or running job (get: how the resource finds it, default a job of
    any kind), wait briefly for a running one to stop, and report it."""
    v = await run_in_threadpool(_cancel, store, job_id, scope, get or _get, noun)
    await store.wait(job_id, scope, 2.0 if v.status == "running" else 0.0)
    v = await run_in_threadpool(store.fetch, job_id, scope) or v
    return v.public()


@router.delete("/v1/jobs/{job_id}", operation_id="cancel_job", response_model=JobPublic,
               responses=error_responses(401, 404, 409, 422, 503))
async def cancel_job(job_id: str, store: StoreDep, scope: ScopeDep):
    """Cancel a queued or running job (a running solve is stopped). Cancelling a
    cancelled job is a no-op; a finished or failed one is a 409."""
    return await cancel_and_report(store, job_id, scope)


@router.get("/v1/jobs/{job_id}/solutions", operation_id="list_solutions",
            response_model=SolutionsPage, responses=error_responses(401, 404, 409, 422, 503))
def list_solutions(job_id: str, store: StoreDep, scope: ScopeDep,
                   cursor: Annotated[int, Query(ge=0, le=MAX_CURSOR,
                                                   description="from a previous page")] = 0,
                   limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                   real_only: bool = False):
    """The solutions of a finished job, a page at a time (real ones first)."""
    v = _get(store, job_id, scope)
    if v.meta.get("kind", "solve") != "solve":
        raise ApiError(409, f"job {job_id} is an estimation: it has cameras, not solutions "
                            "(GET /v1/estimations/{id})")
    raw = store.result_json(v, real_only)
    res = None if raw is None else json.loads(raw)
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
                        **error_responses(401, 404, 413, 415, 422, 429, 503)})
async def solve(body: SolveRequest, store: StoreDep, settings: SettingsDep, scope: ScopeDep,
                response: Response,
                wait_s: Annotated[float | None, Query(ge=0, description="default 10 s")] = None,
                real_only: bool = False):
    """Queue one instance and wait for it up to wait_s: 200 with the result, or 202 with
    the job to poll (as POST /v1/jobs)."""
    payload, inst = body.to_instance(settings)
    wait = settings.solve_wait_s if wait_s is None else min(wait_s, settings.max_solve_wait_s)
    v, dedup = await submit_one(store, payload, inst, scope)
    job_id = v.id
    response.headers["Location"] = f"/v1/jobs/{job_id}"
    # the wait reads the ended job and its result in the round trip that sees it end
    v, raw = await store.wait_view(job_id, scope, wait, real_only, new=not dedup)
    if v is None:
        raise ApiError(404, f"job {job_id} expired")
    if v.status in ("queued", "running"):
        response.status_code = 202
        return v.public(deduplicated=dedup)
    return raw_json(v.public(result=raw_or_none(raw), deduplicated=dedup),
                    headers={"Location": f"/v1/jobs/{job_id}"})

from typing import Annotated

from fastapi import APIRouter, Query, Response

from ..deps import ScopeDep, SettingsDep, StoreDep
from ..errors import ApiError
from ..json_body import ValidatedJsonRoute
from ..responses import MAX_CURSOR, error_responses, raw_json, raw_or_none
from ..schemas import BatchCreate, BatchPublic, BatchResults

router = APIRouter(prefix="/v1/batches", tags=["batches"], route_class=ValidatedJsonRoute)


def _get(store, bid, scope):
    b = store.batch(bid, scope)
    if b is None:
        raise ApiError(404, f"no batch {bid[:64]!r} (unknown, expired, or not yours)")
    return b


@router.post("", operation_id="create_batch", status_code=202, response_model=BatchPublic,
             responses=error_responses(401, 413, 415, 422, 429, 503))
def create_batch(body: BatchCreate, store: StoreDep, settings: SettingsDep, scope: ScopeDep,
                 response: Response):
    """Queue many instances; job ids come back in input order. Identical items share
    one job (and reuse earlier identical jobs)."""
    if len(body.items) > settings.max_batch_items:
        raise ApiError(422, f"items: {len(body.items)} instances; this server accepts at "
                            f"most {settings.max_batch_items} per batch",
                       errors=[{"loc": "items", "msg": f"at most {settings.max_batch_items}"}])
    items = [it.to_instance(settings, f"items[{i}].") for i, it in enumerate(body.items)]
    bid, jobs = store.create_batch(items, scope)
    response.headers["Location"] = f"/v1/batches/{bid}"
    b = store.batch(bid, scope)
    if any(dedup for _, dedup in jobs):  # earlier jobs may have run: read every status
        counts = store.batch_counts(bid, scope)
    else:  # every item is a new job, just queued
        counts = {**dict.fromkeys(("running", "finished", "failed", "cancelled",
                                   "expired"), 0), "queued": len(jobs)}
    return {**b, "counts": counts, "job_ids": [j for j, _ in jobs]}


@router.get("/{batch_id}", operation_id="get_batch", response_model=BatchPublic,
            responses=error_responses(401, 404, 422, 503))
def get_batch(batch_id: str, store: StoreDep, scope: ScopeDep,
              job_ids: Annotated[bool, Query(description="list the job ids")] = False):
    """Counts of the batch's jobs per status. An item that has ended keeps its count
    (finished, failed or cancelled) for up to 30 s after its stored result expires,
    then counts as expired."""
    b = _get(store, batch_id, scope)
    out = {**b, "counts": store.batch_counts(batch_id, scope)}
    if job_ids:
        out["job_ids"] = store.batch_job_ids(batch_id)
    return out


@router.get("/{batch_id}/results", operation_id="get_batch_results",
            response_model=BatchResults, responses=error_responses(401, 404, 422, 503))
def get_batch_results(batch_id: str, store: StoreDep, scope: ScopeDep,
                      cursor: Annotated[int, Query(ge=0, le=MAX_CURSOR,
                                                   description="from a previous page")] = 0,
                      limit: Annotated[int, Query(ge=1, le=200)] = 20,
                      real_only: bool = False):
    """Results in input order, a page at a time; unfinished items have result null."""
    b = _get(store, batch_id, scope)
    ids = store.batch_job_ids(batch_id, cursor, cursor + limit - 1)
    items = []
    for k, (jid, row) in enumerate(zip(ids, store.batch_results(ids, scope, real_only))):
        if row is None:
            items.append({"index": cursor + k, "job_id": jid, "status": "failed",
                          "error": "expired: the result is no longer stored"})
            continue
        status, error, raw = row
        items.append({"index": cursor + k, "job_id": jid, "status": status,
                      "error": error, "result": raw_or_none(raw)})
    nxt = cursor + limit if cursor + limit < b["size"] else None
    return raw_json({"batch_id": batch_id, "items": items,
                     "next_cursor": None if nxt is None else str(nxt)})


@router.delete("/{batch_id}", operation_id="cancel_batch", response_model=BatchPublic,
               responses=error_responses(401, 404, 422, 503))
def cancel_batch(batch_id: str, store: StoreDep, scope: ScopeDep):
    """Cancel the batch's jobs that have not run yet (running ones finish)."""
    b = _get(store, batch_id, scope)
    ids = store.batch_job_ids(batch_id)
    for i in range(0, len(ids), 500):
        mine = [v for v in store.fetch_many(ids[i:i + 500], scope)
                if v is not None and v.status == "queued" and v.meta.get("batch") == batch_id]
        store.cancel_items([v for v in mine if v.meta.get("chunk")])
        for v in mine:
            if not v.meta.get("chunk"):
                store.cancel(v)
    return {**b, "counts": store.batch_counts(batch_id, scope)}

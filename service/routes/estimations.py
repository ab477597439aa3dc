"""Robust estimations as jobs: POST /v1/estimations (many noisy point and line tracks
with outliers → three cameras, solver_core.estimation), with the lifecycle of
/v1/jobs: 202 + Location, GET, DELETE, dedup of identical requests, problem+json.

The body is validated by solver_core.estimation_input (numba-free) from the raw bytes:
up to 100,000 tracks, a pydantic model of them would cost more than the check itself.
The request schema in the OpenAPI document is written out here for the docs.
"""

from __future__ import annotations

from dataclasses import dataclass

from fastapi import APIRouter, Request, Response
from starlette.concurrency import run_in_threadpool

from solver_core.estimation_input import (
    ESTIMATION_PROBLEMS,
    LOSSES,
    MAX_FEATURES,
    SOLVERS,
    EstimationInput,
    parse_estimation,
)
from solver_core.payload import InputError

from ..config import ESTIMATE_TASK
from ..deps import ScopeDep, SettingsDep, StoreDep
from ..errors import ApiError
from ..json_body import loads
from ..responses import error_responses, raw_json, raw_or_none
from ..schemas import JobPublic
from ..store import JobView, Store
from .jobs import cancel_and_report, submit_one

router = APIRouter(tags=["estimations"])

KIND = "estimation"


@dataclass(frozen=True)
class EstimationJob:
    """What the store needs of a job (store.Store._job_data, dedup_key)."""

    inp: EstimationInput
    kind: str = KIND
    task: str = ESTIMATE_TASK
    problem_name: str = KIND
    seed_derived: bool = False

    @property
    def seed(self):
        return self.inp.options["seed"]

    @property
    def time_limit_s(self):
        return self.inp.options["time_limit_s"]

    def data_hash(self):
        return f"{KIND}:{self.inp.data_hash}"


_NUM = {"type": "number"}
REQUEST_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "points": {"type": "array", "maxItems": MAX_FEATURES,
                   "description": "pixel point tracks: [[x, y] in A, in B, in C]",
                   "items": {"type": "array", "minItems": 3, "maxItems": 3,
                             "items": {"type": "array", "items": _NUM,
                                       "minItems": 2, "maxItems": 2}}},
        "lines": {"type": "array", "maxItems": MAX_FEATURES,
                  "description": "line tracks: per view a segment [x1, y1, x2, y2] or a "
                                 "homogeneous pixel line [a, b, c]",
                  "items": {"type": "array", "minItems": 3, "maxItems": 3,
                            "items": {"type": "array", "items": _NUM,
                                      "minItems": 3, "maxItems": 4}}},
        "intrinsics": {"type": ["array", "null"], "minItems": 3, "maxItems": 3,
                       "description": "[K_A, K_B, K_C] (3x3 each); null: calibrated "
                                      "coordinates",
                       "items": {"type": "array", "items": {"type": "array", "items": _NUM}}},
        "options": {
            "type": ["object", "null"], "additionalProperties": False,
            "properties": {
                "threshold_px": {"type": "number", "exclusiveMinimum": 0, "default": 2.0},
                "seed": {"type": "integer", "minimum": 0, "default": 0},
                "success_prob": {"type": "number", "exclusiveMinimum": 0,
                                 "exclusiveMaximum": 1, "default": 0.9999},
                "min_iterations": {"type": "integer", "minimum": 0, "default": 500},
                "max_iterations": {"type": "integer", "minimum": 1, "default": 20000},
                "time_limit_s": {"type": "number", "exclusiveMinimum": 0},
                "solver": {"enum": list(SOLVERS), "default": "auto"},
                "problems": {"type": "array", "items": {"enum": list(ESTIMATION_PROBLEMS)}},
                "refine": {"type": "boolean", "default": True},
                "anchor_tries": {"type": "integer", "minimum": 1, "maximum": 64,
                                 "default": 1},
                "loss": {"enum": list(LOSSES), "default": "cauchy"},
                "junctions": {"enum": ["auto", True, False], "default": "auto",
                              "description": "samples also from junction tracks (where "
                                             "two line tracks meet in all three views): "
                                             "auto when the request has fewer than 10 "
                                             "point tracks, unless options.problems "
                                             "names only problems its own points can "
                                             "sample"},
            },
        },
    },
}
_BODY = {"requestBody": {"required": True,
                         "content": {"application/json": {"schema": REQUEST_SCHEMA}}}}


def _validated(body: bytes, settings) -> tuple[dict, EstimationInput]:
    try:
        obj = loads(body)
    except (ValueError, RecursionError) as e:
        raise InputError([{"loc": "body", "msg": f"invalid JSON: {str(e)[:200]}"}]) from None
    return obj, parse_estimation(obj, settings)


def _get(store: Store, est_id: str, scope: str) -> JobView:
    v = store.fetch(est_id, scope)
    if v is None or v.meta.get("kind") != KIND:
        raise ApiError(404, f"no estimation {est_id[:64]!r} (unknown, expired, or not yours)")
    return v


@router.post("/v1/estimations", operation_id="create_estimation", status_code=202,
             response_model=JobPublic, openapi_extra=_BODY,
             responses={200: {"model": JobPublic,
                              "description": "an identical estimation exists"},
                        **error_responses(401, 413, 415, 422, 429, 503)})
async def create_estimation(request: Request, store: StoreDep, settings: SettingsDep,
                            scope: ScopeDep, response: Response):
    """Queue one robust estimation (README, "Robust estimation"). An identical earlier
    one (same data, options and seed) that is queued, running or finished is returned
    instead (200, `deduplicated: true`). Poll GET /v1/estimations/{id}; its `result` is
    the estimation result (cameras, inliers, stats)."""
    body = await request.body()
    payload, inp = await run_in_threadpool(_validated, body, settings)
    v, dedup = await submit_one(store, payload, EstimationJob(inp), scope)
    response.headers["Location"] = f"/v1/estimations/{v.id}"
    if dedup:
        response.status_code = 200
    return v.public(deduplicated=dedup)


@router.get("/v1/estimations/{est_id}", operation_id="get_estimation",
            response_model=JobPublic, responses=error_responses(401, 404, 422, 503))
def get_estimation(est_id: str, store: StoreDep, scope: ScopeDep, result: bool = True):
    """Status, timestamps, attempts, progress (samples drawn of those needed, inliers);
    the result once finished."""
    v = _get(store, est_id, scope)
    return raw_json(v.public(result=raw_or_none(store.result_json(v)) if result else None))


@router.delete("/v1/estimations/{est_id}", operation_id="cancel_estimation",
               response_model=JobPublic, responses=error_responses(401, 404, 409, 422, 503))
async def cancel_estimation(est_id: str, store: StoreDep, scope: ScopeDep):
    """Cancel a queued or running estimation; a finished or failed one is a 409."""
    return await cancel_and_report(store, est_id, scope, _get, "estimation")

"""Request and response schemas of the API (the OpenAPI document is generated from them).

The request models describe the solve payload of solver_core.payload strictly (no
string-to-number coercion, no NaN, no unknown fields); solver_core.payload.parse_payload
then checks what a schema cannot (zero vectors, singular intrinsics, minimality).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from solver_core.payload import MAX_CORRESPONDENCES, MAX_TIME_LIMIT_S, METHODS
from solver_core.problems import ALL_KINDS

Kind = Literal[ALL_KINDS]  # type: ignore[valid-type]
Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Vector = Annotated[list[Number], Field(min_length=2, max_length=3,
                                       description="a point [x, y] or [x, y, w], or a line "
                                                   "[a, b, c]; any nonzero finite scale")]
Matrix3 = Annotated[list[Annotated[list[Number], Field(min_length=3, max_length=3)]],
                    Field(min_length=3, max_length=3)]
JobStatus = Literal["queued", "running", "finished", "failed", "cancelled"]

_STRICT = ConfigDict(extra="forbid", strict=True)


class Correspondence(BaseModel):
    model_config = _STRICT
    type: Kind = Field(description="feature per view: P (point) or L (line), e.g. PPL")
    views: Annotated[list[Vector], Field(min_length=3, max_length=3)]


class SolveOptions(BaseModel):
    model_config = _STRICT
    method: Literal[METHODS] | None = Field(  # type: ignore[valid-type]
        default=None, description="auto (default): optimal when a start system exists")
    seed: Annotated[int, Field(ge=0, lt=2**63)] | None = Field(
        default=None, description="default: derived from the data (deterministic)")
    real_only: bool | None = Field(default=None, description="omit complex solutions")
    time_limit_s: Annotated[float, Field(gt=0, le=MAX_TIME_LIMIT_S, allow_inf_nan=False)] \
        | None = Field(default=None, description="solver time limit (default 60 s)")


class SolveRequest(BaseModel):
    """One minimal problem instance: correspondences across three views."""

    model_config = ConfigDict(
        extra="forbid", strict=True,
        json_schema_extra={"examples": [{
            "correspondences": [
                {"type": "PPP", "views": [[0.1, 0.2], [0.15, 0.18], [0.05, 0.22]]},
                {"type": "PPL", "views": [[0.3, -0.1], [0.28, -0.05], [1.0, 0.4, -0.2]]},
            ],
            "options": {"real_only": True},
        }]})
    correspondences: Annotated[list[Correspondence],
                               Field(min_length=1, max_length=MAX_CORRESPONDENCES)]
    intrinsics: Annotated[list[Matrix3], Field(min_length=3, max_length=3)] | None = Field(
        default=None, description="[K_A, K_B, K_C]; null: normalised image coordinates")
    options: SolveOptions | None = None


class BatchCreate(BaseModel):
    model_config = _STRICT
    items: Annotated[list[SolveRequest], Field(min_length=1)]


class Progress(BaseModel):
    stage: str = Field(description="queued, loading, tracking, filtering or done")
    paths: int | None = None


class JobPublic(BaseModel):
    id: str
    status: JobStatus
    problem: str = Field(description="canonical problem (one of the 66)")
    input_problem: str
    created_at: str | None = None
    started_at: str | None = None
    ended_at: str | None = None
    attempts: int = Field(description="times a worker started this job")
    retries_left: int | None = None
    progress: Progress | None = None
    deduplicated: bool = Field(
        default=False, description="this submission returned an existing identical job")
    batch_id: str | None = None
    error: str | None = Field(default=None, description="why a failed job failed")
    result: dict[str, Any] | None = Field(
        default=None, description="the solve result when finished (see API.md)")


class BatchPublic(BaseModel):
    id: str
    created_at: str
    size: int
    counts: dict[str, int] = Field(description="jobs per status")
    job_ids: list[str] | None = Field(default=None, description="in input order")


class BatchResultItem(BaseModel):
    index: int
    job_id: str
    status: JobStatus
    error: str | None = None
    result: dict[str, Any] | None = None


class BatchResults(BaseModel):
    batch_id: str
    items: list[BatchResultItem]
    next_cursor: str | None = Field(description="pass as ?cursor= for the next page")


class SolutionsPage(BaseModel):
    job_id: str
    n_solutions: int
    n_real: int
    solutions: list[dict[str, Any]]
    next_cursor: str | None


class ProblemPublic(BaseModel):
    name: str
    counts: dict[str, int] = Field(description="correspondences per kind")
    degree: int = Field(description="number of complex solutions (Theorem 6)")
    optimal: bool = Field(description="a start system is stored: tracks `degree` paths")


class ProblemDetails(BaseModel):
    """RFC 9457 problem details."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[dict[str, str]] | None = Field(
        default=None, description="one {loc, msg} per invalid element")

"""Request and response schemas of the API (the OpenAPI document is generated from them).

The request models describe the solve payload of solver_core.payload strictly (no
string-to-number coercion, no NaN, no unknown fields); solver_core.payload.parse_payload
then checks what a schema cannot (zero vectors, singular intrinsics, minimality).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from solver_core.payload import (
    ANCHOR_PROBLEMS,
    DEFAULT_ANCHOR_TRIES,
    ELIMINATION_PROBLEMS,
    MAX_ANCHOR_TRIES,
    MAX_CORRESPONDENCES,
    METHODS,
    InputError,
    parse_payload,
)
from solver_core.problems import ALL_KINDS, AUTO_OPTIMAL_MAX_DEGREE
from solver_core.settings import Settings

Kind = Literal[ALL_KINDS]  # type: ignore[valid-type]
Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Vector = Annotated[list[Number], Field(min_length=2, max_length=3,
                                       description="a point [x, y] or [x, y, w], or a line "
                                                   "[a, b, c]; any nonzero finite scale")]
Matrix3 = Annotated[list[Annotated[list[Number], Field(min_length=3, max_length=3)]],
                    Field(min_length=3, max_length=3)]
JobStatus = Literal["queued", "running", "finished", "failed", "cancelled"]

_STRICT = ConfigDict(extra="forbid", strict=True)


def _default(field: str):
    """A setting's default (not the environment's value: the document is the same on
    every server)."""
    return Settings.model_fields[field].default


class Correspondence(BaseModel):
    model_config = _STRICT
    type: Kind = Field(description="feature per view: P (point) or L (line), e.g. PPL")
    views: Annotated[list[Vector], Field(min_length=3, max_length=3)]


class SolveOptions(BaseModel):
    model_config = _STRICT
    method: Literal[METHODS] | None = Field(  # type: ignore[valid-type]
        default=None,
        description=f"auto (default): elimination for {', '.join(ELIMINATION_PROBLEMS)} "
                    "(then the optimal ladder if solutions are missing), else optimal when "
                    "the problem's start system is stored and "
                    f"its degree is ≤ {AUTO_OPTIMAL_MAX_DEGREE} (faster there), else witness; "
                    "GET /v1/problems lists the choice per problem. elimination: the closed "
                    "form (five-point relative pose, then the third camera from three "
                    f"quadrics), only for {', '.join(ELIMINATION_PROBLEMS)}: every complex "
                    "solution in ~20 ms. anchor: a few real paths "
                    "from learned anchors (RANSAC speed), only for "
                    f"{', '.join(ANCHOR_PROBLEMS)}; a partial answer by design (result "
                    "status `partial`, or `no_solution` when no path reached one); for "
                    "1PPP+4PPL the closed form's physical mode instead of paths: every "
                    "real solution with the points in front (stats.closed_form)")
    seed: Annotated[int, Field(ge=0, lt=2**63)] | None = Field(
        default=None, description="default: derived from the data (deterministic)")
    real_only: bool | None = Field(default=None, description="omit complex solutions")
    # No maximum in the schema: the server's (a setting) is checked by the validator,
    # with the same message as the CLI's.
    time_limit_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = Field(
        default=None,
        description=f"solver time limit in seconds; default "
                    f"{_default('time_limit_s'):g} (TRIFOCAL_TIME_LIMIT_S), at most "
                    f"{_default('max_time_limit_s'):g} (TRIFOCAL_MAX_TIME_LIMIT_S)")
    anchor_tries: Annotated[int, Field(ge=1, le=MAX_ANCHOR_TRIES)] | None = Field(
        default=None,
        description=f"anchors tried by the anchor method (default {DEFAULT_ANCHOR_TRIES}); "
                    "the other methods ignore it")
    certify: bool | None = Field(
        default=None,
        description="interval (Krawczyk) certificates of the solutions (default false): "
                    "each solution gets `certified` {unique_zero, real, genuine, physical, "
                    "radius, bits}, stats.certificates the counts, the result `certified` "
                    "(true when deg(w) distinct solutions are certified); not with the "
                    "anchor method")


class SolveRequest(BaseModel):
    """One minimal problem instance: correspondences across three views."""

    model_config = ConfigDict(
        extra="forbid", strict=True,
        # The example must be an instance the API accepts (a minimal set: codimensions
        # adding up to 11): 1PPP+4PPL, the data of examples/example5.json. (It was
        # 1PPP+1PPL, codimension 5, which POST /v1/jobs refuses with a 422.)
        json_schema_extra={"examples": [{
            "correspondences": [
                {"type": "PPP", "views": [[0.6132, 0.8549, 0.5979], [0.4599, 0.5713, 0.1812],
                                          [0.6863, 0.4508, 0.1834]]},
                {"type": "PPL", "views": [[0.4970, 0.6532, 0.8429], [0.5405, 0.8342, 0.6734],
                                          [0.2692, 0.8861, 0.1333]]},
                {"type": "PPL", "views": [[0.8933, 0.3375, 0.1054], [0.7062, 0.6669, 0.7141],
                                          [0.3328, 0.8228, 0.6781]]},
                {"type": "PPL", "views": [[0.6251, 0.9248, 0.9849], [0.3232, 0.5453, 0.6941],
                                          [0.3646, 0.1497, 0.1364]]},
                {"type": "PPL", "views": [[0.2896, 0.6909, 0.4914], [0.6898, 0.9855, 0.6777],
                                          [0.6519, 0.8469, 0.6855]]},
            ],
            "options": {"real_only": True},
        }]})
    correspondences: Annotated[list[Correspondence],
                               Field(min_length=1, max_length=MAX_CORRESPONDENCES)]
    intrinsics: Annotated[list[Matrix3], Field(min_length=3, max_length=3)] | None = Field(
        default=None, description="[K_A, K_B, K_C]; null: normalised image coordinates")
    options: SolveOptions | None = None

    def to_instance(self, settings: Settings, loc: str = ""):
        """(the payload dict a worker receives, its solver_core.payload.Instance);
        InputError naming each invalid element, its loc prefixed by `loc` (in a batch:
        "items[3].")."""
        payload = self.model_dump(exclude_none=True)
        try:
            return payload, parse_payload(payload, settings)
        except InputError as e:
            raise InputError([{"loc": loc + x["loc"], "msg": x["msg"]}
                              for x in e.errors]) from None


class BatchCreate(BaseModel):
    model_config = _STRICT
    items: Annotated[list[SolveRequest], Field(min_length=1)]


class Progress(BaseModel):
    stage: str = Field(description="queued, solving, estimating, done or cancelled")
    paths: int | None = Field(default=None, description="a finished solve: paths tracked")
    strategy: str | None = Field(default=None,
                                 description="a running solve: the ladder's strategy")
    paths_done: int | None = Field(default=None, description="... its paths done")
    paths_total: int | None = Field(default=None, description="... of its total")
    eta_s: float | None = Field(default=None,
                                description="... seconds to the strategy's end, at its rate")
    samples: int | None = Field(default=None, description="an estimation: samples drawn")
    samples_needed: int | None = Field(
        default=None, description="an estimation: samples its stopping rule needs now")
    inliers: int | None = Field(default=None,
                                description="an estimation: inliers of the best model")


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
    auto_method: Literal["elimination", "optimal", "witness"] = Field(
        description="what method `auto` uses for this problem (the faster one)")


class ProblemDetails(BaseModel):
    """RFC 9457 problem details."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str | None = None
    instance: str | None = None
    errors: list[dict[str, str]] | None = Field(
        default=None, description="one {loc, msg} per invalid element")

"""GET /v1/jobs/{id}/plot.png: a finished job's cameras, points and lines as a PNG
(solver_core.plot; the same picture as `trifocal plot`). matplotlib is an optional
extra of the server: without it the route answers 501 problem+json."""

from typing import Annotated

from fastapi import APIRouter, Query, Response

from solver_core import plot

from ..deps import ScopeDep, StoreDep
from ..errors import PROBLEM_JSON, ApiError
from ..responses import error_responses
from ..schemas import ProblemDetails

router = APIRouter(tags=["jobs"])

_PNG = {200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
              "description": "the picture"},
        501: {"model": ProblemDetails,
              "description": "this server has no matplotlib (pip install 'trifocal[plot]')",
              "content": {PROBLEM_JSON: {"schema": {
                  "$ref": "#/components/schemas/ProblemDetails"}}}}}
_SIDE = Annotated[int | None, Query(ge=100, le=plot.MAX_PX,
                                    description="pixels (default: by panel count)")]


@router.get("/v1/jobs/{job_id}/plot.png", operation_id="plot_job", response_class=Response,
            responses={**_PNG, **error_responses(401, 404, 409, 422, 503)})
def plot_job(job_id: str, store: StoreDep, scope: ScopeDep,
             solution: Annotated[int | None, Query(
                 ge=1, description="only the K-th real solution (1-based, real ones in "
                                   "result order)")] = None,
             width: _SIDE = None, height: _SIDE = None):
    """The three cameras as frusta with the input's points and lines triangulated, one
    panel per real solution (or `solution` alone); PNG."""
    if not plot.available():
        raise ApiError(501, "this server cannot draw: matplotlib is not installed "
                            "(pip install 'trifocal[plot]')")
    v = store.fetch(job_id, scope)
    if v is None:
        raise ApiError(404, f"no job {job_id[:64]!r} (unknown, expired, or not yours)")
    result = store.result(v)
    if result is None:
        raise ApiError(409, f"job {job_id} has no result ({v.status})")
    args = v.job.args
    payload = args[0] if args and isinstance(args[0], dict) else None
    try:
        size = None
        if width is not None or height is not None:
            w, h = plot.default_size(result, solution)
            size = (width or w, height or h)
        png = plot.render(result, payload, solution=solution, size=size)
    except plot.PlotError as e:
        raise ApiError(422, str(e), errors=[{"loc": "solution", "msg": str(e)}]) from None
    return Response(png, media_type="image/png",
                    headers={"Cache-Control": "private, max-age=3600"})

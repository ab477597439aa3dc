from typing import Literal

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel, Field
from rq import Worker

from ..deps import StoreDep
from ..errors import problem
from ..metrics import render
from ..responses import error_responses

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: Literal["ok"]


class Ready(BaseModel):
    status: Literal["ready"]
    workers: int = Field(description="live workers on the queue")
    queued: int = Field(description="jobs waiting for a worker")


@router.get("/healthz", operation_id="healthz", response_model=Health)
def healthz():
    """The API process is up (no dependency checked)."""
    return {"status": "ok"}


@router.get("/readyz", operation_id="readyz", response_model=Ready,
            responses={503: {**error_responses(503)[503],
                             "description": "Redis unreachable or no live worker"}})
def readyz(store: StoreDep):
    """Ready to solve: Redis answers and at least one worker is alive."""
    store.redis.ping()
    n = Worker.count(connection=store.redis, queue=store.queue)
    if n < 1:
        return problem(503, "no live worker on the queue")
    return {"status": "ready", "workers": n, "queued": store.queue.count}


@router.get("/metrics", operation_id="metrics", response_class=PlainTextResponse,
            responses=error_responses(503))
def metrics(store: StoreDep):
    """Prometheus text format."""
    return PlainTextResponse(render(store), media_type="text/plain; version=0.0.4")

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse
from rq import Worker

from ..deps import StoreDep
from ..errors import problem
from ..metrics import render

router = APIRouter(tags=["health"])


@router.get("/healthz", operation_id="healthz")
def healthz():
    """The API process is up."""
    return {"status": "ok"}


@router.get("/readyz", operation_id="readyz",
            responses={503: {"description": "Redis unreachable or no live worker"}})
def readyz(store: StoreDep):
    """Ready to solve: Redis answers and at least one worker is alive."""
    store.redis.ping()
    n = Worker.count(connection=store.redis, queue=store.queue)
    if n < 1:
        return problem(503, "no live worker on the queue")
    return {"status": "ready", "workers": n, "queued": store.queue.count}


@router.get("/metrics", operation_id="metrics", response_class=PlainTextResponse)
def metrics(store: StoreDep):
    """Prometheus text format."""
    return PlainTextResponse(render(store), media_type="text/plain; version=0.0.4")

from typing import Literal

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel, Field
from redis.exceptions import ConnectionError, TimeoutError

from ..deps import StoreDep
from ..errors import problem
from ..metrics import render
from ..responses import error_responses
from ..store import HEARTBEAT_GRACE_S, heartbeat_period_s

router = APIRouter(tags=["health"])


class Health(BaseModel):
    status: Literal["ok"]


class Ready(BaseModel):
    status: Literal["ready"]
    workers: int = Field(description="workers listening on the queue with a live heartbeat")
    queued: int = Field(description="jobs waiting for a worker")


def embedded_redis_gone(request: Request, store) -> str | None:
    """Why the Redis this process owns (trifocal serve's embedded one, app.state.redis_pid)
    is not serving it, or None (also None when Redis is external). The Redis answering
    must be that very process: a socket path another server took over is not it."""
    pid = request.app.state.redis_pid
    if pid is None:
        return None
    try:
        got = store.redis.info("server").get("process_id")
    except (ConnectionError, TimeoutError):
        return f"the embedded Redis (pid {pid}) does not answer; restart trifocal serve"
    if got != pid:
        return (f"the embedded Redis (pid {pid}) is gone: another Redis (pid {got}) answers "
                "on its socket; restart trifocal serve")
    return None


@router.get("/healthz", operation_id="healthz", response_model=Health,
            responses={503: {**error_responses(503)[503],
                             "description": "the embedded Redis is gone"}})
def healthz(request: Request, store: StoreDep):
    """The API process is up, and under `trifocal serve` its embedded Redis is too (an
    external Redis is /readyz's to check)."""
    gone = embedded_redis_gone(request, store)
    if gone:
        return problem(503, gone, request)
    return {"status": "ok"}


@router.get("/readyz", operation_id="readyz", response_model=Ready,
            responses={503: {**error_responses(503)[503],
                             "description": "Redis unreachable or no live worker"}})
def readyz(request: Request, store: StoreDep):
    """Ready to solve: Redis answers (under `trifocal serve`, its own embedded one) and at
    least one worker listens on the queue with a live heartbeat."""
    gone = embedded_redis_gone(request, store)
    if gone:
        return problem(503, gone, request)
    store.redis.ping()
    live, registered = store.live_workers()
    if live < 1:
        window = heartbeat_period_s(store.settings) + HEARTBEAT_GRACE_S
        return problem(503, f"no live worker on the queue ({registered} registered, none "
                            f"listening with a heartbeat in the last {window} s)", request)
    return {"status": "ready", "workers": live, "queued": store.queue.count}


@router.get("/metrics", operation_id="metrics", response_class=PlainTextResponse,
            responses=error_responses(503))
def metrics(store: StoreDep):
    """Prometheus text format."""
    return PlainTextResponse(render(store), media_type="text/plain; version=0.0.4")

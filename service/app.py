"""The FastAPI application: create_app(settings) wires routers, errors and limits."""

from __future__ import annotations

import gc
from contextlib import asynccontextmanager

import redis.asyncio as aioredis
from fastapi import FastAPI
from redis import Redis

from solver_core import __version__

from . import docs_assets, errors
from .config import Settings, get_settings
from .middleware import BodyLimit, JsonBody
from .routes import batches, estimations, health, jobs, plots, problems
from .store import Store, redis_from_url

DESCRIPTION = """\
Solvers for the minimal problems of three calibrated cameras. POST point/line
correspondences seen in three images; get back every camera configuration (A, B, C)
consistent with them, real and complex. Errors are RFC 9457 problem+json.
"""


def _freeze_heap():
    """Once per process: collect, then move the app as loaded (~77,000 objects: FastAPI,
    pydantic, solver_core's tables) out of the garbage collector's reach (gc.freeze): a
    full collection of it took ~20 ms, inside whichever request set it off."""
    if gc.get_freeze_count() == 0:
        gc.collect()
        gc.freeze()


@asynccontextmanager
async def _lifespan(app: FastAPI):
    _freeze_heap()
    yield
    # the waits' connections belong to this event loop: close them with it
    await app.state.store.aredis.aclose()


def create_app(settings: Settings | None = None, redis: Redis | None = None,
               aredis: aioredis.Redis | None = None, redis_pid: int | None = None) -> FastAPI:
    """The app on settings (default: the environment's). redis/aredis: the synchronous
    client (rq) and the asynchronous one (waits), default from settings.redis_url.
    redis_pid: the process id of a Redis this app owns (trifocal serve's embedded one):
    /healthz and /readyz fail unless that process answers."""
    settings = settings or get_settings()
    if redis is None:
        if not settings.redis_url:
            raise RuntimeError("REDIS_URL is not set (trifocal serve starts an embedded Redis)")
        redis = redis_from_url(settings.redis_url)
    app = FastAPI(title="trifocal", version=__version__, description=DESCRIPTION,
                  separate_input_output_schemas=False, lifespan=_lifespan)
    app.state.settings = settings
    app.state.redis_pid = redis_pid
    app.state.store = Store(redis, settings, aredis)
    errors.install(app)
    docs_assets.install(app)
    for r in (problems.router, jobs.router, plots.router, batches.router, estimations.router,
              health.router):
        app.include_router(r)
    app.add_middleware(JsonBody)
    app.add_middleware(BodyLimit, settings=settings)
    _optional_auth_in_spec(app)
    return app


def _optional_auth_in_spec(app: FastAPI):
    """The bearer key is required only when TRIFOCAL_API_KEYS is set: say so in the spec
    (security [{}, bearer]: either none or the key)."""
    base = app.openapi

    def openapi():
        if app.openapi_schema is None:
            spec = base()
            for ops in spec.get("paths", {}).values():
                for op in ops.values():
                    if isinstance(op, dict) and op.get("security"):
                        op["security"] = [{}, *op["security"]]
            app.openapi_schema = spec
        return app.openapi_schema

    app.openapi = openapi

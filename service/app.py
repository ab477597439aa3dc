"""The FastAPI application: create_app(settings) wires routers, errors and limits."""

from __future__ import annotations

from fastapi import FastAPI
from redis import Redis

from solver_core import __version__

from . import errors
from .config import Settings, get_settings
from .routes import batches, health, jobs, problems
from .store import Store

DESCRIPTION = """\
Solvers for the minimal problems of three calibrated cameras. POST point/line
correspondences seen in three images; get back every camera configuration (A, B, C)
consistent with them, real and complex. Errors are RFC 9457 problem+json.
"""


class BodyLimit:
    """413 for request bodies above max_bytes, counted as they arrive (chunked too)."""

    def __init__(self, app, settings: Settings):
        self.app, self.settings = app, settings

    @property
    def max_bytes(self) -> int:
        return self.settings.max_body_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await self._reject(scope, receive, send)
        seen = 0

        async def counting_receive():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_bytes:
                    raise _TooLarge()
            return msg

        try:
            await self.app(scope, counting_receive, send)
        except _TooLarge:
            await self._reject(scope, receive, send)

    async def _reject(self, scope, receive, send):
        resp = errors.problem(413, f"request body above {self.max_bytes} bytes")
        await resp(scope, receive, send)


class _TooLarge(Exception):
    pass


def redis_from_url(url: str) -> Redis:
    return Redis.from_url(url, socket_timeout=10, socket_connect_timeout=5,
                          health_check_interval=30)


def create_app(settings: Settings | None = None, redis: Redis | None = None) -> FastAPI:
    settings = settings or get_settings()
    if redis is None:
        if not settings.redis_url:
            raise RuntimeError("REDIS_URL is not set (trifocal serve starts an embedded Redis)")
        redis = redis_from_url(settings.redis_url)
    app = FastAPI(title="trifocal", version=__version__, description=DESCRIPTION,
                  separate_input_output_schemas=False)
    app.state.settings = settings
    app.state.store = Store(redis, settings)
    errors.install(app)
    for r in (problems.router, jobs.router, batches.router, health.router):
        app.include_router(r)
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

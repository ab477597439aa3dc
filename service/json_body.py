"""Request bodies decoded fast, with the errors of the standard path.

FastAPI decodes a JSON body with json.loads, then validates the dict against the body
model. For a batch of 2500 anchor instances (2.4 MB) that was 31 ms + 145 ms; pydantic
validating the bytes itself (model_validate_json) made the same model instance in 47 ms
(measured in one process, 2026-12-24). So the routes of the job routers
use ValidatedJsonRoute: their request's json() tries the body model on the raw bytes
first and hands FastAPI the model instance, which its validation passes through as is.
When that fails, the body is decoded as before (json.loads) and FastAPI's validation
reports every error exactly as it did: the fast path never decides an error.
"""

from __future__ import annotations

import json
from typing import Any

import orjson
from fastapi.routing import APIRoute
from pydantic import BaseModel, ValidationError
from starlette.requests import Request


def loads(body: bytes | str) -> Any:
    """json.loads(body), by orjson where it can (2-3× faster on big bodies). The same
    values, except that an integer beyond 64 bits comes back as the nearest float (an
    error for a field that takes an integer, the same number for one that takes a float);
    what orjson refuses (NaN, Infinity, UTF-16/32) goes to json.loads, as do its errors."""
    try:
        return orjson.loads(body)
    except orjson.JSONDecodeError:
        return json.loads(body)


class JsonRequest(Request):
    """A request whose json() is `model` validated from the body bytes when that passes,
    else json.loads(body), as Starlette's."""

    def __init__(self, scope, receive, model: type[BaseModel]):
        super().__init__(scope, receive)
        self._body_model = model

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                self._json = self._body_model.model_validate_json(body)
                return self._json
            except ValidationError:
                pass  # FastAPI's validation of the decoded dict names the errors
            self._json = json.loads(body)  # exact (ints of any size): the error path
        return self._json


def _body_model(route: APIRoute) -> type[BaseModel] | None:
    field = route.body_field
    ann = getattr(getattr(field, "field_info", None), "annotation", None)
    return ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None


class ValidatedJsonRoute(APIRoute):
    """APIRoute whose handler sees a JsonRequest for its body model (FastAPI's
    route_class hook: a custom Request per route)."""

    def get_route_handler(self):
        handler = super().get_route_handler()
        model = _body_model(self)
        if model is None:  # no body (GET, DELETE): FastAPI's request as it is
            return handler

        async def route_handler(request: Request):
            return await handler(JsonRequest(request.scope, request.receive, model))

        return route_handler

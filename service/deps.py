"""FastAPI dependencies: the store, the caller's scope (API-key authentication).

All async: they do no I/O, and an async dependency runs on the event loop (a plain
function would take a trip through the thread pool on every request)."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .config import Settings
from .errors import ApiError
from .store import Store, scope_of

_bearer = HTTPBearer(auto_error=False, description="API key (when authentication is on)")


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


async def get_scope(request: Request,
                    cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
                    ) -> str:
    """The caller's job namespace; 401 when keys are configured and none valid is given."""
    keys = request.app.state.settings.keys()
    if not keys:
        return scope_of(None)
    token = cred.credentials if cred is not None else ""
    if not any(hmac.compare_digest(token.encode(), k.encode()) for k in keys):
        raise ApiError(401, "a valid API key is required: Authorization: Bearer <key>",
                       headers={"WWW-Authenticate": "Bearer"})
    return scope_of(token)


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
ScopeDep = Annotated[str, Depends(get_scope)]

"""ASGI middleware of the app: the request-body size limit, JSON bodies only."""

from __future__ import annotations

from starlette.requests import Request

from .errors import BodyTooLarge, problem

_BODY_METHODS = (b"POST", b"PUT", b"PATCH")


def is_json(content_type: str) -> bool:
    """application/json or a +json type (parameters such as charset ignored)."""
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (media.startswith("application/")
                                           and media.endswith("+json"))


class JsonBody:
    """415 for a request body sent as anything but JSON, or with no Content-Type:
    FastAPI does not decode it, and answered "Input should be a valid dictionary",
    naming no content type (curl -d sends application/x-www-form-urlencoded)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"].encode() not in _BODY_METHODS:
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        ctype = headers.get(b"content-type")
        has_body = headers.get(b"content-length", b"0") != b"0" or b"transfer-encoding" in headers
        if not has_body:
            return await self.app(scope, receive, send)
        text = ctype.decode("latin-1") if ctype is not None else None
        if text is not None and is_json(text):
            return await self.app(scope, receive, send)
        shown = (text.split(";", 1)[0].strip()[:100] or "an empty one") if text is not None \
            else "none given"
        msg = f"the body must be JSON (Content-Type: application/json); Content-Type: {shown}"
        await problem(415, msg, Request(scope),
                      errors=[{"loc": "header.content-type", "msg": msg}])(scope, receive, send)


class BodyLimit:
    """413 for request bodies above max_bytes, counted as they arrive (chunked too)."""

    def __init__(self, app, settings):
        self.app, self.settings = app, settings

    @property
    def max_bytes(self) -> int:
        return self.settings.max_body_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await self._reject(BodyTooLarge(self.max_bytes), scope, receive, send)
        seen = 0

        async def counting_receive():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return msg

        try:
            await self.app(scope, counting_receive, send)
        except BodyTooLarge as exc:  # raised where no handler maps it (errors.py does)
            await self._reject(exc, scope, receive, send)

    async def _reject(self, exc: BodyTooLarge, scope, receive, send):
        await problem(413, exc.detail)(scope, receive, send)

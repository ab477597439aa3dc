"""ASGI middleware of the app: the request-body size limit."""

from __future__ import annotations

from .errors import BodyTooLarge, problem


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

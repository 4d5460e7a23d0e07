"""Structured logs: one JSON object per line, with the replica's name; one line per request (REST
and gRPC) and per session event (created, healed, deleted, expired).

`sattn serve` installs the formatter (SATTN_LOG_FORMAT json, the default; text for people). Every
line has ts, level, logger, msg and replica; request lines add api, method, status, ms,
request_id (from X-Request-Id / x-request-id when the caller sends one, else made here; REST
answers carry it back) and session_id when the call names one; session events add event and
session_id.
"""

from __future__ import annotations

import json
import logging
import time
import uuid
from collections.abc import MutableMapping
from typing import Any

__all__ = ["AccessLog", "JsonFormatter", "configure", "event", "request_id", "requests_log"]

log = logging.getLogger("sattn")
requests_log = logging.getLogger("sattn.requests")
FIELDS = ("event", "session_id", "request_id", "api", "method", "path", "status", "ms",
          "frames", "healed_from", "why")


class JsonFormatter(logging.Formatter):
    def __init__(self, replica: str) -> None:
        super().__init__()
        self.replica = replica

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": round(record.created, 3), "level": record.levelname.lower(),
            "logger": record.name, "msg": record.getMessage(), "replica": self.replica}
        for k in FIELDS:
            if (v := getattr(record, k, None)) is not None:
                out[k] = v
        if record.exc_info:
            out["error"] = self.formatException(record.exc_info)
        return json.dumps(out, ensure_ascii=False)


def configure(level: str, fmt: str, replica: str) -> None:
    """The root logger (and uvicorn's) to stderr, as JSON lines or plain text."""
    handler = logging.StreamHandler()
    if fmt == "json":
        handler.setFormatter(JsonFormatter(replica))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logging.getLogger(name).handlers[:] = []
        logging.getLogger(name).propagate = True


def event(what: str, session_id: str, **extra: Any) -> None:
    """A session event: created, healed, deleted, expired."""
    log.info("session %s", what, extra={"event": what, "session_id": session_id, **extra})


def request_id(given: str | bytes | None) -> str:
    """The caller's request id (at most 128 characters kept), or a new one."""
    if isinstance(given, bytes):
        given = given.decode("latin-1")
    return given[:128] if given else uuid.uuid4().hex


def session_of(path: str) -> str | None:
    parts = path.split("/")
    return parts[3] if len(parts) > 3 and parts[1:3] == ["v1", "sessions"] and parts[3] else None


class AccessLog:
    """ASGI middleware: one line per REST request, and X-Request-Id on every answer."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        rid = request_id(dict(scope["headers"]).get(b"x-request-id"))
        start, status = time.perf_counter(), [0]

        async def tagged(message: MutableMapping[str, Any]) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
                message["headers"] = [*message.get("headers", []),
                                      (b"x-request-id", rid.encode("latin-1", "replace"))]
            await send(message)

        try:
            await self.app(scope, receive, tagged)
        finally:
            path = scope["path"]
            requests_log.info("%s %s %d", scope["method"], path, status[0], extra={
                "api": "rest", "method": scope["method"], "path": path, "status": status[0],
                "ms": round(1000 * (time.perf_counter() - start), 2), "request_id": rid,
                "session_id": session_of(path)})

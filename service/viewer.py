"""The live session viewer (SATTN_VIEWER=1): `GET /view` lists the open sessions, `GET
/view/{session_id}` draws one, live. One self-contained page (viewer.html: HTML, JS, canvas;
nothing fetched from outside) fed by server-sent events: `GET /view/{session_id}/events` sends
the session (tracks, latest prediction, the last 8 grid steps of each track) whenever it takes a
step, and `gone` when it is released. With API keys on, the page asks for one and sends it as
`?key=` (an EventSource cannot send headers): auth.py takes it there for /view only.
"""

from __future__ import annotations

import asyncio
import importlib.resources
import json
from collections import deque
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from sattn.service.core import Predictor
from sattn_client.convert_json import session_to_json

__all__ = ["PAGE", "viewer"]

PAGE = (importlib.resources.files(__package__ or "sattn.service") / "viewer.html").read_text()
POLL_S = 0.1  # how often an event stream looks at its session
PAST_STEPS = 8  # grid steps of each track's past that the page draws
KEEPALIVE_S = 15.0  # a comment line this often, so that proxies keep the stream open

viewer = APIRouter(prefix="/view", tags=["viewer"], include_in_schema=False)


def _core(request: Request) -> Predictor:
    core: Predictor = request.app.state.predictor
    return core


@viewer.get("")
async def page_list() -> Response:
    return HTMLResponse(PAGE)


@viewer.get("/api/sessions")
async def sessions(request: Request) -> Response:
    """The open sessions: id, tracks, steps, age and idle time (seconds)."""
    core = _core(request)
    now = core.store.clock()
    out = [{"session_id": s.id, "tracks": s.tracks, "steps": s.crowd.steps,
            "age_s": round(now - s.created, 1), "idle_s": round(now - s.last_used, 1)}
           for s in core.store.sessions()]
    return JSONResponse({"sessions": out})


@viewer.get("/{session_id}")
async def page_one(session_id: str) -> Response:
    return HTMLResponse(PAGE)


@viewer.get("/{session_id}/events")
async def events(session_id: str, request: Request) -> Response:
    return StreamingResponse(_events(_core(request), session_id, request),
                             media_type="text/event-stream",
                             headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})


async def _events(core: Predictor, session_id: str, request: Request) -> AsyncIterator[str]:
    past: dict[str, deque[list[float]]] = {}
    seen_steps, seen_t, quiet = -1, None, 0.0
    yield "retry: 1000\n\n"
    while not await request.is_disconnected():
        clock = core.session_clock(session_id)  # (the whole SessionInfo only when it moved)
        if clock is None:
            yield f"event: gone\ndata: {json.dumps({'session_id': session_id})}\n\n"
            return
        if clock != (seen_steps, seen_t):
            info = core.peek_session(session_id)
            assert info is not None  # (found a moment ago, in this same turn of the loop)
            if info.steps != seen_steps:
                here = {t.id for t in info.tracks}
                for t in info.tracks:
                    past.setdefault(t.id, deque(maxlen=PAST_STEPS)).append(list(t.position))
                for gone in set(past) - here:
                    del past[gone]
            seen_steps, seen_t, quiet = info.steps, info.t0, 0.0
            body: dict[str, Any] = session_to_json(info)
            body["past"] = {k: list(v) for k, v in past.items()}
            yield f"event: session\ndata: {json.dumps(body)}\n\n"
        await asyncio.sleep(POLL_S)
        quiet += POLL_S
        if quiet >= KEEPALIVE_S:
            quiet = 0.0
            yield ": keep-alive\n\n"

"""The REST API (FastAPI): thin routes over the core; errors as application/problem+json."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Awaitable, Callable, Coroutine, MutableMapping
from dataclasses import replace
from http import HTTPStatus
from typing import Annotated, Any

import orjson
from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response
from fastapi.routing import APIRoute
from fastapi_offline import FastAPIOffline  # (/docs and /redoc: their scripts from the package)
from sattn.service import rules, schemas
from sattn.service.auth import Keys, RestKeys, load_keys
from sattn.service.core import Cancelled, Predictor
from sattn.service.logs import AccessLog
from sattn.service.predictions import heavy, off_loop
from sattn.service.schemas import (
    CreatedOut,
    FrameIn,
    PredictionOut,
    SessionOut,
    UpdateOut,
    WindowIn,
)
from sattn_client.convert_json import (
    detections_from_json,
    prediction_to_json,
    session_to_json,
    window_from_agents,
)
from sattn_client.errors import InvalidArgument, SattnError
from sattn_client.types import TIMEOUT_HEADER, Frame, Prediction, Window
from starlette.exceptions import HTTPException
from starlette.routing import Match

from sattn.defaults import BODY_TIMEOUT_S

__all__ = ["create_app"]

PROBLEM = "application/problem+json"


def _text(s: str) -> str:
    """s as valid UTF-8 (a lone surrogate from the request becomes its escape)."""
    return s.encode("utf-8", "backslashreplace").decode("utf-8")


def problem(status: int, detail: str, code: str, field: str | None = None,
            headers: dict[str, str] | None = None) -> JSONResponse:
    body = {"type": "about:blank", "title": HTTPStatus(status).phrase, "status": status,
            "detail": _text(detail), "code": code,
            "field": None if field is None else _text(field)}
    return JSONResponse(body, status, headers=headers, media_type=PROBLEM)


def _predictor(request: Request) -> Predictor:
    p: Predictor = request.app.state.predictor
    return p


Core = Annotated[Predictor, Depends(_predictor)]
_ERRORS: dict[int | str, dict[str, Any]] = {
    s: {"description": d, "content": {PROBLEM: {}}} for s, d in (
        (400, "the body is not JSON (malformed, not UTF-8, nested too deeply), or its framing "
              "headers are repeated"),
        (408, "the body did not arrive in time"),
        (401, "API keys are on, and the request brought no known one"),
        (404, "unknown or expired session"), (409, "time going backwards"),
        (415, "a body sent with a content type other than application/json"),
        (413, "body too large"), (422, "invalid input; `field` names it"),
        (429, "too many sessions or tracks"), (503, "overloaded or draining; see Retry-After"),
        (504, f"the {TIMEOUT_HEADER} deadline passed before the model answered; nothing "
              "changed"))}


def _deadline(core: Predictor, request: Request) -> float | None:
    """The request's own deadline (X-Request-Timeout), as event-loop time, or None."""
    return core.deadline(rules.check_timeout(request.headers.get(TIMEOUT_HEADER)))


async def _while_connected(request: Request, work: Awaitable[Any]) -> Any:
    """work's result; cancelled (and None) if the client disconnects first, so that what it
    queued for the model is dropped before it runs."""
    task = asyncio.ensure_future(work)

    async def disconnected() -> None:
        while (await request.receive())["type"] != "http.disconnect":
            pass

    watch = asyncio.ensure_future(disconnected())
    try:
        await asyncio.wait({task, watch}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        watch.cancel()
        if not task.done():
            task.cancel()
            request.app.state.predictor.refused(Cancelled("the client went away"))
    try:
        return await task
    except asyncio.CancelledError:
        if task.cancelled():  # (the client left; our own cancellation goes on up)
            return None
        raise


PARSE_IN_THREAD_BYTES = 16 << 10  # bodies this large are parsed and checked off the event loop
MAX_KEYS = 16  # more keys than any object of the API has


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """A JSON object as a dict; a key given twice, or more keys than any of the API's objects
    has, is refused (another parser might keep the first of two keys where json keeps the last,
    and a flood of unknown keys would otherwise be validated, and each one reported)."""
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise InvalidArgument(f"body: the key {_text(key)[:64]!r} appears twice in one "
                                      "object", "body")
            seen.add(key)
    if len(d) > MAX_KEYS:
        raise InvalidArgument(f"body: an object with {len(d)} keys (the API's objects have at "
                              f"most {MAX_KEYS}; unknown fields are not allowed)", "body")
    return d


def _parse_json(body: bytes) -> Any:
    return json.loads(body, object_pairs_hook=_object)


def _check_counts(parsed: Any, max_agents: int) -> None:
    """A window's agents or a frame's detections past MAX_AGENTS are refused before any of them
    is validated (4096 agents with 8 bad positions each made 65,536 errors, which pydantic
    lists in one call that holds the GIL: the event loop waited 0.3 to 0.5 s), as gRPC does."""
    if isinstance(parsed, dict):
        for what in ("agents", "detections"):
            items = parsed.get(what)
            if isinstance(items, list):
                rules.check_count(what, len(items), max_agents)


class _Parsed(Request):
    """A request whose body ThreadParsedRoute has read and parsed: FastAPI's handler takes both
    from here (a Request subclass that overrides body() and json(), FastAPI's own pattern for
    a custom request class), so that nothing parses it again."""

    def __init__(self, request: Request, body: bytes, parsed: Any) -> None:
        super().__init__(request.scope, request.receive)
        self._read, self._parsed = body, parsed

    async def body(self) -> bytes:
        return self._read

    async def json(self) -> Any:
        return self._parsed


class ThreadParsedRoute(APIRoute):
    """A route that parses its JSON body itself: on the event loop when small, and when large
    (PARSE_IN_THREAD_BYTES) in a worker thread, which also validates it, so that neither the
    parse (json.loads takes about 40 ms per MiB here) nor the error list of a body with
    thousands of wrong fields holds the loop that serves every client (a 10 Hz robot's frames,
    over both wires). A thread holds the GIL while it runs, so one large body still slows the
    loop, but no longer stops it (research/service/probe_stall.py). FastAPI then validates the
    result as usual (_Parsed); a body refused here gets the answer FastAPI gives it (400 for
    one that is not JSON), or 422 for a repeated key."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handle = super().get_route_handler()
        field = self.body_field
        if field is None:  # a route that takes no body: nothing to parse
            return handle

        def checked(body: bytes, max_agents: int) -> Any:
            parsed = _parse_json(body)
            _check_counts(parsed, max_agents)
            _, errors = field.validate(parsed, {}, loc=("body",))
            if errors:
                raise RequestValidationError(errors[:1])
            return parsed

        async def route(request: Request) -> Response:
            try:
                body = await request.body()
            except Exception as e:  # a client gone mid-body: FastAPI's answer for it
                raise HTTPException(400, "There was an error parsing the body") from e
            if not body:  # (FastAPI's answer: the body is required)
                return await handle(request)
            max_agents = request.app.state.predictor.limits.max_agents
            try:
                if len(body) < PARSE_IN_THREAD_BYTES:
                    parsed = _parse_json(body)
                    _check_counts(parsed, max_agents)
                else:
                    parsed = await asyncio.to_thread(checked, body, max_agents)
            except json.JSONDecodeError as e:  # FastAPI's own error for it
                raise RequestValidationError([{
                    "type": "json_invalid", "loc": ("body", e.pos), "msg": "JSON decode error",
                    "input": {}, "ctx": {"error": e.msg}}], body=e.doc) from e
            except (RequestValidationError, SattnError):
                raise
            except Exception as e:  # not UTF-8, nested too deeply, a number too long
                raise HTTPException(400, "There was an error parsing the body") from e
            return await handle(_Parsed(request, body, parsed))

        return route


predict = APIRouter(tags=["predict"], route_class=ThreadParsedRoute)
sessions = APIRouter(prefix="/v1/sessions", tags=["sessions"], route_class=ThreadParsedRoute)
health = APIRouter(tags=["health"])


def _agents_json(p: Prediction) -> bytes:
    """The JSON of a prediction's agents (nearly all of its size): encoded once per session step
    (Predictor.encoded), and put whole into each answer that carries it (orjson.Fragment)."""
    return orjson.dumps(prediction_to_json(p)["agents"])


def _prediction(p: Prediction, agents: bytes) -> dict[str, Any]:
    return {"t0": p.t0, "dt": p.dt, "agents": orjson.Fragment(agents)}


def _json(body: bytes) -> Response:
    return Response(body, media_type="application/json")


@predict.post("/v1/predict", response_model=PredictionOut, responses=_ERRORS)
async def post_predict(body: WindowIn, core: Core, request: Request) -> Response:
    """Predict the next 4.8 s of every pedestrian of one observation window (no session)."""
    p = await _while_connected(request, core.predict(body, "rest", _deadline(core, request),
                                                     _window))
    if p is None:
        return Response(status_code=Cancelled.http_status)
    return _json(orjson.dumps(_prediction(p, await off_loop(heavy(p), _agents_json, p))))


def _window(body: WindowIn) -> Window:
    return window_from_agents([a.model_dump() for a in body.agents], body.samples, body.modes,
                              body.levels)


def _frame(body: FrameIn) -> Frame:
    return Frame(body.t, detections_from_json([d.model_dump() for d in body.detections]),
                 body.samples, body.modes, tuple(body.levels))


@sessions.post("", status_code=201, response_model=CreatedOut, responses=_ERRORS)
async def create_session(core: Core) -> Response:
    """Open a session; frames then go to /v1/sessions/{session_id}/frames."""
    return JSONResponse({"session_id": core.create_session().session_id}, 201)


@sessions.put("/{session_id}", status_code=201, response_model=CreatedOut, responses={
    **_ERRORS, 200: {"description": "the session of that id was open already"}})
async def put_session(session_id: str, core: Core, heals: str | None = None) -> Response:
    """Open a session with the caller's id (1 to 64 of A-Z a-z 0-9 _ -): 201, or 200 when it is
    open already. Behind a proxy that routes on the session id, this is how a session lands on
    the replica that every later call of it reaches (deploy/README.md)."""
    existed = core.session_clock(session_id) is not None
    info = core.create_session(session_id, heals)
    return JSONResponse({"session_id": info.session_id}, 200 if existed else 201)


@sessions.get("/{session_id}", response_model=SessionOut, responses=_ERRORS)
async def get_session(session_id: str, core: Core) -> Response:
    """The session's tracks and latest prediction."""
    info = core.get_session(session_id)
    out = session_to_json(replace(info, prediction=None))
    if info.prediction is not None:
        agents = await core.encoded(session_id, info.prediction, "json", _agents_json)
        out["prediction"] = _prediction(info.prediction, agents)
    return _json(orjson.dumps(out))


@sessions.delete("/{session_id}", status_code=204, responses=_ERRORS)
async def delete_session(session_id: str, core: Core) -> Response:
    core.delete_session(session_id)
    return Response(status_code=204)


@sessions.post("/{session_id}/frames", response_model=UpdateOut, responses=_ERRORS)
async def post_frame(session_id: str, body: FrameIn, core: Core, request: Request) -> Response:
    """One frame of detections; the latest prediction (a new one every completed 0.4 s step)."""
    u = await _while_connected(request, core.push(session_id, body, "rest",
                                                  _deadline(core, request), _frame))
    if u is None:
        return Response(status_code=Cancelled.http_status)
    agents = await core.encoded(u.session_id, u.prediction, "json", _agents_json)
    return _json(orjson.dumps({"session_id": u.session_id, "t": u.t, "steps": u.steps,
                               **_prediction(u.prediction, agents)}))


@health.get("/livez")
async def livez() -> dict[str, str]:
    return {"status": "ok"}


@health.get("/readyz", responses={503: {"description": "not ready or draining"}})
async def readyz(core: Core) -> Response:
    if core.ready:
        return JSONResponse({"status": "ready"})
    return JSONResponse({"status": "draining" if core.started else "starting"}, 503)


# HEAD too, for load balancers whose health checks send it (the status without the body; not
# in the schema, where it would be a second operation of the same name)
health.add_api_route("/livez", livez, methods=["HEAD"], include_in_schema=False)
health.add_api_route("/readyz", readyz, methods=["HEAD"], include_in_schema=False)


@health.get("/metrics", response_class=PlainTextResponse, responses={200: {
    "description": "Prometheus text exposition format", "content": {"text/plain": {}}}})
async def metrics(core: Core) -> Response:
    return Response(core.metrics.render(), media_type="text/plain; version=0.0.4")


async def _refused(request: Request, err: Exception) -> Response:
    """The one mapping of an error to its problem+json answer: the core's (and the rules'),
    the body's shape (in the user's words), Starlette's own (unknown route, wrong method, an
    unreadable body: not counted) and any other failure (INTERNAL)."""
    if isinstance(err, HTTPException):
        return _http_problem(request, err)
    status = None
    if isinstance(err, RequestValidationError):
        status, err = schemas.shape_error(err.errors())
    e = request.app.state.predictor.refused(err)
    retry = e.retry_after_s if e.retry_after_s is not None else (
        1.0 if e.http_status == 503 else None)
    headers = {"Retry-After": str(math.ceil(retry))} if retry is not None else None
    return problem(status or e.http_status, e.message, e.code, e.field, headers)


def _http_problem(request: Request, err: HTTPException) -> Response:
    code = {400: "INVALID_ARGUMENT", 404: "NOT_FOUND", 405: "UNIMPLEMENTED"}.get(
        err.status_code, "INVALID_ARGUMENT")
    detail = {404: f"no route {request.url.path!r}",
              405: f"{request.method} is not allowed on {request.url.path!r}",
              400: "body: could not be read as JSON (not UTF-8, nested too deeply, or a number "
                   "with too many digits)",
              }.get(err.status_code, str(err.detail))
    field = "body" if err.status_code == 400 else None
    headers = dict(err.headers or {})
    if err.status_code == 405:  # every method of the path (Starlette names its first route's)
        headers["Allow"] = ", ".join(sorted(
            m for router in (predict, sessions, health) for r in router.routes
            if isinstance(r, APIRoute) and r.matches(request.scope)[0] != Match.NONE
            for m in r.methods or ()))
    return problem(err.status_code, detail, code, field, headers or None)


def _is_json(content_type: bytes) -> bool:
    kind = content_type.split(b";")[0].strip().lower()
    return kind == b"application/json" or (kind.startswith(b"application/")
                                           and kind.endswith(b"+json"))


_UNREAD = {"Connection": "close"}  # an answer before the body was read (all of it): not read


class BodyLimit:
    """ASGI middleware: the whole body read here, within BODY_TIMEOUT_S and max_bytes (408 or
    413 as soon as either is passed, counted as the bytes arrive: a declared length is not
    trusted, since h11 frames a chunked body by its chunks whatever Content-Length says); 415
    for a body that is not JSON; 400 for a request that repeats Content-Type or Content-Length,
    or gives both a length and chunks (RFC 9112 6.3: its framing is ambiguous)."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        names = [name for name, _ in scope["headers"]]
        if (names.count(b"content-type") > 1 or names.count(b"content-length") > 1
                or (b"content-length" in names and b"transfer-encoding" in names)):
            r = problem(400, "headers: Content-Type or Content-Length repeated, or both "
                        "Content-Length and Transfer-Encoding", "INVALID_ARGUMENT", "headers",
                        headers=_UNREAD)
            return await r(scope, receive, send)
        headers = dict(scope["headers"])
        length = headers.get(b"content-length")
        if (length not in (None, b"0") or b"transfer-encoding" in headers) and not _is_json(
                headers.get(b"content-type", b"")):
            r = problem(415, "body: must be JSON, sent with Content-Type: application/json",
                        "INVALID_ARGUMENT", "body", headers=_UNREAD)
            return await r(scope, receive, send)
        if length is not None and int(length) > self.max_bytes:
            return await self._reject(scope, receive, send)
        chunks, size, more = [], 0, True
        try:
            async with asyncio.timeout(BODY_TIMEOUT_S):
                while more:
                    msg = await receive()
                    if msg["type"] != "http.request":  # (the client is gone)
                        return await self.app(scope, receive, send)
                    chunks.append(msg.get("body", b""))
                    size += len(chunks[-1])
                    more = msg.get("more_body", False)
                    if size > self.max_bytes:
                        return await self._reject(scope, receive, send)
        except TimeoutError:
            r = problem(408, f"body: not received within {BODY_TIMEOUT_S:g} s", "DEADLINE_EXCEEDED",
                        "body", headers=_UNREAD)
            return await r(scope, receive, send)
        body, done = b"".join(chunks), False

        async def replay() -> MutableMapping[str, Any]:
            nonlocal done
            if done:
                return await receive()
            done = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    async def _reject(self, scope: Any, receive: Any, send: Any) -> None:
        r = problem(413, f"body: over the limit of {self.max_bytes} bytes", "RESOURCE_EXHAUSTED",
                    "body", headers=_UNREAD)
        await r(scope, receive, send)


REPLICA_HEADER = "X-Sattn-Replica"


class NameReplica:
    """ASGI middleware: every HTTP answer names the replica that gave it."""

    def __init__(self, app: Any, name: str) -> None:
        self.app, self.header = app, (REPLICA_HEADER.lower().encode(), name.encode())

    async def __call__(self, scope: MutableMapping[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)

        async def named(message: MutableMapping[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), self.header]
            await send(message)

        await self.app(scope, receive, named)


def create_app(core: Predictor, keys: Keys | None = None) -> FastAPI:
    """The REST app over core; keys are the API keys it accepts (by default read from core's
    settings; the server passes the set its gRPC side holds, so that both read them once)."""
    app = FastAPIOffline(title="sattn", version="0.1.0", description=(
        "Social Attention trajectory prediction for robots in crowds. Metres in the client's "
        "ground-plane frame, seconds; 12 predicted steps 0.4 s apart."),
        redirect_slashes=False)  # (a path with a slash added is unknown: 404, not a redirect
    # built from the client's own Host header)
    app.state.predictor = core
    app.openapi = lambda: app.openapi_schema or schemas.stating(  # type: ignore[method-assign]
        core.limits, FastAPI.openapi(app))
    for r in (predict, sessions, health):
        app.include_router(r)
    if core.settings.viewer:
        from sattn.service.viewer import viewer

        app.include_router(viewer)
    for error in (SattnError, RequestValidationError, HTTPException, Exception):
        app.add_exception_handler(error, _refused)
    app.add_middleware(BodyLimit, max_bytes=core.settings.max_body_bytes)
    if keys is None:
        keys = Keys(load_keys(core.settings), core.settings.auth_health)
    app.add_middleware(RestKeys, keys=keys, problem=problem)
    app.add_middleware(NameReplica, name=core.settings.replica)
    app.add_middleware(AccessLog)
    return app


"""Fuzz tests that keep the server honest, and regression tests for hostile inputs.

1. The REST API from the real server's /openapi.json (schemathesis): no 5xx, documented status
   codes, content types and response schemas, for every operation; session routes get a
   session that exists (fresh, or with one frame) for two thirds of the cases.
2. gRPC (hypothesis): random and boundary messages for every method of sattn.v1.Predictor, and
   bytes that are not a valid message; no INTERNAL or UNKNOWN, no call without an answer.
3. Hostile inputs reported against the server, one test each.

A request may never end (a handler spinning on the event loop): every call has a timeout; a
server whose loop is found blocked gets an exception raised in its thread to end that handler
(`unblock`), so that the failure is reported and the rest of the suite runs on working servers.
The fuzzers do not shrink (a shrink over hanging inputs takes minutes) and stop at the first
failure; their generation is derandomized, so CI is reproducible.
"""

from __future__ import annotations

import asyncio
import ctypes
import json
import logging
import math
import re
import time
from collections.abc import Callable, Iterator
from typing import Any, NoReturn

import grpc
import httpx
import pytest
import requests
import schemathesis
from google.protobuf import text_format
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from sattn_client.proto import predictor_pb2 as pb
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    RejectedPositiveData,
    content_type_conformance,
    positive_data_acceptance,
    response_schema_conformance,
    status_code_conformance,
)

from .conftest import Running
from .conftest import settings as server_settings

TIMEOUT_S = 5.0  # one normal-size request, REST or gRPC: longer is a hang
CROWD_S = 0.1  # more per pedestrian beyond 8 (a model run for 128 takes seconds on a CPU)
QUICK_S = 1.0  # /livez and a small Predict on a healthy server

GOOD_WINDOW = {"agents": [{"id": "p1", "positions": [[0.0, 0.0], [0.4, 0.0]]}]}
GOOD_PREDICT = pb.PredictRequest(agents=[pb.AgentWindow(id="p1", positions=[
    pb.Observation(x=0.0, y=0.0), pb.Observation(x=0.4, y=0.0)])])

FUZZ = settings(
    max_examples=60, deadline=None, derandomize=True, database=None, print_blob=False,
    phases=[Phase.explicit, Phase.generate], report_multiple_bugs=False,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                           HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture])


# --- servers that may hang -----------------------------------------------------------------


class ServerHung(Exception):
    """Raised inside a server's event-loop thread, to end a handler that never returns."""


def start_server(engine: Any, **kw: Any) -> Running:
    return Running(server_settings(grace_s=1.0, log_level="critical", **kw), engine)


@pytest.fixture(scope="module", autouse=True)
def quiet_servers() -> Iterator[None]:
    """No tracebacks logged by the servers' threads: CPython 3.11's ast module is not
    thread-safe, and the traceback module parses source lines for its carets, so a server
    logging a traceback while pytest formats a failure can fail with "SystemError: AST
    constructor recursion depth mismatch". The answers carry the errors anyway."""
    loggers = [logging.getLogger(n) for n in ("uvicorn", "uvicorn.error", "grpc", "asyncio")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    yield
    for lg, level in zip(loggers, levels, strict=True):
        lg.setLevel(level)


@pytest.fixture(scope="module")
def api(engine: Any) -> Iterator[Running]:
    """One server for the regression tests that cannot hang."""
    r = start_server(engine)
    yield r
    stop_server(r)


def loop_blocked(r: Running, within: float = QUICK_S) -> bool:
    """Whether the server's event loop fails to run a no-op within `within` seconds."""
    fut = asyncio.run_coroutine_threadsafe(asyncio.sleep(0), r.loop)
    try:
        fut.result(within)
        return False
    except TimeoutError:
        fut.cancel()
        return True


def unblock(r: Running) -> bool:
    """End whatever holds the server's event loop; whether it was held."""
    held = False
    for _ in range(5):
        if not loop_blocked(r):
            return held
        held = True
        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(r.thread.ident),
                                                   ctypes.py_object(ServerHung))
    return held


def stop_server(r: Running) -> None:
    """Stop within seconds, even after a hang (a server that will not stop is left behind)."""
    unblock(r)
    r.http.close()
    r.channel.close()
    try:
        r.run(r.service.stop(), timeout=15)
    except TimeoutError:
        return  # its thread is a daemon
    r.loop.call_soon_threadsafe(r.loop.stop)
    r.thread.join(5)


def hang(r: Running, what: str, elapsed: float) -> NoReturn:
    """Fail for a request without an answer, after freeing the server for what follows."""
    held = unblock(r)
    pytest.fail(f"{what}: no answer after {elapsed:.1f} s; " + (
        "it held the server's event loop (nothing else was answered meanwhile)" if held else
        "the server answers other requests, but this one never ends"), pytrace=False)


@pytest.fixture
def lone_server(engine: Any) -> Iterator[Callable[..., Running]]:
    """make_server for inputs that may hang a server: bounded shutdown."""
    started: list[Running] = []

    def make(**kw: Any) -> Running:
        started.append(start_server(engine, **kw))
        return started[-1]

    yield make
    for r in started:
        stop_server(r)


def call(r: Running, method: str, path: str, timeout: float = TIMEOUT_S,
         **kw: Any) -> httpx.Response:
    """One HTTP request that must be answered within `timeout` seconds, on a connection of its
    own (after a 500, uvicorn closes the connection, and a request racing that close on the
    same keep-alive connection would fail with a reset of no concern to it)."""
    kw["headers"] = {"connection": "close", **kw.get("headers", {})}
    start = time.monotonic()
    try:
        return r.http.request(method, path, timeout=timeout, **kw)
    except httpx.TimeoutException:
        body = kw.get("content", kw.get("json", ""))
        hang(r, f"{method} {path} {shorten(body)}", time.monotonic() - start)


def post_json(r: Running, path: str, body: bytes | str | dict[str, Any],
              content_type: str = "application/json") -> httpx.Response:
    """POST a body as given: a dict as JSON, text or bytes as they are."""
    raw = json.dumps(body).encode() if isinstance(body, dict) else body
    return call(r, "POST", path, content=raw, headers={"content-type": content_type})


def shorten(x: Any, n: int = 300) -> str:
    s = repr(x)
    return s if len(s) <= n else s[:n] + f"... ({len(s)} characters)"


def assert_still_healthy(r: Running) -> None:
    """/livez and a normal Predict, each answered quickly."""
    start = time.monotonic()
    assert call(r, "GET", "/livez", timeout=QUICK_S).status_code == 200
    try:
        answer = r.grpc.Predict(GOOD_PREDICT, timeout=QUICK_S)
    except grpc.RpcError as err:
        if err.code() == grpc.StatusCode.DEADLINE_EXCEEDED:
            hang(r, "a normal Predict after the fuzz", time.monotonic() - start)
        raise AssertionError(f"a normal Predict after the fuzz: {err.code().name}: "
                             f"{err.details()}") from None
    assert [a.id for a in answer.agents] == ["p1"]
    assert call(r, "POST", "/v1/predict", json=GOOD_WINDOW, timeout=QUICK_S).status_code == 200


# --- 1. the REST API from its OpenAPI document (schemathesis) -------------------------------

OPERATIONS = [
    ("POST", "/v1/predict"), ("POST", "/v1/sessions"), ("PUT", "/v1/sessions/{session_id}"),
    ("GET", "/v1/sessions/{session_id}"),
    ("DELETE", "/v1/sessions/{session_id}"), ("POST", "/v1/sessions/{session_id}/frames"),
    ("GET", "/livez"), ("GET", "/readyz"), ("GET", "/metrics"),
]
BODIES = {"/v1/predict", "/v1/sessions/{session_id}/frames"}


def accepts_what_the_schema_allows(ctx: Any, response: Any, case: schemathesis.Case) -> None:
    """schemathesis' positive_data_acceptance: a request the schema allows is not refused (the
    schema states every limit the server enforces: its MAX_AGENTS, SAMPLES_MAX, the model's
    modes, a position at the present), but for the one rule JSON Schema cannot state: an id
    unique within its list."""
    try:
        positive_data_acceptance(ctx, response, case)
    except RejectedPositiveData:
        if "duplicate id" not in response.json().get("detail", ""):
            raise


CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_schema_conformance, accepts_what_the_schema_allows]


@pytest.fixture
def fuzz_server(engine: Any) -> Iterator[Running]:
    """A server of one fuzz test's own (a hang found in one does not spoil the next)."""
    r = start_server(engine, max_sessions=100_000)
    yield r
    stop_server(r)


def served_schema(r: Running) -> Any:
    return schemathesis.openapi.from_url(f"{r.url}/openapi.json", config=schemathesis.Config())


def test_the_rest_fuzz_covers_every_operation(fuzz_server):
    operations = [result.ok() for result in served_schema(fuzz_server).get_all_operations()]
    assert {(op.method.upper(), op.path) for op in operations} == set(OPERATIONS)


def session_for(r: Running, kind: str) -> str:
    """A session that exists: 'fresh', or 'primed' with one frame at t = 0."""
    sid = call(r, "POST", "/v1/sessions").json()["session_id"]
    if kind == "primed":
        frame = {"t": 0.0, "detections": [{"id": "a", "x": 0.0, "y": 0.0}]}
        assert call(r, "POST", f"/v1/sessions/{sid}/frames", json=frame).status_code == 200
    return sid


FUZZ_CASES = [  # negative cases only where there is a body to break (a path is always a string)
    pytest.param(m, p, mode, id=f"{m} {p} {mode.value}") for m, p in OPERATIONS
    for mode in GenerationMode if mode == GenerationMode.POSITIVE or p in BODIES]


@pytest.mark.parametrize(("method", "path", "mode"), FUZZ_CASES)
def test_openapi_fuzz(fuzz_server, method, path, mode):
    """Schema-driven cases for one operation: no 5xx, only documented answers."""
    operation = served_schema(fuzz_server)[path][method]
    session_kinds = st.sampled_from(["as generated", "fresh", "primed"])

    @FUZZ
    @given(case=operation.as_strategy(mode), session=session_kinds)
    def fuzz(case: schemathesis.Case, session: str) -> None:
        if "session_id" in (case.path_parameters or {}) and session != "as generated":
            case.path_parameters["session_id"] = session_for(fuzz_server, session)
        start = time.monotonic()
        try:
            case.call_and_validate(checks=CHECKS, timeout=TIMEOUT_S)
        except requests.exceptions.Timeout:
            hang(fuzz_server, f"{method} {case.formatted_path} body={shorten(case.body)}",
                 time.monotonic() - start)

    fuzz()
    assert_still_healthy(fuzz_server)


# --- 2. gRPC (hypothesis) ------------------------------------------------------------------
#
# Messages are valid but for hostile values of one or two kinds (ids, floats, counts, ...): each
# message draws which kinds are hostile and how often, so that many cases get past the first
# check to the model and the session, and each kind of hostile value is met there alone.

NAN, INF = float("nan"), float("inf")


def mostly(normal: st.SearchStrategy[Any], hostile: st.SearchStrategy[Any],
           ) -> st.SearchStrategy[Any]:
    """`normal`, and one time in six `hostile`."""
    return st.integers(0, 5).flatmap(lambda k: hostile if k == 0 else normal)


KINDS = ["id", "huge", "non-finite", "float", "count", "samples", "t", "missing"]


class Hostile:
    """Draws of a composite strategy: of a hostile kind, `heat` percent of them hostile."""

    def __init__(self, draw: Any) -> None:
        self.draw = draw
        self.kinds = draw(st.sets(st.sampled_from(KINDS), max_size=2))
        self.heat = draw(st.sampled_from([10, 30, 100]))

    def hot(self, kind: str) -> bool:
        return kind in self.kinds and self.draw(st.integers(0, 99)) < self.heat

    def __call__(self, kind: str, normal: st.SearchStrategy[Any],
                 hostile: st.SearchStrategy[Any]) -> Any:
        return self.draw(hostile if self.hot(kind) else normal)

    def coordinate(self) -> float:
        """Metres: normal, or huge, non-finite or any float, by the kinds that are hostile."""
        for kind, hostile in (("huge", huge), ("non-finite", non_finite), ("float", any_float)):
            if self.hot(kind):
                x: float = self.draw(hostile)
                return x
        return self.draw(coords)


coords = st.floats(-50, 50)
huge = st.one_of(st.sampled_from([1e9, 1e22, 3.5e38, -2.6e76, 1e300, 1e308, -1e308,
                                  1.7976931348623157e308]),
                 st.floats(1e6, 1.7976931348623157e308), st.floats(-1.7976931348623157e308, -1e6))
non_finite = st.sampled_from([NAN, INF, -INF])
any_float = st.one_of(st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308]),
                      st.floats())

hostile_times = st.one_of(st.sampled_from([
    0.0, -1.0, 1e9, 1e16, 1e22, 1e300, 1e308, -1e300, -1e308, 5e-324, NAN, INF, -INF]),
    st.floats())
# st.text never draws a lone surrogate (protobuf could not encode one anyway); 20,000
# characters: over gRPC's hard limit on metadata (16 KiB), where an error message that repeats
# the id cannot reach the client (between 8 and 16 KiB it fails at random)
hostile_ids = st.one_of(st.sampled_from(["", " ", "\x00", "p0", "x" * 20_000]),
                        st.text(max_size=12), st.text(min_size=200, max_size=400))
hostile_samples = st.one_of(st.sampled_from([20, 21, 2**31 - 1, 2**32 - 1]),
                            st.integers(0, 2**32 - 1))
many = st.sampled_from([100, 128, 129, 200])  # agents or detections: around MAX_AGENTS = 128


@st.composite
def predict_requests(draw: Any) -> pb.PredictRequest:
    pick = Hostile(draw)

    def agent(i: int) -> pb.AgentWindow:
        n = pick("count", st.integers(1, 8), st.sampled_from([0, 9, 10]))
        return pb.AgentWindow(id=pick("id", st.just(f"p{i}"), hostile_ids), positions=[
            pb.Observation(x=pick.coordinate(), y=pick.coordinate(),
                           missing=pick("missing", st.just(False), st.booleans()))
            for _ in range(n)])

    n = pick("count", st.integers(1, 4), st.one_of(st.just(0), many))
    if n > 4:  # many: copies of one agent, renamed apart
        one = agent(0)
        agents = [pb.AgentWindow(id=f"p{i}", positions=one.positions) for i in range(n)]
    else:
        agents = [agent(i) for i in range(n)]
    return pb.PredictRequest(agents=agents,
                             samples=pick("samples", st.integers(0, 3), hostile_samples))


@st.composite
def frames(draw: Any, after: float = 0.0) -> pb.Frame:
    """A frame, mostly a little after `after` seconds."""
    pick = Hostile(draw)

    def detection(i: int) -> pb.Detection:
        return pb.Detection(id=pick("id", st.just(f"d{i}"), hostile_ids),
                            x=pick.coordinate(), y=pick.coordinate())

    n = pick("count", st.integers(0, 4), many)
    if n > 4:
        one = detection(0)
        dets = [pb.Detection(id=f"d{i}", x=one.x, y=one.y) for i in range(n)]
    else:
        dets = [detection(i) for i in range(n)]
    t = pick("t", st.floats(0.01, 2.0).map(lambda dt: after + dt), hostile_times)
    return pb.Frame(t=t, detections=dets,
                    samples=pick("samples", st.integers(0, 3), hostile_samples))


session_kinds = mostly(st.sampled_from(["fresh", "primed"]),
                       st.one_of(st.just("deleted"), hostile_ids))

S = grpc.StatusCode
# Per method, the statuses the proto documents (INVALID_ARGUMENT for any malformed request;
# RESOURCE_EXHAUSTED also for a message over MAX_BODY_BYTES)
ALLOWED = {
    "Predict": {S.OK, S.INVALID_ARGUMENT, S.RESOURCE_EXHAUSTED},
    "CreateSession": {S.OK, S.INVALID_ARGUMENT, S.RESOURCE_EXHAUSTED},
    "GetSession": {S.OK, S.INVALID_ARGUMENT, S.NOT_FOUND},
    "DeleteSession": {S.OK, S.INVALID_ARGUMENT, S.NOT_FOUND},
    "PushFrame": {S.OK, S.INVALID_ARGUMENT, S.NOT_FOUND, S.FAILED_PRECONDITION,
                  S.RESOURCE_EXHAUSTED},
    "StreamFrames": {S.OK, S.INVALID_ARGUMENT, S.RESOURCE_EXHAUSTED},
}
ERROR_CODES = {"INVALID_ARGUMENT", "NOT_FOUND", "FAILED_PRECONDITION", "RESOURCE_EXHAUSTED"}


def refused(method: str, what: str, err: grpc.RpcError) -> None:
    """Fail for a status the method does not document, or an error the client never got to
    read (its details over gRPC's metadata limit: the transport's RESOURCE_EXHAUSTED)."""
    code, details = err.code(), err.details() or ""
    if code not in ALLOWED[method] or "metadata size exceeds" in details:
        pytest.fail(f"{method}: {what}\n-> {code.name}: {shorten(details)}", pytrace=False)


def brief(x: Any) -> str:
    """A message (or a list of them) on one line, long strings cut short."""
    if isinstance(x, list):
        return "[" + ", ".join(brief(m) for m in x) + "]"
    if not hasattr(x, "DESCRIPTOR"):
        return shorten(x)
    m = type(x)()
    m.CopyFrom(x)
    for sub in [m, *(a for f in ("agents", "detections") if hasattr(m, f) for a in getattr(m, f))]:
        for f in ("id", "session_id"):
            v = getattr(sub, f, "")
            if len(v) > 40:
                setattr(sub, f, f"<{len(v)} characters: {v[:12]!r}...>")
    return f"{type(x).__name__}({text_format.MessageToString(m, as_one_line=True)})"


def deadline(request: Any) -> float:
    """Seconds a request may take: TIMEOUT_S, and CROWD_S for each pedestrian beyond 8."""
    n = max(len(getattr(request, "agents", ())), len(getattr(request, "detections", ())))
    return TIMEOUT_S + CROWD_S * max(n - 8, 0)


def rpc(r: Running, method: str, request: Any, raw: bool = False) -> Any:
    """Call one unary method; its answer (None for a documented error). Fails on a hang, on
    any other status, and on a non-finite number in an answer."""
    fn = (r.channel.unary_unary(f"/sattn.v1.Predictor/{method}") if raw
          else getattr(r.grpc, method))
    start = time.monotonic()
    try:
        answer = fn(request, timeout=deadline(request))
    except grpc.RpcError as err:
        code = err.code()
        if code == grpc.StatusCode.DEADLINE_EXCEEDED:
            hang(r, f"{method}: {brief(request)}", time.monotonic() - start)
        refused(method, brief(request), err)
        return None
    if not raw:
        bad = [(where, v) for where, v in doubles(answer) if not math.isfinite(v)]
        if bad:
            pytest.fail(f"{method}: {brief(request)}\n-> OK with {shorten(bad)}", pytrace=False)
    return answer


def doubles(m: Any, where: str = "") -> Iterator[tuple[str, float]]:
    """Every float of a message, with its path."""
    for fd, value in m.ListFields():
        name = f"{where}.{fd.name}" if where else fd.name
        if fd.message_type is not None and fd.message_type.GetOptions().map_entry:
            yield from ((f"{name}[{k!r}]", v) for k, v in value.items() if isinstance(v, float))
        elif fd.message_type is not None:
            for i, item in enumerate(value if fd.is_repeated else [value]):
                yield from doubles(item, f"{name}[{i}]" if fd.is_repeated else name)
        elif fd.type == fd.TYPE_DOUBLE:
            for i, v in enumerate(value if fd.is_repeated else [value]):
                yield (f"{name}[{i}]" if fd.is_repeated else name), v


def grpc_session(r: Running, kind: str) -> str:
    """A session id: of a 'fresh' session, one 'primed' with a frame at t = 0, one 'deleted',
    or (any other kind) the kind itself."""
    if kind not in ("fresh", "primed", "deleted"):
        return kind
    sid: str = rpc(r, "CreateSession", pb.CreateSessionRequest()).session_id
    if kind == "primed":
        rpc(r, "PushFrame", pb.Frame(session_id=sid, t=0.0, detections=[pb.Detection(id="d0")]))
    if kind == "deleted":
        rpc(r, "DeleteSession", pb.DeleteSessionRequest(session_id=sid))
    return sid


def test_grpc_fuzz_predict(fuzz_server):
    @FUZZ
    @given(request=predict_requests())
    def fuzz(request: pb.PredictRequest) -> None:
        answer = rpc(fuzz_server, "Predict", request)
        if answer is not None:
            assert [a.id for a in answer.agents] == [a.id for a in request.agents]

    fuzz()
    assert_still_healthy(fuzz_server)


def varint(n: int) -> bytes:
    out = b""
    while True:
        out += bytes([n & 0x7F | (0x80 if n > 0x7F else 0)])
        n >>= 7
        if not n:
            return out


def field(n: int, payload: bytes) -> bytes:
    """The encoding of a length-delimited field n (a string, bytes or a message)."""
    return varint(n << 3 | 2) + varint(len(payload)) + payload


# CreateSessionRequest: an optional proposed session_id (field 1), and unknown fields beside it
unknown_fields = st.lists(st.tuples(st.integers(2, 2**29 - 1), st.binary(max_size=16)),
                          max_size=3).map(lambda fs: b"".join(field(n, v) for n, v in fs))
proposed_ids = st.one_of(st.none(), st.binary(max_size=70),
                         st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True).map(str.encode))


def test_grpc_fuzz_create_session(fuzz_server):
    @FUZZ
    @given(extra=unknown_fields, proposed=proposed_ids)
    def fuzz(extra: bytes, proposed: bytes | None) -> None:
        request = (b"" if proposed is None else field(1, proposed)) + extra
        raw = rpc(fuzz_server, "CreateSession", request, raw=True)
        valid = not proposed or re.fullmatch(rb"[A-Za-z0-9_-]{1,64}", proposed) is not None
        assert (raw is not None) == valid, "a valid id (or none) creates; any other is refused"
        if raw is None:
            return
        sid = pb.Session.FromString(raw)
        info = rpc(fuzz_server, "GetSession", pb.GetSessionRequest(session_id=sid.session_id))
        assert info.steps == 0 and not info.tracks
        rpc(fuzz_server, "DeleteSession", pb.DeleteSessionRequest(session_id=sid.session_id))

    fuzz()
    assert_still_healthy(fuzz_server)


def test_grpc_fuzz_get_session(fuzz_server):
    @FUZZ
    @given(kind=session_kinds)
    def fuzz(kind: str) -> None:
        sid = grpc_session(fuzz_server, kind)
        answer = rpc(fuzz_server, "GetSession", pb.GetSessionRequest(session_id=sid))
        if answer is not None:
            assert answer.session_id == sid

    fuzz()
    assert_still_healthy(fuzz_server)


def test_grpc_fuzz_delete_session(fuzz_server):
    @FUZZ
    @given(kind=session_kinds)
    def fuzz(kind: str) -> None:
        sid = grpc_session(fuzz_server, kind)
        rpc(fuzz_server, "DeleteSession", pb.DeleteSessionRequest(session_id=sid))
        assert rpc(fuzz_server, "GetSession", pb.GetSessionRequest(session_id=sid)) is None

    fuzz()
    assert_still_healthy(fuzz_server)


def test_grpc_fuzz_push_frame(fuzz_server):
    @FUZZ
    @given(kind=session_kinds, frame=frames())
    def fuzz(kind: str, frame: pb.Frame) -> None:
        frame.session_id = grpc_session(fuzz_server, kind)
        answer = rpc(fuzz_server, "PushFrame", frame)
        if answer is not None:
            assert answer.session_id == frame.session_id and answer.t == frame.t

    fuzz()
    assert_still_healthy(fuzz_server)


@st.composite
def streams(draw: Any) -> tuple[str, list[pb.Frame]]:
    """The first frame's session ('' opens one) and 1 to 5 frames, each of the stream's
    session ('') or, now and then, of another id."""
    first = draw(mostly(st.just(""), session_kinds))
    out, t = [], 0.0
    for k in range(draw(st.integers(1, 5))):
        f = draw(frames(after=t))
        t = f.t if math.isfinite(f.t) else t
        if k > 0:
            f.session_id = draw(mostly(st.just(""), hostile_ids))
        out.append(f)
    return first, out


def test_grpc_fuzz_stream_frames(fuzz_server):
    r = fuzz_server

    @FUZZ
    @given(stream=streams())
    def fuzz(stream: tuple[str, list[pb.Frame]]) -> None:
        first, frames = stream
        frames[0].session_id = grpc_session(r, first) if first else ""
        start = time.monotonic()
        try:
            updates = list(r.grpc.StreamFrames(iter(frames),
                                               timeout=sum(deadline(f) for f in frames)))
        except grpc.RpcError as err:
            if err.code() == grpc.StatusCode.DEADLINE_EXCEEDED:
                hang(r, f"StreamFrames: {brief(frames)}", time.monotonic() - start)
            refused("StreamFrames", brief(frames), err)
            return
        assert len(updates) == len(frames), "one update per frame"
        for f, u in zip(frames, updates, strict=True):
            if u.HasField("error") and u.error.code not in ERROR_CODES:
                pytest.fail(f"StreamFrames: {brief(frames)}\n-> for {brief(f)}: {brief(u.error)}",
                            pytrace=False)
            # (an error's update echoes the refused frame's t, whatever it was)
            bad = [(w, v) for w, v in doubles(u.prediction if u.HasField("error") else u)
                   if not math.isfinite(v)]
            if bad:
                pytest.fail(f"StreamFrames: {brief(frames)}\n-> for {brief(f)}: {shorten(bad)}",
                            pytrace=False)

    fuzz()
    assert_still_healthy(r)


def not_utf8(b: bytes) -> bool:
    try:
        b.decode("utf-8")
        return False
    except UnicodeDecodeError:
        return True


bad_utf8 = st.one_of(  # a stray byte, an overlong form, a surrogate's bytes, beyond U+10FFFF
    st.sampled_from([b"\xff", b"p\x80", b"\xc0\xaf", b"\xed\xa0\x80", b"\xf4\x90\x80\x80"]),
    st.binary(min_size=1, max_size=8).filter(not_utf8))

# Per method: a message with a string field of invalid UTF-8 somewhere, and a valid message
WITH_BAD_UTF8: dict[str, Callable[[bytes], bytes]] = {
    "Predict": lambda s: field(1, field(1, s)),  # agents[0].id
    "CreateSession": lambda s: field(1, s),  # an unknown field, not a string: must be OK
    "GetSession": lambda s: field(1, s),  # session_id
    "DeleteSession": lambda s: field(1, s),  # session_id
    "PushFrame": lambda s: field(3, field(1, s)),  # detections[0].id
    "StreamFrames": lambda s: field(3, field(1, s)),  # detections[0].id
}
VALID: dict[str, bytes] = {
    "Predict": GOOD_PREDICT.SerializeToString(),
    "CreateSession": b"",
    "GetSession": pb.GetSessionRequest(session_id="nope").SerializeToString(),
    "DeleteSession": pb.DeleteSessionRequest(session_id="nope").SerializeToString(),
    "PushFrame": pb.Frame(session_id="nope", t=1.0, detections=[
        pb.Detection(id="a", x=1.0, y=2.0)]).SerializeToString(),
    "StreamFrames": pb.Frame(t=1.0, detections=[pb.Detection(id="a")]).SerializeToString(),
}


def raw_messages(method: str) -> st.SearchStrategy[bytes]:
    """Bytes that are not a valid message, or barely are."""
    valid = VALID[method]
    at = st.integers(0, max(len(valid) - 1, 0))
    cut = at.map(lambda n: valid[:n])
    flipped = st.tuples(at, st.integers(1, 255)).map(
        lambda x: valid[:x[0]] + bytes([valid[x[0]] ^ x[1]]) + valid[x[0] + 1:] if valid else b"")
    return st.one_of(bad_utf8.map(WITH_BAD_UTF8[method]), st.binary(max_size=64), cut, flipped,
                     st.sampled_from([b"\x0a\xff\xff\xff\xff\x0f", b"\x08", b"\xff" * 11,
                                      b"\x0a\x05ab"]))


@pytest.mark.parametrize("method", list(VALID))
def test_grpc_fuzz_undecodable_messages(fuzz_server, method):
    """Raw bytes through a generic channel: INVALID_ARGUMENT (or an answer, for bytes that
    happen to be a valid message), never UNKNOWN or INTERNAL."""
    r = fuzz_server

    @FUZZ
    @given(data=raw_messages(method))
    def fuzz(data: bytes) -> None:
        if method != "StreamFrames":
            rpc(r, method, data, raw=True)
            return
        send = r.channel.stream_stream("/sattn.v1.Predictor/StreamFrames")
        start = time.monotonic()
        try:
            list(send(iter([VALID[method], data]), timeout=TIMEOUT_S))
        except grpc.RpcError as err:
            if err.code() == grpc.StatusCode.DEADLINE_EXCEEDED:
                hang(r, f"StreamFrames: [a good frame, {data!r}]", time.monotonic() - start)
            refused("StreamFrames", f"[a good frame, {data!r}]", err)

    fuzz()
    assert_still_healthy(r)


# --- 3. hostile inputs reported against the server -----------------------------------------


def problem(r: httpx.Response, status: int, field: str | None = None) -> dict[str, Any]:
    """An application/problem+json answer of `status`, naming `field` if given."""
    assert r.status_code == status, f"{r.status_code} {r.headers.get('content-type')}: {r.text}"
    assert r.headers["content-type"] == "application/problem+json", r.headers
    body: dict[str, Any] = r.json()
    assert body["status"] == status and body["detail"], body
    if field is not None:
        assert body["field"] == field and field in body["detail"], body
    return body


def new_session(r: Running, *frames: dict[str, Any]) -> str:
    sid: str = problem_free(call(r, "POST", "/v1/sessions"), 201)["session_id"]
    for f in frames:
        problem_free(post_json(r, f"/v1/sessions/{sid}/frames", f), 200)
    return sid


def problem_free(r: httpx.Response, status: int) -> Any:
    assert r.status_code == status, r.text
    return r.json()


def livez_answers_quickly(r: Running) -> None:
    start = time.monotonic()
    assert call(r, "GET", "/livez", timeout=QUICK_S).status_code == 200
    assert time.monotonic() - start < QUICK_S


NO_ONE: list[dict[str, Any]] = []
ONE = [{"id": "a", "x": 0.0, "y": 0.0}]
FAR_FRAMES = [  # (before, the frame)
    pytest.param([], {"t": 1e300, "detections": NO_ONE}, id="t=1e300"),
    pytest.param([], {"t": 1e22, "detections": NO_ONE}, id="t=1e22"),
    pytest.param([{"t": 0.0, "detections": NO_ONE}], {"t": 1e22, "detections": NO_ONE},
                 id="t=1e22 after t=0"),
    pytest.param([{"t": 0.0, "detections": ONE}], {"t": 1e308, "detections": NO_ONE},
                 id="t=1e308 after t=0"),
    pytest.param([], {"t": 1e300, "detections": ONE}, id="t=1e300 with one detection"),
]


@pytest.mark.parametrize(("before", "frame"), FAR_FRAMES)
def test_a_frame_at_an_absurd_time_is_refused_promptly(lone_server, before, frame):
    """A 4xx naming t within seconds; the server and the session as they were."""
    r = lone_server()
    sid = new_session(r, *before)
    was = call(r, "GET", f"/v1/sessions/{sid}").json()
    answer = post_json(r, f"/v1/sessions/{sid}/frames", frame)
    livez_answers_quickly(r)
    assert 400 <= answer.status_code < 500, f"{answer.status_code}: {answer.text}"
    problem(answer, answer.status_code, "t")
    assert call(r, "GET", f"/v1/sessions/{sid}").json() == was


@pytest.mark.parametrize(("position", "field"), [
    ([1e308, 0.0], "agents[0].positions[0]"), ([0.0, -1e308], "agents[0].positions[0]"),
    ([1e300, 2.0], "agents[0].positions[0]"), ([0.0, -2.6e76], "agents[0].positions[0]"),
])
def test_a_window_position_out_of_float32_range_is_422_naming_it(api, position, field):
    window = {"agents": [{"id": "p1", "positions": [position]}]}
    problem(post_json(api, "/v1/predict", window), 422, field)


@pytest.mark.parametrize(("detection", "field"), [
    ({"id": "a", "x": 1e300, "y": 0.0}, "detections[0].x"),
    ({"id": "a", "x": 0.0, "y": -2.6e76}, "detections[0].y"),
    ({"id": "a", "x": 1e308, "y": 0.0}, "detections[0].x"),
])
@pytest.mark.parametrize("before", [[], [{"t": 0.0, "detections": ONE}]],
                         ids=["first frame", "after a frame"])
def test_a_detection_out_of_float32_range_is_422_and_the_session_goes_on(api, detection,
                                                                         field, before):
    sid = new_session(api, *before)
    url = f"/v1/sessions/{sid}/frames"
    was = call(api, "GET", f"/v1/sessions/{sid}")
    problem(post_json(api, url, {"t": 0.4, "detections": [detection]}), 422, field)
    now = call(api, "GET", f"/v1/sessions/{sid}")
    assert now.status_code == 200 and now.json() == was.json(), now.text
    good = post_json(api, url, {"t": 0.8, "detections": [{"id": "a", "x": 0.8, "y": 0.0}]})
    assert good.status_code == 200, good.text


LONE_SURROGATE = '"\\ud800"'  # the JSON text "\ud800": an escape, not a character


def test_pythons_json_writes_a_lone_surrogate_as_this_escape():
    assert json.dumps("\ud800") == LONE_SURROGATE


def test_a_window_id_with_a_lone_surrogate_is_422_naming_it(api):
    body = f'{{"agents": [{{"id": {LONE_SURROGATE}, "positions": [[0.0, 0.0]]}}]}}'
    problem(post_json(api, "/v1/predict", body.encode()), 422, "agents[0].id")


def test_a_detection_id_with_a_lone_surrogate_is_422_naming_it(api):
    sid = new_session(api)
    body = f'{{"t": 0.0, "detections": [{{"id": {LONE_SURROGATE}, "x": 0.0, "y": 0.0}}]}}'
    problem(post_json(api, f"/v1/sessions/{sid}/frames", body.encode()), 422,
            "detections[0].id")
    assert call(api, "GET", f"/v1/sessions/{sid}").status_code == 200


def test_ids_of_10000_characters_are_422(api):
    long = "p" * 10_000
    window = {"agents": [{"id": long, "positions": [[0.0, 0.0]]}]}
    problem(post_json(api, "/v1/predict", window), 422, "agents[0].id")
    sid = new_session(api)
    frame = {"t": 0.0, "detections": [{"id": long, "x": 0.0, "y": 0.0}]}
    problem(post_json(api, f"/v1/sessions/{sid}/frames", frame), 422, "detections[0].id")


@pytest.mark.parametrize("value", [False, True, "3"], ids=repr)
@pytest.mark.parametrize("where", ["window", "frame"])
def test_samples_that_are_not_an_integer_are_422(api, value, where):
    if where == "window":
        path, body = "/v1/predict", {**GOOD_WINDOW, "samples": value}
    else:
        path = f"/v1/sessions/{new_session(api)}/frames"
        body = {"t": 0.0, "detections": ONE, "samples": value}
    problem(post_json(api, path, body), 422, "samples")


BAD_BODIES = [
    pytest.param(b'{"agents": [{"id": "\xff\xfe", "positions": [[0, 0]]}]}', id="invalid UTF-8"),
    pytest.param(b"\xff\xfe\xfd", id="invalid UTF-8 only"),
    pytest.param(b"[" * 10_000 + b"]" * 10_000, id="nested 10000 deep"),
    pytest.param(b'{"agents": [', id="malformed JSON"),
]


@pytest.mark.parametrize("body", BAD_BODIES)
@pytest.mark.parametrize("where", ["window", "frame"])
def test_a_body_that_is_not_json_is_400(api, body, where):
    path = "/v1/predict" if where == "window" else f"/v1/sessions/{new_session(api)}/frames"
    problem(post_json(api, path, body), 400)


def test_an_unknown_route_is_404_problem_json(api):
    problem(call(api, "GET", "/nope"), 404)


def test_a_wrong_method_is_405_problem_json(api):
    problem(call(api, "PUT", "/v1/predict", json=GOOD_WINDOW), 405)


def test_json_sent_as_text_plain_is_415(api):
    problem(post_json(api, "/v1/predict", GOOD_WINDOW, "text/plain"), 415)


def test_429_at_max_sessions_carries_retry_after(lone_server):
    s = lone_server(max_sessions=2)
    for _ in range(2):
        assert call(s, "POST", "/v1/sessions").status_code == 201
    r = call(s, "POST", "/v1/sessions")
    problem(r, 429)
    assert r.headers.get("retry-after", "").isdigit(), r.headers

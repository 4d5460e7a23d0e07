"""The SDK against servers and proxies that misbehave, on real sockets: answers trickled a
byte at a time, pages that are not sattn's, a gRPC server that takes frames and never
answers, ends a stream early, or answers a frame twice; and the caller's own bad input."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
from collections.abc import Callable, Iterator
from concurrent import futures
from typing import Any

import grpc
import pytest
from sattn_client import AsyncClient, Client, Detection, Frame, InvalidArgument, SattnError
from sattn_client import _wire as w
from sattn_client.errors import DeadlineExceeded, ResourceExhausted, Unavailable
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.proto import predictor_pb2_grpc as pb_grpc

WINDOW = {"p1": [[0.0, 0.0], [0.4, 0.0]]}
Handler = Callable[[socket.socket], None]


class RawHTTP:
    """A server that reads each request's head and answers with handler(connection)."""

    def __init__(self, handler: Handler) -> None:
        self.handler = handler
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            got = b""
            while b"\r\n\r\n" not in got:
                if not (chunk := conn.recv(65536)):
                    return
                got += chunk
            head = got.split(b"\r\n\r\n")[0].lower()
            length = next((int(line.split(b":")[1]) for line in head.split(b"\r\n")
                           if line.startswith(b"content-length:")), 0)
            body = got.split(b"\r\n\r\n", 1)[1]
            while len(body) < length and (chunk := conn.recv(65536)):
                body += chunk
            with contextlib.suppress(OSError):
                self.handler(conn)

    def close(self) -> None:
        self.sock.close()


def answer(status: int, body: bytes, ctype: str = "text/html", extra: str = "") -> Handler:
    def h(conn: socket.socket) -> None:
        conn.sendall(f"HTTP/1.1 {status} X\r\nContent-Type: {ctype}\r\nContent-Length: "
                     f"{len(body)}\r\nConnection: close\r\n{extra}\r\n".encode() + body)
    return h


def trickle(part: str) -> Handler:
    """Headers (or, after whole headers, a body) a byte every 0.2 s, for ever."""
    def h(conn: socket.socket) -> None:
        head = b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 999\r\n"
        if part == "body":
            conn.sendall(head + b"\r\n")
        data = head if part == "headers" else b"{" + b" " * 998
        for byte in data:
            conn.sendall(bytes([byte]))
            time.sleep(0.2)
    return h


@pytest.mark.parametrize("part", ["headers", "body"])
def test_a_rest_answer_trickled_a_byte_at_a_time_ends_at_the_timeout(part):
    # httpx's timeout bounds each read: a call was held for as long as the server trickled
    fake = RawHTTP(trickle(part))
    try:
        began = time.monotonic()
        with Client(fake.url, timeout=1.0, reconnect_s=0) as c, pytest.raises(DeadlineExceeded):
            c.predict(WINDOW)
        assert time.monotonic() - began < 2.0

        async def run() -> None:
            async with AsyncClient(fake.url, timeout=1.0, reconnect_s=0) as c:
                await c.predict(WINDOW)

        began = time.monotonic()
        with pytest.raises(DeadlineExceeded):
            asyncio.run(run())
        assert time.monotonic() - began < 2.0
    finally:
        fake.close()


@pytest.mark.parametrize(("handler", "error"), [
    (answer(200, b"<html>Welcome to the captive portal</html>"), SattnError),
    (answer(200, b'{"t0": 0, "dt": 0.4, "agents": [{"id"', "application/json"), SattnError),
    (answer(200, b"[]", "application/json"), SattnError),
    (answer(302, b"<html>moved</html>", extra="Location: http://elsewhere/\r\n"), SattnError),
    (answer(204, b""), SattnError),
    (answer(503, b'{"message": "failure to get a peer from the ring-balancer"}',
            "application/json"), Unavailable),
    (answer(503, b'{"code": ["UNAVAILABLE"]}', "application/json"), Unavailable),
    (answer(429, b'{"code": "RESOURCE_EXHAUSTED", "detail": "full", "field": null}',
            "application/problem+json", "Retry-After: 7\r\n"), ResourceExhausted),
], ids=["portal page", "truncated JSON", "a list", "redirect", "no content", "foreign 503",
        "odd code", "ours with Retry-After"])
def test_answers_that_are_not_sattns_are_typed_errors_never_a_parsers_own(handler, error):
    fake = RawHTTP(handler)
    try:
        for call in ("predict", "create"):
            with (Client(fake.url, timeout=2, reconnect_s=0.3, backoff_s=0.05) as c,
                  pytest.raises(SattnError) as e):
                c.predict(WINDOW) if call == "predict" else c.create_session()
            assert type(e.value) is error, repr(e.value)
            if error is ResourceExhausted:
                assert e.value.retry_after_s == 7.0  # (REST read no Retry-After before)
    finally:
        fake.close()


class Fake(pb_grpc.PredictorServicer):
    """A Predictor whose StreamFrames misbehaves as `mode` says."""

    def __init__(self, mode: str) -> None:
        self.mode, self.streams = mode, 0

    def Predict(self, request: Any, context: Any) -> pb.Prediction:
        # 5 MB: past grpc's default receive limit, as a server with MAX_AGENTS raised answers
        return pb.Prediction(dt=0.4, agents=[pb.AgentPrediction(
            id=f"p{k}", rho=[0.5] * 12, samples=[pb.Trajectory(points=[pb.Point(x=1.0, y=2.0)] * 12)
                                                 for _ in range(20)]) for k in range(1000)])

    def CreateSession(self, request: Any, context: Any) -> pb.Session:
        return pb.Session(session_id=request.session_id or "s")

    def DeleteSession(self, request: Any, context: Any) -> pb.DeleteSessionResponse:
        return pb.DeleteSessionResponse()

    def PushFrame(self, request: Any, context: Any) -> pb.SessionUpdate:
        return pb.SessionUpdate(session_id=request.session_id, t=request.t, steps=1)

    def StreamFrames(self, requests: Iterator[pb.Frame], context: Any) -> Iterator[Any]:
        self.streams += 1
        if self.mode == "extra":
            yield pb.SessionUpdate(t=-1.0)
        for k, f in enumerate(requests):
            if self.mode == "silent":  # takes every frame, answers none, never ends
                while context.is_active():
                    time.sleep(0.05)
                return
            if self.mode == "ends-after-3" and k == 3:
                return  # status OK, frames left unanswered
            yield pb.SessionUpdate(session_id=f.session_id, t=f.t, steps=1)


@pytest.fixture
def fake_grpc(request: pytest.FixtureRequest) -> Iterator[tuple[str, Fake]]:
    fake = Fake(request.param)
    server = grpc.server(futures.ThreadPoolExecutor(8))
    pb_grpc.add_PredictorServicer_to_server(fake, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    yield f"grpc://127.0.0.1:{port}", fake
    server.stop(None)


def frames(n: int) -> list[Frame]:
    return [Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0),)) for k in range(n)]


def both(url: str, make: Callable[[Any], Iterator[Any]]) -> list[Any]:
    """What the sync and the async client's stream each give: their updates' t, or the
    error that ended them, and the seconds they took."""
    out = []
    began = time.monotonic()
    with Client(url, timeout=1.0, reconnect_s=2, backoff_s=0.05) as c:
        s = c.session()
        try:
            out.append(([u.t for u in s.stream(make(s))], time.monotonic() - began))
        except Exception as err:  # noqa: BLE001  (compared by the test)
            out.append((err, time.monotonic() - began))

    async def run() -> Any:
        async with AsyncClient(url, timeout=1.0, reconnect_s=2, backoff_s=0.05) as c:
            s = await c.session()
            try:
                return [u.t async for u in s.stream(make(s))]
            except Exception as err:  # noqa: BLE001
                return err

    began = time.monotonic()
    out.append((asyncio.run(run()), time.monotonic() - began))
    return out


@pytest.mark.parametrize("fake_grpc", ["silent"], indirect=True)
def test_a_stream_whose_frames_are_never_answered_ends_at_the_timeout(fake_grpc):
    # the server took frames and answered none, its pings answered: the stream waited for ever
    url, _ = fake_grpc
    for got, seconds in both(url, lambda s: iter(frames(3))):
        assert isinstance(got, DeadlineExceeded) and seconds < 3.0, (got, seconds)


@pytest.mark.parametrize("fake_grpc", ["ends-after-3"], indirect=True)
def test_a_stream_ended_early_with_ok_is_reopened_and_no_frame_is_lost(fake_grpc):
    url, fake = fake_grpc
    for got, _ in both(url, lambda s: iter(frames(10))):
        assert got == pytest.approx([0.1 * k for k in range(10)])  # (3 updates, silently)
    assert fake.streams > 2


@pytest.mark.parametrize("fake_grpc", ["extra"], indirect=True)
def test_an_update_that_answers_no_frame_is_a_sattn_error(fake_grpc):
    url, _ = fake_grpc
    for got, _ in both(url, lambda s: iter(frames(3))):
        assert type(got) is SattnError and "answers no frame" in got.message  # (IndexError)


class CameraDied(Exception):
    pass


@pytest.mark.parametrize("fake_grpc", ["ok"], indirect=True)
def test_the_callers_own_frame_source_error_reaches_the_caller(fake_grpc):
    # grpc reported it as its own "Exception iterating requests!" (async: a CancelledError)
    url, _ = fake_grpc

    def source(_: Any) -> Iterator[Frame]:
        yield from frames(3)
        raise CameraDied("the camera is gone")

    async def asource() -> Any:
        for f in frames(3):
            yield f
        raise CameraDied("the camera is gone")

    got = both(url, source)
    assert isinstance(got[0][0], CameraDied)
    assert isinstance(got[1][0], CameraDied)  # (a sync generator, iterated by the async feed)

    async def run() -> Any:
        async with AsyncClient(url, timeout=1.0) as c:
            s = await c.session()
            seen = []
            with pytest.raises(CameraDied):
                async for u in s.stream(asource()):
                    seen.append(u.t)
            return seen

    assert asyncio.run(run()) == pytest.approx([0.0, 0.1, 0.2])


def test_detections_in_odd_forms_are_read_right_or_refused_here():
    # a dict {id: (x, y)} was iterated as its keys: "a12" became track "a" at (1, 2)
    f = w.to_frame(0.0, {"a12": (5, 5), 7: (6.0, 6.0)})
    assert f.detections == (Detection("a12", 5.0, 5.0), Detection("7", 6.0, 6.0))
    for bad, field in [([("a", True, 0.0)], "detections[0].x"),
                       ([("a", "1.5", 0.0)], "detections[0].x"),
                       ([(None, 1.0, 0.0)], "detections[0].id"),
                       ([{"id": "a", "x": 1.0}], "detections[0].y"),
                       ([("a", 1.0, 2.0, 3.0)], "detections[0]")]:
        with pytest.raises(InvalidArgument) as e:
            w.to_frame(0.0, bad)
        assert e.value.field == field
    with pytest.raises(InvalidArgument) as e:
        w.to_frame(0.0, [], samples=2.0)  # type: ignore[arg-type]
    assert e.value.field == "samples"
    with pytest.raises(InvalidArgument) as e:
        w.to_window({"p": [[0.0, 0.0, 0.0]]})
    assert e.value.field == "agents[0].positions[0]"


def test_leaving_a_session_while_the_server_is_away_does_not_wait_out_a_retry_budget():
    fake = RawHTTP(answer(503, b"<html>draining</html>"))
    try:
        with Client(fake.url, timeout=1, reconnect_s=2, backoff_s=0.05) as c:
            s = c.session("given")  # (an id given: no create, the server is away)
            began = time.monotonic()
            with pytest.raises(RuntimeError, match="the caller's own"), s:
                raise RuntimeError("the caller's own")
            assert time.monotonic() - began < 1.0  # (one delete, not 2 s of retries)
    finally:
        fake.close()


@pytest.mark.parametrize("fake_grpc", ["ok"], indirect=True)
def test_an_answer_past_grpcs_default_receive_limit_is_taken(fake_grpc):
    url, _ = fake_grpc
    with Client(url, timeout=10) as c:
        p = c.predict(WINDOW)
    assert len(p.agents) == 1000 and len(p.agents[0].samples) == 20


def endless(gzip_bomb: bool) -> Handler:
    """A 200 whose body never ends (chunked), or a small gzip that inflates to 1 GiB."""
    def h(conn: socket.socket) -> None:
        if gzip_bomb:
            import zlib
            z = zlib.compressobj(9, zlib.DEFLATED, 31)
            body = b"".join(z.compress(b" " * 2**20) for _ in range(1024)) + z.flush()
            conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-"
                         b"Encoding: gzip\r\nContent-Length: %d\r\n\r\n" % len(body) + body)
            return
        conn.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n"
                     b"Transfer-Encoding: chunked\r\n\r\n")
        chunk = b" " * 2**20
        while True:
            conn.sendall(b"%x\r\n" % len(chunk) + chunk + b"\r\n")
    return h


@pytest.mark.parametrize("gzip_bomb", [False, True], ids=["endless", "gzip bomb"])
def test_a_rest_answer_past_64_mib_is_refused_not_read_whole(gzip_bomb):
    """It was read whole into memory (as far as the timeout let it: gigabytes on loopback)."""
    fake = RawHTTP(endless(gzip_bomb))
    try:
        with Client(fake.url, timeout=30, reconnect_s=0) as c, \
                pytest.raises(ResourceExhausted, match="64 MiB"):
            c.predict(WINDOW)

        async def run() -> None:
            async with AsyncClient(fake.url, timeout=30, reconnect_s=0) as c:
                await c.predict(WINDOW)

        with pytest.raises(ResourceExhausted, match="64 MiB"):
            asyncio.run(run())
    finally:
        fake.close()

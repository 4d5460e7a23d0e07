"""The REST port's connections and bodies under clients that do not play by the rules: slow
or silent connections, too many of them, ambiguous framing, repeated keys, and a session
deleted and opened again while a frame is under way. Real servers, raw sockets."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import socket
import threading
import time

import grpc
import httpx
import pytest
from sattn.service import http_guard, rest
from sattn.service import server as server_module
from sattn_client.errors import DeadlineExceeded, NotFound
from sattn_client.types import Detection, Frame

WINDOW = {"agents": [{"id": "a", "positions": [[0.0, 0.0], [0.4, 0.0]]}]}


def connect(r, data: bytes = b"") -> socket.socket:
    s = socket.create_connection(("127.0.0.1", r.service.http_port), timeout=10)
    if data:
        s.sendall(data)
    return s


def answer(s: socket.socket) -> tuple[int, bytes]:
    """The status and body of the one answer the server writes before closing, or (0, b"")
    when it closes without one."""
    got = b""
    while chunk := s.recv(65536):
        got += chunk
    if not got:
        return 0, b""
    head, _, body = got.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), body


def one_answer(s: socket.socket) -> int:
    """The status of the next answer on a kept-alive connection, read to its end."""
    got = b""
    while b"\r\n\r\n" not in got:
        got += s.recv(65536)
    head, _, body = got.partition(b"\r\n\r\n")
    length = next(int(line.split(b":")[1]) for line in head.split(b"\r\n")
                  if line.lower().startswith(b"content-length:"))
    while len(body) < length:
        body += s.recv(65536)
    return int(head.split(b" ")[1])


def closed_within(s: socket.socket, seconds: float) -> bool:
    s.settimeout(seconds)
    try:
        return s.recv(1) == b""
    except TimeoutError:
        return False


def test_a_declared_length_with_chunks_is_refused_not_read_past_the_limit(make_server):
    # h11 frames a chunked body by its chunks whatever Content-Length says: a body limit that
    # trusted the length read any amount (150 MiB took 300 MB of memory, answered 200)
    r = make_server(max_body_bytes=4096)
    for length in (b"5", b"0"):
        s = connect(r, b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
                    b"\r\nContent-Length: " + length + b"\r\nTransfer-Encoding: chunked\r\n\r\n"
                    b"2000\r\n" + b" " * 0x2000 + b"\r\n")
        status, body = answer(s)
        assert status == 400 and json.loads(body)["field"] == "headers"
    # (chunks alone were counted as they came before too: 413 once past the limit)
    s = connect(r, b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                b"Transfer-Encoding: chunked\r\n\r\n")
    with contextlib.suppress(OSError):  # (the server may close while the rest is still sent)
        for _ in range(64):
            s.sendall(b"400\r\n" + b" " * 0x400 + b"\r\n")
    with contextlib.suppress(OSError):
        status, _ = answer(s)
        assert status in (0, 413)
    assert httpx.post(f"{r.url}/v1/predict", json=WINDOW).status_code == 200


def test_a_repeated_content_type_is_400(server):
    # (two equal lengths h11 merges into one, and two different ones it refuses itself)
    body = json.dumps(WINDOW).encode()
    for first, second in ((b"text/plain", b"application/json"),
                          (b"application/json", b"text/plain")):
        s = connect(server, b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nConnection: close\r\n"
                    b"Content-Type: " + first + b"\r\nContent-Type: " + second + b"\r\n"
                    b"Content-Length: %d\r\n\r\n" % len(body) + body)
        status, got = answer(s)
        assert status == 400 and json.loads(got)["field"] == "headers", got


def test_bytes_that_are_not_http_get_a_problem_too(server):
    # uvicorn's own answer to what h11 cannot parse was text/plain, unlike every other refusal
    for junk in (b"NOT HTTP AT ALL\r\n\r\n", b"GET / HTTP/1.1\r\nHost x\r\n\r\n",
                 b"GET / HTTP/1.1\r\nHost: x\r\nContent-Length: -1\r\n\r\n"):
        s = connect(server, junk)
        got = b""
        while chunk := s.recv(65536):
            got += chunk
        head, _, body = got.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 400 "), got
        assert b"content-type: application/problem+json" in head.lower()
        problem = json.loads(body)
        assert (problem["status"], problem["code"]) == (400, "INVALID_ARGUMENT"), problem
    assert server.http.post("/v1/predict", json=WINDOW).status_code == 200


@pytest.mark.parametrize(("text", "what"), [
    ('{"agents": [{"id": "a", "id": "b", "positions": [[0, 0]]}]}', "'id' appears twice"),
    ('{"agents": [{"id": "a", "positions": [[0, 0]]}], "agents": []}', "'agents' appears twice"),
    ("{" + ", ".join(f'"k{i}": 0' for i in range(5000)) + "}", "5000 keys"),
])
def test_a_repeated_key_or_a_flood_of_keys_is_refused(server, text, what):
    for padded in (text, text[:-1] + " " * (rest.PARSE_IN_THREAD_BYTES + 10) + "}"):
        r = server.http.post("/v1/predict", content=padded.encode(),
                             headers={"content-type": "application/json"})
        assert r.status_code == 422, r.text
        assert r.json()["field"] == "body" and what in r.json()["detail"]


def test_a_large_body_with_thousands_of_errors_is_checked_off_the_event_loop(server,
                                                                             monkeypatch):
    # agents whose 8 positions are strings: a validation error each, listed in a worker thread
    # (on the loop, 24,000 of them held every client for about 0.6 s); the answer names the
    # first
    made: list[tuple[threading.Thread, int]] = []

    class Recorded(rest.RequestValidationError):
        def __init__(self, errors, **kw) -> None:
            made.append((threading.current_thread(), len(errors)))
            super().__init__(errors, **kw)

    monkeypatch.setattr(rest, "RequestValidationError", Recorded)
    bad = json.dumps({"agents": [{"id": str(i), "positions": ["x"] * 8} for i in range(128)]})
    r = server.http.post("/v1/predict", content=bad[:-1] + " " * rest.PARSE_IN_THREAD_BYTES + "}",
                         headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["field"] == "agents[0].positions[0]"
    assert len(made) == 1 and made[0][0] is not server.thread and made[0][1] == 1


def test_silent_and_slow_connections_are_closed(make_server, monkeypatch):
    monkeypatch.setattr(server_module, "HTTP_KEEP_ALIVE_S", 1)
    monkeypatch.setattr(http_guard, "HEADER_TIMEOUT_S", 1.0)
    monkeypatch.setattr(rest, "BODY_TIMEOUT_S", 1.0)
    r = make_server()
    silent = connect(r)
    headers = connect(r, b"POST /v1/predict HTTP/1.1\r\nHost: x\r\n")
    body = connect(r, b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
                   b"\r\nContent-Length: 100\r\n\r\n{")
    start = time.monotonic()
    for s in (silent, headers):
        assert closed_within(s, 5)
    status, got = answer(body)
    assert status == 408 and json.loads(got)["field"] == "body"
    assert time.monotonic() - start < 5
    # a request that comes in time on a kept-alive connection is answered as ever
    with httpx.Client(base_url=r.url) as c:
        for _ in range(2):
            assert c.post("/v1/predict", json=WINDOW).status_code == 200
            time.sleep(0.3)


def test_an_early_answer_closes_and_a_kept_alive_connection_outlives_the_header_time(
        make_server, monkeypatch):
    monkeypatch.setattr(server_module, "HTTP_KEEP_ALIVE_S", 3)
    monkeypatch.setattr(http_guard, "HEADER_TIMEOUT_S", 0.5)
    r = make_server(max_body_bytes=4096)
    # an answer before the body was read (415, 413) closes the connection: the rest is not read
    for head in (b"Content-Type: text/plain\r\nContent-Length: 10\r\n",
                 b"Content-Type: application/json\r\nContent-Length: 5000\r\n"):
        s = connect(r, b"POST /v1/predict HTTP/1.1\r\nHost: x\r\n" + head + b"\r\n")
        status, _ = answer(s)
        assert status in (413, 415)
    # an idle kept-alive connection stays for the keep-alive time, past the header time
    body = json.dumps(WINDOW).encode()
    request = (b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
               b"Content-Length: %d\r\n\r\n" % len(body) + body)
    s = connect(r, request)
    assert one_answer(s) == 200
    assert not closed_within(s, 1.5)  # (3 x the header time)
    s.sendall(request)
    assert one_answer(s) == 200
    assert closed_within(s, 6)  # and then goes at the keep-alive time


@pytest.mark.parametrize(("samples", "modes"), [(20, 20), (5, 0)])  # 4.6 MB, 0.5 MB
def test_a_client_that_does_not_read_its_answer_is_cut_off(make_server, monkeypatch, samples,
                                                           modes):
    # (the smaller answer fits in the sockets' buffers: it was never watched, and a close()
    # at the keep-alive time would have waited for the flush)
    monkeypatch.setattr(http_guard, "SEND_TIMEOUT_S", 1.0)
    r = make_server()
    window = {"agents": [{"id": str(i), "positions": [[i * 0.7, 0.0], [i * 0.7 + 0.4, 0.0]]}
                         for i in range(128)], "samples": samples, "modes": modes}
    body = json.dumps(window).encode()
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", r.service.http_port))
    s.sendall(b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
              b"Content-Length: %d\r\n\r\n" % len(body) + body)
    connections = r.service.http.server_state.connections
    deadline = time.monotonic() + 10
    while not connections and time.monotonic() < deadline:  # (accepted)
        time.sleep(0.01)
    assert connections
    deadline = time.monotonic() + 30  # (the answer takes a while to make, then 1 s unread)
    while connections and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not connections  # the server let go of the connection and its answer
    s.close()


def test_connections_past_max_connections_get_503_and_are_closed(make_server):
    r = make_server(max_connections=3)
    held = [connect(r) for _ in range(3)]
    status, got = answer(connect(r))
    assert status == 503 and json.loads(got)["code"] == "UNAVAILABLE"
    for s in held:
        s.close()
    deadline = time.monotonic() + 10  # (until the server has seen them close)
    while (code := httpx.post(f"{r.url}/v1/predict", json=WINDOW).status_code) == 503:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert code == 200


def test_grpc_connections_past_max_connections_are_refused(make_server):
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    r = make_server(max_connections=2)
    own = [("grpc.use_local_subchannel_pool", 1)]  # (each channel its own connection)
    channels = [grpc.insecure_channel(r.target, options=own) for _ in range(3)]
    try:
        ask = [health_pb2_grpc.HealthStub(c).Check for c in channels]
        for check in ask[:2]:
            assert check(health_pb2.HealthCheckRequest(), timeout=10).status == 1
        with pytest.raises(grpc.RpcError) as e:
            ask[2](health_pb2.HealthCheckRequest(), timeout=5)
        assert e.value.code() == grpc.StatusCode.UNAVAILABLE
    finally:
        for c in channels:
            c.close()


def _frame(t: float) -> Frame:
    return Frame(t, tuple(Detection(f"p{i}", i * 0.7 + t, 0.0) for i in range(8)))


def test_a_frame_whose_session_is_deleted_and_opened_again_meanwhile_is_not_found(make_server):
    r = make_server()
    core = r.core
    sid = core.create_session("healing").session_id
    r.run(core.push(sid, _frame(0.0)))

    async def race() -> tuple[BaseException | None, int]:
        submit, entered, go = core.batcher.submit, asyncio.Event(), asyncio.Event()

        async def held(job, deadline=None):  # the frame's first model step waits here
            entered.set()
            await go.wait()
            return await submit(job, deadline)

        core.batcher.submit = held
        try:
            frame = asyncio.ensure_future(core.push(sid, _frame(1.2)))
            await entered.wait()
            core.delete_session(sid)
            core.create_session(sid)  # a client healing its session by the same id
            go.set()
            try:
                await frame
                err = None
            except NotFound as e:
                err = e
        finally:
            core.batcher.submit = submit
        return err, core.get_session(sid).steps

    err, steps = r.run(race())
    assert isinstance(err, NotFound)  # (it was 200, and went into the deleted session)
    assert steps == 0  # the new session has none of it


def test_a_frame_whose_session_is_deleted_while_its_answer_is_converted_is_not_found(
        make_server, monkeypatch):
    # a large prediction is converted off the event loop: a DELETE (and a PUT of the same id)
    # may come meanwhile, and the frame must not land in the session it no longer is
    from sattn.service import session as session_module

    r = make_server()
    core = r.core
    sid = core.create_session("converting").session_id
    r.run(core.push(sid, _frame(0.0)))
    entered, go = threading.Event(), threading.Event()
    convert = session_module.Draft.convert

    def held(self) -> None:  # in the converter thread
        entered.set()
        go.wait(10)
        convert(self)

    monkeypatch.setattr(session_module.Draft, "heavy", property(lambda self: True))
    monkeypatch.setattr(session_module.Draft, "convert", held)

    async def race() -> BaseException | None:
        frame = asyncio.ensure_future(core.push(sid, _frame(0.4)))
        while not entered.is_set():
            await asyncio.sleep(0.01)
        core.delete_session(sid)
        core.create_session(sid)
        go.set()
        try:
            await frame
        except NotFound as e:
            return e
        return None

    assert isinstance(r.run(race()), NotFound)
    assert core.get_session(sid).steps == 0


def test_a_deadline_already_past_changes_nothing_even_without_a_model_step(server):
    sid = server.http.post("/v1/sessions").json()["session_id"]
    late = {"X-Request-Timeout": "1e-9"}
    r = server.http.post(f"/v1/sessions/{sid}/frames", json={"t": 0.0, "detections": []},
                         headers=late)
    assert r.status_code == 504
    assert server.http.get(f"/v1/sessions/{sid}").json()["steps"] == 0
    assert server.http.post("/v1/predict", json={"agents": []}, headers=late).status_code == 504
    with pytest.raises(DeadlineExceeded):
        server.run(server.core.push(sid, Frame(0.0, ()), deadline=0.0))


def test_accept_errors_when_out_of_descriptors_are_logged_once_a_second(caplog):
    # asyncio logs a traceback for every socket it then fails to accept: thousands a second
    loop = asyncio.new_event_loop()
    try:
        http_guard.quiet_accept_errors(loop)
        with caplog.at_level("ERROR"):
            for _ in range(500):
                loop.call_exception_handler({"message": "socket.accept() out of system "
                                             "resource", "exception": OSError(24, "Too many")})
            loop.call_exception_handler({"message": "something else"})
    finally:
        loop.close()
    lines = [r.getMessage() for r in caplog.records]
    assert sum("out of open files" in m for m in lines) == 1
    assert sum("something else" in m for m in lines) == 1  # (the loop's own handler)


def test_a_low_open_files_limit_lowers_max_connections_so_that_past_it_they_are_refused(
        tmp_path):
    """With room for fewer than MAX_CONNECTIONS on both ports, the server takes what the limit
    allows and refuses the rest with 503: before, past the descriptors, accepts failed and
    clients hung."""
    import os
    import resource
    import shutil
    import subprocess
    import sys

    from sattn.service.server import RESERVED_DESCRIPTORS

    limit = RESERVED_DESCRIPTORS + 2 * 40
    http = socket.socket()
    http.bind(("127.0.0.1", 0))
    port = http.getsockname()[1]
    http.close()
    env = {**os.environ, "SATTN_HOST": "127.0.0.1", "SATTN_HTTP_PORT": str(port),
           "SATTN_GRPC_PORT": "0", "SATTN_THREADS": "1", "SATTN_DEVICE": "cpu"}
    log = (tmp_path / "serve.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sattn.cli", "serve"], env=env, stdout=log,
        stderr=subprocess.STDOUT,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (limit, limit)))
    held: list[socket.socket] = []
    try:
        end = time.monotonic() + 90
        while True:
            assert proc.poll() is None and time.monotonic() < end, (tmp_path / "serve.log")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).is_success:
                    break
            time.sleep(0.3)
        for _ in range(40):  # the cap: (limit - reserved) / 2, each held open, silent
            held.append(socket.create_connection(("127.0.0.1", port), timeout=10))
        time.sleep(0.5)
        extra = socket.create_connection(("127.0.0.1", port), timeout=10)
        status, body = answer(extra)
        assert status == 503 and json.loads(body)["code"] == "UNAVAILABLE"
        for s in held[:5]:
            s.close()
        time.sleep(0.5)
        assert httpx.get(f"http://127.0.0.1:{port}/livez", timeout=5).status_code == 200
        # the listen backlog fits the descriptors left too: asyncio accepts a backlog's worth
        # in one turn before any is refused (uvicorn's 2048 ran a burst out of descriptors)
        if shutil.which("ss"):  # (its Send-Q of a listening socket: the backlog)
            out = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True,
                                 text=True, check=True).stdout.split()
            assert int(out[2]) == http_guard.accept_backlog(limit, 40) == 64
    finally:
        for s in held:
            s.close()
        proc.terminate()
        proc.wait(30)
    assert "MAX_CONNECTIONS 4096 lowered to 40" in (tmp_path / "serve.log").read_text()


def test_bytes_that_are_not_http_after_an_early_answer_close_the_connection_quietly(
        make_server, caplog):
    """A keyless request is answered 401 before its body is read; a body that then does not
    parse left no answer possible, and uvicorn's 400 raised out of data_received (asyncio
    logged a fatal error with a traceback)."""
    r = make_server(api_keys="k1")
    with caplog.at_level(logging.ERROR):
        s = connect(r, b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
                    b"\r\nTransfer-Encoding: chunked\r\n\r\n5\r\n{\"a\":")
        time.sleep(0.3)
        s.sendall(b"\r\nzz\r\n\r\n")
        status, _ = answer(s)  # (the 401, then the end: answer reads to it)
        assert status == 401
        assert httpx.get(f"{r.url}/livez").status_code == 200
    assert not [x for x in caplog.records if x.levelno >= logging.ERROR], caplog.text

"""Structured logs: a line per request and per session event, as JSON with the replica."""

from __future__ import annotations

import json
import logging
import queue
import time

import grpc
import pytest
from sattn.service.logs import JsonFormatter
from sattn_client import Client
from sattn_client.proto import predictor_pb2 as pb

from .conftest import Running


def lines(caplog: pytest.LogCaptureFixture, logger: str) -> list[dict]:
    """The captured records of one logger, as the JSON lines `sattn serve` writes."""
    fmt = JsonFormatter("replica-x")
    return [json.loads(fmt.format(r)) for r in caplog.records if r.name == logger]


def test_each_rest_request_is_one_json_line_with_its_request_id(server: Running, caplog):
    with caplog.at_level(logging.INFO):
        r = server.http.put("/v1/sessions/log-1", headers={"X-Request-Id": "req-42"})
        assert r.headers["x-request-id"] == "req-42"
        server.http.post("/v1/sessions/log-1/frames", json={"t": 0.0, "detections": []})
        assert len(server.http.get("/livez").headers["x-request-id"]) == 32  # made here
        server.http.delete("/v1/sessions/log-1")
    got = lines(caplog, "sattn.requests")
    put = next(x for x in got if x["method"] == "PUT")
    assert put == {**put, "api": "rest", "path": "/v1/sessions/log-1", "status": 201,
                   "request_id": "req-42", "session_id": "log-1", "replica": "replica-x"}
    assert put["ms"] >= 0
    events = [(x["event"], x["session_id"]) for x in lines(caplog, "sattn")
              if "event" in x]
    assert ("created", "log-1") in events and ("deleted", "log-1") in events


def test_grpc_calls_and_streams_are_logged(server: Running, caplog):
    with caplog.at_level(logging.INFO):
        server.grpc.CreateSession(pb.CreateSessionRequest(session_id="log-g"), timeout=10,
                                  metadata=(("x-request-id", "g-7"),))
        list(server.grpc.StreamFrames(iter([pb.Frame(session_id="log-g", t=0.0)] * 1),
                                      timeout=10))
        made = server.grpc.CreateSession(pb.CreateSessionRequest(), timeout=10)
    got = lines(caplog, "sattn.requests")
    create = next(x for x in got if x["method"] == "CreateSession")
    assert create["api"] == "grpc" and create["status"] == "OK"
    assert create["request_id"] == "g-7"
    # a session opened without an id in the message is logged by the id it was given
    assert [x["session_id"] for x in got if x["method"] == "CreateSession"][-1] == \
        made.session_id
    stream = next(x for x in got if x["method"] == "StreamFrames")
    assert stream["session_id"] == "log-g" and stream["frames"] == 1


@pytest.mark.parametrize("scheme", ["http", "grpc"])
def test_a_session_the_sdk_heals_is_logged_as_healed(server: Running, caplog, scheme):
    url = server.url if scheme == "http" else f"grpc://{server.target}"
    with caplog.at_level(logging.INFO), Client(url) as c:
        s = c.session()
        s.push(0.0, [("a", 0.0, 0.0)])
        lost = s.session_id
        server.http.delete(f"/v1/sessions/{lost}")
        s.push(0.4, [("a", 0.4, 0.0)])
        assert s.healed == 1
    healed = [x for x in lines(caplog, "sattn") if x.get("event") == "healed"]
    assert healed and healed[-1]["healed_from"] == lost
    assert healed[-1]["session_id"] == s.session_id != lost


def _stream_log(caplog: pytest.LogCaptureFixture, session_id: str) -> dict:
    """The stream's log line, once it is written (after the call has ended, client side)."""
    end = time.monotonic() + 5
    while True:
        found = [x for x in lines(caplog, "sattn.requests")
                 if x["method"] == "StreamFrames" and x.get("session_id") == session_id]
        if found:
            return found[0]
        assert time.monotonic() < end, "the stream's log line did not come"
        time.sleep(0.05)


@pytest.mark.parametrize("end", ["cancel", "deadline"])
def test_a_stream_the_client_left_is_not_logged_as_ok(server: Running, caplog, end):
    """A stream waiting for its next frame when the client cancels, or its deadline passes,
    ends for the handler like a stream the client closed: the log says which it was."""
    sid = f"log-{end}"
    server.grpc.CreateSession(pb.CreateSessionRequest(session_id=sid), timeout=10)
    frames: queue.Queue = queue.Queue()
    frames.put(pb.Frame(session_id=sid, t=0.0))
    with caplog.at_level(logging.INFO):
        call = server.grpc.StreamFrames(iter(frames.get, None),
                                        timeout=1.0 if end == "deadline" else 30)
        next(call)  # the first frame answered; the stream now waits for the next
        if end == "cancel":
            call.cancel()
        with pytest.raises(grpc.RpcError) as e:
            next(call)
        want = "CANCELLED" if end == "cancel" else "DEADLINE_EXCEEDED"
        assert e.value.code().name == want
        logged = _stream_log(caplog, sid)
    frames.put(None)
    assert logged["status"] == want


def test_a_unary_call_answered_after_its_deadline_is_not_logged_ok(server: Running, caplog,
                                                                   monkeypatch):
    """Its handler ran to the end (the event loop held past the deadline, so nothing cancelled
    it), but the client had given up: DEADLINE_EXCEEDED, as the client saw it."""
    from sattn.service import grpc_api

    convert = grpc_api.session_to_pb
    monkeypatch.setattr(grpc_api, "session_to_pb",
                        lambda info: (time.sleep(0.4), convert(info))[1])
    server.grpc.CreateSession(pb.CreateSessionRequest(session_id="late-1"), timeout=10)
    with caplog.at_level(logging.INFO):
        with pytest.raises(grpc.RpcError) as e:
            server.grpc.GetSession(pb.GetSessionRequest(session_id="late-1"), timeout=0.15)
        assert e.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        end = time.monotonic() + 5
        while not (got := [x for x in lines(caplog, "sattn.requests")
                           if x["method"] == "GetSession"]):
            assert time.monotonic() < end, "the call was not logged"
            time.sleep(0.05)
    assert got[0]["status"] == "DEADLINE_EXCEEDED", got


def test_the_exit_line_of_a_signal_is_written_even_when_the_log_stream_is_busy():
    """A signal handler runs inside the flush of stderr's buffer if the signal comes then, and
    every write to that stream raises (reentrant call): the process still says why it exits."""
    import subprocess
    import sys

    code = (
        "import logging\n"
        "from sattn.service import server\n"
        "class Busy(logging.Handler):\n"
        "    def emit(self, record):\n"
        "        raise RuntimeError('reentrant call inside <_io.BufferedWriter>')\n"
        "    def handleError(self, record):\n"
        "        raise\n"
        "logging.getLogger().handlers[:] = [Busy()]\n"
        "server._exit_now(143, 'signal 15 while starting')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 143
    line = json.loads(done.stderr.strip().splitlines()[-1])
    assert line["msg"] == "signal 15 while starting: exiting now" and line["level"] == "error"

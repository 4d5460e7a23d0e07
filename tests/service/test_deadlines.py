"""Deadlines, callers that leave, and big windows beside session steps, on real servers."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import grpc
import pytest
from sattn.model.checkpoint import default_checkpoint
from sattn.service.engine import Engine
from sattn_client import Client, DeadlineExceeded
from sattn_client.proto import predictor_pb2 as pb

from .conftest import Running, settings

GOOD = {"agents": [{"id": "a", "positions": [[0.4 * k, 0.0] for k in range(8)]},
                   {"id": "b", "positions": [[0.0, 0.4 * k] for k in range(8)]}]}


def labelled(s: Running, name: str, label: str) -> float:
    """The sample of a labelled counter, e.g. labelled(s, "sattn_jobs_dropped_total",
    'reason="deadline"') (0 when absent)."""
    for line in s.http.get("/metrics").text.splitlines():
        if line.startswith(name + "{") and label in line:
            return float(line.rsplit(" ", 1)[1])
    return 0.0


def crowd(n: int, seed: int = 0) -> pb.PredictRequest:
    """n walkers on a grid 1 m apart, 8 observed steps each."""
    return pb.PredictRequest(agents=[pb.AgentWindow(id=f"p{i}", positions=[
        pb.Observation(x=float(i % 12) + 0.3 * k, y=float(i // 12) + 0.01 * seed)
        for k in range(8)]) for i in range(n)])


class Gate:
    """Wraps a batcher's whole-batch runner: the first call blocks until `open()`."""

    def __init__(self, s: Running) -> None:
        self.batcher = s.core.batcher
        self.inner = self.batcher._run
        self.calls: list[int] = []
        self.entered, self.released = threading.Event(), threading.Event()
        self.batcher._run = self

    def __call__(self, jobs: list[Any]) -> Any:
        self.calls.append(len(jobs))
        if len(self.calls) == 1:
            self.entered.set()
            self.released.wait(30)
        return self.inner(jobs)

    def open(self) -> None:
        self.released.set()

    def restore(self) -> None:
        self.released.set()
        self.batcher._run = self.inner


@pytest.fixture
def gated(make_server: Any) -> Iterator[tuple[Running, Gate]]:
    s = make_server()
    gate = Gate(s)
    yield s, gate
    gate.restore()


def _busy(s: Running, gate: Gate) -> threading.Thread:
    """A window that holds the model thread until the gate opens."""
    t = threading.Thread(target=lambda: s.http.post("/v1/predict", json=GOOD))
    t.start()
    assert gate.entered.wait(30)
    return t


def test_a_rest_request_past_its_deadline_is_504_and_never_runs(gated):
    s, gate = gated
    busy = _busy(s, gate)
    r = s.http.post("/v1/predict", json=GOOD, headers={"X-Request-Timeout": "0.2"})
    assert r.status_code == 504 and r.json()["code"] == "DEADLINE_EXCEEDED"
    gate.open()
    busy.join(30)
    assert gate.calls == [1]  # the late one was dropped, not run
    assert labelled(s, "sattn_jobs_dropped_total", 'reason="deadline"') == 1
    assert s.http.post("/v1/predict", json=GOOD, headers={"X-Request-Timeout": "5"}).is_success


def test_a_bad_timeout_header_names_itself(server):
    for bad in ("0", "-1", "nan", "soon", "1e9", "1_0", "0x10", "infinity"):
        r = server.http.post("/v1/predict", json=GOOD, headers={"X-Request-Timeout": bad})
        assert r.status_code == 422 and r.json()["field"] == "X-Request-Timeout", bad


def test_a_session_frame_past_its_deadline_changes_nothing(gated):
    s, gate = gated
    sid = s.http.post("/v1/sessions").json()["session_id"]
    url = f"/v1/sessions/{sid}/frames"
    busy = _busy(s, gate)
    r = s.http.post(url, json={"t": 0.0, "detections": [{"id": "a", "x": 0, "y": 0}]},
                    headers={"X-Request-Timeout": "0.2"})
    assert r.status_code == 504
    gate.open()
    busy.join(30)
    assert s.http.get(f"/v1/sessions/{sid}").json()["steps"] == 0
    r = s.http.post(url, json={"t": 0.0, "detections": [{"id": "a", "x": 0, "y": 0}]})
    assert r.status_code == 200 and r.json()["steps"] == 1


def test_a_rest_client_that_disconnects_leaves_no_work_behind(gated):
    s, gate = gated
    busy = _busy(s, gate)
    body = (b'{"agents": [{"id": "a", "positions": [[0, 0], [0.4, 0]]}]}')
    host, port = s.url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port))) as sock:
        sock.sendall(b"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: application/json"
                     b"\r\nContent-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body)
        time.sleep(0.3)  # queued behind the busy window
    end = time.monotonic() + 10
    while labelled(s, "sattn_errors_total", 'kind="CANCELLED"') < 1 and time.monotonic() < end:
        time.sleep(0.02)
    gate.open()
    busy.join(30)
    assert s.http.get("/livez").is_success
    assert gate.calls == [1]
    assert labelled(s, "sattn_jobs_dropped_total", 'reason="cancelled"') == 1


def test_the_sdk_sends_its_timeout_and_gets_deadline_exceeded(gated):
    s, gate = gated
    busy = _busy(s, gate)
    with Client(s.url, timeout=0.3, reconnect_s=0) as c, pytest.raises(DeadlineExceeded) as e:
        c.predict({"a": [[0, 0], [0.4, 0]]})
    # the server's 504, not the client giving up: the header is a little shorter than its wait
    assert "passed before the model answered" in e.value.message
    end = time.monotonic() + 10
    while labelled(s, "sattn_jobs_dropped_total", 'reason="deadline"') < 1 and \
            time.monotonic() < end:
        time.sleep(0.02)  # the server drops it at the same deadline
    # its own deadline, from the header: without it the job would go as a disconnect
    assert labelled(s, "sattn_jobs_dropped_total", 'reason="deadline"') == 1
    gate.open()
    busy.join(30)
    assert gate.calls == [1]


def test_abandoned_big_windows_delay_a_small_request_by_at_most_one_chunk(engine):
    """Three 128-agent windows on the dense (all pairs) model whose callers give up after
    0.2 s: the model stops at the chunk under way, and a 2-agent request is answered next."""
    dense = Engine.load(default_checkpoint("all", head="rollout"), "cpu")
    s = Running(settings(), dense)
    try:
        calls = [s.grpc.Predict.future(crowd(128, i), timeout=0.2) for i in range(3)]
        for c in calls:
            with pytest.raises(grpc.RpcError) as e:
                c.result()
            assert e.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        before = labelled(s, "sattn_agent_steps_total", 'lane="window"')
        small = s.grpc.Predict(crowd(2), timeout=30)
        after = labelled(s, "sattn_agent_steps_total", 'lane="window"')
        assert len(small.agents) == 2
        # at most the chunk under way when they gave up (1 step of all 3 x 128 agents) and one
        # begun as the cancellations arrived; the whole windows would be 3 x 128 x 8
        assert after - before <= 2 * 3 * 128 + 2 * 8
        assert after < 3 * 128 * 8
    finally:
        s.close()


def test_session_steps_run_between_the_chunks_of_a_big_window(make_server):
    s = make_server()
    runner = s.core.batcher._runner
    events: list[str] = []

    class Watch:
        def __getattr__(self, name: str) -> Any:
            return getattr(runner, name)

        def start_windows(self, jobs: list[Any]) -> Any:
            events.append("start")
            return runner.start_windows(jobs)

        def advance(self, run: Any, steps: int) -> None:
            if events.count("advance") == 0:  # hold the first chunk until a step is queued
                end = time.monotonic() + 30
                while not s.core.batcher._steps and time.monotonic() < end:
                    time.sleep(0.005)
            events.append("advance")
            runner.advance(run, steps)

        def finish(self, run: Any) -> Any:
            events.append("finish")
            return runner.finish(run)

    s.core.batcher._runner = Watch()
    inner = s.core.batcher._run

    def steps(jobs: list[Any]) -> Any:
        events.append("steps")
        return inner(jobs)

    s.core.batcher._run = steps
    big = threading.Thread(target=lambda: s.grpc.Predict(crowd(128), timeout=60))
    big.start()
    end = time.monotonic() + 30
    while "start" not in events and time.monotonic() < end:
        time.sleep(0.005)
    sid = s.http.post("/v1/sessions").json()["session_id"]
    r = s.http.post(f"/v1/sessions/{sid}/frames",
                    json={"t": 0.0, "detections": [{"id": "a", "x": 0, "y": 0}]})
    big.join(60)
    assert r.status_code == 200
    assert events[0] == "start" and events[-1] == "finish"
    assert events.index("steps") < events.index("finish")  # served before the window ended
    assert events.count("advance") >= 2  # 128 agents x 8 steps, 256 agent-steps per chunk

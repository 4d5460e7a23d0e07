"""REST and gRPC on a real server: windows, sessions, health, metrics, generated code."""

from __future__ import annotations

import asyncio
import queue
import subprocess
import sys
import time
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from sattn_client.convert_json import prediction_from_json
from sattn_client.convert_pb import prediction_from_pb, session_from_pb, update_from_pb
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.types import Prediction

ROOT = Path(__file__).resolve().parents[2]

WINDOW = {"agents": [
    {"id": "p1", "positions": [[0.0, 0.0], [0.4, 0.0], [0.8, 0.05], [1.2, 0.1], [1.6, 0.1],
                               [2.0, 0.1], [2.4, 0.15], [2.8, 0.2]]},
    {"id": "p2", "positions": [[5.0, 1.0], None, [4.4, 1.0], [4.1, 1.1]]},
    {"id": "p3", "positions": [[1.0, 3.0]]},
], "samples": 3}


def window_pb(w: dict) -> pb.PredictRequest:
    return pb.PredictRequest(samples=w["samples"], agents=[pb.AgentWindow(id=a["id"], positions=[
        pb.Observation(missing=True) if p is None else pb.Observation(x=p[0], y=p[1])
        for p in a["positions"]]) for a in w["agents"]])


def means(p: Prediction) -> dict[str, np.ndarray]:
    return {a.id: np.array(a.mean) for a in p.agents}


def test_window_same_over_rest_and_grpc(server):
    r = server.http.post("/v1/predict", json=WINDOW)
    assert r.status_code == 200, r.text
    rest = prediction_from_json(r.json())
    rpc = prediction_from_pb(server.grpc.Predict(window_pb(WINDOW), timeout=10))
    assert rest.ids == rpc.ids == ["p1", "p2", "p3"]
    for a, b in zip(rest.agents, rpc.agents, strict=True):
        np.testing.assert_allclose(a.mean, b.mean, atol=1e-6)
        np.testing.assert_allclose(a.sigma, b.sigma, atol=1e-6)
        np.testing.assert_allclose(a.rho, b.rho, atol=1e-6)
        assert a.attention.keys() == b.attention.keys()


def test_window_prediction_holds_every_field(server):
    p = prediction_from_json(server.http.post("/v1/predict", json=WINDOW).json())
    assert p.t0 == 0.0 and p.dt == 0.4
    a = p.agent("p1")
    np.testing.assert_allclose(a.t, 0.4 * np.arange(1, 13), atol=1e-9)
    assert len(a.mean) == len(a.sigma) == len(a.rho) == 12
    assert len(a.samples) == 3 and all(len(s) == 12 for s in a.samples)
    assert set(a.attention) == {"p2", "p3"}
    assert abs(sum(a.attention.values()) - 1) < 1e-5
    assert all(s[0] > 0 and s[1] > 0 for s in a.sigma)
    # walking +x at 1 m/s: the first predicted point is about 0.4 m further on
    assert 3.0 < a.mean[0][0] < 3.4 and abs(a.mean[0][1] - 0.2) < 0.2
    lone = server.http.post("/v1/predict", json={"agents": [WINDOW["agents"][0]]}).json()
    assert lone["agents"][0]["attention"] == {} and lone["agents"][0]["samples"] == []


def test_session_fed_a_window_predicts_the_same(server):
    """Frames on the grid, agents joining late, in another order: the window's prediction.
    (A window's null step restarts that agent; a session coasts it instead, so p2 is left out.)"""
    agents = [a for a in WINDOW["agents"] if a["id"] != "p2"]
    window = prediction_from_json(server.http.post("/v1/predict", json={"agents": agents}).json())
    session = server.grpc.CreateSession(pb.CreateSessionRequest(), timeout=10)
    for k in range(8):
        dets = [pb.Detection(id=a["id"], x=a["positions"][i][0], y=a["positions"][i][1])
                for a in reversed(agents) if (i := k - (8 - len(a["positions"]))) >= 0]
        u = server.grpc.PushFrame(pb.Frame(session_id=session.session_id, t=0.4 * k,
                                           detections=dets), timeout=10)
    update = update_from_pb(u)
    assert update.steps == 8 and abs(update.prediction.t0 - 2.8) < 1e-9
    got = means(update.prediction)
    for i, m in means(window).items():
        np.testing.assert_allclose(got[i], m, atol=1e-5)


def test_grpc_session_lifecycle(server):
    s = server.grpc.CreateSession(pb.CreateSessionRequest(), timeout=10)
    info = session_from_pb(server.grpc.GetSession(pb.GetSessionRequest(session_id=s.session_id)))
    assert info.steps == 0 and info.tracks == () and info.prediction is None
    assert info.t0 is None  # no frame yet: told apart from a first frame at t = 0
    assert not server.grpc.GetSession(pb.GetSessionRequest(session_id=s.session_id),
                                      timeout=10).HasField("t0")
    assert server.http.get(f"/v1/sessions/{s.session_id}").json()["t0"] is None
    server.grpc.DeleteSession(pb.DeleteSessionRequest(session_id=s.session_id), timeout=10)
    try:
        server.grpc.GetSession(pb.GetSessionRequest(session_id=s.session_id), timeout=10)
        raise AssertionError("deleted session still there")
    except grpc.RpcError as err:
        assert err.code() == grpc.StatusCode.NOT_FOUND and "deleted" in err.details()


def test_stream_answers_every_frame_and_survives_a_bad_one(server):
    frames = [pb.Frame(t=0.1 * k, detections=[pb.Detection(id="a", x=0.1 * k, y=0.0)])
              for k in range(10)]
    frames[5] = pb.Frame(t=0.5, detections=[pb.Detection(id="a", x=float("nan"), y=0.0)])
    updates = list(server.grpc.StreamFrames(iter(frames), timeout=30))
    assert len(updates) == 10
    sid = updates[0].session_id
    assert sid and all(u.session_id == sid for u in updates)
    bad = updates[5].error
    assert bad.code == "INVALID_ARGUMENT" and "detections[0].x" in bad.message
    assert [u.steps for u in updates if not u.error.code] == [1, 1, 1, 1, 2, 2, 2, 3, 3]
    assert abs(updates[9].prediction.t0 - 0.8) < 1e-9
    # the refused frame's update still carries the unchanged session's steps and prediction
    assert bad.field == "detections[0].x" and updates[5].steps == updates[4].steps == 2
    assert updates[5].prediction == updates[4].prediction


@pytest.mark.parametrize("where", ["model", "servicer"])
def test_a_frame_whose_processing_fails_gets_internal_and_the_stream_goes_on(
    make_server, monkeypatch, where
):
    """A failure that is no SattnError refuses that frame only, whether it comes from the
    model (the batcher's model call raising, once: the core turns it into INTERNAL) or from
    the servicer itself (reading the frame raising, once: StreamFrames' own last resort). Its
    update carries INTERNAL with the unchanged session; the stream and the session go on."""
    from sattn.service import grpc_api

    s = make_server()
    run, read = s.core.batcher._run, grpc_api.frame_from_pb

    def broken_once(*args):
        if where == "model":
            s.core.batcher._run = run
        else:
            monkeypatch.setattr(grpc_api, "frame_from_pb", read)
        raise RuntimeError("CUDA error: an illegal memory access was encountered")

    def break_next() -> None:
        if where == "model":
            s.core.batcher._run = broken_once
        else:
            monkeypatch.setattr(grpc_api, "frame_from_pb", broken_once)

    sent: queue.Queue[pb.Frame | None] = queue.Queue()
    call = s.grpc.StreamFrames(iter(sent.get, None), timeout=30)
    errors = s.metric('sattn_errors_total{kind="INTERNAL"}')
    updates = []
    for k, t in enumerate((0.0, 0.4, 0.8, 1.2)):  # each frame completes one grid step
        if k == 2:  # after the update of 0.4 came back: the next frame fails
            break_next()
        sent.put(pb.Frame(t=t, detections=[pb.Detection(id="a", x=t, y=0.0),
                                           pb.Detection(id="b", x=3.0, y=t)]))
        updates.append(next(call))
    sent.put(None)
    assert list(call) == []  # the stream ends when the frames do, without an error
    ok, failed = updates[1], updates[2]
    assert failed.error.code == "INTERNAL"
    assert failed.error.message == "internal error: RuntimeError"  # no internals leak
    assert failed.session_id == ok.session_id and failed.t == pytest.approx(0.8)
    assert failed.steps == ok.steps == 2 and failed.prediction == ok.prediction
    assert s.metric('sattn_errors_total{kind="INTERNAL"}') == errors + 1
    # the next frame fills the grid step of the refused one (0.8) and its own (1.2)
    after = updates[3]
    assert not after.error.code and after.session_id == ok.session_id and after.steps == 4
    assert after.prediction.t0 == pytest.approx(1.2)
    assert s.core.batcher._run is run and grpc_api.frame_from_pb is read


def test_health_readiness_and_reflection(server):
    assert server.http.get("/livez").status_code == 200
    assert server.http.get("/readyz").json() == {"status": "ready"}
    for path in ("/livez", "/readyz"):  # a load balancer's HEAD check: the status, no body
        r = server.http.head(path)
        assert r.status_code == 200 and r.content == b""
    checks = health_pb2_grpc.HealthStub(server.channel)
    for name in ("", "sattn.v1.Predictor"):
        r = checks.Check(health_pb2.HealthCheckRequest(service=name), timeout=10)
        assert r.status == health_pb2.HealthCheckResponse.SERVING
    listed = checks.List(health_pb2.HealthListRequest(), timeout=10).statuses
    assert {n: r.status for n, r in listed.items()} == {
        "": health_pb2.HealthCheckResponse.SERVING,
        "sattn.v1.Predictor": health_pb2.HealthCheckResponse.SERVING}
    refl = reflection_pb2_grpc.ServerReflectionStub(server.channel)
    req = reflection_pb2.ServerReflectionRequest(list_services="")
    names = {s.name for r in refl.ServerReflectionInfo(iter([req]), timeout=10)
             for s in r.list_services_response.service}
    assert {"sattn.v1.Predictor", "grpc.health.v1.Health"} <= names
    # reflection v1 too (what current grpcurl and Postman ask for): the same messages
    v1 = server.channel.stream_stream(
        "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
        request_serializer=reflection_pb2.ServerReflectionRequest.SerializeToString,
        response_deserializer=reflection_pb2.ServerReflectionResponse.FromString)
    reqs = [req, reflection_pb2.ServerReflectionRequest(file_containing_symbol="sattn.v1.Frame")]
    listed, found = list(v1(iter(reqs), timeout=10))
    assert {s.name for s in listed.list_services_response.service} == names
    assert found.file_descriptor_response.file_descriptor_proto
    # every service listed can be described (grpcurl describe stops at the first that cannot)
    for call in (v1, refl.ServerReflectionInfo):
        asks = [reflection_pb2.ServerReflectionRequest(file_containing_symbol=n) for n in names]
        for name, r in zip(names, call(iter(asks), timeout=10), strict=True):
            assert r.file_descriptor_response.file_descriptor_proto, (name, r.error_response)
    # and so can a method by its full name (`grpcurl describe sattn.v1.Predictor.Predict`),
    # while a method that does not exist is not found
    asks = [reflection_pb2.ServerReflectionRequest(file_containing_symbol=n) for n in
            ("sattn.v1.Predictor.StreamFrames", "sattn.v1.Predictor.Nope")]
    method, nope = list(v1(iter(asks), timeout=10))
    assert method.file_descriptor_response.file_descriptor_proto
    assert nope.error_response.error_code == grpc.StatusCode.NOT_FOUND.value[0]
    assert "/v1/predict" in server.http.get("/openapi.json").json()["paths"]
    assert server.http.get("/docs").status_code == 200


def test_shutdown_fails_readiness_first_then_refuses_work(make_server):
    s = make_server(drain_delay_s=1.5, grace_s=0.5)
    checks = health_pb2_grpc.HealthStub(s.channel)
    stopping = asyncio.run_coroutine_threadsafe(s.service.stop(), s.loop)
    time.sleep(0.5)  # within the drain delay: not ready, but still serving
    r = s.http.get("/readyz")
    assert r.status_code == 503 and r.json()["status"] == "draining"
    assert s.http.head("/readyz").status_code == 503
    status = checks.Check(health_pb2.HealthCheckRequest(service="sattn.v1.Predictor"), timeout=5)
    assert status.status == health_pb2.HealthCheckResponse.NOT_SERVING
    assert s.http.post("/v1/predict", json=WINDOW).status_code == 200
    s.core.draining = True  # (as after the delay) new work gets 503 with Retry-After
    r = s.http.post("/v1/predict", json=WINDOW)
    assert r.status_code == 503 and r.headers["retry-after"]
    stopping.result(10)


def test_generated_code_matches_the_proto():
    r = subprocess.run([sys.executable, str(ROOT / "scripts/gen_proto.py"), "--check"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_baseline_checkpoint_serves_windows_and_sessions():
    """SATTN_MODEL may name a baseline: no attention (an empty map), sessions step the same."""
    from sattn.model.checkpoint import default_checkpoint
    from sattn.service.engine import Engine

    from .conftest import Running, settings

    r = Running(settings(), Engine.load(default_checkpoint("zara1", "social-lstm"), "cpu"))
    try:
        agents = [a for a in WINDOW["agents"] if a["id"] != "p2"]
        resp = r.http.post("/v1/predict", json={"agents": agents, "samples": 2})
        assert resp.status_code == 200, resp.text
        window = prediction_from_json(resp.json())
        assert all(not a.attention for a in window.agents)
        sid = r.http.post("/v1/sessions", json={}).json()["session_id"]
        for k in range(8):
            dets = [{"id": a["id"], "x": a["positions"][i][0], "y": a["positions"][i][1]}
                    for a in agents if (i := k - (8 - len(a["positions"]))) >= 0]
            u = r.http.post(f"/v1/sessions/{sid}/frames", json={"t": 0.4 * k, "detections": dets})
            assert u.status_code == 200, u.text
        got = means(prediction_from_json(u.json()))
        for i, m in means(window).items():
            np.testing.assert_allclose(got[i], m, atol=1e-5)
    finally:
        r.close()


def test_rest_connections_send_without_waiting_for_acks(server):
    """Nagle off on every accepted HTTP connection: a keep-alive client would otherwise wait
    for a delayed ACK (about 40 ms) between a response's headers and its body."""
    import socket

    with httpx.Client(base_url=server.url) as c:
        assert c.get("/livez").status_code == 200
        conns = server.service.http.server_state.connections
        socks = [p.transport.get_extra_info("socket") for p in conns]
        assert socks and all(
            s.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) for s in socks)


def test_a_sessions_prediction_is_encoded_once_per_wire_while_it_is_the_latest(make_server):
    """Predictor.encoded: the frames between two steps answer with one encoding per wire,
    kept on the session; a new step's prediction is encoded afresh and the old one dropped; a
    released session keeps nothing."""
    from sattn_client.convert_pb import prediction_to_pb
    from sattn_client.types import Detection, Frame

    s = make_server()
    core = s.core
    sid = core.create_session().session_id

    def push(t: float):
        return s.run(core.push(sid, Frame(t, (Detection("a", t, 0.0),))))

    def encoded(u, wire="grpc"):
        return s.run(core.encoded(sid, u.prediction, wire, prediction_to_pb))

    first = push(0.0)
    m = encoded(first)
    between = push(0.1)  # no step: the same prediction, the same message
    assert between.prediction is first.prediction and encoded(between) is m
    assert encoded(first, "other") is not m  # (each wire its own)
    stepped = push(0.4)
    fresh = encoded(stepped)
    assert fresh is not m and fresh.t0 == pytest.approx(0.4)
    assert core.store.find(sid).encoded.keys() == {"grpc"}  # the old step's are gone
    core.delete_session(sid)
    assert encoded(stepped) is not fresh  # encoded, not kept


def test_an_open_stream_ends_unavailable_when_the_server_drains(make_server):
    """A robot's stream does not wait out the grace: once the drain begins, it ends with
    UNAVAILABLE, which gRPC clients take as "reconnect" (the SDK does, and heals)."""
    s = make_server(drain_delay_s=0.2, grace_s=10)
    frames: queue.Queue = queue.Queue()
    call = s.grpc.StreamFrames(iter(frames.get, None), timeout=30)
    frames.put(pb.Frame(t=0.0, detections=[pb.Detection(id="a", x=0.0, y=0.0)]))
    first = next(call)
    assert first.session_id and not first.HasField("error")
    began = time.monotonic()
    stopping = asyncio.run_coroutine_threadsafe(s.service.stop(), s.loop)
    with pytest.raises(grpc.RpcError) as e:
        next(call)  # no frame sent: the stream ends on its own
    assert e.value.code() == grpc.StatusCode.UNAVAILABLE
    assert time.monotonic() - began < 5  # not after the 10 s grace
    frames.put(None)
    stopping.result(20)


def test_a_call_about_another_session_than_its_routing_metadata_is_refused(server):
    """The proxy routes a gRPC session call by its metadata x-sattn-session: a message naming
    another session may be on the wrong replica, so it is refused, and changes nothing."""
    for sid in ("route-a", "route-b"):
        server.grpc.CreateSession(pb.CreateSessionRequest(session_id=sid), timeout=10,
                                  metadata=(("x-sattn-session", sid),))
    frame = pb.Frame(session_id="route-b", t=0.0, detections=[pb.Detection(id="p", x=1, y=2)])
    with pytest.raises(grpc.RpcError) as e:
        server.grpc.PushFrame(frame, timeout=10, metadata=(("x-sattn-session", "route-a"),))
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "x-sattn-session" in e.value.details()
    (u,) = server.grpc.StreamFrames(iter([frame]), timeout=10,
                                    metadata=(("x-sattn-session", "route-a"),))
    assert u.error.code == "INVALID_ARGUMENT" and u.error.field == "session_id"
    for sid in ("route-a", "route-b"):
        got = server.grpc.GetSession(pb.GetSessionRequest(session_id=sid), timeout=10,
                                     metadata=(("x-sattn-session", sid),))
        assert got.steps == 0 and not got.tracks
    # the same frame under its own session's metadata is taken
    ok = server.grpc.PushFrame(frame, timeout=10, metadata=(("x-sattn-session", "route-b"),))
    assert not ok.HasField("error")
    # a stream routed by its metadata is that session's, when its frames name none: not a new
    # session opened on whichever replica the metadata routed it to
    open_before = server.metric("sattn_sessions_active")
    anon = pb.Frame(t=0.4, detections=[pb.Detection(id="p", x=1.4, y=2)])
    (u,) = server.grpc.StreamFrames(iter([anon]), timeout=10,
                                    metadata=(("x-sattn-session", "route-b"),))
    assert u.session_id == "route-b" and not u.HasField("error") and u.steps == 2
    (u,) = server.grpc.StreamFrames(iter([anon]), timeout=10,
                                    metadata=(("x-sattn-session", "route-lost"),))
    assert (u.session_id, u.error.code) == ("route-lost", "NOT_FOUND")
    assert server.metric("sattn_sessions_active") == open_before


def test_once_draining_rest_refuses_new_connections_and_closes_its_own(make_server):
    """nginx does not read readiness: while the replica finishes its calls in flight (held open
    here), its REST port refuses new connections and closes its idle ones, so that a proxy's
    call or retry goes to the next replica rather than back to this one."""
    s = make_server(drain_delay_s=0.2, grace_s=5)
    grpc_stop = s.service.grpc.stop

    async def slow_stop(grace: float) -> None:  # as if a call were still in flight
        await asyncio.sleep(2.0)
        await grpc_stop(grace)

    s.service.grpc.stop = slow_stop
    kept = httpx.Client(base_url=s.url, timeout=5)
    assert kept.post("/v1/predict", json=WINDOW).status_code == 200  # (a kept-alive connection)
    stopping = asyncio.run_coroutine_threadsafe(s.service.stop(), s.loop)
    end = time.monotonic() + 5
    while not s.core.draining:
        assert time.monotonic() < end
        time.sleep(0.02)
    time.sleep(0.1)
    with pytest.raises(httpx.TransportError):  # its connection closed, a new one refused
        kept.post("/v1/predict", json=WINDOW)
    with pytest.raises(httpx.ConnectError):
        httpx.post(f"{s.url}/v1/predict", json=WINDOW, timeout=2)
    kept.close()
    stopping.result(20)

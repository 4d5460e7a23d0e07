"""gRPC calls that a stub does not make but a hostile or broken client can: a unary call with
no message or two, garbage to health and reflection, huge ids in a routed call, a stream's
first frame that is not taken, and which session a stream's frames without an id reach."""

from __future__ import annotations

import logging
import threading
import time

import grpc
import pytest
from grpc_health.v1 import health_pb2
from grpc_reflection.v1alpha import reflection_pb2
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.types import SESSION_HEADER

REQ = pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[
    pb.Observation(x=0.0, y=0.0), pb.Observation(x=0.4, y=0.0)])])


def _raw(server, path: str, streaming: bool = True):
    """A call to `path` that sends bytes as they are, as a stream of requests."""
    make = server.channel.stream_unary if streaming else server.channel.unary_unary
    return make(path, request_serializer=None, response_deserializer=None)


@pytest.mark.parametrize("path", ["/sattn.v1.Predictor/Predict",
                                  "/sattn.v1.Predictor/GetSession",
                                  "/grpc.health.v1.Health/Check"])
def test_a_unary_call_with_no_message_is_invalid_argument_and_one_is_answered_at_once(
        server, path):
    # grpcio's asyncio server left a call half-closed without a message unanswered for ever
    with pytest.raises(grpc.RpcError) as e:
        _raw(server, path)(iter([]), timeout=10)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT, e.value.details()
    assert "no message" in e.value.details()
    # a message that the client does not follow with its half-close is answered all the same
    message = {"Predict": REQ.SerializeToString(), "Check": b"",
               "GetSession": pb.GetSessionRequest(session_id="nope").SerializeToString()}[
        path.rsplit("/", 1)[1]]
    answered = threading.Event()

    def requests():
        yield message
        answered.wait(10)  # (the client half-closes only once it has its answer)

    call = _raw(server, path).future(requests(), timeout=10)
    try:
        call.result(timeout=8)
    except grpc.RpcError as err:  # (GetSession of a session that does not exist)
        assert err.code() == grpc.StatusCode.NOT_FOUND and "GetSession" in path
    finally:
        answered.set()


def test_garbage_to_health_and_reflection_is_invalid_argument(server):
    garbage = b"\xff\xff\xff"
    for path in ("/grpc.health.v1.Health/Check", "/grpc.health.v1.Health/List"):
        with pytest.raises(grpc.RpcError) as e:
            _raw(server, path, streaming=False)(garbage, timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT, e.value.details()
    for path in ("/grpc.health.v1.Health/Watch",
                 "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
                 "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo"):
        call = server.channel.stream_stream(path, request_serializer=None,
                                            response_deserializer=None)
        with pytest.raises(grpc.RpcError) as e:
            list(call(iter([garbage]), timeout=10))
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT, e.value.details()
    # the proper calls still work: Watch answers its first status, reflection lists
    watch = server.channel.unary_stream(
        "/grpc.health.v1.Health/Watch",
        request_serializer=health_pb2.HealthCheckRequest.SerializeToString,
        response_deserializer=health_pb2.HealthCheckResponse.FromString)
    first = next(iter(watch(health_pb2.HealthCheckRequest(), timeout=2)))
    assert first.status == health_pb2.HealthCheckResponse.SERVING
    refl = server.channel.stream_stream(
        "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
        request_serializer=reflection_pb2.ServerReflectionRequest.SerializeToString,
        response_deserializer=reflection_pb2.ServerReflectionResponse.FromString)
    listed = list(refl(iter([reflection_pb2.ServerReflectionRequest(list_services="")]),
                       timeout=10))
    assert listed[0].list_services_response.service


def test_a_routed_call_with_a_huge_id_is_refused_in_a_short_message(server, caplog):
    # the refusal quoted both ids whole: 5000 characters made its trailers too large for the
    # client (RESOURCE_EXHAUSTED), and a megabyte of id in a stream ended the stream; the
    # request log, whole too
    huge = "x" * 5000
    with caplog.at_level(logging.INFO):
        with pytest.raises(grpc.RpcError) as e:
            server.grpc.GetSession(pb.GetSessionRequest(session_id=huge), timeout=10,
                                   metadata=((SESSION_HEADER, "abc"),))
        end = time.monotonic() + 5  # (the line is written once the call has ended)
        while not (logged := [r for r in caplog.records if r.name == "sattn.requests"
                              and getattr(r, "method", "") == "GetSession"]):
            assert time.monotonic() < end, "the call was not logged"
            time.sleep(0.05)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert len(e.value.details()) < 600
    assert all(len(r.session_id) <= 131 for r in logged)  # type: ignore[attr-defined]  (128 + ...)
    ups = list(server.grpc.StreamFrames(iter([pb.Frame(session_id="\0" * (1 << 19), t=0.0),
                                              pb.Frame(session_id="abc", t=0.0)]),
                                        timeout=10, metadata=((SESSION_HEADER, "abc"),)))
    assert len(ups) == 2 and ups[0].error.code == "INVALID_ARGUMENT"
    assert len(ups[0].SerializeToString()) < 4096


def test_a_streams_first_frame_that_is_not_taken_leaves_no_session(make_server):
    s = make_server()
    run = s.core.batcher._run

    def broken(jobs):
        raise RuntimeError("out of memory")

    before = s.metric("sattn_sessions_active")
    s.core.batcher._run = broken
    try:
        frame = pb.Frame(t=0.0, detections=[pb.Detection(id="a", x=0.0, y=0.0)])
        ups = list(s.grpc.StreamFrames(iter([frame]), timeout=10))
    finally:
        s.core.batcher._run = run
    assert len(ups) == 1 and ups[0].error.code == "INTERNAL" and not ups[0].session_id
    assert s.metric("sattn_sessions_active") == before  # (it opened one, known to nobody)
    # and the stream's next frame opens its session as a first frame does
    calls: list[int] = []

    def once(jobs):
        calls.append(len(jobs))
        return broken(jobs) if len(calls) == 1 else run(jobs)

    s.core.batcher._run = once
    try:
        ups = list(s.grpc.StreamFrames(iter([frame, pb.Frame(t=0.4, detections=[
            pb.Detection(id="a", x=0.4, y=0.0)])]), timeout=10))
    finally:
        s.core.batcher._run = run
    assert ups[0].error.code == "INTERNAL" and not ups[0].session_id
    assert not ups[1].error.code and ups[1].session_id and ups[1].steps == 1
    assert s.metric("sattn_sessions_active") == before + 1


def test_frames_without_an_id_go_to_the_first_session_the_stream_named(server):
    for sid in ("first-named", "named-later"):
        assert server.http.put(f"/v1/sessions/{sid}").is_success
    det = [pb.Detection(id="a", x=0.0, y=0.0)]
    ups = list(server.grpc.StreamFrames(iter([
        pb.Frame(session_id="first-named", t=1.0, detections=det),
        pb.Frame(session_id="named-later", t=1.0, detections=det),
        pb.Frame(t=2.0, detections=det)]), timeout=10))
    assert [u.session_id for u in ups] == ["first-named", "named-later", "first-named"]
    assert not any(u.error.code for u in ups)


def test_behind_the_proxy_a_session_without_an_id_opens_where_it_was_routed(server):
    """The proxy sends the key it hashed a call by as x-sattn-route (deploy/nginx.conf): a
    session opened without an id takes it, and a session call without x-sattn-session, which
    the proxy could only send to a replica at random, is refused every time; straight to a
    replica (no x-sattn-route) both work as before."""
    g = server.grpc
    made = g.CreateSession(pb.CreateSessionRequest(), metadata=(("x-sattn-route", "k1"),),
                           timeout=10)
    assert made.session_id == "k1"
    named = g.CreateSession(pb.CreateSessionRequest(), metadata=((SESSION_HEADER, "h1"),
                                                                 ("x-sattn-route", "h1")),
                            timeout=10)
    assert named.session_id == "h1"
    for sid in ("k1", "h1"):
        with pytest.raises(grpc.RpcError) as e:
            g.GetSession(pb.GetSessionRequest(session_id=sid),
                         metadata=(("x-sattn-route", "other"),), timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert SESSION_HEADER in e.value.details()
        assert g.GetSession(pb.GetSessionRequest(session_id=sid), metadata=(
            (SESSION_HEADER, sid), ("x-sattn-route", sid)), timeout=10).session_id == sid
        assert g.GetSession(pb.GetSessionRequest(session_id=sid), timeout=10).session_id == sid
    # a key taken already, or not a valid id, is not used: a server-made id
    again = g.CreateSession(pb.CreateSessionRequest(), metadata=(("x-sattn-route", "k1"),),
                            timeout=10)
    assert again.session_id not in ("k1", "")
    odd = g.CreateSession(pb.CreateSessionRequest(), metadata=(("x-sattn-route", "a b"),),
                          timeout=10)
    assert odd.session_id not in ("a b", "")
    # the metadata given twice: nginx (from 1.23) hashes the values joined, the replica would
    # read the first; refused, with or without an id in the message
    for req in (pb.CreateSessionRequest(), pb.CreateSessionRequest(session_id="h1")):
        with pytest.raises(grpc.RpcError) as e:
            g.CreateSession(req, metadata=((SESSION_HEADER, "h1"), ("x-sattn-route", "h1, h1")),
                            timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "give it once" in e.value.details()
    # a stream: its first frame without an id opens the session under the stream's key, and
    # its later frames reach it; a frame naming another session is refused in its update
    frames = [pb.Frame(t=0.4 * k, detections=[pb.Detection(id="a", x=0.4 * k)]) for k in range(3)]
    frames.append(pb.Frame(session_id="k1", t=5.0))
    ups = list(g.StreamFrames(iter(frames), metadata=(("x-sattn-route", "s1"),), timeout=10))
    assert [u.session_id for u in ups[:3]] == ["s1"] * 3 and ups[2].steps == 3
    assert not any(u.error.code for u in ups[:3])
    assert ups[3].error.code == "INVALID_ARGUMENT" and ups[3].error.field == SESSION_HEADER

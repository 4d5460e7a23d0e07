"""Bad input: a clear error naming the field, the session exactly as it was, no crash."""

from __future__ import annotations

import asyncio

import grpc
import httpx
import pytest
from sattn_client._wire import update_error
from sattn_client.proto import predictor_pb2 as pb

GOOD = {"agents": [{"id": "p1", "positions": [[0.0, 0.0], [0.4, 0.0]]}]}

BAD_WINDOWS = [
    ({"agents": [{"id": "p1", "positions": [[0.0, float("nan")]]}]}, "agents[0].positions[0]"),
    ({"agents": [{"id": "p1", "positions": [[0.0, 1e400]]}]}, "agents[0].positions[0]"),
    ({"agents": [{"id": "p1", "positions": [[0.0, 0.0, 1.0]]}]}, "agents[0].positions[0]"),
    ({"agents": [{"id": "p1", "positions": [[0.0, 0.0], [None, 0.0]]}]}, "agents[0].positions[1]"),
    ({"agents": [{"id": "p1", "positions": [[0.0, "0"]]}]}, "agents[0].positions[0]"),
    ({"agents": [{"id": "p1", "positions": [[0.0, 0.0]] * 9}]}, "agents[0].positions"),
    ({"agents": [{"id": "p1", "positions": []}]}, "agents[0].positions"),
    ({"agents": [{"id": "p1", "positions": [[0.0, 0.0], None]}]}, "agents[0].positions"),
    ({"agents": [{"id": "p1", "positions": [[0, 0]]}, {"id": "p1", "positions": [[1, 1]]}]},
     "agents[1].id"),
    ({"agents": [{"id": "", "positions": [[0, 0]]}]}, "agents[0].id"),
    ({"agents": [{"id": "p1", "positions": [[0, 0]]}], "samples": 21}, "samples"),
    ({"agents": [{"id": "p1", "positions": [[0, 0]]}], "samples": -1}, "samples"),
    ({"agents": [{"id": "p1", "positions": [[0, 0]], "speed": 1}]}, "agents[0].speed"),
    ({"agents": [{"id": "p1", "positions": "here"}]}, "agents[0].positions"),
    ({"agents": [{"id": f"p{i}", "positions": [[i, 0]]} for i in range(129)]}, "agents"),
    ({}, "agents"),
]


def problem(r: httpx.Response, status: int, field: str | None) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/problem+json"
    body = r.json()
    assert body["status"] == status and body["detail"]
    if field is not None:
        assert body["field"] == field and field in body["detail"], body
    return body


@pytest.mark.parametrize(("body", "field"), BAD_WINDOWS)
def test_bad_windows_get_422_naming_the_field(server, body, field):
    import json

    r = server.http.post("/v1/predict", content=json.dumps(body),
                         headers={"content-type": "application/json"})
    problem(r, 422, field)


def test_bad_windows_over_grpc_are_invalid_argument(server):
    cases = [
        pb.PredictRequest(agents=[pb.AgentWindow(id="p1", positions=[
            pb.Observation(x=float("inf"), y=0)])]),
        pb.PredictRequest(agents=[pb.AgentWindow(id="p1", positions=[pb.Observation()] * 9)]),
        pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[pb.Observation()]),
                                  pb.AgentWindow(id="a", positions=[pb.Observation()])]),
        pb.PredictRequest(samples=99, agents=[pb.AgentWindow(id="a", positions=[
            pb.Observation()])]),
    ]
    for req, field in zip(cases, ["agents[0].positions[0]", "agents[0].positions",
                                  "agents[1].id", "samples"], strict=True):
        with pytest.raises(grpc.RpcError) as e:
            server.grpc.Predict(req, timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and field in e.value.details()
    assert server.http.post("/v1/predict", json=GOOD).status_code == 200


def test_bad_frames_leave_the_session_as_it_was(server):
    sid = server.http.post("/v1/sessions").json()["session_id"]
    url = f"/v1/sessions/{sid}/frames"
    for t in (0.0, 0.4, 0.5):
        assert server.http.post(url, json={"t": t, "detections": [
            {"id": "a", "x": t, "y": 0.0}, {"id": "b", "x": 1.0, "y": t}]}).status_code == 200
    before = server.http.get(f"/v1/sessions/{sid}").json()
    nan, inf = float("nan"), float("inf")
    import json

    cases = [
        ({"t": 0.9, "detections": [{"id": "a", "x": nan, "y": 0}]}, 422, "detections[0].x"),
        ({"t": 0.9, "detections": [{"id": "a", "x": 0, "y": inf}]}, 422, "detections[0].y"),
        ({"t": 0.9, "detections": [{"id": "a", "x": 0, "y": 0}, {"id": "a", "x": 1, "y": 1}]},
         422, "detections[1].id"),
        ({"t": 0.9, "detections": [{"id": f"p{i}", "x": i, "y": 0} for i in range(129)]}, 422,
         "detections"),
        ({"t": 0.9, "detections": [{"id": "a", "x": 0}]}, 422, "detections[0].y"),
        ({"t": 0.9, "detections": [], "colour": "red"}, 422, "colour"),
        ({"t": nan, "detections": []}, 422, "t"),
        ({"t": 0.9, "detections": [], "samples": 50}, 422, "samples"),
        ({"t": 0.45, "detections": []}, 409, "t"),  # time going backwards
        ({"t": 0.5, "detections": []}, 409, "t"),  # ... or standing still
    ]
    for body, status, field in cases:
        r = server.http.post(url, content=json.dumps(body),
                             headers={"content-type": "application/json"})
        problem(r, status, field)
        assert server.http.get(f"/v1/sessions/{sid}").json() == before
    # the same over gRPC
    for f, code in [
        (pb.Frame(session_id=sid, t=0.3), grpc.StatusCode.FAILED_PRECONDITION),
        (pb.Frame(session_id=sid, t=0.9, detections=[pb.Detection(id="a", x=nan)]),
         grpc.StatusCode.INVALID_ARGUMENT),
        (pb.Frame(session_id="nope", t=0.9), grpc.StatusCode.NOT_FOUND),
    ]:
        with pytest.raises(grpc.RpcError) as e:
            server.grpc.PushFrame(f, timeout=10)
        assert e.value.code() == code
    assert server.http.get(f"/v1/sessions/{sid}").json() == before
    ok = server.http.post(url, json={"t": 0.9, "detections": [{"id": "a", "x": 0.9, "y": 0}]})
    assert ok.status_code == 200 and ok.json()["steps"] == before["steps"] + 1


def test_unknown_sessions_are_404(server):
    problem(server.http.get("/v1/sessions/nope"), 404, "session_id")
    problem(server.http.delete("/v1/sessions/nope"), 404, "session_id")
    problem(server.http.post("/v1/sessions/nope/frames", json={"t": 0, "detections": []}), 404,
            "session_id")


def test_limits_on_sessions_and_tracks(make_server):
    s = make_server(max_sessions=2, max_agents=3, track_coast_s=1.2)
    a = s.http.post("/v1/sessions").json()["session_id"]
    s.http.post("/v1/sessions")
    problem(s.http.post("/v1/sessions"), 429, None)
    with pytest.raises(grpc.RpcError) as e:
        s.grpc.CreateSession(pb.CreateSessionRequest(), timeout=10)
    assert e.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    url = f"/v1/sessions/{a}/frames"
    dets = [{"id": i, "x": float(k), "y": 0.0} for k, i in enumerate("abc")]
    assert s.http.post(url, json={"t": 0.0, "detections": dets}).status_code == 200
    # a, b, c would coast while d, e, f arrive: six tracks, more than MAX_AGENTS. Detections
    # come first (refusing the frame would refuse every later one too: the session could
    # never step past 0.4 s for a, b, c to coast out); those missing leave early.
    new = [{"id": i, "x": float(k), "y": 5.0} for k, i in enumerate("def")]
    r = s.http.post(url, json={"t": 0.4, "detections": new})
    assert r.status_code == 200 and [g["id"] for g in r.json()["agents"]] == list("def")
    # a comes back while d, e, f coast: a and two of them (the same age: in slot order) stay
    s.http.post(url, json={"t": 0.8, "detections": [dets[0]]})
    tracks = s.http.get(f"/v1/sessions/{a}").json()["tracks"]
    assert sorted(t["id"] for t in tracks) == ["a", "d", "e"]


def test_a_crowd_renamed_by_its_tracker_is_followed_not_refused(make_server):
    """A tracker that renames a crowd of more than half MAX_AGENTS (its old names coasting):
    every frame was refused with 429 and the session never stepped again, even after a long
    gap (the old tracks could not coast out of a step that was never taken)."""
    s = make_server(max_agents=128)
    sid = s.http.post("/v1/sessions").json()["session_id"]
    url = f"/v1/sessions/{sid}/frames"

    def crowd(name: str, t: float) -> dict:
        return {"t": t, "detections": [{"id": f"{name}{k}", "x": 0.5 * k + 0.4 * t, "y": 0.0}
                                       for k in range(100)]}

    assert s.http.post(url, json=crowd("A", 0.0)).status_code == 200
    for k in range(1, 18):  # 10 Hz, the same people as B*
        r = s.http.post(url, json=crowd("B", round(0.1 * k, 9)))
        assert r.status_code == 200, r.text
        info = s.http.get(f"/v1/sessions/{sid}").json()
        assert len(info["tracks"]) <= 128
        if k == 4:  # step 0.4: the B tracks, and as many A tracks as there is room for
            assert sorted(t["id"][0] for t in info["tracks"]) == ["A"] * 28 + ["B"] * 100
    # step 1.6: the A tracks have coasted out (1.2 s), the session went on stepping
    assert info["steps"] == 5 and {t["id"][0] for t in info["tracks"]} == {"B"}


def test_frames_between_two_steps_with_new_ids_each_keep_no_more_than_a_crowd(make_server):
    """Each frame within one grid step, with fresh ids: the ids seen were kept without bound
    (frame by frame slower, holding the event loop; memory freed only with the session)."""
    s = make_server(max_agents=8)
    sid = s.http.post("/v1/sessions").json()["session_id"]
    for k in range(40):
        dets = [{"id": f"f{k}-{j}", "x": float(j), "y": 0.0} for j in range(8)]
        r = s.http.post(f"/v1/sessions/{sid}/frames", json={"t": 1e-3 * k, "detections": dets})
        assert r.status_code == 200
    session = s.core.store.find(sid)
    assert len(session.crowd.seen) <= 8 + len(session.crowd.slots)
    assert {f"f39-{j}" for j in range(8)} <= session.crowd.seen.keys()  # the latest stay


def test_bodies_over_the_limit_get_413(make_server):
    s = make_server(max_body_bytes=2048)
    big = {"agents": [{"id": f"p{i}", "positions": [[0.0, 0.0]] * 8} for i in range(40)]}
    problem(s.http.post("/v1/predict", json=big), 413, "body")

    def chunks():
        yield b'{"agents": ['
        for i in range(100):
            yield b'{"id": "p%d", "positions": [[0, 0]]},' % i
        yield b'{"id": "last", "positions": [[0, 0]]}]}'

    problem(s.http.post("/v1/predict", content=chunks(),
                        headers={"content-type": "application/json"}), 413, "body")
    assert s.http.post("/v1/predict", json=GOOD).status_code == 200


def test_a_full_queue_answers_503_with_retry_after(make_server):
    s = make_server(queue_max=1, max_batch_agents=1)
    window = {"agents": [{"id": "p1", "positions": [[0.0, 0.0]] * 8}]}

    async def burst() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=s.url, timeout=30) as c:
            return await asyncio.gather(*(c.post("/v1/predict", json=window) for _ in range(40)))

    codes = [r.status_code for r in asyncio.run(burst())]
    assert 200 in codes and 503 in codes and set(codes) == {200, 503}
    r = next(r for r in asyncio.run(burst()) if r.status_code == 503)
    assert r.headers["retry-after"] == "1" and r.json()["code"] == "UNAVAILABLE"
    assert s.http.post("/v1/predict", json=window).status_code == 200
    assert s.metric('sattn_errors_total{kind="UNAVAILABLE"}') > 0


def test_queue_full_over_grpc_is_unavailable(make_server):
    s = make_server(queue_max=1, max_batch_agents=1)
    req = pb.PredictRequest(agents=[pb.AgentWindow(id="p", positions=[pb.Observation()] * 8)])

    async def burst() -> list[grpc.StatusCode]:
        async with grpc.aio.insecure_channel(s.target) as ch:
            from sattn_client.proto import predictor_pb2_grpc as pb_grpc

            stub = pb_grpc.PredictorStub(ch)

            async def one() -> grpc.StatusCode:
                try:
                    await stub.Predict(req, timeout=30)
                    return grpc.StatusCode.OK
                except grpc.aio.AioRpcError as err:
                    return err.code()

            return await asyncio.gather(*(one() for _ in range(40)))

    codes = set(asyncio.run(burst()))
    assert codes == {grpc.StatusCode.OK, grpc.StatusCode.UNAVAILABLE}


def _session_after_one_step(s) -> tuple[str, str, dict]:
    """A new session with one step of one pedestrian: its id, frames URL and state."""
    sid = s.http.post("/v1/sessions").json()["session_id"]
    url = f"/v1/sessions/{sid}/frames"
    assert s.http.post(url, json={"t": 0.0, "detections": [{"id": "a", "x": 0, "y": 0}]}).is_success
    return sid, url, s.http.get(f"/v1/sessions/{sid}").json()


def test_a_failing_model_is_a_500_and_the_session_is_unchanged(make_server):
    s = make_server()
    sid, url, before = _session_after_one_step(s)
    run = s.core.batcher._run

    def broken(jobs):
        raise RuntimeError("out of memory")

    s.core.batcher._run = broken
    r = s.http.post(url, json={"t": 0.4, "detections": [{"id": "a", "x": 0.4, "y": 0}]})
    assert r.status_code == 500 and r.json()["code"] == "INTERNAL"
    assert s.http.get(f"/v1/sessions/{sid}").json() == before
    s.core.batcher._run = run
    r = s.http.post(url, json={"t": 0.4, "detections": [{"id": "a", "x": 0.4, "y": 0}]})
    assert r.status_code == 200 and r.json()["steps"] == 2


def _status_details(err: grpc.RpcError) -> dict:
    """The google.rpc.Status details of a failed call, by type name."""
    from google.rpc import error_details_pb2, status_pb2

    blob = dict(err.trailing_metadata())["grpc-status-details-bin"]
    out = {}
    for d in status_pb2.Status.FromString(blob).details:
        for cls in (error_details_pb2.ErrorInfo, error_details_pb2.BadRequest,
                    error_details_pb2.RetryInfo):
            if d.Is(cls.DESCRIPTOR):
                m = cls()
                d.Unpack(m)
                out[cls.__name__] = m
    return out


def test_grpc_errors_carry_the_field_in_the_rich_error_model(make_server):
    s = make_server(max_sessions=1)
    req = pb.PredictRequest(agents=[pb.AgentWindow(id="p1", positions=[
        pb.Observation(x=2e4, y=0)])])
    with pytest.raises(grpc.RpcError) as e:
        s.grpc.Predict(req, timeout=10)
    d = _status_details(e.value)
    assert d["BadRequest"].field_violations[0].field == "agents[0].positions[0]"
    assert d["ErrorInfo"].reason == "INVALID_ARGUMENT" and d["ErrorInfo"].domain == "sattn"
    s.grpc.CreateSession(pb.CreateSessionRequest(), timeout=10)
    with pytest.raises(grpc.RpcError) as e:
        s.grpc.CreateSession(pb.CreateSessionRequest(), timeout=10)
    assert e.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert _status_details(e.value)["RetryInfo"].retry_delay.seconds >= 1
    # a stream's first frame, which would open a session, is refused the same way: its update
    # says when to try again, as the call's RetryInfo does
    (u,) = s.grpc.StreamFrames(iter([pb.Frame(t=0.0)]), timeout=10)
    assert u.error.code == "RESOURCE_EXHAUSTED" and u.error.retry_after_s >= 1
    assert update_error(u).retry_after_s == u.error.retry_after_s


def test_grpc_requests_that_are_not_messages_are_invalid_argument(server):
    good = pb.PredictRequest(agents=[pb.AgentWindow(id="ab", positions=[
        pb.Observation(x=0, y=0)])]).SerializeToString()
    raw = server.channel.unary_unary("/sattn.v1.Predictor/Predict")
    for body in (good.replace(b"ab", b"\xff\xfe"), b"\x0a\xff\xff\xff", b"\xff" * 7):
        with pytest.raises(grpc.RpcError) as e:
            raw(body, timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT, e.value.details()
        assert "request: not a valid sattn.v1.PredictRequest" in e.value.details()
    stream = server.channel.stream_stream("/sattn.v1.Predictor/StreamFrames")
    frame = pb.Frame(t=0.0, detections=[pb.Detection(id="a", x=0, y=0)]).SerializeToString()
    ups = [pb.SessionUpdate.FromString(m) for m in stream(iter([b"\x0a\xff", frame]), timeout=10)]
    assert ups[0].error.code == "INVALID_ARGUMENT" and ups[0].error.field == "request"
    assert not ups[1].error.code and ups[1].steps == 1


def test_an_empty_session_id_is_invalid_argument(server):
    for call, req in ((server.grpc.PushFrame, pb.Frame(t=1.0)),
                      (server.grpc.GetSession, pb.GetSessionRequest()),
                      (server.grpc.DeleteSession, pb.DeleteSessionRequest())):
        with pytest.raises(grpc.RpcError) as e:
            call(req, timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert _status_details(e.value)["BadRequest"].field_violations[0].field == "session_id"


def test_a_step_with_a_non_finite_prediction_is_refused_and_changes_nothing(make_server):
    s = make_server()
    sid, url, before = _session_after_one_step(s)
    run = s.core.batcher._run

    def overflowing(jobs):
        out = run(jobs)
        for f in out:
            f.sigma[:] = float("inf")
        return out

    s.core.batcher._run = overflowing
    r = s.http.post(url, json={"t": 0.4, "detections": [{"id": "a", "x": 0.4, "y": 0}]})
    problem(r, 422, "detections")
    problem(s.http.post("/v1/predict", json=GOOD), 422, "agents")
    assert s.http.get(f"/v1/sessions/{sid}").json() == before
    s.core.batcher._run = run
    r = s.http.post(url, json={"t": 0.4, "detections": [{"id": "a", "x": 0.4, "y": 0}]})
    assert r.status_code == 200 and r.json()["steps"] == 2


def test_a_frame_after_a_long_gap_takes_few_steps_and_forgets_the_old_tracks(server):
    sid = server.http.post("/v1/sessions").json()["session_id"]
    url = f"/v1/sessions/{sid}/frames"
    for t in (0.0, 0.4, 0.8):
        assert server.http.post(url, json={"t": t, "detections": [
            {"id": "a", "x": t, "y": 0.0}]}).status_code == 200
    steps = server.metric("sattn_steps_total")
    r = server.http.post(url, json={"t": 3.9e9, "detections": [{"id": "a", "x": 9, "y": 9}]},
                         timeout=10)
    assert r.status_code == 200, r.text
    assert server.metric("sattn_steps_total") - steps <= 8  # coasting out, then one jump
    body = r.json()
    assert body["steps"] == round(3.9e9 / 0.4) + 1 and body["t0"] == pytest.approx(3.9e9)
    (a,) = body["agents"]  # "a" starts afresh at (9, 9): nothing of its old motion is kept
    assert abs(a["mean"][0][0] - 9) < 0.3 and abs(a["mean"][0][1] - 9) < 0.3


def test_a_stream_answers_a_malformed_frame_with_its_own_session(server):
    stream = server.channel.stream_stream("/sattn.v1.Predictor/StreamFrames")
    good = pb.Frame(t=0.0, detections=[pb.Detection(id="a", x=0, y=0)]).SerializeToString()
    ups = [pb.SessionUpdate.FromString(m) for m in stream(iter([good, b"\xff\xff"]), timeout=10)]
    assert ups[1].error.code == "INVALID_ARGUMENT" and ups[1].error.field == "request"
    assert ups[1].session_id == ups[0].session_id != ""
    assert ups[1].steps == ups[0].steps == 1 and ups[1].prediction == ups[0].prediction


def test_refused_first_frames_of_a_stream_open_no_session(make_server):
    s = make_server()
    bad = [pb.Frame(t=float("nan")), pb.Frame(t=0.0, samples=99),
           pb.Frame(t=0.0, detections=[pb.Detection(id="a", x=float("inf"), y=0)])]
    ups = list(s.grpc.StreamFrames(iter(bad), timeout=10))
    assert [u.error.field for u in ups] == ["t", "samples", "detections[0].x"]
    assert [u.session_id for u in ups] == ["", "", ""]
    assert s.metric("sattn_sessions_active") == 0
    ups = list(s.grpc.StreamFrames(iter([*bad[:1], pb.Frame(t=0.0)]), timeout=10))
    assert ups[1].session_id and not ups[1].error.code  # the first good frame opens one
    assert s.metric("sattn_sessions_active") == 1


def test_a_message_over_max_body_bytes_is_refused_like_bad_input(make_server):
    """Between MAX_BODY_BYTES and gRPC's own limit: a stream's update says so and the stream goes
    on; a unary call gets RESOURCE_EXHAUSTED in the rich error model."""
    s = make_server(max_body_bytes=4096)
    crowd = [pb.Detection(id=f"pedestrian-{i}", x=1.5, y=2.5) for i in range(120)]
    big = pb.Frame(t=0.4, detections=crowd)
    assert 4096 < big.ByteSize() < 4 * 4096
    frames = [pb.Frame(t=0.0, detections=crowd[:2]), big,
              pb.Frame(t=0.4, detections=crowd[:2])]
    ups = list(s.grpc.StreamFrames(iter(frames), timeout=10))
    assert ups[1].error.code == "RESOURCE_EXHAUSTED" and ups[1].error.field == "request"
    assert "over the limit of 4096 bytes" in ups[1].error.message
    assert ups[1].session_id == ups[0].session_id and ups[1].steps == 1
    assert not ups[2].error.code and ups[2].steps == 2
    big.session_id = ups[0].session_id
    with pytest.raises(grpc.RpcError) as e:
        s.grpc.PushFrame(big, timeout=10)
    assert e.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert _status_details(e.value)["ErrorInfo"].metadata["field"] == "request"


def test_too_many_agents_are_refused_before_anything_else_is_read(server):
    from sattn.defaults import MAX_AGENTS_CAP

    many = [pb.Detection(id=f"p{i}", x=0, y=0) for i in range(129)]
    with pytest.raises(grpc.RpcError) as e:  # before the session is looked up
        server.grpc.PushFrame(pb.Frame(session_id="no-such-session", t=0, detections=many),
                              timeout=10)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "129 detections, more than MAX_AGENTS = 128" in e.value.details()
    # REST: a list longer than the server takes is refused before its items are validated (as
    # over gRPC: 4096 agents of 8 bad positions made 65,536 errors to list)
    for n in (129, MAX_AGENTS_CAP + 1):
        r = server.http.post("/v1/predict", json={"agents": [{"id": 1}] * n})
        assert f"{n} agents, more than MAX_AGENTS = 128" in problem(r, 422, "agents")["detail"]
    r = server.http.post("/v1/sessions/no-such-session/frames",
                         json={"t": 0, "detections": [{"id": 1}] * 129})
    assert "129 detections, more than" in problem(r, 422, "detections")["detail"]


def test_max_agents_cannot_be_set_past_the_cap():
    from pydantic import ValidationError
    from sattn.service.settings import Settings

    from sattn.defaults import MAX_AGENTS_CAP

    assert Settings(max_agents=MAX_AGENTS_CAP).max_agents == MAX_AGENTS_CAP
    with pytest.raises(ValidationError):
        Settings(max_agents=MAX_AGENTS_CAP + 1)


def test_a_misspelt_setting_is_named_and_kubernetes_service_variables_are_not():
    from sattn.service.settings import unknown_variables

    env = {"SATTN_THREDS": "2", "SATTN_THREADS": "2", "SATTN_DATA": "d", "PATH": "/bin",
           "SATTN_SERVICE_HOST": "10.0.0.1", "SATTN_SERVICE_PORT_GRPC": "50051",
           "SATTN_PORT": "tcp://10.0.0.1:8000", "SATTN_PORT_8000_TCP_ADDR": "10.0.0.1",
           "SATTN_REPLICAS_PORT_50051_TCP_PROTO": "tcp", "SATTN_GRACE": "10",
           "sattn_grace_s": "5", "Sattn_Devise": "cpu"}
    assert unknown_variables(env) == ["SATTN_GRACE", "SATTN_THREDS", "Sattn_Devise"]


def test_the_early_checks_keep_the_order_of_the_full_ones(server):
    """A request with several faults is refused for the same one as before the early size
    checks, and as over REST: the first agent's bad id before the second's 9 positions."""
    req = pb.PredictRequest(agents=[
        pb.AgentWindow(id="", positions=[pb.Observation()]),
        pb.AgentWindow(id="b", positions=[pb.Observation()] * 9)])
    with pytest.raises(grpc.RpcError) as e:
        server.grpc.Predict(req, timeout=10)
    assert _status_details(e.value)["BadRequest"].field_violations[0].field == "agents[0].id"
    many = pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[pb.Observation()] * 10**5)])
    with pytest.raises(grpc.RpcError) as e:  # (only the first 9 of them converted)
        server.grpc.Predict(many, timeout=10)
    assert "agents[0].positions: more than 8 positions" in e.value.details()
    body = {"agents": [{"id": "", "positions": [[0, 0]]}, {"id": "b", "positions": [[0, 0]] * 9}]}
    r = server.http.post("/v1/predict", json=body)
    assert r.json()["field"] == "agents[0].id"


def test_malformed_and_oversized_messages_are_counted_as_refusals(make_server):
    s = make_server(max_body_bytes=4096)
    key = 'sattn_errors_total{kind="INVALID_ARGUMENT"}'
    raw = s.channel.unary_unary("/sattn.v1.Predictor/Predict")
    with pytest.raises(grpc.RpcError):
        raw(b"\xff" * 7, timeout=10)
    assert s.metric(key) == 1
    big = pb.PredictRequest(agents=[pb.AgentWindow(id=f"p{i}", positions=[pb.Observation()])
                                    for i in range(1000)])
    with pytest.raises(grpc.RpcError):
        s.grpc.Predict(big, timeout=10)
    assert s.metric('sattn_errors_total{kind="RESOURCE_EXHAUSTED"}') == 1


def test_a_server_starts_with_a_body_limit_past_a_quarter_of_grpc_s_largest(make_server):
    s = make_server(max_body_bytes=600 << 20)  # 4 x that is past gRPC's int32 option
    assert s.http.post("/v1/predict", json=GOOD).status_code == 200


PAD = 20 << 10  # bytes of JSON whitespace: past rest.PARSE_IN_THREAD_BYTES


def _post(server, path: str, text: str) -> httpx.Response:
    return server.http.post(path, content=text.encode(),
                            headers={"content-type": "application/json"})


@pytest.mark.parametrize(("body", "field"), BAD_WINDOWS[::3])
def test_large_bodies_parsed_off_the_event_loop_are_answered_the_same(server, body, field):
    import json

    text = json.dumps(body)
    padded = text[:-1] + " " * PAD + text[-1]
    small, large = _post(server, "/v1/predict", text), _post(server, "/v1/predict", padded)
    assert large.status_code == small.status_code == 422
    assert large.json() == small.json()


def test_large_good_and_malformed_bodies_are_answered_as_small_ones(server):
    import json

    ok = json.dumps(GOOD)
    assert _post(server, "/v1/predict", ok[:-1] + " " * PAD + "}").json() == (
        _post(server, "/v1/predict", ok).json())
    # malformed past the threshold: FastAPI's own parse names where, as for a small body
    broken = '{"agents": [' + " " * PAD + "}"
    r = _post(server, "/v1/predict", broken)
    problem(r, 400, "body")
    assert f"at character {len(broken) - 1}" in r.json()["detail"]


def test_a_large_body_is_parsed_in_a_worker_thread_and_only_once(server, monkeypatch):
    import json
    import threading
    import types

    from sattn.service import rest

    where: list[threading.Thread] = []

    def parse(body: bytes) -> object:
        where.append(threading.current_thread())
        return json.loads(body)

    again: list[int] = []  # Starlette's own parse, which the cached result must spare
    monkeypatch.setattr(rest, "_parse_json", parse)
    monkeypatch.setattr("starlette.requests.json", types.SimpleNamespace(
        loads=lambda b: again.append(len(b)) or json.loads(b)))
    sid = server.http.post("/v1/sessions").json()["session_id"]
    frame = {"t": 0.0, "detections": [{"id": "p1", "x": 1.0, "y": 2.0}]}
    text = json.dumps(frame)
    r = _post(server, f"/v1/sessions/{sid}/frames", text[:-1] + " " * PAD + "}")
    assert r.status_code == 200, r.text
    assert len(where) == 1 and where[0] is not server.thread  # not the server's event loop
    assert again == []
    assert _post(server, f"/v1/sessions/{sid}/frames",
                 json.dumps({**frame, "t": 0.4})).status_code == 200
    # a small body: parsed by the same function (it refuses repeated keys), on the loop
    assert len(where) == 2 and where[1] is server.thread and again == []


def test_a_client_gone_mid_body_is_a_400_and_body_less_routes_do_not_read(server):
    """Called as ASGI with a body cut off by a disconnect (small and past the threshold)."""
    from sattn.service import rest

    app = rest.create_app(server.core)

    async def call(path: str, body: bytes) -> tuple[list[int], bytes]:
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
                 "method": "POST", "scheme": "http", "path": path, "raw_path": path.encode(),
                 "query_string": b"", "root_path": "", "client": ("127.0.0.1", 1),
                 "server": ("127.0.0.1", 80), "headers": [
                     (b"content-type", b"application/json"),
                     (b"content-length", str(len(body) + 10).encode())]}
        msgs = [{"type": "http.request", "body": body, "more_body": True}]

        async def receive() -> dict:
            return msgs.pop(0) if msgs else {"type": "http.disconnect"}

        sent: list[dict] = []

        async def send(m: dict) -> None:
            sent.append(m)

        await app(scope, receive, send)
        return ([m["status"] for m in sent if m["type"] == "http.response.start"],
                b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body"))

    internal = server.metric('sattn_errors_total{kind="INTERNAL"}')
    for body in (b'{"agents": [', b'{"agents": [' + b" " * PAD):
        status, text = server.run(call("/v1/predict", body))
        assert status == [400] and b'"field":"body"' in text, text
    status, _ = server.run(call("/v1/sessions", b'{"a": 1'))  # takes no body: never read
    assert status == [201]
    assert server.metric('sattn_errors_total{kind="INTERNAL"}') == internal


@pytest.mark.parametrize(("method", "path"), [("GET", "/v1/sessions/"), ("POST", "/v1/predict/"),
                                              ("GET", "/livez/")])
def test_a_path_with_a_trailing_slash_is_unknown_not_redirected(server, method, path):
    """Starlette redirected it (307) to a URL built from the request's Host header."""
    r = server.http.request(method, path, headers={"host": "attacker.example"})
    problem(r, 404, None)
    assert "location" not in r.headers

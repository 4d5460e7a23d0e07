"""Confidence levels on the wire: the checkpoint's conformal factors over REST, gRPC and the SDK;
bad levels refused naming the field, the session unchanged."""

from __future__ import annotations

import json
from collections.abc import Iterator

import grpc
import numpy as np
import pytest
from sattn.model.checkpoint import default_checkpoint, load_levels
from sattn.service.engine import Engine
from sattn_client import Client, FailedPrecondition, InvalidArgument
from sattn_client.proto import predictor_pb2 as pb

from .conftest import Running, settings
from .test_bad_input import _status_details, problem

WINDOW = {"agents": [{"id": "a", "positions": [[0.4 * k, 0.0] for k in range(8)]},
                     {"id": "b", "positions": [[3.0, 0.3 * k] for k in range(8)]}]}
ASKED = [0.5, 0.9, 0.95]
nan = float("nan")
BAD = [([0.0], "levels[0]"), ([1.0], "levels[0]"), ([0.5, 1.5], "levels[1]"),
       ([0.5, -0.1], "levels[1]"), ([nan], "levels[0]"), ([float("inf")], "levels[0]"),
       ([0.5, 0.9, 0.5], "levels[2]"), ([0.1 * k for k in range(1, 10)], "levels")]
BAD_JSON = [*BAD, (["0.5"], "levels[0]"), ([True], "levels[0]"), (0.5, "levels"),
            ([[0.5]], "levels[0]")]


def _window(levels: list[float]) -> pb.PredictRequest:
    return pb.PredictRequest(levels=levels, agents=[pb.AgentWindow(id="a", positions=[
        pb.Observation(x=0.0, y=0.0), pb.Observation(x=0.4, y=0.0)])])


def test_levels_answer_the_checkpoints_factors_on_both_wires(server):
    factors = load_levels(default_checkpoint("all"))
    assert factors is not None
    want = factors.at(ASKED)
    body = server.http.post("/v1/predict", json={**WINDOW, "levels": ASKED}).json()
    for a in body["agents"]:  # every pedestrian, the same factors, in the order asked
        assert [lv["p"] for lv in a["levels"]] == ASKED
        np.testing.assert_allclose([lv["scale"] for lv in a["levels"]], want, rtol=1e-12)
    window = {a["id"]: a["positions"] for a in WINDOW["agents"]}
    with Client(server.url) as rest, Client(f"grpc://{server.target}") as rpc:
        p_rest, p_rpc = rest.predict(window, levels=ASKED), rpc.predict(window, levels=ASKED)
    for a_rest, a_rpc in zip(p_rest.agents, p_rpc.agents, strict=True):
        assert a_rest.levels == a_rpc.levels  # the same numbers, bit for bit
        assert [lv.p for lv in a_rpc.levels] == ASKED and len(a_rpc.levels[0].scale) == 12
    # a higher level, a larger region; none asked, none answered
    k = np.array(want)
    assert (np.diff(k, axis=0) > 0).all()
    assert server.http.post("/v1/predict", json=WINDOW).json()["agents"][0]["levels"] == []


def test_a_frame_asks_for_levels_like_modes(server):
    with Client(f"grpc://{server.target}") as rpc, rpc.session() as g, \
            Client(server.url) as rest, rest.session() as r:
        for k in range(9):
            asked = [0.9] if k == 8 else []
            dets = [("a", 0.4 * k, 0.0), ("b", 3.0, 0.3 * k)]
            ug, ur = g.push(0.4 * k, dets, levels=asked), r.push(0.4 * k, dets, levels=asked)
            for u in (ug, ur):
                assert all(len(a.levels) == len(asked) for a in u.prediction.agents)
        assert ug.prediction.agents[0].levels == ur.prediction.agents[0].levels
        info = r.info()  # the session's latest prediction keeps them
        assert info.prediction is not None and info.prediction.agents[0].levels[0].p == 0.9
        # the same frame again is a retry, answered again; with other levels it is a new frame
        # at the same time, refused 409
        assert r.push(0.4 * 8, dets, levels=[0.9]) == ur
        with pytest.raises(FailedPrecondition) as e:
            r.push(0.4 * 8, dets, levels=[0.5])
        assert e.value.field == "t"


@pytest.mark.parametrize(("levels", "field"), BAD_JSON)
def test_bad_levels_of_a_window_get_422_naming_the_field(server, levels, field):
    r = server.http.post("/v1/predict", content=json.dumps({**WINDOW, "levels": levels}),
                         headers={"content-type": "application/json"})
    problem(r, 422, field)


@pytest.mark.parametrize(("levels", "field"), BAD)
def test_bad_levels_of_a_window_over_grpc_are_invalid_argument(server, levels, field):
    with pytest.raises(grpc.RpcError) as e:
        server.grpc.Predict(_window(levels), timeout=10)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and field in e.value.details()
    assert _status_details(e.value)["BadRequest"].field_violations[0].field == field


def test_bad_levels_of_a_frame_leave_the_session_as_it_was(server):
    sid = server.http.post("/v1/sessions").json()["session_id"]
    url = f"/v1/sessions/{sid}/frames"
    for t in (0.0, 0.4):
        assert server.http.post(url, json={"t": t, "detections": [
            {"id": "a", "x": t, "y": 0.0}]}).status_code == 200
    before = server.http.get(f"/v1/sessions/{sid}").json()
    frame = {"t": 0.8, "detections": [{"id": "a", "x": 0.8, "y": 0.0}]}
    for levels, field in BAD_JSON:
        r = server.http.post(url, content=json.dumps({**frame, "levels": levels}),
                             headers={"content-type": "application/json"})
        problem(r, 422, field)
        assert server.http.get(f"/v1/sessions/{sid}").json() == before
    for levels, field in BAD:
        f = pb.Frame(session_id=sid, t=0.8, levels=levels, detections=[
            pb.Detection(id="a", x=0.8, y=0.0)])
        with pytest.raises(grpc.RpcError) as e:
            server.grpc.PushFrame(f, timeout=10)
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and field in e.value.details()
        (up,) = server.grpc.StreamFrames(iter([f]), timeout=10, metadata=(
            ("x-sattn-session", sid),))
        assert up.error.code == "INVALID_ARGUMENT" and up.error.field == field
        assert up.steps == before["steps"]
    assert server.http.get(f"/v1/sessions/{sid}").json() == before
    ok = server.http.post(url, json={**frame, "levels": [0.9]})
    assert ok.status_code == 200 and ok.json()["steps"] == before["steps"] + 1


@pytest.fixture(scope="module")
def uncalibrated() -> Iterator[Running]:
    """The paper's rollout head: a checkpoint without conformal factors."""
    path = default_checkpoint("all", head="rollout")
    assert load_levels(path) is None
    r = Running(settings(), Engine.load(path, "cpu"))
    yield r
    r.close()


def test_a_model_without_factors_refuses_levels_naming_them(uncalibrated):
    r = uncalibrated.http.post("/v1/predict", json={**WINDOW, "levels": [0.9]})
    assert r.status_code == 422 and r.json()["field"] == "levels"
    assert "no conformal factors" in r.json()["detail"]
    with Client(f"grpc://{uncalibrated.target}") as c, pytest.raises(InvalidArgument) as e:
        c.predict({"a": [[0.0, 0.0]]}, levels=[0.9])
    assert e.value.field == "levels"
    assert uncalibrated.http.post("/v1/predict", json=WINDOW).status_code == 200


def test_the_openapi_document_states_the_levels_rules(server):
    doc = server.http.get("/openapi.json").json()
    shapes = doc["components"]["schemas"]
    for name in ("WindowIn", "FrameIn"):
        lv = shapes[name]["properties"]["levels"]
        assert lv["maxItems"] == 8 and lv["uniqueItems"] is True
        assert lv["items"]["exclusiveMinimum"] == 0 and lv["items"]["exclusiveMaximum"] == 1
    assert "levels" in shapes["AgentOut"]["properties"]

"""The rules of a request, as the OpenAPI document states them and as REST tells a shape error."""

from __future__ import annotations

import json
from typing import Any

import jsonschema
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc


def _body_schema(doc: dict[str, Any], name: str) -> dict[str, Any]:
    """A request body's schema from the document, its $refs resolvable."""
    return {**doc["components"]["schemas"][name], "components": doc["components"]}


def test_the_schema_states_this_servers_limits(make_server):
    s = make_server(max_agents=7, samples_max=5)
    doc = s.http.get("/openapi.json").json()
    shapes = doc["components"]["schemas"]
    for model, many in (("WindowIn", "agents"), ("FrameIn", "detections")):
        fields = shapes[model]["properties"]
        assert fields[many]["maxItems"] == 7
        assert fields["samples"]["minimum"] == 0 and fields["samples"]["maximum"] == 5
        assert fields["modes"]["maximum"] == s.core.limits.modes_max
    put = doc["paths"]["/v1/sessions/{session_id}"]["put"]["parameters"]
    assert [p["schema"]["pattern"] for p in put if p["name"] == "session_id"] == [
        "^[A-Za-z0-9_-]{1,64}$"]
    # what the schema allows, the server takes: 7 agents, 5 samples
    window = {"agents": [{"id": f"p{i}", "positions": [[i, 0.0]]} for i in range(7)],
              "samples": 5}
    jsonschema.validate(window, _body_schema(doc, "WindowIn"))
    assert s.http.post("/v1/predict", json=window).status_code == 200
    window["agents"].append({"id": "p7", "positions": [[7.0, 0.0]]})
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(window, _body_schema(doc, "WindowIn"))


@pytest.mark.parametrize(("positions", "allowed"), [
    ([[0.0, 0.0]], True), ([None, [0.0, 0.0]], True), ([[0.0, 0.0], None, [1.0, 0.0]], True),
    ([[0.0, 0.0], None], False), ([None], False), ([[0.0, 0.0]] * 7 + [None], False),
])
def test_the_schema_allows_a_window_only_with_its_present_position(server, positions, allowed):
    doc = server.http.get("/openapi.json").json()
    window = {"agents": [{"id": "p1", "positions": positions}]}
    try:
        jsonschema.validate(window, _body_schema(doc, "WindowIn"))
        valid = True
    except jsonschema.ValidationError:
        valid = False
    assert valid == allowed
    assert (server.http.post("/v1/predict", json=window).status_code == 200) == allowed


@pytest.mark.parametrize("method", ["OPTIONS", "PATCH", "POST"])
def test_an_answer_405_names_every_method_of_its_path(server, method):
    """Starlette named only the first route's (PUT) of /v1/sessions/{session_id}."""
    doc = server.http.get("/openapi.json").json()
    for path, url in (("/v1/sessions/{session_id}", "/v1/sessions/abc"),
                      ("/v1/predict", "/v1/predict"), ("/v1/sessions", "/v1/sessions")):
        if method == "POST" and path != "/v1/sessions/{session_id}":
            continue
        r = server.http.request(method, url)
        assert r.status_code == 405, r.text
        allowed = {m.strip() for m in r.headers["allow"].split(",")}
        assert allowed - {"HEAD"} == {m.upper() for m in doc["paths"][path]}, (path, allowed)


def test_a_count_sent_as_a_whole_json_number_is_that_count(server):
    """JSON Schema's integer takes 2.0 (and the fuzzer sends it): so does the server."""
    window = {"agents": [{"id": "p1", "positions": [[0.0, 0.0], [0.4, 0.0]]}]}
    r = server.http.post("/v1/predict", json={**window, "samples": 2.0})
    assert r.status_code == 200 and len(r.json()["agents"][0]["samples"]) == 2
    r = server.http.post("/v1/predict", json={**window, "samples": 2.5})
    assert r.status_code == 422 and r.json()["field"] == "samples"


SHAPES = [  # (body, field, words the answer must have)
    ({"agents": [{"id": "p1", "positions": [[0.0, 0.0, 1.0]]}]}, "agents[0].positions[0]",
     "a position is [x, y] or null"),
    ({"agents": [{"id": "p1", "positions": [[0.0, "0"]]}]}, "agents[0].positions[0]",
     'a position is [x, y] or null, x and y in metres within 10000 of the origin; y is "0"'),
    ({"agents": [{"id": "p1", "positions": ["here"]}]}, "agents[0].positions[0]",
     'a position is [x, y] or null'),
    ({"agents": [{"id": "p1", "positions": "here"}]}, "agents[0].positions",
     'positions is a list of 1 to 8 positions, each [x, y] or null; not "here"'),
    ({"agents": [{"id": "p1", "positions": [[0, 0]] * 9}]}, "agents[0].positions",
     "positions is a list of 1 to 8 positions, each [x, y] or null; not a list of 9"),
    ({"agents": [{"id": 7, "positions": [[0, 0]]}]}, "agents[0].id",
     "an id is a string of 1 to 128 characters; not 7"),
    ({"agents": ["p1"]}, "agents[0]", 'an agent is {id, positions}; not "p1"'),
    ({"agents": {"p1": [[0, 0]]}}, "agents", "agents is a list of agents, each {id, positions}"),
    ({}, "agents", "missing"),
    ({"agents": [], "samples": True}, "samples", "samples is a whole number; not true"),
    ({"agents": [{"id": "p1", "positions": [[0, 0]], "speed": 1}]}, "agents[0].speed",
     "not a field of this request"),
]


@pytest.mark.parametrize(("body", "field", "words"), SHAPES)
def test_a_shape_error_is_told_in_the_users_words(server, body, field, words):
    r = server.http.post("/v1/predict", content=json.dumps(body),
                         headers={"content-type": "application/json"})
    answer = r.json()
    assert r.status_code == 422 and answer["field"] == field, answer
    assert answer["detail"].startswith(f"{field}: ") and words in answer["detail"], answer
    assert "Input should" not in answer["detail"] and "validation" not in answer["detail"]


def test_a_frame_shape_error_is_told_in_the_users_words(server):
    sid = server.http.post("/v1/sessions").json()["session_id"]
    r = server.http.post(f"/v1/sessions/{sid}/frames",
                         json={"t": "now", "detections": [{"id": "a", "x": 0.0}]})
    assert r.json()["detail"] == 't: t is a number, seconds; not "now"'
    r = server.http.post(f"/v1/sessions/{sid}/frames",
                         json={"t": 0.0, "detections": [{"id": "a", "x": 0.0}]})
    assert r.json()["detail"] == "detections[0].y: y is a number, metres; missing"


def test_health_list_follows_what_was_set(server):
    """List reads the statuses through the servicer's public Check (not grpcio's private
    _server_status): a service set NOT_SERVING is listed so."""
    from sattn.service.grpc_api import SERVICE, set_serving

    checks = health_pb2_grpc.HealthStub(server.channel)
    health = server.service.health
    try:
        server.run(set_serving(health, False))
        listed = checks.List(health_pb2.HealthListRequest(), timeout=10).statuses
        assert {n: r.status for n, r in listed.items()} == {
            "": health_pb2.HealthCheckResponse.NOT_SERVING,
            SERVICE: health_pb2.HealthCheckResponse.NOT_SERVING}
    finally:
        server.run(set_serving(health, True))

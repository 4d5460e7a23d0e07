"""A crowd far from the origin (map coordinates) is predicted as the same crowd near it, moved:
the model's float32 resolves a millimetre only within about 8 km, and its velocities less, so
positions enter it about an origin of their own (service/engine.py)."""

from __future__ import annotations

import math

import numpy as np
from sattn_client.proto import predictor_pb2 as pb

FAR = np.array([9000.0, -9500.0])  # within MAX_COORD_M (1e4 m)
TOL_M = 2e-4  # 0.2 mm; it was up to 15 mm


def walkers(n: int = 24, steps: int = 8) -> np.ndarray:
    """(steps, n, 2): people walking straight at 1.3 m/s in all directions, seed fixed."""
    rng = np.random.default_rng(3)
    start = rng.uniform(0.0, 12.0, (n, 2))
    ang = rng.uniform(0.0, 2 * math.pi, n)
    v = 0.52 * np.stack([np.cos(ang), np.sin(ang)], -1)
    return start[None] + np.arange(steps)[:, None, None] * v[None]


def window(track: np.ndarray) -> dict:
    return {"agents": [{"id": f"p{k}", "positions": track[:, k].tolist()}
                       for k in range(track.shape[1])], "modes": 2}


def futures(answer: dict) -> np.ndarray:
    """(agents, 12 + 2 modes * 12, 2): the answer's positions (samples are draws: they differ
    from call to call)."""
    return np.array([a["mean"] + [p for m in a["modes"] for p in m["mean"]]
                     for a in answer["agents"]])


def test_a_window_9_km_out_is_predicted_as_the_same_window_near_the_origin(server):
    track = walkers()
    near = server.http.post("/v1/predict", json=window(track)).json()
    far = server.http.post("/v1/predict", json=window(track + FAR)).json()
    assert np.abs(futures(far) - FAR - futures(near)).max() < TOL_M
    for a, b in zip(near["agents"], far["agents"], strict=True):  # the rest unchanged
        assert a["sigma"] == b["sigma"] and a["attention"] == b["attention"]


def test_a_session_9_km_out_is_predicted_as_the_same_session_near_the_origin(server):
    track = walkers(steps=12)

    def run(offset: np.ndarray) -> list[np.ndarray]:
        sid = server.http.post("/v1/sessions").json()["session_id"]
        means = []
        for t in range(track.shape[0]):
            dets = [{"id": f"p{k}", "x": x, "y": y}
                    for k, (x, y) in enumerate((track[t] + offset).tolist())]
            r = server.http.post(f"/v1/sessions/{sid}/frames",
                                 json={"t": 0.4 * t, "detections": dets})
            assert r.status_code == 200, r.text
            means.append(np.array([a["mean"] for a in r.json()["agents"]]) - offset)
        return means

    for near, far in zip(run(np.zeros(2)), run(FAR), strict=True):
        assert np.abs(far - near).max() < TOL_M


def test_grpc_answers_a_far_window_as_rest_does(server):
    track = walkers() + FAR
    rest = server.http.post("/v1/predict", json=window(track)).json()
    req = pb.PredictRequest(agents=[pb.AgentWindow(id=f"p{k}", positions=[
        pb.Observation(x=x, y=y) for x, y in track[:, k].tolist()])
        for k in range(track.shape[1])])
    answer = server.grpc.Predict(req, timeout=30)
    got = np.array([[(p.x, p.y) for p in a.mean] for a in answer.agents])
    want = np.array([a["mean"] for a in rest["agents"]])
    assert np.abs(got - want).max() < TOL_M


def test_a_stray_detection_kilometres_away_does_not_move_the_crowds_predictions(server):
    """A tracker's glitch far from the crowd (outside every neighbourhood) changes nothing for
    the crowd: with the crowd's mean as origin, one stray dragged it kilometres off (3 mm)."""
    track = walkers(n=6) + FAR
    alone = futures(server.http.post("/v1/predict", json=window(track)).json())
    body = window(track)
    body["agents"].append({"id": "stray", "positions": [[-9900.0, 9900.0]]})
    with_stray = futures(server.http.post("/v1/predict", json=body).json())[:-1]
    assert np.abs(with_stray - alone).max() < TOL_M

    def session(stray: bool) -> np.ndarray:
        sid = server.http.post("/v1/sessions").json()["session_id"]
        for t in range(track.shape[0]):
            dets = [{"id": f"p{k}", "x": x, "y": y} for k, (x, y) in enumerate(track[t].tolist())]
            if stray and t == 6:
                dets.append({"id": "stray", "x": -9900.0, "y": 9900.0})
            r = server.http.post(f"/v1/sessions/{sid}/frames",
                                 json={"t": 0.4 * t, "detections": dets})
        return np.array([a["mean"] for a in r.json()["agents"] if a["id"] != "stray"])

    assert np.abs(session(True) - session(False)).max() < TOL_M

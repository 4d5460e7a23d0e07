"""Sessions on a real server: the 0.4 s grid, interpolation, coasting, TTL, concurrency; what
depends on time runs on a clock the test moves or waits for a state, not for a while."""

from __future__ import annotations

import threading
import time

import grpc
import numpy as np
from sattn_client.proto import predictor_pb2 as pb


def frame(t: float, dets: dict[str, tuple[float, float]], samples: int = 0) -> dict:
    return {"t": t, "detections": [{"id": i, "x": x, "y": y} for i, (x, y) in dets.items()],
            "samples": samples}


def new_session(server) -> str:
    r = server.http.post("/v1/sessions")
    assert r.status_code == 201
    return r.json()["session_id"]


def push(server, sid: str, t: float, dets: dict[str, tuple[float, float]]) -> dict:
    r = server.http.post(f"/v1/sessions/{sid}/frames", json=frame(t, dets))
    assert r.status_code == 200, r.text
    return r.json()


def test_a_10hz_stream_steps_once_per_grid_step(server):
    sid = new_session(server)
    steps, t0s, answers = [], [], []
    for k in range(21):  # 0.0 ... 2.0 s at 10 Hz
        t = round(12.3 + 0.1 * k, 10)
        u = push(server, sid, t, {"a": (0.1 * k, 0.0), "b": (3.0, 0.12 * k)})
        steps.append(u["steps"])
        t0s.append(u["t0"])
        answers.append(u["agents"])
    assert steps == [1] * 4 + [2] * 4 + [3] * 4 + [4] * 4 + [5] * 4 + [6]
    np.testing.assert_allclose(sorted(set(t0s)), 12.3 + 0.4 * np.arange(6), atol=1e-9)
    assert answers[1] == answers[0] == answers[3] and answers[4] != answers[3]
    last = answers[-1][0]
    np.testing.assert_allclose(last["t"], t0s[-1] + 0.4 * np.arange(1, 13), atol=1e-9)
    # a walks +x at 1 m/s: predicted about 0.4 m further after 0.4 s
    assert abs(last["mean"][0][0] - 2.4) < 0.15


def test_tracks_are_interpolated_onto_the_grid(server):
    sid = new_session(server)
    push(server, sid, 0.0, {"a": (0.0, 0.0)})
    push(server, sid, 0.3, {"a": (3.0, 1.0)})
    push(server, sid, 0.5, {"a": (5.0, 2.0)})  # completes the step at 0.4
    info = server.http.get(f"/v1/sessions/{sid}").json()
    assert info["steps"] == 2 and abs(info["t0"] - 0.4) < 1e-9
    (track,) = info["tracks"]
    np.testing.assert_allclose(track["position"], [4.0, 1.5], atol=1e-6)
    assert track["last_seen"] == 0.5 and not track["coasting"]


def test_tracks_appear_coast_and_leave(server):
    sid = new_session(server)
    members, coasting, pred_b = [], [], None
    for k in range(26):  # 0.0 ... 2.5 s
        t = round(0.1 * k, 10)
        dets = {"a": (0.1 * k, 0.0)}
        if t <= 0.4:
            dets["b"] = (2.0, 0.1 * k)  # b is last seen at 0.4 s
        if t >= 1.0:
            dets["c"] = (5.0 - 0.1 * k, 1.0)  # c appears at 1.0 s
        u = push(server, sid, t, dets)
        if abs(t - 0.4) < 1e-9:
            pred_b = next(a for a in u["agents"] if a["id"] == "b")["mean"][0]
        if k % 4 == 0:  # every grid step
            info = server.http.get(f"/v1/sessions/{sid}").json()
            members.append(sorted(tr["id"] for tr in info["tracks"]))
            coasting.append(sorted(tr["id"] for tr in info["tracks"] if tr["coasting"]))
            if abs(t - 0.8) < 1e-9:  # b's first coasted step is at its own prediction
                b = next(tr for tr in info["tracks"] if tr["id"] == "b")
                np.testing.assert_allclose(b["position"], pred_b, atol=1e-6)
                assert set(next(a for a in u["agents"] if a["id"] == "a")["attention"]) == {"b"}
    # steps at 0.0 0.4 0.8 1.2 1.6 2.0 2.4: b coasts up to 1.2 s after 0.4, then leaves;
    # c, first seen at 1.0, joins at 1.2
    assert members == [["a", "b"], ["a", "b"], ["a", "b"], ["a", "b", "c"], ["a", "b", "c"],
                       ["a", "c"], ["a", "c"]]
    assert coasting == [[], [], ["b"], ["b"], ["b"], [], []]


class Clock:
    """A monotonic clock that moves only when told."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_idle_sessions_expire_once(make_server):
    s = make_server(session_ttl_s=30)
    clock = s.core.store.clock = Clock()  # the reaper and every use read this clock
    sid = new_session(s)
    keep = new_session(s)
    clock.now += 20
    push(s, keep, 0.0, {"a": (0.0, 0.0)})  # used at 20 s: idle for 10 s when sid's 30 s end
    clock.now += 10
    assert s.run(_reap(s)) == []  # idle exactly the TTL: not yet
    clock.now += 0.5
    gone = s.run(_reap(s)) + s.run(_reap(s))  # (the reaper may have been first: no matter)
    assert gone in ([sid], [])
    r = s.http.get(f"/v1/sessions/{sid}")
    assert r.status_code == 404 and "expired after 30 s idle" in r.json()["detail"]
    assert s.http.get(f"/v1/sessions/{keep}").status_code == 200
    assert s.metric("sattn_sessions_evicted_total") == 1
    assert s.core.store.release(sid) is False  # released already: nothing happens
    assert s.http.delete(f"/v1/sessions/{sid}").status_code == 404
    assert s.metric("sattn_sessions_active") == 1
    clock.now += 30.5  # keep was last used by the GET above
    s.run(_reap(s))
    assert s.metric("sattn_sessions_evicted_total") == 2 and len(s.core.store) == 0


async def _reap(server) -> list[str]:
    return server.core.store.reap()


def test_many_sessions_from_concurrent_clients_are_batched(make_server):
    s = make_server(batch_wait_ms=20)
    results: dict[int, list] = {}
    run, firsts = s.core.batcher._run, []

    def gated(jobs):
        """The first batch waits until the other sessions' first steps are queued behind it
        (as if the model were slow), so that the next batch takes them all together."""
        if not firsts:
            deadline = time.monotonic() + 60
            while len(jobs) + s.core.batcher.queued < 12 and time.monotonic() < deadline:
                time.sleep(0.005)
        firsts.append(sum(j.state is None for j in jobs))  # sessions' first steps
        return run(jobs)

    s.core.batcher._run = gated

    def client(i: int) -> None:
        with grpc.insecure_channel(s.target) as ch:
            from sattn_client.proto import predictor_pb2_grpc as pb_grpc

            frames = [pb.Frame(t=0.1 * k, detections=[
                pb.Detection(id=f"p{j}", x=0.1 * k + j, y=float(i)) for j in range(4)])
                for k in range(24)]
            results[i] = list(pb_grpc.PredictorStub(ch).StreamFrames(iter(frames), timeout=60))

    threads = [threading.Thread(target=client, args=(i,)) for i in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(90)
    assert len(results) == 12
    ids = {u[0].session_id for u in results.values()}
    assert len(ids) == 12
    for updates in results.values():
        assert [u.steps for u in updates] == [1 + k // 4 for k in range(24)]
        assert not any(u.error.code for u in updates)
        assert len(updates[-1].prediction.agents) == 4
    jobs = s.metric("sattn_batch_jobs_sum")
    batches = s.metric("sattn_batch_jobs_count")
    assert jobs == 12 * 6  # one job per session step
    assert batches == len(firsts) < jobs  # several sessions per batch
    assert firsts[0] + firsts[1] == 12  # every session's first step in the first two batches
    assert s.metric("sattn_tracks_active") == 48


def test_the_tracks_gauge_follows_pushes_and_releases(make_server):
    s = make_server()
    a, b = new_session(s), new_session(s)
    push(s, a, 0.0, {"x": (0.0, 0.0), "y": (1.0, 0.0)})
    push(s, b, 0.0, {"z": (0.0, 0.0)})
    assert s.metric("sattn_tracks_active") == 3
    s.http.delete(f"/v1/sessions/{a}")
    assert s.metric("sattn_tracks_active") == 1


_MEMORY_PROBE = """
import json, time
from tests.service.conftest import Running, settings
from sattn.model.checkpoint import default_checkpoint
from sattn.service.engine import Engine
from sattn.service.soak import rss_mb as rss


async def expire(store):
    store.clock = lambda: time.monotonic() + 10 * store.ttl_s  # every session is now idle
    store.reap()
    store.clock = time.monotonic


s = Running(settings(session_ttl_s=600), Engine.load(default_checkpoint("all"), "cpu"))
crowd = [{"id": str(k), "x": float(k % 16), "y": float(k // 16)} for k in range(128)]


def fill(n=40):
    for _ in range(n):
        sid = s.http.post("/v1/sessions").json()["session_id"]
        assert s.http.post(f"/v1/sessions/{sid}/frames",
                           json={"t": 0.0, "detections": crowd}).status_code == 200


fill()  # a first round pays for what stays allocated (caches, pools)
s.run(expire(s.core.store))
time.sleep(1.5)  # (the reaper gives freed memory back within a second)
base = rss()
fill()
grown = rss() - base
s.run(expire(s.core.store))
deadline = time.monotonic() + 5
while rss() > base + 30 and time.monotonic() < deadline:
    time.sleep(0.2)
print(json.dumps({"sessions": len(s.core.store), "grown": grown, "left": rss() - base}))
"""


def test_the_memory_of_expired_sessions_goes_back_to_the_system():
    # in a process of its own, so that nothing else the suite does moves its memory
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", _MEMORY_PROBE], capture_output=True, text=True,
                       cwd=root, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["sessions"] == 0 and m["grown"] > 40  # 40 sessions of 128 hold ~2.5 MB each
    assert m["left"] <= 30, m  # MiB: within 30 of where it was before the round


def test_a_caller_may_name_its_session_and_creating_it_again_is_harmless(server):
    r = server.http.put("/v1/sessions/robot-7_a")
    assert r.status_code == 201 and r.json() == {"session_id": "robot-7_a"}
    frame = {"t": 0.0, "detections": [{"id": "a", "x": 0, "y": 0}]}
    assert server.http.post("/v1/sessions/robot-7_a/frames", json=frame).json()["steps"] == 1
    again = server.http.put("/v1/sessions/robot-7_a")
    assert again.status_code == 200  # the open session, unchanged
    assert server.http.get("/v1/sessions/robot-7_a").json()["steps"] == 1
    for bad in ("a" * 65, "no%20spaces", "dots.not.ok"):
        r = server.http.put(f"/v1/sessions/{bad}")
        assert r.status_code == 422 and r.json()["field"] == "session_id", bad
    server.http.delete("/v1/sessions/robot-7_a")


def test_grpc_creates_the_session_a_caller_names_but_a_stream_never_does(server):
    s = server.grpc.CreateSession(pb.CreateSessionRequest(session_id="g-1"), timeout=10)
    assert s.session_id == "g-1"
    assert server.grpc.CreateSession(pb.CreateSessionRequest(session_id="g-1"),
                                     timeout=10).session_id == "g-1"
    frames = [pb.Frame(session_id="g-1", t=0.4 * k, detections=[pb.Detection(id="a", x=k, y=0)])
              for k in range(3)]
    ups = list(server.grpc.StreamFrames(iter(frames), timeout=30))
    assert [u.session_id for u in ups] == ["g-1"] * 3 and [u.steps for u in ups] == [1, 2, 3]
    # a stream that names a session nobody created is NOT_FOUND (a lost session heals)
    ups = list(server.grpc.StreamFrames(iter([pb.Frame(session_id="g-unknown", t=0.0)]),
                                        timeout=30))
    assert ups[0].error.code == "NOT_FOUND"
    # and its next frames, which leave the id empty to mean the stream's session, are too: not
    # a new session opened in its place
    opened = server.metric("sattn_sessions_active")
    ups = list(server.grpc.StreamFrames(iter([pb.Frame(session_id="g-unknown", t=0.0),
                                              pb.Frame(t=0.4)]), timeout=30))
    assert [(u.session_id, u.error.code) for u in ups] == [("g-unknown", "NOT_FOUND")] * 2
    assert server.metric("sattn_sessions_active") == opened


def test_every_answer_names_its_replica(make_server):
    s = make_server(replica="replica-a")
    assert s.http.get("/livez").headers["x-sattn-replica"] == "replica-a"
    assert s.http.put("/v1/sessions/x1").headers["x-sattn-replica"] == "replica-a"
    _, call = s.grpc.CreateSession.with_call(pb.CreateSessionRequest(), timeout=10)
    assert ("x-sattn-replica", "replica-a") in call.initial_metadata()
    stream = s.grpc.StreamFrames(iter([pb.Frame(t=0.0)]), timeout=10)
    assert ("x-sattn-replica", "replica-a") in stream.initial_metadata()
    list(stream)


def test_the_latest_frame_sent_again_is_answered_again_and_changes_nothing(server):
    """A client whose answer was lost (a deadline that passed while it was sent, a connection
    broken) resends the frame: it gets the same answer, not a refusal, and the session is as
    it was; another frame at that time is still refused, over either wire."""
    sid = new_session(server)
    for k in range(5):
        push(server, sid, 0.4 * k, {"a": (0.4 * k, 0.0), "b": (3.0, 0.3 * k)})
    body = frame(2.0, {"a": (2.0, 0.0), "b": (3.0, 1.5)}, samples=3)
    first = server.http.post(f"/v1/sessions/{sid}/frames", json=body)
    assert first.status_code == 200
    before = server.http.get(f"/v1/sessions/{sid}").json()
    again = server.http.post(f"/v1/sessions/{sid}/frames", json=body)
    assert again.status_code == 200 and again.json() == first.json()  # samples included
    assert server.http.get(f"/v1/sessions/{sid}").json() == before
    late = server.http.post(f"/v1/sessions/{sid}/frames", json=body,
                            headers={"X-Request-Timeout": "0.000000001"})
    assert late.status_code == 504  # a retry meets its deadline too
    moved = frame(2.0, {"a": (2.1, 0.0), "b": (3.0, 1.5)}, samples=3)
    r = server.http.post(f"/v1/sessions/{sid}/frames", json=moved)
    assert r.status_code == 409 and r.json()["field"] == "t"
    # over gRPC: its own latest frame, sent twice, the same update twice
    f = pb.Frame(session_id=sid, t=2.4, detections=[pb.Detection(id="a", x=2.4, y=0.0)])
    u1, u2 = server.grpc.PushFrame(f, timeout=10), server.grpc.PushFrame(f, timeout=10)
    assert u1 == u2 and u1.steps == before["steps"] + 1
    f.detections[0].x = 2.5
    try:
        server.grpc.PushFrame(f, timeout=10)
        raise AssertionError("a different frame at the same time was taken")
    except grpc.RpcError as e:
        assert e.code() == grpc.StatusCode.FAILED_PRECONDITION
    # the REST frame of before is no longer the latest: refused now
    assert server.http.post(f"/v1/sessions/{sid}/frames", json=body).status_code == 409

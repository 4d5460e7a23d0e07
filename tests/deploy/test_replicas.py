"""Three `sattn serve` replicas behind nginx (deploy/nginx.conf, its ports and servers replaced),
30 sessions through the proxy with the SDK (15 over REST, 15 as gRPC streams): every call of a
session reaches one replica; a replica killed (SIGKILL) costs no caller an error; a replica
stopped (SIGTERM) drains and exits within its grace period, and its sessions move."""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import httpx
import pytest
from sattn_client import Client, Detection, Frame
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.proto import predictor_pb2_grpc as pb_grpc

ROOT = Path(__file__).resolve().parents[2]
NGINX = shutil.which("nginx") or next(
    (p for p in ("/usr/sbin/nginx", "/usr/local/sbin/nginx") if os.access(p, os.X_OK)), None)
pytestmark = pytest.mark.skipif(
    NGINX is None, reason="nginx is not installed (apt-get install nginx-light; .ci/run does)")
GRACE_S = 3.0
SESSIONS = 30


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Replica:
    def __init__(self, name: str, log: Path) -> None:
        self.name, self.http, self.grpc = name, free_port(), free_port()
        env = {**os.environ, "SATTN_HOST": "127.0.0.1", "SATTN_HTTP_PORT": str(self.http),
               "SATTN_GRPC_PORT": str(self.grpc), "SATTN_REPLICA": name, "SATTN_THREADS": "1",
               "SATTN_DEVICE": "cpu", "SATTN_GRACE_S": str(GRACE_S),
               "SATTN_DRAIN_DELAY_S": "0.5", "SATTN_LOG_LEVEL": "warning"}
        self.log = log.open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "sattn.cli", "serve"], env=env,
                                     stdout=self.log, stderr=subprocess.STDOUT, cwd=ROOT)

    def ready(self) -> bool:
        try:
            return httpx.get(f"http://127.0.0.1:{self.http}/readyz", timeout=1).is_success
        except httpx.HTTPError:
            return False


def nginx_conf(replicas: list[Replica], http: int, grpc_port: int, tmp: Path) -> str:
    """deploy/nginx.conf with these replicas and ports, its temp files under tmp."""
    text = (ROOT / "deploy" / "nginx.conf").read_text()
    for i, r in enumerate(replicas):
        text = text.replace(f"server sattn-{i}:8000", f"server 127.0.0.1:{r.http}")
        text = text.replace(f"server sattn-{i}:50051", f"server 127.0.0.1:{r.grpc}")
    assert not re.search(r"server sattn-", re.sub(r"#.*", "", text)), \
        "a replica of the file was not replaced"
    text = text.replace("listen 8000;", f"listen 127.0.0.1:{http};")
    text = text.replace("listen 50051 http2;", f"listen 127.0.0.1:{grpc_port} http2;")
    temp = " ".join(f"{k}_temp_path {tmp / k};" for k in
                    ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"))
    return text.replace("http {", f"http {{\n  access_log off;\n  {temp}", 1)


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[dict[str, Any]]:
    replicas = [Replica(f"r{i}", tmp_path / f"r{i}.log") for i in range(3)]
    http, grpc_port = free_port(), free_port()
    conf = tmp_path / "nginx.conf"
    conf.write_text(nginx_conf(replicas, http, grpc_port, tmp_path))
    proxy = subprocess.Popen([NGINX, "-p", str(tmp_path), "-c", str(conf), "-e", "stderr", "-g",
                              f"daemon off; pid {tmp_path / 'nginx.pid'};"],
                             stdout=subprocess.DEVNULL, stderr=(tmp_path / "nginx.log").open("w"))
    try:
        end = time.monotonic() + 90
        while not all(r.ready() for r in replicas):
            assert time.monotonic() < end, "the replicas did not get ready in 90 s"
            assert all(r.proc.poll() is None for r in replicas), "a replica exited"
            time.sleep(0.3)
        yield {"replicas": replicas, "http": f"http://127.0.0.1:{http}",
               "grpc": f"127.0.0.1:{grpc_port}"}
    finally:
        proxy.terminate()
        for r in replicas:
            if r.proc.poll() is None:
                r.proc.kill()
        for p in [proxy, *(r.proc for r in replicas)]:
            p.wait(10)


def detections(k: int, i: int) -> list[Detection]:
    return [Detection(f"p{j}", 0.4 * k + j, float(i)) for j in range(3)]


class StreamDriver:
    """One gRPC session's stream in a thread: frames put in, updates (or an error) out."""

    def __init__(self, client: Client) -> None:
        self.session = client.session()
        self.frames: queue.Queue[Frame | None] = queue.Queue()
        self.updates: list[Any] = []
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _feed(self) -> Iterator[Frame]:
        while (f := self.frames.get()) is not None:
            yield f

    def _run(self) -> None:
        try:
            for u in self.session.stream(self._feed()):
                self.updates.append(u)
        except BaseException as err:  # noqa: BLE001  (reported by the test)
            self.error = err


def replica_of(c: dict[str, Any], sid: str, over: str) -> str:
    """The replica that holds sid, from a GetSession through the proxy (one that does not
    hold it raises: 404 / NOT_FOUND)."""
    if over == "http":
        r = httpx.get(f"{c['http']}/v1/sessions/{sid}", timeout=5)
        r.raise_for_status()
        return r.headers["x-sattn-replica"]
    with grpc.insecure_channel(c["grpc"]) as ch:
        _, call = pb_grpc.PredictorStub(ch).GetSession.with_call(
            pb.GetSessionRequest(session_id=sid), metadata=(("x-sattn-session", sid),),
            timeout=5)
        return dict(call.initial_metadata())["x-sattn-replica"]


def test_sessions_keep_their_replica_and_survive_a_kill_and_a_drain(cluster):
    c = cluster
    start = time.monotonic()
    rest = Client(c["http"], reconnect_s=30)
    rpc = Client(f"grpc://{c['grpc']}", reconnect_s=30)
    half = SESSIONS // 2
    sessions = [rest.session() for _ in range(half)]
    streams = [StreamDriver(rpc) for _ in range(half)]
    t = 0.0

    def step_all(expect_healed: bool = False) -> None:
        """One frame into every session (0.4 s later than the last), all answered."""
        nonlocal t
        for i, s in enumerate(sessions):
            u = s.push(t, detections(int(t / 0.4), i))
            assert len(u.prediction.agents) == 3  # a prediction at once, healed or not
        for i, d in enumerate(streams):
            d.frames.put(Frame(t, tuple(detections(int(t / 0.4), half + i))))
        n = round(t / 0.4) + 1
        end = time.monotonic() + 30
        while any(len(d.updates) < n and d.error is None for d in streams):
            assert time.monotonic() < end, "a stream stopped answering"
            time.sleep(0.01)
        for d in streams:
            assert d.error is None, repr(d.error)
            assert len(d.updates[-1].prediction.agents) == 3
        t += 0.4

    # 1. every call of a session reaches the replica that created it
    for _ in range(4):
        step_all()
    where = {s.session_id: replica_of(c, s.session_id, "http") for s in sessions}
    where |= {d.session.session_id: replica_of(c, d.session.session_id, "grpc")
              for d in streams}
    assert all(s.healed == 0 for s in sessions) and all(d.session.healed == 0 for d in streams)
    assert len(set(where.values())) >= 2  # spread over the replicas

    # 1b. a gRPC stream outlives nginx's default body limit (1 MiB, which nginx counts over a
    # whole stream): 1.2 MB of frames through the proxy, every one answered
    crowd = [pb.Detection(id=f"{j:0128d}", x=float(j), y=0.0) for j in range(60)]
    frames = [pb.Frame(t=0.01 * k, detections=crowd) for k in range(140)]
    assert sum(f.ByteSize() for f in frames) > 1.1 * 2**20
    with grpc.insecure_channel(c["grpc"]) as ch:
        ups = list(pb_grpc.PredictorStub(ch).StreamFrames(iter(frames), timeout=60))
    assert len(ups) == len(frames) and not any(u.error.code for u in ups)

    # 1c. a session opened with POST /v1/sessions (the caller proposes no id) is opened where
    # its id hashes: the proxy sends it on as PUT /v1/sessions/{the id it hashed}
    for _ in range(6):
        r = httpx.post(f"{c['http']}/v1/sessions", timeout=5)
        assert r.status_code == 201, r.text
        sid = r.json()["session_id"]
        for k in range(3):
            f = httpx.post(f"{c['http']}/v1/sessions/{sid}/frames", timeout=5,
                           json={"t": 0.4 * k, "detections": [{"id": "a", "x": 0.4 * k, "y": 0}]})
            assert f.status_code == 200, f.text
            assert f.headers["x-sattn-replica"] == r.headers["x-sattn-replica"]

    # 1d. the proxy's own refusal is problem+json, as the replicas' are
    r = httpx.post(f"{c['http']}/v1/predict", content=b" " * (2 << 20),
                   headers={"content-type": "application/json"}, timeout=10)
    assert (r.status_code, r.headers["content-type"]) == (413, "application/problem+json")
    assert r.json()["code"] == "RESOURCE_EXHAUSTED"
    host, port = c["http"].rsplit("/", 1)[1].split(":")
    for junk, status in ((b"NOT HTTP\r\n\r\n", 400), (b"GET /x HTTP/1.1\r\nHost x\r\n\r\n", 400),
                         (b"GET /" + b"a" * 20000 + b" HTTP/1.1\r\nHost: a\r\n\r\n", 414),
                         (b"GET /livez HTTP/2.0\r\nHost: a\r\n\r\n", 505),
                         (b"POST /v1/predict HTTP/1.1\r\nHost: a\r\nTransfer-Encoding: gzip\r\n"
                          b"\r\n", 501)):
        with socket.create_connection((host, int(port)), timeout=5) as sock:
            sock.sendall(junk)
            got = b""
            while chunk := sock.recv(65536):
                got += chunk
        head, _, body = got.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 %d " % status), got[:200]
        assert b"content-type: application/problem+json" in head.lower()
        assert json.loads(body)["status"] == status

    # 1e. gRPC: a CreateSession without an id, and a stream whose first frame names no
    # session, open their session where its id hashes (the proxy's key, x-sattn-route), so the
    # calls that then name it in their metadata reach it; a session call without that metadata
    # is refused every time, not sent to a replica at random
    with grpc.insecure_channel(c["grpc"]) as ch:
        stub = pb_grpc.PredictorStub(ch)
        for _ in range(6):
            made, call = stub.CreateSession.with_call(pb.CreateSessionRequest(), timeout=5)
            sid = made.session_id
            home = dict(call.initial_metadata())["x-sattn-replica"]
            for k in range(3):
                u, call = stub.PushFrame.with_call(
                    pb.Frame(session_id=sid, t=0.4 * k, detections=[pb.Detection(id="a")]),
                    metadata=(("x-sattn-session", sid),), timeout=5)
                assert dict(call.initial_metadata())["x-sattn-replica"] == home
            assert u.steps == 3
            with pytest.raises(grpc.RpcError) as e:
                stub.GetSession(pb.GetSessionRequest(session_id=sid), timeout=5)
            assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert "x-sattn-session" in e.value.details()
        for _ in range(6):
            ups = list(stub.StreamFrames(iter([pb.Frame(t=0.0, detections=[pb.Detection(
                id="a")])]), timeout=10))
            assert not ups[0].error.code
            assert replica_of(c, ups[0].session_id, "grpc")  # (NOT_FOUND raises)

    # 1f. a client in another language (Node's grpc-js, tests/client/node) through the proxy:
    # its session calls carry x-sattn-session, so its session keeps one replica
    node_dir = ROOT / "tests" / "client" / "node"
    if shutil.which("node") and (node_dir / "node_modules" / "@grpc" / "grpc-js").is_dir():
        done = subprocess.run(["node", "client.js", c["grpc"], str(ROOT / "proto")],
                              cwd=node_dir, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        seen = json.loads(done.stdout)
        assert seen["stream"]["n"] == 11 and seen["push"]["steps"] == 3, seen
        assert seen["get"]["steps"] == 3 and seen["deleted"] == {}

    # 2. the replica holding most sessions is killed: nobody sees an error, and those sessions
    # heal on another replica (their predictions at once: the SDK replays their history)
    names = [r.name for r in c["replicas"]]
    victim = max(names, key=lambda n: list(where.values()).count(n))
    every = [*sessions, *(d.session for d in streams)]
    doomed = [s for s in every if where[s.session_id] == victim]  # (ids change as they heal)
    spared = [s for s in every if where[s.session_id] != victim]
    next(r for r in c["replicas"] if r.name == victim).proc.send_signal(signal.SIGKILL)
    for _ in range(3):
        step_all()
    assert doomed and all(s.healed == 1 for s in doomed)
    assert all(s.healed == 0 for s in spared)
    moved = {s.session_id: replica_of(c, s.session_id, "http") for s in sessions}
    assert victim not in moved.values()

    # 3. another replica is stopped gracefully: it exits within its grace period and its
    # sessions move, with no error seen
    left = [r for r in c["replicas"] if r.name != victim]
    stopping = left[0]
    stopping.proc.send_signal(signal.SIGTERM)
    begun = time.monotonic()
    for _ in range(3):
        step_all()
    stopping.proc.wait(0.5 + 2 * GRACE_S + 10)
    assert time.monotonic() - begun <= 0.5 + 2 * GRACE_S + 10
    for _ in range(2):
        step_all()
    assert {replica_of(c, s.session_id, "http") for s in sessions} == {left[1].name}
    for d in streams:
        d.frames.put(None)
        d.thread.join(10)
        assert d.error is None
    rest.close()
    rpc.close()
    # 4. with no replica left, the proxy answers 503 problem+json, UNAVAILABLE, retry later
    left[1].proc.send_signal(signal.SIGKILL)
    left[1].proc.wait(10)
    r = httpx.post(f"{c['http']}/v1/predict", json={"agents": []}, timeout=10)
    assert (r.status_code, r.headers["content-type"]) == (503, "application/problem+json")
    assert r.json()["code"] == "UNAVAILABLE" and r.headers["retry-after"] == "1"
    assert time.monotonic() - start < 120

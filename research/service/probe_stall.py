"""How long hostile requests of about 1 MiB hold the server for everyone else: a robot pushes
frames at 10 Hz over gRPC while each kind of oversized or invalid request arrives (three at once),
and the robot's frame latency is printed per kind, against the robot alone (a table).

    python research/service/probe_stall.py   (starts `sattn serve` on free ports, then stops it)
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import grpc
import httpx
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.proto import predictor_pb2_grpc as pb_grpc

LIMIT = 1 << 20  # MAX_BODY_BYTES


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def filled(item: str, head: str, tail: str = "]}") -> bytes:
    """head + item, item, ... + tail: as many items as fit in LIMIT bytes."""
    n = (LIMIT - len(head) - len(tail)) // (len(item) + 1)
    return (head + ",".join([item] * n) + tail).encode()


def attacks(http: str, grpc_target: str) -> dict[str, Callable[[], object]]:
    stub = pb_grpc.PredictorStub(grpc.insecure_channel(grpc_target))
    rest = {
        "REST frame, invalid detections": ("/v1/sessions/x/frames", filled(
            '{"id":1,"x":"a","y":null}', '{"t":1,"detections":[')),
        "REST window, tiny agents": ("/v1/predict", filled(
            '{"id":"a","positions":[[0,0]]}', '{"agents":[')),
        "REST window, one agent, many positions": ("/v1/predict", filled(
            "[0,0]", '{"agents":[{"id":"a","positions":[', "]}]}")),
    }
    out: dict[str, Callable[[], object]] = {
        name: (lambda path=path, body=body: httpx.post(
            http + path, content=body, headers={"content-type": "application/json"}, timeout=60))
        for name, (path, body) in rest.items()}
    agents = pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[pb.Observation()])])
    n = LIMIT // agents.ByteSize() - 1
    many = pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[pb.Observation()])] * n)
    one = pb.Frame(session_id="x", detections=[pb.Detection(id="a", x=1, y=1)])
    frame = pb.Frame(session_id="x", detections=list(one.detections) * (LIMIT // one.ByteSize()))
    long = pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[pb.Observation()] * (
        LIMIT // 3))])
    assert max(m.ByteSize() for m in (many, frame, long)) <= LIMIT

    def unary(call: Callable[..., object], m: object) -> Callable[[], object]:
        def go() -> object:
            try:
                return call(m, timeout=60)
            except grpc.RpcError as e:
                return e.code()
        return go
    out["gRPC Predict, tiny agents"] = unary(stub.Predict, many)
    out["gRPC Predict, one agent, many positions"] = unary(stub.Predict, long)
    out["gRPC PushFrame, many detections"] = unary(stub.PushFrame, frame)
    return out


def robot_latency(stub: pb_grpc.PredictorStub, sid: str, t0: float, frames: int,
                  during: Callable[[], object] | None) -> list[float]:
    """ms per PushFrame of `frames` frames at 10 Hz, with three `during` calls at once."""
    lat: list[float] = []

    def robot() -> None:
        for k in range(frames):
            s = time.perf_counter()
            stub.PushFrame(pb.Frame(session_id=sid, t=t0 + 0.1 * k, detections=[
                pb.Detection(id="a", x=0.1 * k, y=0.0)]), timeout=30)
            lat.append(1000 * (time.perf_counter() - s))
            time.sleep(max(0.0, 0.1 - (time.perf_counter() - s)))
    r = threading.Thread(target=robot)
    r.start()
    if during is not None:
        time.sleep(0.5)
        hits = [threading.Thread(target=during) for _ in range(3)]
        for h in hits:
            h.start()
        for h in hits:
            h.join()
    r.join()
    return sorted(lat)


@contextlib.contextmanager
def served(src: Path | None = None, **settings: str) -> Iterator[tuple[str, str]]:
    """`sattn serve` on free ports, ready (from the checkout src, default this one's package;
    settings: more SATTN_* variables): its REST URL and gRPC target; stopped after."""
    http_port, grpc_port = free_port(), free_port()
    env = {**os.environ, "SATTN_HOST": "127.0.0.1", "SATTN_HTTP_PORT": str(http_port),
           "SATTN_GRPC_PORT": str(grpc_port), "SATTN_DEVICE": "cpu",
           "SATTN_LOG_LEVEL": "warning", "SATTN_DRAIN_DELAY_S": "0",
           **{f"SATTN_{k.upper()}": v for k, v in settings.items()},
           **({"PYTHONPATH": str(src)} if src is not None else {})}
    proc = subprocess.Popen([sys.executable, "-m", "sattn.cli", "serve"], env=env, cwd=src)
    http = f"http://127.0.0.1:{http_port}"
    try:
        end = time.monotonic() + 120
        while True:
            try:
                if httpx.get(http + "/readyz", timeout=1).is_success:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > end or proc.poll() is not None:
                raise SystemExit("the server did not get ready")
            time.sleep(0.3)
        yield http, f"127.0.0.1:{grpc_port}"
    finally:
        proc.terminate()
        proc.wait(30)


def main() -> None:
    with served(threads="1") as (http, target):
        stub = pb_grpc.PredictorStub(grpc.insecure_channel(target))
        sid = stub.CreateSession(pb.CreateSessionRequest(session_id="robot")).session_id
        rows = [("the robot alone", robot_latency(stub, sid, 0.0, 20, None))]
        t0 = 10.0
        for name, call in attacks(http, target).items():
            rows.append((name + " (x3)", robot_latency(stub, sid, t0, 20, call)))
            t0 += 10.0
        print("| while | robot PushFrame median ms | max ms |\n|---|---:|---:|")
        for name, lat in rows:
            print(f"| {name} | {lat[len(lat) // 2]:.0f} | {lat[-1]:.0f} |")


if __name__ == "__main__":
    main()

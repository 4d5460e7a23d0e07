"""What the largest legal answers cost the server's other clients: 128 pedestrians with 20
samples and 20 modes make a 4.6 MB JSON answer (2.2 MB as a message), all of it pure Python.

1. In this process: converting one such forecast to a prediction and encoding it for each wire,
   in ms (the least of 5), with the collector as it is and after gc.freeze() (as the server
   does once started).
2. On a real server (`sattn serve` from this checkout, or from --src DIR, another checkout, to
   compare): GET /livez (the event loop alone) and a small gRPC Predict (which also waits its
   turn at the model: a 128-pedestrian pass takes about 130 ms here), alone and while another
   client asks for large answers at 10 Hz (REST windows, gRPC windows, REST frames of a
   128-track session asking for them), median and max ms.

    python research/service/probe_answer_cost.py [--src DIR] [--seconds 8]
"""

from __future__ import annotations

import argparse
import gc
import threading
import time
from collections.abc import Callable
from pathlib import Path

import grpc
import httpx
from probe_stall import served  # (scripts/: the same server start)
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.proto import predictor_pb2_grpc as pb_grpc

N, K, M = 128, 20, 20


def crowd(t: float = 0.0) -> list[tuple[str, float, float]]:
    return [(f"p{i}", (i % 16) * 0.7 + 1.2 * t, (i // 16) * 0.7) for i in range(N)]


def conversion_costs() -> None:
    import orjson
    from sattn.model.checkpoint import default_checkpoint
    from sattn.service.engine import Engine
    from sattn.service.predictions import to_prediction, window_job
    from sattn_client.convert_json import prediction_to_json
    from sattn_client.convert_pb import prediction_to_pb
    from sattn_client.types import AgentWindow, Window

    engine = Engine.load(default_checkpoint("all"), "cpu")
    w = Window(tuple(AgentWindow(i, tuple((x + 0.4 * k, y) for k in range(8)))
                     for i, x, y in crowd()), K, M)
    forecast = engine.run([window_job(w)])[0]
    ids = [a.id for a in w.agents]
    steps: dict[str, Callable[[], object]] = {
        "to_prediction": lambda: to_prediction(ids, forecast, 0.0)}
    p = to_prediction(ids, forecast, 0.0)
    steps["REST: to JSON (orjson)"] = lambda: orjson.dumps(prediction_to_json(p))
    steps["gRPC: to the message"] = lambda: prediction_to_pb(p).SerializeToString()
    rows = []
    for name, fn in steps.items():
        times = {}
        for frozen in (False, True):
            if frozen:
                gc.freeze()
            best = min(_timed(fn) for _ in range(5))
            times[frozen] = best
            gc.unfreeze()
        rows.append((name, times[False], times[True]))
    print(f"Converting and encoding one answer of {N} pedestrians, {K} samples, {M} modes (ms):\n")
    print("| step | as it is | after gc.freeze() |\n|---|---:|---:|")
    for name, a, b in rows:
        print(f"| {name} | {a:.0f} | {b:.0f} |")
    print()


def _timed(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return 1000 * (time.perf_counter() - start)


def loads(http: str, stub: pb_grpc.PredictorStub) -> dict[str, Callable[[float], object]]:
    window = {"agents": [{"id": i, "positions": [[x + 0.4 * k, y] for k in range(8)]}
                         for i, x, y in crowd()], "samples": K, "modes": M}
    request = pb.PredictRequest(samples=K, modes=M, agents=[pb.AgentWindow(id=i, positions=[
        pb.Observation(x=x + 0.4 * k, y=y) for k in range(8)]) for i, x, y in crowd()])
    client = httpx.Client(base_url=http, timeout=60)
    sid = client.post("/v1/sessions").json()["session_id"]

    def frame(t: float) -> object:
        return client.post(f"/v1/sessions/{sid}/frames", json={
            "t": t, "samples": K, "modes": M,
            "detections": [{"id": i, "x": x, "y": y} for i, x, y in crowd(t)]})
    return {"REST windows": lambda t: client.post("/v1/predict", json=window),
            "gRPC windows": lambda t: stub.Predict(request, timeout=60),
            "REST frames at 10 Hz": frame}


def small_latency(http: str, stub: pb_grpc.PredictorStub, seconds: float,
                  load: Callable[[float], object] | None) -> tuple[list[float], list[float]]:
    """ms of GET /livez (the event loop alone) and of a 2-pedestrian gRPC Predict (which also
    waits its turn at the model), taken in turn every 50 ms while `load` runs at 10 Hz."""
    small = pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[
        pb.Observation(x=0.0, y=0.0), pb.Observation(x=0.4, y=0.0)])])
    stop, live, predict = time.monotonic() + seconds, [], []

    def loader() -> None:
        t = time.time() % 1000
        while time.monotonic() < stop:
            began = time.monotonic()
            load(t)  # type: ignore[misc]
            t += 0.1
            time.sleep(max(0.0, 0.1 - (time.monotonic() - began)))
    threads = [threading.Thread(target=loader)] if load else []
    for th in threads:
        th.start()
    with httpx.Client(base_url=http, timeout=60) as c:
        while time.monotonic() < stop:
            start = time.perf_counter()
            c.get("/livez")
            live.append(1000 * (time.perf_counter() - start))
            time.sleep(0.025)
            start = time.perf_counter()
            stub.Predict(small, timeout=60)
            predict.append(1000 * (time.perf_counter() - start))
            time.sleep(0.025)
    for th in threads:
        th.join()
    return sorted(live), sorted(predict)


def measured(src: Path, seconds: float) -> None:
    with served(src) as (http, target):
        stub = pb_grpc.PredictorStub(grpc.insecure_channel(target))
        rows = [("nothing", small_latency(http, stub, seconds, None))]
        for name, load in loads(http, stub).items():
            rows.append((name, small_latency(http, stub, seconds, load)))
        print(f"GET /livez and a small gRPC Predict, in turn every 50 ms, server from "
              f"{src.name or src} (ms):\n")
        print("| while another client asks for | /livez median | /livez max | Predict median "
              "| Predict max |\n|---|---:|---:|---:|---:|")
        for name, (live, predict) in rows:
            print(f"| {name} | {live[len(live) // 2]:.0f} | {live[-1]:.0f} | "
                  f"{predict[len(predict) // 2]:.0f} | {predict[-1]:.0f} |")
        print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", type=Path, default=Path(__file__).resolve().parents[2],
                    help="the checkout whose server is started (default: this one)")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--no-conversion", action="store_true", help="skip part 1")
    a = ap.parse_args()
    if not a.no_conversion:
        conversion_costs()
    measured(a.src.resolve(), a.seconds)


if __name__ == "__main__":
    main()

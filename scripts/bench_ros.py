"""How fast `sattn replay` runs offline: a 10-minute bag of 20 people at 10 Hz (`make bench`).

The bag is made here: vision_msgs/Detection3DArray in base_link of a robot driving a circle in
odom (its /tf at 50 Hz), 20 people walking at 1.3 m/s with wandering headings in a 30 m square.
It is replayed as `sattn replay IN OUT` does (the model loaded included) in each storage format,
and the table gives the seconds of each, and the CPU time the process spent on it (all its
threads: on a machine shared with other work, the wall time can be several times that).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from sattn.ros import TF, VISION, typestore
from sattn.ros_bag import replay, write_bag


def messages(minutes: float, people: int, rate_hz: float, seed: int = 0
             ) -> list[tuple[str, int, Any]]:
    """(topic, ns, message) of the bag, in time order."""
    T = typestore().types  # noqa: N806
    rng = np.random.default_rng(seed)
    n = round(minutes * 60 * rate_hz)
    pos = rng.uniform(0, 30, (people, 2))
    heading = rng.uniform(-math.pi, math.pi, people)

    def header(ns: int, frame: str) -> Any:
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    def v3(x: float, y: float, z: float) -> Any:
        return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def robot(ns: int) -> tuple[float, float, float]:
        a = 0.05 * ns * 1e-9  # rad: a 10 m circle about (15, 15), once in two minutes
        return 15 + 10 * math.cos(a), 15 + 10 * math.sin(a), a + math.pi / 2

    ident = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    out: list[tuple[str, int, Any]] = []
    t0 = 1_700_000_000 * 10**9
    for k in range(round(n * 50 / rate_hz) + 50):  # /tf at 50 Hz, past the last detection
        ns = t0 + k * 20_000_000
        x, y, yaw = robot(ns - t0)
        out.append(("/tf", ns, T[TF](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=header(ns, "odom"), child_frame_id="base_link",
            transform=T["geometry_msgs/msg/Transform"](
                translation=v3(x, y, 0.0), rotation=T["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))))])))
    dt = 1 / rate_hz
    for k in range(n):
        ns = t0 + round(k * dt * 1e9)
        heading += rng.normal(0, 0.1, people)
        pos += 1.3 * dt * np.stack([np.cos(heading), np.sin(heading)], -1)
        out_of = (pos < 0) | (pos > 30)  # walk back in
        heading[out_of.any(1)] += math.pi
        pos = np.clip(pos, 0, 30)
        x, y, yaw = robot(ns - t0)
        c, s = math.cos(yaw), math.sin(yaw)
        d = pos - (x, y)
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
        h = header(ns, "base_link")
        out.append(("/tracks", ns, T[VISION](header=h, detections=[
            T["vision_msgs/msg/Detection3D"](header=h, results=[], bbox=T[
                "vision_msgs/msg/BoundingBox3D"](center=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=float(px), y=float(py), z=0.9),
                    orientation=ident), size=v3(0.5, 0.5, 1.8)), id=f"p{i}")
            for i, (px, py) in enumerate(local.tolist())])))
    out.sort(key=lambda m: m[1])
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--people", type=int, default=20)
    p.add_argument("--rate", type=float, default=10.0, help="detection messages per second")
    p.add_argument("--storage", nargs="+", default=["sqlite3", "mcap"])
    p.add_argument("--paths", type=int, default=10, help="sattn replay --paths")
    p.add_argument("--threads", type=int, default=0, help="sattn replay --threads")
    a = p.parse_args()
    started = time.perf_counter()
    msgs = messages(a.minutes, a.people, a.rate)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for storage in a.storage:
            src, dst = Path(tmp) / f"in-{storage}", Path(tmp) / f"out-{storage}"
            write_bag(src, storage, {"/tf": TF, "/tracks": VISION}, msgs)
            made = time.perf_counter() - started
            cpu = time.process_time()
            s = replay(src, dst, paths=a.paths, threads=a.threads, progress=False)
            rows.append((storage, s.messages, s.steps, made, s.seconds,
                         time.process_time() - cpu))
            started = time.perf_counter()
    print(f"sattn replay, offline: {a.minutes:g} min of {a.people} people at {a.rate:g} Hz, "
          f"--paths {a.paths}, --threads {a.threads}\n")
    print("| storage | messages | steps predicted | bag made (s) | replay (s) | its CPU time (s) |")
    print("|---|---|---|---|---|---|")
    for storage, m, steps, made, took, cpu in rows:
        print(f"| {storage} | {m} | {steps} | {made:.1f} | {took:.1f} | {cpu:.1f} |")


if __name__ == "__main__":
    main()

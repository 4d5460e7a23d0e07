"""`sattn bench soak`: sessions created, streamed and dropped without pause against a real server
for M minutes; the server's memory every minute (--every).

The server (REST and gRPC on free loopback ports, SESSION_TTL_S short so that sessions left
behind expire within the run) runs in a background thread of this process; the main thread
keeps `concurrency` sessions going over one grpc.aio channel. Each session is created with an id
of the client's, streams 10 to 40 frames of N walking pedestrians at 10 Hz, and is then deleted
(half of them) or left to expire (the other half). Every minute it prints the process's resident
memory, the sessions open, created, deleted and expired so far, and the errors (refused frames
and failed calls); at the end a table, and whether memory stayed flat: the last minute's
resident memory within FLAT_MB of the first report's.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import grpc
import numpy as np
from sattn.model.checkpoint import default_checkpoint
from sattn.service.engine import Engine
from sattn.service.load import Background, Crowd
from sattn.service.server import Service
from sattn.service.settings import Settings
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.proto import predictor_pb2_grpc as pb_grpc
from sattn_client.types import SESSION_HEADER

__all__ = ["run_soak"]

FLAT_MB = 30.0  # the most resident memory may grow from the first minute to the last
TTL_S = 5.0  # the soak server's SESSION_TTL_S


@dataclass
class Counts:
    created: int = 0
    deleted: int = 0
    left: int = 0  # left to expire
    frames: int = 0
    errors: int = 0


@dataclass(frozen=True)
class Report:
    t_s: float  # seconds since the start
    rss_mb: float
    open_sessions: int
    created: int
    deleted: int
    expired: int
    frames: int
    errors: int


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(x.split()[1]) for x in f if x.startswith("VmRSS")) / 1024


async def _session(stub: Any, agents: int, rng: np.random.Generator, counts: Counts) -> None:
    sid = secrets.token_hex(8)
    meta = ((SESSION_HEADER, sid),)
    try:
        await stub.CreateSession(pb.CreateSessionRequest(session_id=sid), timeout=10,
                                 metadata=meta)
        counts.created += 1
        crowd = Crowd(agents, rng)
        n = int(rng.integers(10, 41))

        async def frames() -> Any:
            for k in range(n):
                f = crowd.frame(0.1 * k)
                f.session_id = sid
                yield f
                await asyncio.sleep(0.1)

        async for u in stub.StreamFrames(frames(), timeout=60, metadata=meta):
            counts.frames += 1
            if u.HasField("error"):
                counts.errors += 1
        if rng.random() < 0.5:
            await stub.DeleteSession(pb.DeleteSessionRequest(session_id=sid), timeout=10,
                                     metadata=meta)
            counts.deleted += 1
        else:
            counts.left += 1
    except grpc.RpcError:
        counts.errors += 1


async def _soak(service: Service, minutes: float, concurrency: int, agents: int,
                every_s: float) -> list[Report]:
    rng = np.random.default_rng(0)
    counts = Counts()
    out: list[Report] = []
    metrics = service.core.metrics
    async with grpc.aio.insecure_channel(f"127.0.0.1:{service.grpc_port}") as channel:
        stub = pb_grpc.PredictorStub(channel)
        start = time.perf_counter()
        end = start + 60 * minutes
        running: set[asyncio.Task[None]] = set()
        nxt = start + every_s
        while (now := time.perf_counter()) < end:
            while len(running) < concurrency:
                running.add(asyncio.create_task(_session(stub, agents, rng, counts)))
            done, running = await asyncio.wait(running, timeout=min(0.5, max(0.0, nxt - now)),
                                               return_when=asyncio.FIRST_COMPLETED)
            if time.perf_counter() >= nxt:
                expired = int(metrics.registry.get_sample_value("sattn_sessions_evicted_total")
                              or 0)
                m = Report(round(time.perf_counter() - start), round(rss_mb(), 1),
                           len(service.core.store),
                           counts.created, counts.deleted, expired, counts.frames, counts.errors)
                out.append(m)
                print("soak: " + ", ".join(f"{k} {v}" for k, v in asdict(m).items()),
                      file=sys.stderr, flush=True)
                nxt += every_s
        await asyncio.gather(*running, return_exceptions=True)
    return out


def run_soak(minutes: float, concurrency: int = 32, agents: int = 10, every_s: float = 60.0,
             json_path: str | Path | None = None, threads: int = 0) -> dict[str, Any]:
    """Soak a fresh server for `minutes`; print the table; return (and write) the numbers."""
    engine = Engine.load(default_checkpoint("all"), "cpu", threads)
    engine.warm_up()
    settings = Settings.model_validate(dict(
        http_port=0, grpc_port=0, host="127.0.0.1", log_level="warning", session_ttl_s=TTL_S,
        max_sessions=100_000, grace_s=1.0, drain_delay_s=0))
    background = Background()
    service = Service(settings, engine)
    asyncio.run_coroutine_threadsafe(service.start(), background.loop).result(60)
    try:
        rows = asyncio.run(_soak(service, minutes, concurrency, agents, every_s))
    finally:
        asyncio.run_coroutine_threadsafe(service.stop(), background.loop).result(60)
        background.close()
    growth = rows[-1].rss_mb - rows[0].rss_mb if rows else float("nan")
    flat = bool(rows) and growth <= FLAT_MB
    print(f"soak: {minutes:g} min, {concurrency} sessions at a time of {agents} pedestrians, "
          f"10 frames/s each, half deleted and half left to expire (SESSION_TTL_S {TTL_S:g})\n")
    print("| t (s) | RSS MB | open | created | deleted | expired | frames | errors |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r.t_s:g} | {r.rss_mb:.1f} | {r.open_sessions} | {r.created} | {r.deleted} "
              f"| {r.expired} | {r.frames} | {r.errors} |")
    print(f"\nResident memory from the first report to the last: {growth:+.1f} MB "
          f"({'flat' if flat else 'NOT flat'}: the bar is +{FLAT_MB:g} MB).")
    out = {"minutes": minutes, "concurrency": concurrency, "agents": agents,
           "every_s": every_s, "ttl_s": TTL_S, "flat_mb": FLAT_MB, "growth_mb": growth,
           "flat": flat, "rows": [asdict(r) for r in rows]}
    if json_path is not None:
        Path(json_path).write_text(json.dumps(out, indent=1) + "\n")
    return out

"""`sattn bench load`: a real server under S concurrent gRPC streams, with batching on and off.

Each run starts a Service (REST and gRPC on free loopback ports) in a background thread with its
own event loop, over one engine loaded once for all runs. The main thread's event loop drives S
StreamFrames streams on one grpc.aio channel: every session sends frames of N pedestrians
walking on straight lines at `rate_hz`, open loop (each frame leaves at its scheduled time,
whether or not the previous one was answered), from a random phase within one 0.4 s model step.
A frame's latency runs from its scheduled send time to the arrival of its update, so a server
that falls behind shows it as growing latency (no coordinated omission). The first WARM_UP_S
seconds are not measured; frames still unanswered DRAIN_S after the last send count with their
age at that cut-off, so that they raise the percentiles rather than vanish from them.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Coroutine
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import grpc
import numpy as np
import torch
from sattn.model.checkpoint import default_checkpoint
from sattn.service.engine import Engine
from sattn.service.metrics import Metrics
from sattn.service.predictions import window_job
from sattn.service.server import Service
from sattn.service.settings import Settings
from sattn_client import Client
from sattn_client.convert_pb import window_from_pb
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.proto import predictor_pb2_grpc as pb_grpc

from sattn.defaults import STEP_S

__all__ = ["report_json", "run_load"]

T = TypeVar("T")

DT = STEP_S  # seconds per model step
WARM_UP_S = 1.0  # seconds at the start of a run that are not measured
DRAIN_S = 2.0  # seconds after the last send that late updates may still arrive
LEAD_S = 0.2  # seconds between opening the streams and the first scheduled frame
TARGET_MS = 100.0  # the p99 latency a run should stay under
NOISE_M = 0.03  # metres, standard deviation of the detection noise
BATCH_AGENTS_ON = 2048  # max_batch_agents with batching on (the default)
BATCH_WAIT_MS = 2.0  # batch_wait_ms in both modes (the default)
WINDOW_EVERY_S = 1.0  # seconds between the big windows of a case that has them
CALL_REPEATS = 200  # calls per transport in the per-call overhead table
CAPACITY_LADDER = (4, 8, 12, 16, 24, 32, 40, 48, 64, 80, 96, 128, 160, 192, 256, 320, 384, 512)
SAMPLES = ("sattn_steps_total", "sattn_batch_jobs_sum", "sattn_batch_jobs_count",
           "sattn_model_seconds_sum", "sattn_model_seconds_count")


@dataclass(frozen=True)
class Case:
    """One run: S sessions of N pedestrians, batching 'on' or 'off'; and, beside them, a
    `window_agents`-agent window Predict every WINDOW_EVERY_S seconds (0: none)."""

    sessions: int
    agents: int
    batching: str
    window_agents: int = 0


@dataclass
class Stream:
    """One session's scheduled send times and update arrival times (perf_counter seconds)."""

    sent: list[float] = field(default_factory=list)
    received: list[float] = field(default_factory=list)
    errors: int = 0  # updates that carried an error


@dataclass(frozen=True)
class Snapshot:
    """The process's wall and CPU clocks (seconds) and the server's counters at one instant."""

    wall: float
    cpu: float
    values: dict[str, float]


@dataclass(frozen=True)
class Result:
    """What one run measured over its measured time (after the warm-up)."""

    case: Case
    offered: int  # frames due in the measured time
    answered: int  # of those, frames whose update arrived before the cut-off
    errors: int  # of those, updates that carried an error
    p50_ms: float
    p99_ms: float
    achieved_hz: float  # updates received per second per session
    steps_per_s: float  # 0.4 s session steps the server took per second
    jobs_per_batch: float  # mean jobs per model batch
    model_ms: float  # mean model time per batch, milliseconds
    cpu_pct: float  # process CPU time over wall time, percent of one core
    window_p99_ms: float = math.nan  # the big windows' p99 latency (a case with them)
    windows: int = 0  # big windows answered


class Crowd:
    """N pedestrians on straight lines at walking speed, detected with a little noise."""

    def __init__(self, agents: int, rng: np.random.Generator) -> None:
        heading = rng.uniform(0.0, 2 * math.pi, agents)
        speed = rng.uniform(1.0, 1.6, agents)  # m/s
        self.start = rng.uniform(-5.0, 5.0, (agents, 2))  # metres
        self.velocity = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        self.ids = [f"p{i}" for i in range(agents)]
        self.rng = rng

    def frame(self, t: float) -> pb.Frame:
        """The detections at t seconds (positions in metres)."""
        xy = self.start + self.velocity * t + self.rng.normal(0.0, NOISE_M, self.start.shape)
        dets = [pb.Detection(id=i, x=x, y=y) for i, (x, y) in zip(self.ids, xy.tolist(),
                                                                   strict=True)]
        return pb.Frame(t=t, detections=dets)


class Background:
    """An event loop in a daemon thread, for the server under test."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="sattn-server",
                                       daemon=True)
        self.thread.start()

    async def call(self, coro: Coroutine[Any, Any, T]) -> T:
        """Run coro on the background loop and wait for it without blocking this loop."""
        return await asyncio.wrap_future(asyncio.run_coroutine_threadsafe(coro, self.loop))

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)
        self.loop.close()


def run_load(sessions: list[int], agents: list[int], seconds: float, rate_hz: float,
             batching: str, device: str, threads: int,
             json_path: str | Path | None = None,
             model: str | Path | None = None,
             window_agents: list[int] | None = None,
             capacity: list[int] | None = None,
             calls: int = CALL_REPEATS, bf16: bool = False) -> dict[str, Any]:
    """Run every (sessions, agents) pair with batching on and/or off (with a big window every
    second beside it where window_agents says so); then, for each N in `capacity`, the most
    sessions of N that keep p99 under the target; then the per-call overhead of each transport
    (`calls` calls each, 0: skip). Print Markdown tables; return (and, given json_path, write)
    the numbers as JSON (`report_json`). model: the checkpoint served (default all.pt)."""
    window_agents = window_agents or [0] * len(sessions)
    if not len(sessions) == len(agents) == len(window_agents):
        raise ValueError(f"--agents and --window-agents: one per --sessions entry "
                         f"({len(sessions)}), not {len(agents)} and {len(window_agents)}")
    if seconds <= WARM_UP_S:
        raise ValueError(f"--seconds: must be more than the {WARM_UP_S} s warm-up")
    if rate_hz <= 0 or min(sessions + agents) < 1:
        raise ValueError("--rate, --sessions and --agents must be positive")
    modes = ("on", "off") if batching == "both" else (batching,)
    cases = [Case(s, n, m, w) for s, n, w in zip(sessions, agents, window_agents, strict=True)
             for m in modes]
    start = time.perf_counter()
    path = Path(model) if model else default_checkpoint("all")
    engine = Engine.load(path, device, threads, bf16)
    engine.warm_up()
    results = asyncio.run(_run_all(cases, engine, seconds, rate_hz))
    print(_report(results, engine, seconds, rate_hz))
    found = asyncio.run(_capacity(capacity or [], engine, min(seconds, 6.0), rate_hz))
    if found:
        print("\n" + _capacity_report(found))
    overhead = measure_calls(engine, calls) if calls else []
    if overhead:
        print("\n" + _calls_report(overhead, calls))
    out = report_json(results, engine, seconds, rate_hz, time.perf_counter() - start)
    out["capacity"] = found
    out["calls"] = overhead
    out["model"] = str(model) if model else "model/checkpoints/all.pt"
    out["head"] = engine.model.cfg.head
    out["precision"] = "bf16" if bf16 else "fp32"
    if json_path is not None:
        Path(json_path).write_text(json.dumps(out, indent=1) + "\n")
    return out


async def _run_all(cases: list[Case], engine: Engine, seconds: float,
                   rate_hz: float) -> list[Result]:
    """Each case on a fresh Service over the same engine, one after the other."""
    background = Background()
    results = []
    try:
        for case in cases:
            print(f"load: {case.sessions} sessions x {case.agents} pedestrians, batching "
                  f"{case.batching}, {seconds:g} s ...", file=sys.stderr, flush=True)
            result = await _run_case(background, case, engine, seconds, rate_hz)
            print(f"load:   {_summary(result)}", file=sys.stderr, flush=True)
            results.append(result)
    finally:
        background.close()
    return results


def _settings(case: Case, engine: Engine) -> Settings:
    """Loopback, free ports; batching off: a batch holds one session's N agents (no SATTN_*)."""
    max_agents = BATCH_AGENTS_ON if case.batching == "on" else case.agents
    return Settings.model_validate(dict(
        http_port=0, grpc_port=0, host="127.0.0.1", log_level="warning",
        device=engine.device.type, max_batch_agents=max_agents, batch_wait_ms=BATCH_WAIT_MS,
        grace_s=1.0))


async def _run_case(background: Background, case: Case, engine: Engine, seconds: float,
                    rate_hz: float) -> Result:
    """Start a server, drive it for `seconds`, stop it."""
    service = Service(_settings(case, engine), engine)
    await background.call(service.start())
    try:
        return await _drive(service, case, seconds, rate_hz)
    finally:
        await background.call(service.stop())


async def _drive(service: Service, case: Case, seconds: float, rate_hz: float) -> Result:
    """S open-loop streams; counters read at the end of the warm-up and at the last send."""
    rng = np.random.default_rng(case.sessions * 1000 + case.agents)
    metrics = service.core.metrics
    async with grpc.aio.insecure_channel(f"127.0.0.1:{service.grpc_port}") as channel:
        stub = pb_grpc.PredictorStub(channel)
        origin = time.perf_counter() + LEAD_S
        warm, end = origin + WARM_UP_S, origin + seconds
        streams = [Stream() for _ in range(case.sessions)]
        calls = [stub.StreamFrames(_frames(Crowd(case.agents, rng), s,
                                           origin + rng.uniform(0.0, DT), rate_hz, end))
                 for s in streams]
        tasks = [asyncio.create_task(_receive(c, s)) for c, s in zip(calls, streams, strict=True)]
        big: list[float] = []
        if case.window_agents:
            tasks.append(asyncio.create_task(_windows(stub, case.window_agents, origin, end, big)))
        await _sleep_until(warm)
        before = _snapshot(metrics)
        await _sleep_until(end)
        after = _snapshot(metrics)
        cutoff = end + DRAIN_S
        await asyncio.wait(tasks, timeout=max(0.0, cutoff - time.perf_counter()))
        for c in calls:
            c.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    result = _result(case, streams, before, after, cutoff)
    if case.window_agents:
        result = replace(result, windows=len(big), window_p99_ms=(
            float(np.percentile(big, 99)) * 1000 if big else math.nan))
    return result


def big_window(agents: int) -> pb.PredictRequest:
    """A crowd of `agents` walkers, 8 observed steps, about 1.5 m^2 each."""
    rng = np.random.default_rng(agents)
    crowd = Crowd(agents, rng)
    side = math.sqrt(1.5 * agents)
    crowd.start = rng.uniform(0.0, side, (agents, 2))
    frames = [crowd.frame(k * DT) for k in range(8)]
    return pb.PredictRequest(agents=[pb.AgentWindow(id=i, positions=[
        pb.Observation(x=f.detections[j].x, y=f.detections[j].y) for f in frames])
        for j, i in enumerate(crowd.ids)])


async def _windows(stub: Any, agents: int, first: float, end: float, latency: list[float]
                   ) -> None:
    """A big window Predict every WINDOW_EVERY_S from `first` until `end`, each on schedule
    (open loop); their latencies (seconds) in `latency`."""
    request = big_window(agents)

    async def one(due: float) -> None:
        await stub.Predict(request, timeout=30)
        latency.append(time.perf_counter() - due)

    pending = []
    k = 0
    while (due := first + k * WINDOW_EVERY_S) < end:
        await _sleep_until(due)
        pending.append(asyncio.create_task(one(due)))
        k += 1
    await asyncio.gather(*pending, return_exceptions=True)


async def _frames(crowd: Crowd, stream: Stream, first: float, rate_hz: float,
                  end: float) -> AsyncIterator[pb.Frame]:
    """One frame every 1/rate_hz s from perf_counter `first` until `end`, each on schedule."""
    k = 0
    while (due := first + k / rate_hz) < end:
        await _sleep_until(due)
        stream.sent.append(due)
        yield crowd.frame(k / rate_hz)
        k += 1


async def _receive(call: Any, stream: Stream) -> None:
    """Note each update's arrival (updates come in order, one per frame)."""
    async for update in call:
        stream.received.append(time.perf_counter())
        if update.HasField("error"):
            stream.errors += 1


async def _sleep_until(t: float) -> None:
    """Sleep until perf_counter reaches t seconds."""
    await asyncio.sleep(max(0.0, t - time.perf_counter()))


def _snapshot(metrics: Metrics) -> Snapshot:
    """The clocks and the server's counters now (0 for a sample not there yet)."""
    values = {name: metrics.registry.get_sample_value(name) or 0.0 for name in SAMPLES}
    return Snapshot(time.perf_counter(), time.process_time(), values)


def _latencies(streams: list[Stream], start: float, stop: float,
               cutoff: float) -> tuple[np.ndarray, int, int]:
    """Seconds from each frame due in [start, stop) to its update (or to cutoff); answered, errors.

    An update with an error is answered but counted in errors too.
    """
    late: list[float] = []
    answered = errors = 0
    for s in streams:
        for i, due in enumerate(s.sent):
            if not start <= due < stop:
                continue
            if i < len(s.received):
                late.append(s.received[i] - due)
                answered += 1
            else:
                late.append(cutoff - due)
        errors += s.errors
    return np.asarray(late), answered, errors


def _ratio(num: float, den: float) -> float:
    """num / den, NaN when den is 0."""
    return num / den if den else math.nan


def _result(case: Case, streams: list[Stream], before: Snapshot, after: Snapshot,
            cutoff: float) -> Result:
    """The run's numbers over the measured time, from the two snapshots and the streams."""
    wall = after.wall - before.wall
    delta = {k: after.values[k] - before.values[k] for k in SAMPLES}
    late, answered, errors = _latencies(streams, before.wall, after.wall, cutoff)
    p50, p99 = (float(x) for x in np.percentile(late, [50, 99]) * 1000) if late.size else (
        math.nan, math.nan)
    arrived = sum(before.wall <= t < after.wall for s in streams for t in s.received)
    return Result(
        case=case, offered=int(late.size), answered=answered, errors=errors,
        p50_ms=p50, p99_ms=p99,
        achieved_hz=arrived / wall / case.sessions,
        steps_per_s=delta["sattn_steps_total"] / wall,
        jobs_per_batch=_ratio(delta["sattn_batch_jobs_sum"], delta["sattn_batch_jobs_count"]),
        model_ms=1000 * _ratio(delta["sattn_model_seconds_sum"],
                               delta["sattn_model_seconds_count"]),
        cpu_pct=100 * (after.cpu - before.cpu) / wall)


async def _capacity(agents: list[int], engine: Engine, seconds: float, rate_hz: float
                    ) -> list[dict[str, Any]]:
    """For each N, batching on and off, the most sessions of N pedestrians whose p99 stays
    under TARGET_MS: up CAPACITY_LADDER until a count misses it twice in a row."""
    background = Background()
    found = []
    try:
        for n, mode in [(n, m) for n in agents for m in ("on", "off")]:
            runs: dict[int, Result] = {}

            async def ok(s: int, n: int = n, mode: str = mode,
                         runs: dict[int, Result] = runs) -> bool:
                print(f"capacity: {s} sessions x {n}, batching {mode} ...", file=sys.stderr,
                      flush=True)
                r = await _run_case(background, Case(s, n, mode), engine, seconds, rate_hz)
                print(f"capacity:   {_summary(r)}", file=sys.stderr, flush=True)
                runs[s] = r
                return r.p99_ms < TARGET_MS and r.answered == r.offered and not r.errors

            good, bad = 0, 0  # the most that passed, the least that failed (twice)
            for sessions in CAPACITY_LADDER:
                if await ok(sessions) or await ok(sessions):  # (one rerun: a hiccup is not a limit)
                    good = sessions
                else:
                    bad = sessions
                    break
            cores = os.cpu_count() or 1
            found.append({"agents": n, "batching": mode, "sessions": good, "per_core": good / cores,
                          "p99_ms": _finite(runs[good].p99_ms) if good in runs else None,
                          "failed_at": bad, "failed_p99_ms": _finite(runs[bad].p99_ms)
                          if bad in runs else None, "seconds": seconds})
    finally:
        background.close()
    return found


def _capacity_report(found: list[dict[str, Any]]) -> str:
    cores = os.cpu_count()
    lines = [f"Capacity ({found[0]['seconds']:g} s runs, {cores} cores): the most sessions "
             f"whose p99 stays under {TARGET_MS:g} ms, at the frame rate above (up the ladder "
             f"{', '.join(map(str, CAPACITY_LADDER[:8]))}, ... until a count misses twice)", "",
             "| pedestrians per session | batching | sessions | sessions per core "
             "| p99 ms there | first miss (sessions, p99 ms) |", "|---:|---|---:|---:|---:|---|"]
    for f in found:
        p99 = "-" if f["p99_ms"] is None else f"{f['p99_ms']:.1f}"
        miss = "-" if f["failed_p99_ms"] is None else f"{f['failed_at']}, {f['failed_p99_ms']:.0f}"
        lines.append(f"| {f['agents']} | {f['batching']} | {f['sessions']} "
                     f"| {f['per_core']:.1f} | {p99} | {miss} |")
    by = {(f["agents"], f["batching"]): f["sessions"] for f in found}
    for n in sorted({f["agents"] for f in found}):
        on, off = by.get((n, "on")), by.get((n, "off"))
        if on is not None and off:
            lines.append(f"\nAt N = {n}, batching on holds {on / off:.1f}x the sessions of "
                         "batching off.")
    return "\n".join(lines)


def measure_calls(engine: Engine, repeats: int) -> list[dict[str, Any]]:
    """The median ms of one 2-agent window Predict through each transport (the SDK over REST
    and over gRPC, curl, a raw grpc stub) and of the engine alone, on a fresh server."""
    request = big_window(2)
    window = {a.id: [[o.x, o.y] for o in a.positions] for a in request.agents}
    body = json.dumps({"agents": [{"id": k, "positions": v} for k, v in window.items()]})
    background = Background()
    service = Service(_settings(Case(1, 2, "on"), engine), engine)
    asyncio.run_coroutine_threadsafe(service.start(), background.loop).result(60)
    rest, target = f"http://127.0.0.1:{service.http_port}", f"127.0.0.1:{service.grpc_port}"
    rows: list[dict[str, Any]] = []

    def median_ms(fn: Any, n: int = repeats) -> float:
        fn()
        times = []
        for _ in range(n):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return 1000 * float(np.median(times))

    try:
        wjob = window_job(window_from_pb(request))
        rows.append({"path": "engine alone (the model's work)", "ms": median_ms(
            lambda: engine.run([wjob]))})
        with Client(rest) as c:
            rows.append({"path": "SDK, REST (httpx, keep-alive)", "ms": median_ms(
                lambda: c.predict(window))})
        with Client(f"grpc://{target}") as c:
            rows.append({"path": "SDK, gRPC", "ms": median_ms(lambda: c.predict(window))})
        with grpc.insecure_channel(target) as ch:
            stub = pb_grpc.PredictorStub(ch)
            rows.append({"path": "raw grpc stub (Python)", "ms": median_ms(
                lambda: stub.Predict(request, timeout=10))})
        curl = shutil.which("curl")
        if curl:
            n = min(repeats, 50)
            args = [curl, "-s", "-w", "%{time_total}\n", "-H",
                    "Content-Type: application/json", "--data", body]
            urls = [x for _ in range(n) for x in ("-o", "/dev/null", f"{rest}/v1/predict")]
            out = subprocess.run(args + urls, capture_output=True, text=True,
                                 check=True).stdout.split()
            rows.append({"path": "curl (one process, keep-alive)",
                         "ms": 1000 * float(np.median([float(x) for x in out[1:]]))})
    finally:
        asyncio.run_coroutine_threadsafe(service.stop(), background.loop).result(60)
        background.close()
    model = rows[0]["ms"]
    for r in rows[1:]:
        r["overhead_ms"] = r["ms"] - model
    return rows


def _calls_report(rows: list[dict[str, Any]], repeats: int) -> str:
    lines = [f"Per-call overhead: one 2-agent window Predict, median of {repeats} calls on "
             "loopback (curl: of up to 50 in one curl process), against the engine alone", "",
             "| path | ms per call | overhead over the engine, ms |", "|---|---:|---:|"]
    for r in rows:
        over = f"{r['overhead_ms']:.2f}" if "overhead_ms" in r else "-"
        lines.append(f"| {r['path']} | {r['ms']:.2f} | {over} |")
    return "\n".join(lines)


def _summary(r: Result) -> str:
    """One line for stderr."""
    return (f"{r.answered}/{r.offered} frames answered, p50 {r.p50_ms:.1f} ms, p99 "
            f"{r.p99_ms:.1f} ms, {r.achieved_hz:.1f} Hz/session, {r.steps_per_s:.1f} steps/s "
            f"(needed {r.case.sessions / DT:.0f}), {r.jobs_per_batch:.1f} jobs/batch, "
            f"{r.model_ms:.1f} ms/batch, CPU {r.cpu_pct:.0f} %")


def _row(r: Result, rate_hz: float) -> str:
    """One table row."""
    c = r.case
    cells = [c.sessions, c.agents, c.batching, f"{r.answered}/{r.offered}", r.errors,
             f"{r.p50_ms:.1f}", f"{r.p99_ms:.1f}", "yes" if r.p99_ms < TARGET_MS else "no",
             f"{r.achieved_hz:.2f} / {rate_hz:g}", f"{r.steps_per_s:.1f} / {c.sessions / DT:.0f}",
             f"{r.jobs_per_batch:.1f}", f"{r.model_ms:.1f}", f"{r.cpu_pct:.0f}",
             f"{c.window_agents} ({r.windows}), p99 {r.window_p99_ms:.0f} ms"
             if c.window_agents else "-"]
    return "| " + " | ".join(str(x) for x in cells) + " |"


def _ratios(results: list[Result]) -> list[str]:
    """Steps per second with batching on over off, for each pair that ran both."""
    by = {(r.case.sessions, r.case.agents, r.case.batching): r for r in results}
    lines = []
    for (s, n, mode), on in by.items():
        off = by.get((s, n, "off"))
        if mode == "on" and off is not None:
            lines.append(f"- {s} sessions x {n} pedestrians: {on.steps_per_s:.1f} / "
                         f"{off.steps_per_s:.1f} steps/s = "
                         f"{_ratio(on.steps_per_s, off.steps_per_s):.2f}x with batching")
    return lines


def _finite(x: float) -> float | None:
    """x, or None for NaN (JSON has no NaN)."""
    return None if math.isnan(x) else x


def report_json(results: list[Result], engine: Engine, seconds: float, rate_hz: float,
                wall_s: float) -> dict[str, Any]:
    """The table's numbers and the run's settings, for results/load.json."""
    rows = []
    for r in results:
        nums = {k: (_finite(v) if isinstance(v, float) else v)
                for k, v in asdict(r).items() if k != "case"}
        rows.append({"sessions": r.case.sessions, "agents": r.case.agents,
                     "batching": r.case.batching, "window_agents": r.case.window_agents, **nums,
                     "needed_steps_per_s": r.case.sessions / DT})
    return {"torch": torch.__version__, "device": str(engine.device),
            "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
            "seconds": seconds, "warm_up_s": WARM_UP_S, "drain_s": DRAIN_S,
            "rate_hz": rate_hz, "batch_wait_ms": BATCH_WAIT_MS,
            "max_batch_agents_on": BATCH_AGENTS_ON, "target_p99_ms": TARGET_MS,
            "wall_s": wall_s, "results": rows}


def _report(results: list[Result], engine: Engine, seconds: float, rate_hz: float) -> str:
    """The Markdown table, the on/off ratios and how to read them."""
    head = (f"torch {torch.__version__}, device {engine.device}, precision "
            f"{'bf16' if engine.bf16 else 'fp32'}, {torch.get_num_threads()} "
            f"torch threads, os.cpu_count() = {os.cpu_count()}; each run {seconds:g} s "
            f"({WARM_UP_S:g} s warm-up not measured), {rate_hz:g} frames/s per session, "
            f"batch_wait_ms {BATCH_WAIT_MS:g}, max_batch_agents {BATCH_AGENTS_ON} (on) or N "
            "(off: one session per batch)")
    cols = ["sessions", "pedestrians", "batching", "frames answered", "errors", "p50 ms",
            "p99 ms", f"p99 < {TARGET_MS:g} ms", "frames/s per session (achieved / offered)",
            "steps/s (achieved / needed)", "jobs/batch", "model ms/batch", "CPU % of one core",
            f"a window every {WINDOW_EVERY_S:g} s beside: agents (answered), latency"]
    table = ["| " + " | ".join(cols) + " |",
             "|---|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---|"]
    table += [_row(r, rate_hz) for r in results]
    ratios = _ratios(results)
    notes = [
        "Latency: from a frame's scheduled send time to its update's arrival, over the frames "
        "due in the measured time. Frames are sent open loop, so a run that cannot keep up "
        "shows achieved frames/s below the offered rate and latency that grows through the "
        f"run; frames still unanswered {DRAIN_S:g} s after the last send count with their age "
        "then (a lower bound).",
        f"Steps/s: 0.4 s session steps the server took per second (sattn_steps_total); each "
        f"session needs {1 / DT:g} per second. Where achieved < needed the server is at "
        "capacity, so steps/s is its throughput; with batching off that is expected.",
        "CPU %: process CPU time over wall time (100 = one core); the load generator runs in "
        "the same process as the server and shares its cores.",
        f"A window beside: a gRPC Predict of that many pedestrians every {WINDOW_EVERY_S:g} s, "
        "open loop, while the streams run (the head-of-line case: session steps are served "
        "between the window's chunks); its latency from its scheduled send to its answer.",
    ]
    parts = [head, "", *table, ""]
    if ratios:
        parts += ["Throughput, batching on / off (model steps per second):", "", *ratios, ""]
    parts += [f"- {n}" for n in notes]
    return "\n".join(parts)

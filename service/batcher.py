"""One batcher for the whole process: pending jobs of all sessions and windows, run together.

Two lanes. Session steps (small, and a robot waits on each) wait at most `wait_s` for company,
or until `max_agents` agents are gathered, and run as one batch. Windows are batched the same
way, but observed a chunk of steps at a time (at most `chunk_agent_steps` agents x steps per
chunk, at least one step). When both lanes have work they take turns, a batch of steps and a
chunk of windows: a 128-agent window holds a session step back by one chunk, not by the whole
window, and a stream of steps cannot starve the windows.

A job whose caller has gone (its future cancelled: a gRPC deadline or cancellation, a REST
client that disconnected) is never started, and a window batch whose callers have all gone
stops at its next chunk. A job with a deadline is answered DeadlineExceeded when it passes,
by a timer, whatever the model is doing; if it had not started, it never will.
Everything runs on one worker thread (the model is never on the event loop). A session has at
most one job in flight (its lock), so its order is kept.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from sattn.service.jobs import Forecast, Job, ModelRunner, WindowJob
from sattn.service.metrics import Metrics
from sattn_client.errors import DeadlineExceeded, Unavailable

__all__ = ["Batcher"]


@dataclass
class _Pending:
    job: Job
    future: asyncio.Future[Forecast]
    queued: float  # perf_counter seconds
    started: bool = False  # taken into a batch

    def gone(self, metrics: Metrics) -> bool:
        """True for a job nobody waits for any more (cancelled by its caller, or answered
        DeadlineExceeded by its timer); one never started counts as dropped."""
        if not self.future.done():
            return False
        if self.future.cancelled() and not self.started:
            metrics.dropped.labels(reason="cancelled").inc()
        return True

    def expire(self, metrics: Metrics) -> None:
        """The deadline's timer: answer DeadlineExceeded now, running or not (a batch under way
        finishes, but nobody waits for this job's share of it)."""
        if self.future.done():
            return
        self.future.set_exception(DeadlineExceeded(
            "the request's deadline passed before the model answered it"))
        if not self.started:
            metrics.dropped.labels(reason="deadline").inc()


class Batcher:
    def __init__(
        self,
        runner: ModelRunner,
        wait_s: float,
        max_agents: int,
        queue_max: int,
        metrics: Metrics,
        chunk_agent_steps: int = 256,
    ) -> None:
        self._runner = runner
        self._run = runner.run  # whole batches: steps, and windows that fit in one chunk
        self.wait_s = wait_s
        self.max_agents = max_agents
        self.queue_max = queue_max
        self.chunk_agent_steps = chunk_agent_steps
        self.metrics = metrics
        self._steps: deque[_Pending] = deque()
        self._windows: deque[_Pending] = deque()
        self._wake = asyncio.Event()
        self._active: tuple[Any, list[_Pending]] | None = None  # a window batch under way
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="sattn-model")
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._loop(), name="batcher")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        left = [*self._steps, *self._windows, *(self._active[1] if self._active else [])]
        self._steps.clear()
        self._windows.clear()
        for p in left:
            if not p.future.done():
                p.future.set_exception(Unavailable("the server is shutting down"))
        self._pool.shutdown(wait=False, cancel_futures=True)  # (a running batch ends alone)

    @property
    def queued(self) -> int:
        return len(self._steps) + len(self._windows)

    async def submit(self, job: Job, deadline: float | None = None) -> Forecast:
        """The job's forecast; Unavailable when the queue is full, DeadlineExceeded when the
        event-loop time `deadline` passes before it runs."""
        loop = asyncio.get_running_loop()
        if self.queued >= self.queue_max:
            raise Unavailable(f"the model queue is full ({self.queue_max} jobs); retry shortly")
        if deadline is not None and loop.time() >= deadline:
            self.metrics.dropped.labels(reason="deadline").inc()
            raise DeadlineExceeded("the request's deadline passed before it reached the model")
        fut: asyncio.Future[Forecast] = loop.create_future()
        p = _Pending(job, fut, time.perf_counter())
        timer = None if deadline is None else loop.call_at(deadline, p.expire, self.metrics)
        (self._windows if isinstance(job, WindowJob) else self._steps).append(p)
        self._wake.set()
        try:
            return await fut
        finally:
            if timer is not None:
                timer.cancel()

    async def on_model_thread(self, fn: Callable[[], Any]) -> Any:
        """Call fn on the model's thread (the warm-up), outside any batch."""
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn)

    async def _loop(self) -> None:
        window_turn = False  # under contention steps and window chunks take turns
        while True:
            self._prune()
            windows_waiting = self._active is not None or bool(self._windows)
            if self._steps and not (windows_waiting and window_turn):
                await self._run_steps(await self._gather(self._steps))
                window_turn = True
                continue
            window_turn = False
            if self._active is not None:
                await self._run_chunk()
            elif self._windows:
                batch = await self._gather(self._windows)
                jobs = [p.job for p in batch]
                steps = max((j.positions.shape[0] for j in jobs if isinstance(j, WindowJob)),
                            default=0)
                if sum(j.agents for j in jobs) * steps <= self.chunk_agent_steps:
                    await self._run_steps(batch, "window", steps)  # small: in one go
                elif batch:
                    run = await self._on_thread(self._runner.start_windows, jobs)
                    self._active = (run, batch)
            else:
                self._wake.clear()
                await self._wake.wait()

    def _prune(self) -> None:
        """Drop queued jobs nobody waits for, and a window batch whose callers are all gone."""
        for lane in (self._steps, self._windows):
            live = [p for p in lane if not p.gone(self.metrics)]
            lane.clear()
            lane.extend(live)
        if self._active is not None and all(p.gone(self.metrics) for p in self._active[1]):
            self._active = None

    async def _gather(self, lane: deque[_Pending]) -> list[_Pending]:
        """The lane's first jobs up to max_agents, after waiting wait_s for company."""
        loop = asyncio.get_running_loop()
        agents = lambda: sum(p.job.agents for p in lane)  # noqa: E731
        end = loop.time() + self.wait_s
        while agents() < self.max_agents and (left := end - loop.time()) > 0:
            self._wake.clear()
            try:
                await asyncio.wait_for(self._wake.wait(), left)
            except TimeoutError:
                break
        self._prune()
        batch: list[_Pending] = []
        total = 0
        while lane and (not batch or total + lane[0].job.agents <= self.max_agents):
            p = lane.popleft()
            p.started = True
            batch.append(p)
            total += p.job.agents
        start = time.perf_counter()
        for p in batch:
            self.metrics.queue_wait.observe(start - p.queued)
        return batch

    async def _run_steps(self, batch: list[_Pending], lane: str = "step", steps: int = 1
                         ) -> None:
        """A batch in one call of the model."""
        if not batch:
            return
        start = time.perf_counter()
        try:
            results = await self._on_thread(self._run, [p.job for p in batch])
        except Exception as err:
            self._fail(batch, err)
            return
        self._count(batch, time.perf_counter() - start, lane, steps)
        self._deliver(batch, results)

    async def _run_chunk(self) -> None:
        """One chunk of the window batch under way; its forecasts after the last."""
        assert self._active is not None
        run, batch = self._active
        agents = sum(p.job.agents for p in batch)
        steps = max(1, self.chunk_agent_steps // max(agents, 1))
        start = time.perf_counter()
        try:
            if run.steps_left > steps:
                await self._on_thread(self._runner.advance, run, steps)
                self._count(batch, time.perf_counter() - start, "window", steps)
                return
            left = run.steps_left
            results = await self._on_thread(self._runner.finish, run)
        except Exception as err:
            self._active = None
            self._fail(batch, err)
            return
        self._active = None
        self._count(batch, time.perf_counter() - start, "window", left)
        self._deliver(batch, results)

    async def _on_thread(self, fn: Any, *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    def _fail(self, batch: list[_Pending], err: Exception) -> None:
        """The model failed: every job of the batch gets the error."""
        self.metrics.errors.labels(kind="model").inc()
        for p in batch:
            if not p.future.done():
                p.future.set_exception(err)

    def _count(self, batch: list[_Pending], seconds: float, lane: str, steps: int) -> None:
        agents = sum(p.job.agents for p in batch)
        self.metrics.model_seconds.observe(seconds)
        self.metrics.batch_jobs.observe(len(batch))
        self.metrics.batch_agents.observe(agents)
        self.metrics.agent_steps.labels(lane=lane).inc(agents * steps)

    @staticmethod
    def _deliver(batch: list[_Pending], results: list[Forecast]) -> None:
        for p, r in zip(batch, results, strict=True):
            if not p.future.done():
                p.future.set_result(r)

"""One batcher for the whole process: pending jobs of all sessions and windows, run together.

Jobs wait at most `wait_s` for company, or until `max_agents` agents are gathered; the batch
runs on one worker thread (the model is never on the event loop), and each job's future gets
its own forecast. A session has at most one job in flight (its lock), so its order is kept.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from sattn_client.errors import Unavailable

from .jobs import Forecast, Job
from .metrics import Metrics

__all__ = ["Batcher"]


@dataclass
class _Pending:
    job: Job
    future: asyncio.Future[Forecast]
    queued: float  # perf_counter seconds


class Batcher:
    def __init__(
        self,
        run: Callable[[list[Job]], list[Forecast]],
        wait_s: float,
        max_agents: int,
        queue_max: int,
        metrics: Metrics,
    ) -> None:
        self._run = run
        self.wait_s = wait_s
        self.max_agents = max_agents
        self.queue_max = queue_max
        self.metrics = metrics
        self._queue: asyncio.Queue[_Pending] = asyncio.Queue()
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="sattn-model")
        self._task: asyncio.Task[None] | None = None
        self._carry: _Pending | None = None  # the job that did not fit the last batch

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._loop(), name="batcher")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        left = [self._carry] if self._carry else []
        while not self._queue.empty():
            left.append(self._queue.get_nowait())
        for p in left:
            if not p.future.done():
                p.future.set_exception(Unavailable("the server is shutting down"))
        self._pool.shutdown(wait=False, cancel_futures=True)  # (a running batch ends alone)

    async def submit(self, job: Job) -> Forecast:
        """The job's forecast; Unavailable when the queue is full."""
        if self._queue.qsize() >= self.queue_max:
            raise Unavailable(f"the model queue is full ({self.queue_max} jobs); retry shortly")
        fut: asyncio.Future[Forecast] = asyncio.get_running_loop().create_future()
        self._queue.put_nowait(_Pending(job, fut, time.perf_counter()))
        return await fut

    async def on_model_thread(self, fn: Callable[[], Any]) -> Any:
        """Call fn on the model's thread (the warm-up), outside any batch."""
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn)

    async def _loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            first, self._carry = self._carry, None
            batch = [first if first is not None else await self._queue.get()]
            agents = batch[0].job.agents
            deadline = loop.time() + self.wait_s
            while agents < self.max_agents:
                if self._queue.empty():
                    left = deadline - loop.time()
                    if left <= 0:
                        break
                    try:
                        nxt = await asyncio.wait_for(self._queue.get(), left)
                    except TimeoutError:
                        break
                else:
                    nxt = self._queue.get_nowait()
                if agents + nxt.job.agents > self.max_agents:
                    self._carry = nxt
                    break
                batch.append(nxt)
                agents += nxt.job.agents
            await self._run_batch(batch, agents)

    async def _run_batch(self, batch: list[_Pending], agents: int) -> None:
        live = [p for p in batch if not p.future.cancelled()]
        if not live:
            return
        start = time.perf_counter()
        for p in live:
            self.metrics.queue_wait.observe(start - p.queued)
        loop = asyncio.get_running_loop()
        try:
            results: list[Any] = await loop.run_in_executor(
                self._pool, self._run, [p.job for p in live])
        except Exception as err:  # the model failed: every job of the batch gets the error
            self.metrics.errors.labels(kind="model").inc()
            for p in live:
                if not p.future.done():
                    p.future.set_exception(err)
            return
        self.metrics.model_seconds.observe(time.perf_counter() - start)
        self.metrics.batch_jobs.observe(len(live))
        self.metrics.batch_agents.observe(sum(p.job.agents for p in live))
        for p, r in zip(live, results, strict=True):
            if not p.future.done():
                p.future.set_result(r)

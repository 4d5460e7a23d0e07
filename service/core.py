"""The core objects behind both APIs: windows, sessions and frames, over one batcher."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Iterator
from typing import Any, ClassVar, TypeVar

import numpy as np
from sattn.service import logs, rules
from sattn.service.batcher import Batcher
from sattn.service.jobs import ModelRunner
from sattn.service.metrics import Metrics
from sattn.service.predictions import (
    check_forecast,
    heavy,
    heavy_forecast,
    off_loop,
    to_prediction,
    window_job,
)
from sattn.service.rules import Limits
from sattn.service.session import Session
from sattn.service.settings import Settings
from sattn.service.store import SessionStore
from sattn_client.errors import DeadlineExceeded, NotFound, SattnError, Unavailable
from sattn_client.types import Frame, Prediction, SessionInfo, SessionUpdate, Window

__all__ = ["Cancelled", "Predictor"]

E = TypeVar("E")

log = logging.getLogger("sattn")

DRAINING = "the server is shutting down"  # the UNAVAILABLE of new work (and open streams)


class Cancelled(SattnError):
    """The caller went away before its answer (counted; 499 is nginx's status for it)."""

    code: ClassVar[str] = "CANCELLED"
    http_status: ClassVar[int] = 499


class Predictor:
    """What REST and gRPC both call; they only translate."""

    def __init__(
        self, runner: ModelRunner, settings: Settings,
        warm_up: Callable[[], None] | None = None, modes_max: int = 0, levels: bool = False,
    ) -> None:
        self.settings = s = settings
        self.metrics = Metrics()
        self.limits = Limits(s.max_agents, s.samples_max, s.track_coast_s, modes_max, levels,
                             s.calibration_step)
        self.store = SessionStore(self.limits, s.max_sessions, s.session_ttl_s, self.metrics)
        self.batcher = Batcher(runner, s.batch_wait_ms / 1000, s.max_batch_agents, s.queue_max,
                               self.metrics, s.window_chunk_agent_steps)
        self._warm_up = warm_up
        self._reaper: asyncio.Task[None] | None = None
        self.ready = False  # loaded and warmed up; False again once shutdown begins
        self.draining = False  # refusing new work
        self.drain_started = asyncio.Event()  # set with draining: open streams end
        self.started = False

    async def start(self) -> None:
        self.batcher.start()
        self._reaper = asyncio.get_running_loop().create_task(self.store.run_reaper())
        if self._warm_up is not None:
            await self.batcher.on_model_thread(self._warm_up)
        self.ready = self.started = True

    def drain(self) -> None:
        """Refuse new work from now on, and end the open streams."""
        self.ready, self.draining = False, True
        self.drain_started.set()

    async def stop(self) -> None:
        self.drain()
        if self._reaper is not None:
            self._reaper.cancel()
            await asyncio.gather(self._reaper, return_exceptions=True)
        await self.batcher.stop()

    @contextlib.contextmanager
    def _guard(self) -> Iterator[None]:
        """Refuse new work while draining. Any failure other than a SattnError (the model's) is
        logged and becomes an INTERNAL SattnError, answered like the others (a 500 that keeps
        the connection open)."""
        try:
            if self.draining:
                raise Unavailable(DRAINING)
            yield
        except SattnError:
            raise
        except Exception as err:
            raise _internal(err) from err

    def refused(self, err: BaseException) -> SattnError:
        """The one place refusals are counted (by kind): err as the SattnError a wire answers
        with (any other exception logged, and INTERNAL). Each wire's error mapper calls it."""
        if not isinstance(err, SattnError):
            err = _internal(err)
        self.metrics.errors.labels(kind=err.code).inc()
        return err

    @staticmethod
    def deadline(timeout_s: float | None) -> float | None:
        """The event-loop time `timeout_s` seconds from now (None: no deadline)."""
        return None if timeout_s is None else asyncio.get_running_loop().time() + timeout_s

    async def predict(self, request: Any, api: str = "rest", deadline: float | None = None,
                      convert: Callable[[Any], Window] | None = None) -> Prediction:
        """The prediction of a window: `request` a Window, or a wire's message (with agents,
        samples, modes and levels) that `convert` makes one once this head has passed the rules.
        deadline: event-loop time after which the caller no longer waits (Predictor.deadline);
        work still queued then is dropped and answered DeadlineExceeded."""
        with self._guard():
            rules.check_window_head(len(request.agents), request.samples, request.modes,
                                    request.levels, self.limits)
            window: Window = _as(request, convert)
            rules.check_agents(window.agents)
            job = window_job(window)
            self.metrics.windows.labels(api=api).inc()
            ids = [a.id for a in window.agents]
            if not ids:
                _in_time(deadline)
                return Prediction(0.0, 0.4, ())
            forecast = await self.batcher.submit(job, deadline)
            check_forecast(forecast, "agents")
            return await off_loop(heavy_forecast(forecast), to_prediction, ids, forecast, 0.0)

    def create_session(self, session_id: str | None = None, heals: str | None = None
                       ) -> SessionInfo:
        """A new session; with the caller's id, that one (or the open session of that id).
        heals: the id of the session a client lost and rebuilds in this one (logged)."""
        with self._guard():
            info = self.store.create(session_id).info()
            if heals:
                logs.event("healed", info.session_id, healed_from=heals[:128])
            return info

    async def encoded(self, session_id: str, prediction: Prediction, wire: str,
                      encode: Callable[[Prediction], E]) -> E:
        """prediction as `wire` encodes it (a message, JSON bytes), encoded once while it is the
        session's latest: the frames between two grid steps, and a refused frame's update, all
        answer with it. Large ones are encoded off the event loop. Do not change the result."""
        s = self.store.find(session_id)
        hit = None if s is None else s.encoded.get(wire)
        if hit is not None and hit[0] is prediction:
            return hit[1]
        value = await off_loop(heavy(prediction), encode, prediction)
        s = self.store.find(session_id)  # (still the session's latest after the await?)
        if s is not None and s.crowd.prediction is prediction:
            s.encoded[wire] = (prediction, value)
        return value

    def abandon_session(self, session_id: str) -> None:
        """Release a session opened for a frame that was then not taken (refused, cancelled,
        too late): it holds nothing, and its caller was never told its id."""
        self.store.release(session_id, "was opened for a frame that was not taken")

    def get_session(self, session_id: str) -> SessionInfo:
        with self._guard():
            rules.check_named(session_id)
            return self.store.get(session_id).info()

    def peek_session(self, session_id: str) -> SessionInfo | None:
        """The session as it is, without using it; None for an unknown one."""
        s = self.store.find(session_id)
        return None if s is None else s.info()

    def session_clock(self, session_id: str) -> tuple[int, float | None] | None:
        """(steps, t0 of the latest step) of the session as it is, without using it or building
        its info; None for an unknown one."""
        s = self.store.find(session_id)
        return None if s is None else s.clock()

    def delete_session(self, session_id: str) -> None:
        with self._guard():
            rules.check_named(session_id)
            self.store.get(session_id)  # NotFound for an unknown one
            self.store.release(session_id)

    def _still(self, session_id: str, s: Session) -> None:
        """NotFound unless s is still the live session of its id: deleted meanwhile, or deleted
        and opened again by the same id (a client healing), the frame would land in neither."""
        if self.store.get(session_id) is not s:
            raise NotFound(f"session_id: session {session_id!r} was deleted while this frame "
                           "waited (a new session of that id is open now)", "session_id")

    async def push(self, session_id: str | None, request: Any, api: str = "rest",
                   deadline: float | None = None, convert: Callable[[Any], Frame] | None = None,
                   home: str | None = None) -> SessionUpdate:
        """Apply one frame (a Frame, or a wire's message with t, detections, samples, modes and
        levels that `convert` makes one once this head has passed the rules): every grid step it
        completes, then the latest prediction. A frame whose deadline passes before its last
        step ran changes nothing (DeadlineExceeded); the latest frame taken, sent again, changes
        nothing either and is answered again. session_id None: a session is opened for a frame
        that passes the rules (with the id `home`, else a new one), released unless taken."""
        with self._guard():
            if session_id is not None:
                rules.check_named(session_id)
            rules.check_frame_head(request.t, request.samples, request.modes, request.levels,
                                   len(request.detections), self.limits)
            frame: Frame = _as(request, convert)
            if session_id is not None:
                return await self._push(session_id, frame, api, deadline, checked=False)
            rules.check_detections(frame.detections)  # (before a session is opened for it)
            opened = self.store.create(home).id
            try:
                return await self._push(opened, frame, api, deadline, checked=True)
            except BaseException:
                self.abandon_session(opened)
                raise

    async def _push(self, session_id: str, frame: Frame, api: str, deadline: float | None,
                    checked: bool) -> SessionUpdate:
        """push, once the frame's head (and, if `checked`, its detections) passed the rules."""
        s = self.store.get(session_id)
        async with s.lock:
            self._still(session_id, s)  # after waiting for the lock
            if s.repeats(frame):  # a retry of a frame taken already: its answer again
                _in_time(deadline)
                s.last_used = self.store.clock()
                self.metrics.frames_repeated.labels(api=api).inc()
                return s.update()
            draft = s.draft(frame, checked)
            before = s.tracks
            while (job := draft.next_job()) is not None:
                forecast = None
                if job.agents:
                    forecast = await self.batcher.submit(job, deadline)
                    check_forecast(forecast, "detections")
                else:
                    await asyncio.sleep(0)  # never hold the event loop between steps
                self._still(session_id, s)
                draft.apply(forecast)
                self.metrics.steps.inc()
            await off_loop(draft.heavy, draft.convert)
            self._still(session_id, s)
            _in_time(deadline)  # (a frame that ran no model met no deadline yet)
            scored = s.quality.totals()
            s.commit(draft)
            new = s.quality.totals() - scored
            self.metrics.scored(s.quality.levels, new[0], *np.split(new[1:], 2))
            s.last_used = self.store.clock()
            self.store.tracks_changed(s, s.tracks - before)
        self.metrics.frames.labels(api=api).inc()
        return s.update()


def _as(request: Any, convert: Callable[[Any], Any] | None) -> Any:
    return request if convert is None else convert(request)


def _internal(err: BaseException) -> SattnError:
    log.error("internal error", exc_info=err)
    return SattnError(f"internal error: {type(err).__name__}")


def _in_time(deadline: float | None) -> None:
    """DeadlineExceeded once the event-loop time deadline has passed."""
    if deadline is not None and asyncio.get_running_loop().time() >= deadline:
        raise DeadlineExceeded("the request's deadline passed before it was answered; nothing "
                               "changed")

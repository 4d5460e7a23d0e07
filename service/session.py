"""A crowd session: tracks resampled onto the model's 0.4 s grid, and the crowd's state.

A frame completes every grid step at or before its time t. At each completed step a track is
at the linear interpolation of its detections either side of the step; a track missing there
coasts on its own most-likely prediction for up to `coast_s` after its last detection, and is
dropped after that. Frames are applied as drafts: nothing changes until `commit`, so a frame
that fails (bad input, too many tracks, an overloaded model) leaves the session as it was.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sattn.service import rules
from sattn.service.jobs import Forecast, StepJob
from sattn.service.predictions import heavy_forecast, to_prediction
from sattn.service.quality import Quality
from sattn.service.rules import Limits
from sattn_client.errors import InvalidArgument
from sattn_client.types import (
    DT,
    Frame,
    Point,
    Prediction,
    SessionInfo,
    SessionUpdate,
    Track,
)

__all__ = ["Draft", "Session"]

EPS = 1e-6  # seconds: times closer than this are the same instant


@dataclass(frozen=True)
class _Seen:
    t: float  # seconds, the track's latest detection
    xy: Point


@dataclass
class _Crowd:
    """The part of a session that a step changes."""

    grid0: float | None = None  # seconds, the time of step 0
    steps: int = 0  # steps taken; the next one is at grid0 + steps * DT
    slots: list[str] = field(default_factory=list)  # the agents of `state`, in order
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (N, 2) metres
    next_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    state: Any = None  # the engine's crowd state after the last step
    prediction: Prediction | None = None
    seen: dict[str, _Seen] = field(default_factory=dict)
    last_t: float | None = None  # seconds, the latest frame


class Session:
    """One crowd's tracks and state; a frame at a time, under `lock`."""

    def __init__(self, session_id: str, limits: Limits, now: float) -> None:
        self.id = session_id
        self.limits = limits
        self.lock = asyncio.Lock()
        self.last_used = now  # monotonic seconds
        self.created = now
        self.crowd = _Crowd()
        # the latest prediction as each wire encodes it (Predictor.encoded), kept until the next
        self.encoded: dict[str, tuple[Prediction, Any]] = {}
        self.last_frame: Frame | None = None  # the latest frame taken (repeats answers it again)
        self.quality = Quality(limits.calibration_step)

    def draft(self, frame: Frame, checked: bool = False) -> Draft:
        """The frame (its head passed the rules; its detections too if `checked`) against the
        session; raises with the field at fault."""
        if not checked:
            rules.check_detections(frame.detections)
        rules.check_after(frame.t, self.crowd.last_t)
        return Draft(self.crowd, frame, self.limits, self.quality)

    def repeats(self, frame: Frame) -> bool:
        """True for the latest frame taken, sent again: a client that lost its answer (a deadline
        that passed as it was sent, a broken connection) retries, and gets that answer again
        instead of a refusal for a time not after the latest frame's."""
        return frame == self.last_frame

    def commit(self, draft: Draft) -> None:
        before = self.crowd.prediction
        self.crowd = draft.finish()
        self.last_frame = draft.frame
        for step, ids, xy, f in draft.taken:
            if f is None:
                self.quality.step(step, ids, xy)
            else:
                n = len(ids)  # (the detected pedestrians come first in the forecast)
                self.quality.step(step, ids, xy, f.mean[:, :n], f.sigma[:, :n], f.rho[:, :n],
                                  f.levels, f.level_scale)
        if self.crowd.prediction is not before:  # (a frame between two steps keeps it)
            self.encoded = {}

    def info(self) -> SessionInfo:
        c = self.crowd
        tracks = tuple(
            Track(i, (float(p[0]), float(p[1])), c.seen[i].t, c.seen[i].t < self.t0 - EPS)
            for i, p in zip(c.slots, c.positions, strict=True))
        steps, t0 = self.clock()
        return SessionInfo(self.id, t0, steps, tracks, c.prediction, self.quality.report())

    def clock(self) -> tuple[int, float | None]:
        """(grid steps taken, the latest step's time; None before the first)."""
        return self.crowd.steps, self.t0 if self.crowd.steps else None

    def update(self) -> SessionUpdate:
        c = self.crowd
        assert c.prediction is not None and c.last_t is not None
        return SessionUpdate(self.id, c.last_t, c.steps, c.prediction)

    @property
    def t0(self) -> float:
        """Seconds, the time of the latest step (0 before the first)."""
        c = self.crowd
        return 0.0 if c.grid0 is None or c.steps == 0 else c.grid0 + (c.steps - 1) * DT

    @property
    def tracks(self) -> int:
        return len(self.crowd.slots)


class Draft:
    """The steps a frame completes, taken on a copy of the session's crowd."""

    def __init__(self, crowd: _Crowd, frame: Frame, limits: Limits, quality: Quality) -> None:
        self.c = _Crowd(**vars(crowd))
        self.quality = quality  # (read only: the session's factors, as online calibration has them)
        self.frame = frame
        self.limits = limits
        self.dets = {d.id: (d.x, d.y) for d in frame.detections}
        if self.c.grid0 is None:
            self.c.grid0 = frame.t
        self._pending: tuple[list[str], np.ndarray, float, int] | None = None
        # each step taken: (its number, the ids detected there, their positions, the forecast)
        self.taken: list[tuple[int, list[str], np.ndarray, Forecast | None]] = []
        self._forecast: tuple[list[str], Forecast, float] | None = None
        self._taken = 0  # steps this frame has asked for
        self._max_steps = int(limits.coast_s / DT) + 8

    def next_job(self) -> StepJob | None:
        """The next completed step's job (it may have no agents); None when all are taken."""
        c, t, coast = self.c, self.frame.t, self.limits.coast_s
        assert c.grid0 is not None
        g = c.grid0 + c.steps * DT
        if g > t + EPS:
            return None
        if g < t - DT and (c.last_t is None or g > c.last_t + coast + EPS):
            # A gap: every track has gone (coasted out) and none is back before t's own step,
            # so the steps between are empty; go straight to the last one at or before t.
            c.steps = int(math.floor((t - c.grid0) / DT + EPS))
            g = c.grid0 + c.steps * DT
            c.slots, c.state, c.next_pos = [], None, np.zeros((0, 2), np.float32)
        self._taken += 1
        if self._taken > self._max_steps:  # (the jump above keeps every frame within this)
            raise InvalidArgument(f"t: {t} s would advance the session by more than "
                                  f"{self._max_steps} grid steps in one frame", "t")
        slot = {i: k for k, i in enumerate(c.slots)}
        ids, xy = [], []
        for i, p in self.dets.items():  # detected now: interpolated at g, if seen before g
            prev = c.seen.get(i)
            if abs(t - g) <= EPS:
                q = p
            elif prev is not None and prev.t < g and g - prev.t <= coast + EPS:
                w = (g - prev.t) / (t - prev.t)
                q = (prev.xy[0] + w * (p[0] - prev.xy[0]), prev.xy[1] + w * (p[1] - prev.xy[1]))
            else:
                continue
            ids.append(i)
            xy.append(q)
        taken, detected = set(ids), len(ids)
        coasting = [i for i in slot  # missing at g: coast on the prediction, for a while
                    if i not in taken and i not in self.dets and g - c.seen[i].t <= coast + EPS]
        # (detected now but not before g, for too long: it joins anew later.) Detections come
        # first: past MAX_AGENTS the tracks missing longest leave early, or a crowd renamed by
        # its tracker would be refused at every frame, its old names never coasting out.
        room = max(self.limits.max_agents - len(ids), 0)
        if len(coasting) > room:
            stay = set(sorted(coasting, key=lambda i: -c.seen[i].t)[:room])
            coasting = [i for i in coasting if i in stay]
        for i in coasting:
            ids.append(i)
            xy.append((float(c.next_pos[slot[i], 0]), float(c.next_pos[slot[i], 1])))
        index = np.array([slot.get(i, -1) for i in ids], np.int64)
        positions = np.asarray(xy, np.float64).reshape(-1, 2)
        self._pending = (ids, positions, g, detected)
        return StepJob(c.state, index, positions, self.frame.samples, self.frame.modes,
                       self.frame.levels)

    def apply(self, forecast: Forecast | None) -> None:
        """Take the pending step with its forecast (None for a step without agents)."""
        assert self._pending is not None
        ids, positions, g, detected = self._pending
        c = self.c
        self.taken.append((c.steps, ids[:detected], positions[:detected], forecast))
        c.slots, c.positions, c.steps = ids, positions, c.steps + 1
        if forecast is None:
            c.state, c.next_pos = None, np.zeros((0, 2), np.float32)
            c.prediction, self._forecast = Prediction(g, DT, ()), None
        else:
            if forecast.level_scale is not None:
                forecast.level_scale = self.quality.online(forecast.levels, forecast.level_scale)
            c.state, c.next_pos = forecast.state, forecast.mean[0]
            self._forecast = (ids, forecast, g)  # (converted once, for the frame's last step)
        self._pending = None

    @property
    def heavy(self) -> bool:
        """Whether the last step's prediction is big enough to convert off the event loop."""
        return self._forecast is not None and heavy_forecast(self._forecast[1])

    def convert(self) -> None:
        """The last step's forecast as the crowd's prediction (a plain function: it may run in
        a worker thread, while the frame holds the session's lock)."""
        if self._forecast is not None:
            ids, forecast, g = self._forecast
            self.c.prediction = to_prediction(ids, forecast, g)
            self._forecast = None

    def finish(self) -> _Crowd:
        """The crowd after the frame: its detections remembered, old ones forgotten."""
        self.convert()
        c, t = self.c, self.frame.t
        slots = set(c.slots)
        seen = {i: s for i, s in c.seen.items()
                if i in slots or t - s.t <= self.limits.coast_s}
        seen.update({i: _Seen(t, p) for i, p in self.dets.items()})
        others = [i for i in seen if i not in slots]  # seen, not yet joined (or gone)
        if len(others) > self.limits.max_agents:  # frames between two steps, each with new
            # ids, would grow this without end: those seen longest ago are forgotten
            others.sort(key=lambda i: seen[i].t)
            for i in others[:len(others) - self.limits.max_agents]:
                del seen[i]
        c.seen, c.last_t = seen, t
        if c.prediction is None:
            c.prediction = Prediction(0.0, DT, ())
        return c

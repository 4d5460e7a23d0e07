"""Prometheus metrics of one server, in their own registry (tests run several servers)."""

from __future__ import annotations

import numpy as np
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from sattn_client.types import DT

__all__ = ["Metrics"]

_SIZES = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
_SECONDS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5)
_SCORED = (2, 5, 11)  # the steps whose matured predictions are counted: 1.2, 2.4 and 4.8 s ahead


class Metrics:
    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.batch_jobs = Histogram("sattn_batch_jobs", "Jobs (session steps and windows) per "
                                    "model batch", buckets=_SIZES, registry=r)
        self.batch_agents = Histogram("sattn_batch_agents", "Agents per model batch",
                                      buckets=_SIZES, registry=r)
        self.queue_wait = Histogram("sattn_queue_wait_seconds", "Time a job waited for its batch",
                                    buckets=_SECONDS, registry=r)
        self.model_seconds = Histogram("sattn_model_seconds", "Model time per batch, or per "
                                       "chunk of a big window batch", buckets=_SECONDS,
                                       registry=r)
        self.agent_steps = Counter("sattn_agent_steps", "Agents x observed steps the model ran, "
                                   "by lane (session steps, windows)", ["lane"], registry=r)
        self.dropped = Counter("sattn_jobs_dropped", "Jobs never run: their caller had gone "
                               "(cancelled) or their deadline passed", ["reason"], registry=r)
        self.sessions = Gauge("sattn_sessions_active", "Open sessions", registry=r)
        self.tracks = Gauge("sattn_tracks_active", "Tracks over all open sessions", registry=r)
        self.evictions = Counter("sattn_sessions_evicted", "Sessions released by the reaper "
                                 "(idle for SESSION_TTL_S)", registry=r)
        self.errors = Counter("sattn_errors", "Rejected requests and failures by kind",
                              ["kind"], registry=r)
        self.frames = Counter("sattn_frames", "Frames accepted", ["api"], registry=r)
        self.frames_repeated = Counter("sattn_frames_repeated", "A session's latest frame sent "
                                       "again (a retry), answered again", ["api"], registry=r)
        self.steps = Counter("sattn_steps", "Session steps taken (0.4 s each)", registry=r)
        self.windows = Counter("sattn_windows", "Window predictions", ["api"], registry=r)
        self.matured = Counter("sattn_predictions_matured", "Session predictions whose truth "
                               "arrived, by horizon (seconds ahead: 1.2, 2.4, 4.8)", ["horizon"],
                               registry=r)
        self.level_matured = Counter("sattn_level_predictions_matured", "Matured predictions "
                                     "that asked for a level, by level (to 3 decimals) and "
                                     "horizon", ["level", "horizon"], registry=r)
        self.level_misses = Counter("sattn_level_misses", "Matured predictions whose truth fell "
                                    "outside the asked level's region, by level and horizon",
                                    ["level", "horizon"], registry=r)

    def scored(self, levels: list[float], count: np.ndarray, asked: np.ndarray,
               missed: np.ndarray) -> None:
        """A frame's matured predictions: count (12,) per step ahead; asked and missed
        (len(levels) or more, 12) per level."""
        for s in _SCORED:
            h = f"{DT * (s + 1):.1f}"
            if count[s]:
                self.matured.labels(horizon=h).inc(int(count[s]))
            for j in np.flatnonzero(asked[:len(levels), s]):
                lv = f"{round(levels[j], 3):g}"
                self.level_matured.labels(level=lv, horizon=h).inc(int(asked[j, s]))
                if missed[j, s]:
                    self.level_misses.labels(level=lv, horizon=h).inc(int(missed[j, s]))

    def render(self) -> bytes:
        return generate_latest(self.registry)

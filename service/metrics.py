"""Prometheus metrics of one server, in their own registry (tests run several servers)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

__all__ = ["Metrics"]

_SIZES = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
_SECONDS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5)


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

    def render(self) -> bytes:
        return generate_latest(self.registry)

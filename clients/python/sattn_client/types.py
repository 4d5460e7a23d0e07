"""The domain types of sattn, shared by the server's REST and gRPC layers and the SDK.

Positions and standard deviations are metres in the client's ground-plane frame; times are
seconds. No fastapi, grpc or torch here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "DT", "HEALS_KEY", "HORIZON", "MAX_COORD_M", "MAX_ID_CHARS", "MAX_LEVELS", "MAX_TIME_S",
    "OBS_LEN", "SESSION_HEADER", "SESSION_ID_PATTERN", "TIMEOUT_HEADER",
    "AgentPrediction", "AgentWindow", "Detection", "Frame", "HorizonQuality", "Level",
    "LevelShare", "Mode", "Point",
    "Prediction", "SessionInfo", "SessionUpdate", "Track", "Window",
]

DT = 0.4  # seconds between model steps
OBS_LEN = 8  # steps of an observation window
HORIZON = 12  # predicted steps (4.8 s)

# What the service accepts (larger values are refused, naming the field):
MAX_COORD_M = 1e4  # |x|, |y| metres (the server takes each crowd about an origin of its own)
MAX_TIME_S = 4e9  # |t| seconds (Unix time until 2096): 0.4 s steps stay exact to under 1 us
TIMEOUT_HEADER = "X-Request-Timeout"  # REST: seconds the caller waits (gRPC: its deadline)
HEALS_KEY = "x-sattn-heals"  # gRPC metadata of a CreateSession that heals a lost session: the
# id of the session it rebuilds
SESSION_HEADER = "x-sattn-session"  # gRPC metadata naming the session, for affinity routing
MAX_LEVELS = 8  # confidence levels a request may ask for, each in (0, 1)
MAX_ID_CHARS = 128  # an id is 1 to 128 characters of valid Unicode (no lone surrogates)
SESSION_ID_PATTERN = "[A-Za-z0-9_-]{1,64}"  # a session id the caller proposes (a URL, a header)

Point = tuple[float, float]  # (x, y) metres


@dataclass(frozen=True)
class Detection:
    """One pedestrian seen in one frame at (x, y) metres."""

    id: str
    x: float
    y: float


@dataclass(frozen=True)
class Frame:
    """The detections of one instant t (seconds); `samples` sampled futures, the `modes` most
    probable modes and the confidence `levels` wanted in the prediction."""

    t: float
    detections: tuple[Detection, ...]
    samples: int = 0
    modes: int = 0
    levels: tuple[float, ...] = ()


@dataclass(frozen=True)
class AgentWindow:
    """Up to 8 positions 0.4 s apart, oldest first, the last at the present; None: not seen."""

    id: str
    positions: tuple[Point | None, ...]


@dataclass(frozen=True)
class Window:
    """An observation window of a crowd, for the stateless predict call."""

    agents: tuple[AgentWindow, ...]
    samples: int = 0
    modes: int = 0
    levels: tuple[float, ...] = ()


@dataclass(frozen=True)
class Mode:
    """One of a pedestrian's possible futures: its probability p, and per step (12, 0.4 s apart,
    the prediction's times) the mean (m), sigma (m) and rho of a bivariate Gaussian."""

    p: float
    mean: tuple[Point, ...]
    sigma: tuple[Point, ...]
    rho: tuple[float, ...]


@dataclass(frozen=True)
class Level:
    """A confidence region per step: the ellipse of (sigma * scale[i], rho) about the
    most-likely point of step i holds share p of the true positions (conformal, held out)."""

    p: float
    scale: tuple[float, ...]


@dataclass(frozen=True)
class AgentPrediction:
    """One pedestrian's next 12 steps: times (s), mean, sigma (m), rho, samples, attention."""

    id: str
    t: tuple[float, ...]
    mean: tuple[Point, ...]
    sigma: tuple[Point, ...]  # standard deviations along x and y
    rho: tuple[float, ...]  # correlation of x and y
    samples: tuple[tuple[Point, ...], ...] = ()  # K futures of 12 points
    attention: Mapping[str, float] = field(default_factory=dict)  # neighbour id -> weight
    # (over the neighbours attended to: the k nearest within R)
    modes: tuple[Mode, ...] = ()  # the most probable modes first, when asked for
    levels: tuple[Level, ...] = ()  # the confidence levels asked for, in their order

    def as_numpy(self) -> dict[str, np.ndarray]:
        """Arrays: t (12,), mean and sigma (12, 2), rho (12,), samples (K, 12, 2)."""
        import numpy as np

        return {"t": np.asarray(self.t, dtype=float),
                "mean": np.asarray(self.mean, dtype=float).reshape(-1, 2),
                "sigma": np.asarray(self.sigma, dtype=float).reshape(-1, 2),
                "rho": np.asarray(self.rho, dtype=float),
                "samples": np.asarray(self.samples, dtype=float).reshape(-1, len(self.t), 2)}


@dataclass(frozen=True)
class Prediction:
    """Predictions of a crowd made at t0 (s) for points dt (s) apart."""

    t0: float
    dt: float
    agents: tuple[AgentPrediction, ...]

    def agent(self, agent_id: str) -> AgentPrediction:
        """The prediction of one agent by id; KeyError when it has none."""
        for a in self.agents:
            if a.id == agent_id:
                return a
        raise KeyError(agent_id)

    @property
    def ids(self) -> list[str]:
        return [a.id for a in self.agents]

    def as_numpy(self) -> dict[str, Any]:
        """Per agent id, the arrays of AgentPrediction.as_numpy."""
        return {a.id: a.as_numpy() for a in self.agents}


@dataclass(frozen=True)
class Track:
    """A session's track at its latest step: position (m), last detection (s), coasting."""

    id: str
    position: Point
    last_seen: float
    coasting: bool


@dataclass(frozen=True)
class SessionInfo:
    """A session: its latest step time t0 (s; None before its first frame), steps taken, tracks
    and latest prediction (None before its first frame)."""

    session_id: str
    t0: float | None
    steps: int
    tracks: tuple[Track, ...]
    prediction: Prediction | None
    quality: tuple[HorizonQuality, ...] = ()  # per horizon, 0.4 s to 4.8 s ahead


@dataclass(frozen=True)
class LevelShare:
    """Of a session's matured predictions that asked for level p: how many, and the share of
    their true positions inside that level's region (None before any)."""

    p: float
    count: int
    share: float | None


@dataclass(frozen=True)
class HorizonQuality:
    """A session's live accuracy `horizon` seconds ahead: its matured predictions (of pedestrians
    detected when predicted, at the step before, and when predicted for), the model's ADE there
    and constant velocity's on the same pedestrians (m; None before any), each level's share."""

    horizon: float
    count: int
    ade: float | None
    cv_ade: float | None
    levels: tuple[LevelShare, ...]


@dataclass(frozen=True)
class SessionUpdate:
    """The answer to one frame: the latest prediction, valid for its step at prediction.t0."""

    session_id: str
    t: float
    steps: int
    prediction: Prediction

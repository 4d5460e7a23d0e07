"""The REST API's request and response shapes (pydantic), for validation and OpenAPI.

Value checks (finite numbers, lengths, duplicate ids, limits) live in the core, so that REST and
gRPC reject the same things with the same messages.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "AgentIn", "AgentOut", "CreatedOut", "DetectionIn", "FrameIn", "PredictionOut", "SessionOut",
    "TrackOut", "UpdateOut", "WindowIn",
]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")  # unknown fields are an error


class AgentIn(_In):
    id: str = Field(description="pedestrian id, unique within the window")
    positions: list[tuple[float, float] | None] = Field(
        description="up to 8 [x, y] in metres, 0.4 s apart, oldest first, the last at the "
        "present; null where the pedestrian was not seen")


class WindowIn(_In):
    agents: list[AgentIn]
    samples: int = Field(0, description="sampled futures per pedestrian (0 to SAMPLES_MAX)")


class DetectionIn(_In):
    id: str = Field(description="track id, unique within the frame")
    x: float = Field(description="metres")
    y: float = Field(description="metres")


class FrameIn(_In):
    t: float = Field(description="seconds; must increase within a session")
    detections: list[DetectionIn]
    samples: int = Field(0, description="sampled futures per pedestrian (0 to SAMPLES_MAX)")


class AgentOut(BaseModel):
    id: str
    t: list[float] = Field(description="12 times, seconds: t0 + 0.4 ... t0 + 4.8")
    mean: list[tuple[float, float]] = Field(description="12 most-likely positions, metres")
    sigma: list[tuple[float, float]] = Field(description="12 standard deviations (x, y), metres")
    rho: list[float] = Field(description="12 correlations of x and y")
    samples: list[list[tuple[float, float]]] = Field(description="K futures of 12 points, m")
    attention: dict[str, float] = Field(description="neighbour id -> attention weight now")


class PredictionOut(BaseModel):
    t0: float = Field(description="seconds, the present (0 for a window)")
    dt: float = Field(description="seconds between predicted points")
    agents: list[AgentOut]


class UpdateOut(PredictionOut):
    session_id: str
    t: float = Field(description="seconds, the frame's time")
    steps: int = Field(description="0.4 s grid steps the session has taken")


class TrackOut(BaseModel):
    id: str
    position: tuple[float, float] = Field(description="metres, at the latest step")
    last_seen: float = Field(description="seconds, the latest detection")
    coasting: bool = Field(description="not detected lately: moving on its own prediction")


class SessionOut(BaseModel):
    session_id: str
    t0: float = Field(description="seconds, the latest step (0 before the first frame)")
    steps: int
    tracks: list[TrackOut]
    prediction: PredictionOut | None


class CreatedOut(BaseModel):
    session_id: str

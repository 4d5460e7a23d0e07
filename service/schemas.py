"""The REST API's request and response shapes (pydantic), for validation and OpenAPI.

Value checks (finite numbers, lengths, duplicate ids, limits) live in the core, so that REST and
gRPC reject the same things with the same messages.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field
from sattn_client.types import MAX_COORD_M, MAX_ID_CHARS, MAX_TIME_S, OBS_LEN

from sattn.defaults import MAX_AGENTS_CAP

# Numbers are strict (no booleans, no strings); the bounds are stated here and enforced by the
# core, which names the field at fault the same way for REST and gRPC. A list of agents or
# detections longer than any server takes (MAX_AGENTS_CAP) is refused before its items are read,
# and one longer than this server's MAX_AGENTS before they are converted (rest.py).
Metres = Annotated[float, Field(strict=True, description="metres",
                                json_schema_extra={"minimum": -MAX_COORD_M,
                                                   "maximum": MAX_COORD_M})]
Id = Annotated[str, Field(min_length=1, max_length=MAX_ID_CHARS,
                          description=f"1 to {MAX_ID_CHARS} characters of valid Unicode")]
Samples = Annotated[int, Field(strict=True, ge=0, description="sampled futures per pedestrian "
                               "(0 to SAMPLES_MAX, 20 unless configured)")]

__all__ = [
    "AgentIn", "AgentOut", "CreatedOut", "DetectionIn", "FrameIn", "ModeOut", "PredictionOut",
    "SessionOut",
    "TrackOut", "UpdateOut", "WindowIn",
]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")  # unknown fields are an error


class AgentIn(_In):
    id: Id = Field(description="pedestrian id, unique within the window")
    positions: list[tuple[Metres, Metres] | None] = Field(
        min_length=1, max_length=OBS_LEN,
        description="up to 8 [x, y] in metres, 0.4 s apart, oldest first, the last at the "
        "present (not null); null where the pedestrian was not seen")


Modes = Annotated[int, Field(strict=True, ge=0, description="the most probable modes per "
                             "pedestrian in the answer (0 to the model's K; 0 for a model "
                             "without the modes head)")]


class WindowIn(_In):
    agents: list[AgentIn] = Field(max_length=MAX_AGENTS_CAP,
                                  description="at most MAX_AGENTS (128 unless configured)")
    samples: Samples = 0
    modes: Modes = 0


class DetectionIn(_In):
    id: Id = Field(description="track id, unique within the frame")
    x: Metres
    y: Metres


class FrameIn(_In):
    t: float = Field(strict=True, description="seconds; must increase within a session",
                     json_schema_extra={"minimum": -MAX_TIME_S, "maximum": MAX_TIME_S})
    detections: list[DetectionIn] = Field(max_length=MAX_AGENTS_CAP,
                                          description="at most MAX_AGENTS (128 unless "
                                          "configured)")
    samples: Samples = 0
    modes: Modes = 0


class ModeOut(BaseModel):
    p: float = Field(description="probability (a pedestrian's K modes sum to 1)")
    mean: list[tuple[float, float]] = Field(description="12 positions, metres")
    sigma: list[tuple[float, float]] = Field(description="12 standard deviations (x, y), m")
    rho: list[float] = Field(description="12 correlations of x and y")


class AgentOut(BaseModel):
    id: str
    t: list[float] = Field(description="12 times, seconds: t0 + 0.4 ... t0 + 4.8")
    mean: list[tuple[float, float]] = Field(description="12 most-likely positions, metres")
    sigma: list[tuple[float, float]] = Field(description="12 standard deviations (x, y), metres")
    rho: list[float] = Field(description="12 correlations of x and y")
    samples: list[list[tuple[float, float]]] = Field(description="K futures of 12 points, m")
    attention: dict[str, float] = Field(description="neighbour id -> attention weight now")
    modes: list[ModeOut] = Field(description="the most probable modes first, as many as asked")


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
    t0: float | None = Field(description="seconds, the latest step (null before the first "
                             "frame)")
    steps: int
    tracks: list[TrackOut]
    prediction: PredictionOut | None


class CreatedOut(BaseModel):
    session_id: str

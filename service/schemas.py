"""The REST API's request and response shapes (pydantic), for validation and OpenAPI.

Value checks (finite numbers, lengths, duplicate ids, limits) are the core's rules (rules.py),
so that REST and gRPC reject the same things with the same messages; the OpenAPI document states
them, with this server's limits (`stating`), and a shape error is told in the user's words
(`shape_error`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field
from sattn.service.rules import Limits
from sattn_client.errors import InvalidArgument
from sattn_client.types import (
    MAX_COORD_M,
    MAX_ID_CHARS,
    MAX_LEVELS,
    MAX_TIME_S,
    OBS_LEN,
    SESSION_ID_PATTERN,
)

from sattn.defaults import MAX_AGENTS_CAP


def _whole(v: Any) -> Any:
    """A count sent as a JSON number with no fraction (20.0), as JSON Schema's "integer" takes
    it, as that integer."""
    return int(v) if isinstance(v, float) and v.is_integer() else v


def _present_last(schema: dict[str, Any]) -> None:
    """positions, of any length from 1 to OBS_LEN, ends with a position, not null."""
    schema["anyOf"] = [{"minItems": k, "maxItems": k,
                        "prefixItems": [{}] * (k - 1) + [{"type": "array"}]}
                       for k in range(1, OBS_LEN + 1)]


# Numbers are strict (no booleans, no strings); the bounds are stated here and enforced by the
# core, which names the field at fault the same way for REST and gRPC. A list of agents or
# detections longer than any server takes (MAX_AGENTS_CAP) is refused before its items are read,
# and one longer than this server's MAX_AGENTS before they are validated (rest.py).
Metres = Annotated[float, Field(strict=True, description="metres",
                                json_schema_extra={"minimum": -MAX_COORD_M,
                                                   "maximum": MAX_COORD_M})]
Id = Annotated[str, Field(min_length=1, max_length=MAX_ID_CHARS,
                          description=f"1 to {MAX_ID_CHARS} characters of valid Unicode")]
_COUNT = {"minimum": 0}  # (and at most the server's limit: the core's rule, and `stating`)
Samples = Annotated[int, BeforeValidator(_whole), Field(
    strict=True, json_schema_extra=_COUNT, description="sampled futures per pedestrian (0 to "
    "SAMPLES_MAX)")]

__all__ = [
    "AgentIn", "AgentOut", "CreatedOut", "DetectionIn", "FrameIn", "HorizonQualityOut",
    "LevelOut", "LevelShareOut", "ModeOut", "PredictionOut", "SessionOut", "TrackOut",
    "UpdateOut", "WindowIn",
]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")  # unknown fields are an error


class AgentIn(_In):
    id: Id = Field(description="pedestrian id, unique within the window")
    positions: list[tuple[Metres, Metres] | None] = Field(
        min_length=1, max_length=OBS_LEN, json_schema_extra=_present_last,
        description="up to 8 [x, y] in metres, 0.4 s apart, oldest first, the last at the "
        "present (not null); null where the pedestrian was not seen")


Modes = Annotated[int, BeforeValidator(_whole), Field(
    strict=True, json_schema_extra=_COUNT, description="the most probable modes per "
    "pedestrian in the answer (0 to the model's K; 0 for a model without the modes head)")]


Levels = Annotated[list[Annotated[float, Field(strict=True, json_schema_extra={
    "exclusiveMinimum": 0, "exclusiveMaximum": 1})]], Field(
    json_schema_extra={"maxItems": MAX_LEVELS, "uniqueItems": True},
    description=f"confidence levels, each in (0, 1), at most {MAX_LEVELS}, none twice: each "
    "pedestrian's answer gets their conformal regions (a model without conformal factors "
    "takes none)")]


class WindowIn(_In):
    agents: list[AgentIn] = Field(max_length=MAX_AGENTS_CAP,
                                  description="at most MAX_AGENTS of this server")
    samples: Samples = 0
    modes: Modes = 0
    levels: Levels = []


class DetectionIn(_In):
    id: Id = Field(description="track id, unique within the frame")
    x: Metres
    y: Metres


class FrameIn(_In):
    t: float = Field(strict=True, description="seconds; must increase within a session",
                     json_schema_extra={"minimum": -MAX_TIME_S, "maximum": MAX_TIME_S})
    detections: list[DetectionIn] = Field(max_length=MAX_AGENTS_CAP,
                                          description="at most MAX_AGENTS of this server")
    samples: Samples = 0
    modes: Modes = 0
    levels: Levels = []


class ModeOut(BaseModel):
    p: float = Field(description="probability (a pedestrian's K modes sum to 1)")
    mean: list[tuple[float, float]] = Field(description="12 positions, metres")
    sigma: list[tuple[float, float]] = Field(description="12 standard deviations (x, y), m")
    rho: list[float] = Field(description="12 correlations of x and y")


class LevelOut(BaseModel):
    p: float = Field(description="the level asked for")
    scale: list[float] = Field(description="12 factors: the ellipse of (sigma * scale[i], rho) "
                               "about step i's most-likely point holds share p of the true "
                               "positions (split conformal, on scenes the model never saw)")


class AgentOut(BaseModel):
    id: str
    t: list[float] = Field(description="12 times, seconds: t0 + 0.4 ... t0 + 4.8")
    mean: list[tuple[float, float]] = Field(description="12 most-likely positions, metres")
    sigma: list[tuple[float, float]] = Field(description="12 standard deviations (x, y), metres")
    rho: list[float] = Field(description="12 correlations of x and y")
    samples: list[list[tuple[float, float]]] = Field(description="K futures of 12 points, m")
    attention: dict[str, float] = Field(description="neighbour id -> attention weight now")
    modes: list[ModeOut] = Field(description="the most probable modes first, as many as asked")
    levels: list[LevelOut] = Field(description="the confidence levels asked for, in order")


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


class LevelShareOut(BaseModel):
    p: float
    count: int = Field(description="the matured predictions that asked for this level")
    share: float | None = Field(description="of their true positions, the share inside the "
                                "level's region (null before any)")


class HorizonQualityOut(BaseModel):
    horizon: float = Field(description="seconds ahead")
    count: int = Field(description="matured predictions scored: of pedestrians detected when "
                       "predicted, at the step before and at the predicted step")
    ade: float | None = Field(description="metres, the model's mean displacement (null before "
                              "any)")
    cv_ade: float | None = Field(description="metres, constant velocity's on the same "
                                 "pedestrians")
    levels: list[LevelShareOut]


class SessionOut(BaseModel):
    session_id: str
    t0: float | None = Field(description="seconds, the latest step (null before the first "
                             "frame)")
    steps: int
    tracks: list[TrackOut]
    prediction: PredictionOut | None
    quality: list[HorizonQualityOut] = Field(
        description="live accuracy per horizon, 0.4 s to 4.8 s ahead")


class CreatedOut(BaseModel):
    session_id: str


def stating(limits: Limits, doc: dict[str, Any]) -> dict[str, Any]:
    """The OpenAPI document `doc` (changed in place) stating this server's own limits, which
    the core enforces: MAX_AGENTS, SAMPLES_MAX, the model's modes, a new session's id."""
    shapes = doc["components"]["schemas"]
    for model, many in (("WindowIn", "agents"), ("FrameIn", "detections")):
        fields = shapes[model]["properties"]
        fields[many]["maxItems"] = limits.max_agents
        fields["samples"]["maximum"] = limits.samples_max
        fields["modes"]["maximum"] = limits.modes_max
    for p in doc["paths"]["/v1/sessions/{session_id}"]["put"]["parameters"]:
        if p["name"] == "session_id":
            p["schema"]["pattern"] = f"^{SESSION_ID_PATTERN}$"
    return doc


# A shape error, told by what the field is (the key of the field named last in its location;
# "agents[]": an item of agents)
SHAPES = {
    "agents": "agents is a list of agents, each {id, positions}",
    "agents[]": "an agent is {id, positions}",
    "detections": "detections is a list of detections, each {id, x, y}",
    "detections[]": "a detection is {id, x, y}",
    "id": f"an id is a string of 1 to {MAX_ID_CHARS} characters",
    "positions": f"positions is a list of 1 to {OBS_LEN} positions, each [x, y] or null",
    "positions[]": f"a position is [x, y] or null, x and y in metres within {MAX_COORD_M:g} of "
                   "the origin",
    "x": "x is a number, metres", "y": "y is a number, metres",
    "t": "t is a number, seconds",
    "samples": "samples is a whole number", "modes": "modes is a whole number",
    "levels": "levels is a list of numbers between 0 and 1",
    "levels[]": "a level is a number between 0 and 1 (both excluded)",
}


def _shown(v: Any) -> str:
    """What was sent, briefly, in JSON's words."""
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    return json.dumps(v[:40] + "..." if isinstance(v, str) and len(v) > 40 else v)


def _where(loc: Sequence[Any]) -> str:
    """('agents', 0, 'positions') -> 'agents[0].positions'."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def shape_error(errors: Sequence[Any]) -> tuple[int, InvalidArgument]:
    """The HTTP status and error of a body that is not the shape of its request (pydantic's
    first error), naming the field as the rules do."""
    first: dict[str, Any] = dict(errors[0]) if errors else {"loc": (), "msg": "invalid request"}
    kind = first.get("type")
    loc: tuple[Any, ...] = tuple(first.get("loc", ()))
    loc = loc[1:] if loc[:1] == ("body",) else loc
    if kind == "json_invalid":
        why = (first.get("ctx") or {}).get("error", "")
        return 400, InvalidArgument(f"body: not valid JSON ({why} at character {loc[-1]})",
                                    "body")
    if not loc:  # the body itself: not an object, or a key that is not text
        msg = first["msg"] if kind == "string_unicode" else (
            "must be a JSON object, sent with Content-Type: application/json")
        return 422, InvalidArgument(f"body: {msg}", "body")
    if len(loc) == 5 and loc[0:3:2] == ("agents", "positions"):  # a coordinate of a position:
        what = f"{'xy'[loc[4]]} is {_shown(first.get('input'))}"  # named by its position
        loc = loc[:4]
    else:
        what = "missing" if kind == "missing" else f"not {_shown(first.get('input'))}"
    where = _where(loc)
    names = [p for p in loc if isinstance(p, str)]
    if kind == "extra_forbidden":
        return 422, InvalidArgument(f"{where}: not a field of this request (unknown fields are "
                                    "not allowed)", where)
    key = names[-1] + ("[]" if isinstance(loc[-1], int) else "")
    shape = SHAPES.get(key, str(first.get("msg", "invalid")))
    return 422, InvalidArgument(f"{where}: {shape}; {what}", where)

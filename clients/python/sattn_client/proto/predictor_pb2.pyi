# Generated from proto/sattn/v1/predictor.proto by scripts/gen_proto.py. Do not edit.
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Point(_message.Message):
    __slots__ = ("x", "y")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ...) -> None: ...

class Observation(_message.Message):
    __slots__ = ("x", "y", "missing")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    MISSING_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    missing: bool
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., missing: _Optional[bool] = ...) -> None: ...

class AgentWindow(_message.Message):
    __slots__ = ("id", "positions")
    ID_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    id: str
    positions: _containers.RepeatedCompositeFieldContainer[Observation]
    def __init__(self, id: _Optional[str] = ..., positions: _Optional[_Iterable[_Union[Observation, _Mapping]]] = ...) -> None: ...

class PredictRequest(_message.Message):
    __slots__ = ("agents", "samples", "modes", "levels")
    AGENTS_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    LEVELS_FIELD_NUMBER: _ClassVar[int]
    agents: _containers.RepeatedCompositeFieldContainer[AgentWindow]
    samples: int
    modes: int
    levels: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, agents: _Optional[_Iterable[_Union[AgentWindow, _Mapping]]] = ..., samples: _Optional[int] = ..., modes: _Optional[int] = ..., levels: _Optional[_Iterable[float]] = ...) -> None: ...

class Trajectory(_message.Message):
    __slots__ = ("points",)
    POINTS_FIELD_NUMBER: _ClassVar[int]
    points: _containers.RepeatedCompositeFieldContainer[Point]
    def __init__(self, points: _Optional[_Iterable[_Union[Point, _Mapping]]] = ...) -> None: ...

class Mode(_message.Message):
    __slots__ = ("p", "mean", "sigma", "rho")
    P_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    SIGMA_FIELD_NUMBER: _ClassVar[int]
    RHO_FIELD_NUMBER: _ClassVar[int]
    p: float
    mean: _containers.RepeatedCompositeFieldContainer[Point]
    sigma: _containers.RepeatedCompositeFieldContainer[Point]
    rho: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, p: _Optional[float] = ..., mean: _Optional[_Iterable[_Union[Point, _Mapping]]] = ..., sigma: _Optional[_Iterable[_Union[Point, _Mapping]]] = ..., rho: _Optional[_Iterable[float]] = ...) -> None: ...

class Level(_message.Message):
    __slots__ = ("p", "scale")
    P_FIELD_NUMBER: _ClassVar[int]
    SCALE_FIELD_NUMBER: _ClassVar[int]
    p: float
    scale: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, p: _Optional[float] = ..., scale: _Optional[_Iterable[float]] = ...) -> None: ...

class AgentPrediction(_message.Message):
    __slots__ = ("id", "t", "mean", "sigma", "rho", "samples", "attention", "modes", "levels")
    class AttentionEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    ID_FIELD_NUMBER: _ClassVar[int]
    T_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    SIGMA_FIELD_NUMBER: _ClassVar[int]
    RHO_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    ATTENTION_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    LEVELS_FIELD_NUMBER: _ClassVar[int]
    id: str
    t: _containers.RepeatedScalarFieldContainer[float]
    mean: _containers.RepeatedCompositeFieldContainer[Point]
    sigma: _containers.RepeatedCompositeFieldContainer[Point]
    rho: _containers.RepeatedScalarFieldContainer[float]
    samples: _containers.RepeatedCompositeFieldContainer[Trajectory]
    attention: _containers.ScalarMap[str, float]
    modes: _containers.RepeatedCompositeFieldContainer[Mode]
    levels: _containers.RepeatedCompositeFieldContainer[Level]
    def __init__(self, id: _Optional[str] = ..., t: _Optional[_Iterable[float]] = ..., mean: _Optional[_Iterable[_Union[Point, _Mapping]]] = ..., sigma: _Optional[_Iterable[_Union[Point, _Mapping]]] = ..., rho: _Optional[_Iterable[float]] = ..., samples: _Optional[_Iterable[_Union[Trajectory, _Mapping]]] = ..., attention: _Optional[_Mapping[str, float]] = ..., modes: _Optional[_Iterable[_Union[Mode, _Mapping]]] = ..., levels: _Optional[_Iterable[_Union[Level, _Mapping]]] = ...) -> None: ...

class Prediction(_message.Message):
    __slots__ = ("t0", "dt", "agents")
    T0_FIELD_NUMBER: _ClassVar[int]
    DT_FIELD_NUMBER: _ClassVar[int]
    AGENTS_FIELD_NUMBER: _ClassVar[int]
    t0: float
    dt: float
    agents: _containers.RepeatedCompositeFieldContainer[AgentPrediction]
    def __init__(self, t0: _Optional[float] = ..., dt: _Optional[float] = ..., agents: _Optional[_Iterable[_Union[AgentPrediction, _Mapping]]] = ...) -> None: ...

class Detection(_message.Message):
    __slots__ = ("id", "x", "y")
    ID_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    id: str
    x: float
    y: float
    def __init__(self, id: _Optional[str] = ..., x: _Optional[float] = ..., y: _Optional[float] = ...) -> None: ...

class Frame(_message.Message):
    __slots__ = ("session_id", "t", "detections", "samples", "modes", "levels")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    T_FIELD_NUMBER: _ClassVar[int]
    DETECTIONS_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    LEVELS_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    t: float
    detections: _containers.RepeatedCompositeFieldContainer[Detection]
    samples: int
    modes: int
    levels: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, session_id: _Optional[str] = ..., t: _Optional[float] = ..., detections: _Optional[_Iterable[_Union[Detection, _Mapping]]] = ..., samples: _Optional[int] = ..., modes: _Optional[int] = ..., levels: _Optional[_Iterable[float]] = ...) -> None: ...

class Track(_message.Message):
    __slots__ = ("id", "position", "last_seen", "coasting")
    ID_FIELD_NUMBER: _ClassVar[int]
    POSITION_FIELD_NUMBER: _ClassVar[int]
    LAST_SEEN_FIELD_NUMBER: _ClassVar[int]
    COASTING_FIELD_NUMBER: _ClassVar[int]
    id: str
    position: Point
    last_seen: float
    coasting: bool
    def __init__(self, id: _Optional[str] = ..., position: _Optional[_Union[Point, _Mapping]] = ..., last_seen: _Optional[float] = ..., coasting: _Optional[bool] = ...) -> None: ...

class Error(_message.Message):
    __slots__ = ("code", "message", "field", "retry_after_s")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    RETRY_AFTER_S_FIELD_NUMBER: _ClassVar[int]
    code: str
    message: str
    field: str
    retry_after_s: float
    def __init__(self, code: _Optional[str] = ..., message: _Optional[str] = ..., field: _Optional[str] = ..., retry_after_s: _Optional[float] = ...) -> None: ...

class SessionUpdate(_message.Message):
    __slots__ = ("session_id", "t", "steps", "prediction", "error")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    T_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    PREDICTION_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    t: float
    steps: int
    prediction: Prediction
    error: Error
    def __init__(self, session_id: _Optional[str] = ..., t: _Optional[float] = ..., steps: _Optional[int] = ..., prediction: _Optional[_Union[Prediction, _Mapping]] = ..., error: _Optional[_Union[Error, _Mapping]] = ...) -> None: ...

class Session(_message.Message):
    __slots__ = ("session_id", "t0", "steps", "tracks", "prediction", "quality")
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    T0_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    TRACKS_FIELD_NUMBER: _ClassVar[int]
    PREDICTION_FIELD_NUMBER: _ClassVar[int]
    QUALITY_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    t0: float
    steps: int
    tracks: _containers.RepeatedCompositeFieldContainer[Track]
    prediction: Prediction
    quality: _containers.RepeatedCompositeFieldContainer[HorizonQuality]
    def __init__(self, session_id: _Optional[str] = ..., t0: _Optional[float] = ..., steps: _Optional[int] = ..., tracks: _Optional[_Iterable[_Union[Track, _Mapping]]] = ..., prediction: _Optional[_Union[Prediction, _Mapping]] = ..., quality: _Optional[_Iterable[_Union[HorizonQuality, _Mapping]]] = ...) -> None: ...

class LevelShare(_message.Message):
    __slots__ = ("p", "count", "share")
    P_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    SHARE_FIELD_NUMBER: _ClassVar[int]
    p: float
    count: int
    share: float
    def __init__(self, p: _Optional[float] = ..., count: _Optional[int] = ..., share: _Optional[float] = ...) -> None: ...

class HorizonQuality(_message.Message):
    __slots__ = ("horizon", "count", "ade", "cv_ade", "levels")
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    COUNT_FIELD_NUMBER: _ClassVar[int]
    ADE_FIELD_NUMBER: _ClassVar[int]
    CV_ADE_FIELD_NUMBER: _ClassVar[int]
    LEVELS_FIELD_NUMBER: _ClassVar[int]
    horizon: float
    count: int
    ade: float
    cv_ade: float
    levels: _containers.RepeatedCompositeFieldContainer[LevelShare]
    def __init__(self, horizon: _Optional[float] = ..., count: _Optional[int] = ..., ade: _Optional[float] = ..., cv_ade: _Optional[float] = ..., levels: _Optional[_Iterable[_Union[LevelShare, _Mapping]]] = ...) -> None: ...

class CreateSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class GetSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class DeleteSessionRequest(_message.Message):
    __slots__ = ("session_id",)
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    def __init__(self, session_id: _Optional[str] = ...) -> None: ...

class DeleteSessionResponse(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

"""sattn-client: the domain types, errors and gRPC code of the sattn service."""

from .errors import (
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    ResourceExhausted,
    SattnError,
    Unavailable,
)
from .types import (
    DT,
    HORIZON,
    OBS_LEN,
    AgentPrediction,
    AgentWindow,
    Detection,
    Frame,
    Point,
    Prediction,
    SessionInfo,
    SessionUpdate,
    Track,
    Window,
)

__all__ = [
    "DT", "HORIZON", "OBS_LEN", "AgentPrediction", "AgentWindow", "Detection",
    "FailedPrecondition", "Frame", "InvalidArgument", "NotFound", "Point", "Prediction",
    "ResourceExhausted", "SattnError", "SessionInfo", "SessionUpdate", "Track", "Unavailable",
    "Window",
]
__version__ = "0.1.0"

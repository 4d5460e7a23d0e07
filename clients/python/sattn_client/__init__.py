"""sattn-client: the SDK of the sattn trajectory-prediction service (REST and gRPC, sync and
asyncio), and the domain types and errors that the server shares.

    with Client("http://localhost:8000") as c:
        p = c.predict({"p1": [[0.0, 0.0], [0.4, 0.0]], "p2": [[3.0, 1.0]]})
        with c.session() as s:
            u = s.push(12.3, [("p1", 1.0, 2.0)])

Positions and sigmas are metres, times seconds; predictions are 12 points 0.4 s apart.
"""

from .aio import AsyncClient, AsyncSession
from .client import Client, Session
from .errors import (
    DeadlineExceeded,
    FailedPrecondition,
    InvalidArgument,
    NotFound,
    ResourceExhausted,
    SattnError,
    Unauthenticated,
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
    Level,
    Mode,
    Point,
    Prediction,
    SessionInfo,
    SessionUpdate,
    Track,
    Window,
)

__all__ = [
    "DT", "HORIZON", "OBS_LEN", "AgentPrediction", "AgentWindow", "AsyncClient", "AsyncSession",
    "Client", "DeadlineExceeded", "Detection", "FailedPrecondition", "Frame", "InvalidArgument",
    "Level", "Mode", "NotFound", "Point", "Prediction", "ResourceExhausted", "SattnError",
    "Session", "SessionInfo", "SessionUpdate", "Track", "Unauthenticated", "Unavailable",
    "Window",
]
__version__ = "0.1.0"

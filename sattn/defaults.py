"""Every constant and default of sattn, defined once: the model's time grid, the service's
settings and the training flags. Imports no torch (the service's sessions and batcher, and the
command line's --help, need none)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "BATCH_WAIT_MS", "BODY_TIMEOUT_S", "DRAIN_DELAY_S", "GRACE_S", "GRPC_PORT", "HTTP_PORT",
    "MAX_AGENTS", "MAX_AGENTS_CAP", "MAX_BATCH_AGENTS", "MAX_BODY_BYTES", "MAX_CONNECTIONS",
    "MAX_SESSIONS", "MAX_TIMEOUT_S", "OBS_LEN", "PRED_LEN", "QUEUE_MAX", "SAMPLES_MAX", "SEQ_LEN",
    "SESSION_TTL_S", "STEP_S", "TRACK_COAST_S", "TrainArgs", "WINDOW_CHUNK_AGENT_STEPS",
    "CALIBRATION_STEP",
]

# The time grid (the SDK's sattn_client.types states the same on the wire; a test checks).
STEP_S = 0.4  # seconds between model steps (10 ETH/UCY frame ids)
OBS_LEN = 8  # observed steps (3.2 s)
PRED_LEN = 12  # predicted steps (4.8 s)
SEQ_LEN = OBS_LEN + PRED_LEN

# The service (each is a SATTN_* setting of service/settings.py).
HTTP_PORT = 8000
GRPC_PORT = 50051
SESSION_TTL_S = 30.0  # idle seconds before a session is released
MAX_SESSIONS = 1000
MAX_AGENTS = 128  # pedestrians per window or session
MAX_AGENTS_CAP = 4096  # the most MAX_AGENTS may be: REST refuses a longer list unread
BATCH_WAIT_MS = 2.0  # how long a job waits for company
MAX_BATCH_AGENTS = 2048
WINDOW_CHUNK_AGENT_STEPS = 256  # a big window batch runs this many agents x steps at a time
MAX_TIMEOUT_S = 3600.0  # the longest deadline a request may carry
QUEUE_MAX = 4096  # jobs waiting for the model
TRACK_COAST_S = 1.2  # seconds a missing track coasts before it is dropped
CALIBRATION_STEP = 0.02  # a session's online calibration: log-factor step per matured prediction
SAMPLES_MAX = 20
MAX_BODY_BYTES = 1 << 20  # REST bodies and gRPC messages
BODY_TIMEOUT_S = 60.0  # seconds a REST request's body may take to arrive
MAX_CONNECTIONS = 4096  # connections open at once, on each port
GRACE_S = 5.0  # seconds to finish requests on shutdown
DRAIN_DELAY_S = 1.0  # seconds of failing readiness before new work is refused


@dataclass
class TrainArgs:
    """Training flags; defaults are the paper's (Adam 1e-3, clip 10, batch 8, 100 epochs)."""

    fold: str
    out: str
    arch: str = "social-attention"  # or social-lstm, lstm (the paper's baselines)
    epochs: int = 100
    stride: int = 1  # steps between training windows; an epoch is one pass over them
    batch: int = 8
    lr: float = 1e-3
    lr_schedule: str = "constant"  # or "cosine" (to lr / 20 at the last epoch)
    decay_epochs: int = 0  # with "constant": the last N epochs decay on a cosine to lr / 20
    clip: float = 10.0
    seed: int = 0
    bf16: bool = False
    augment: bool = True  # random rotation and flip of each window
    rollout: bool = True  # predicted steps are fed the model's own mean (as at test time)
    all_steps: bool = False  # loss on all 19 transitions (the paper's loss: the 12 predicted)
    ema: float = 0.0  # decay of an exponential moving average of the weights (0: off)
    ade_weight: float = 0.0  # add this times the displacement error (metres) of each mean
    weight_decay: float = 0.0  # decoupled (AdamW) weight decay; 0: plain Adam
    speed_scale: float = 0.0  # scale each window's motion about its present by U(1 - s, 1 + s)
    paper: bool = False  # the paper's variant: absolute node positions, m/sqrt(d) scores
    val_stride: int = 1
    max_windows: int = 0  # use only the first N training windows (0: all); for tests
    init: str | None = None  # start from this checkpoint's weights (the modes head's anchors
    # and base are fitted afresh to the fold)
    data: str | None = None
    threads: int = 0
    model: dict[str, Any] = field(default_factory=dict)  # extra ModelConfig fields

"""The jobs the batcher runs and the forecasts they give: numpy arrays, no torch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

__all__ = ["Forecast", "Job", "ModelRunner", "StepJob", "WindowJob"]


@dataclass
class WindowJob:
    """A whole observation window, from an empty state."""

    positions: np.ndarray  # (T, N, 2) metres, oldest first; the last step is the present
    present: np.ndarray  # (T, N) bool
    samples: int = 0
    modes: int = 0  # the most probable modes wanted
    levels: tuple[float, ...] = ()  # the confidence levels wanted

    @property
    def agents(self) -> int:
        return int(self.positions.shape[1])


@dataclass
class StepJob:
    """One 0.4 s step of a session's crowd, from the state its previous step left."""

    state: Any  # the previous Forecast.state, or None for the first step
    index: np.ndarray  # (N,) int: each agent's slot in that state, -1 for one that just joined
    positions: np.ndarray  # (N, 2) metres at this step
    samples: int = 0
    modes: int = 0
    levels: tuple[float, ...] = ()

    @property
    def agents(self) -> int:
        return int(self.positions.shape[0])


Job = WindowJob | StepJob


@dataclass
class Forecast:
    """The next 12 steps of every agent of a job (all present at the job's last step)."""

    state: Any  # the crowd state after the job's last step (for the session's next step)
    mean: np.ndarray  # (12, N, 2) metres
    sigma: np.ndarray  # (12, N, 2) metres
    rho: np.ndarray  # (12, N)
    attention: np.ndarray  # (N, N) weights of agent v over neighbour u at the present
    samples: np.ndarray  # (K, 12, N, 2) metres
    mode_p: np.ndarray | None = None  # (M, N) the M most probable modes' probabilities
    mode_mean: np.ndarray | None = None  # (M, 12, N, 2) metres
    mode_sigma: np.ndarray | None = None  # (M, 12, N, 2) metres
    mode_rho: np.ndarray | None = None  # (M, 12, N)
    levels: tuple[float, ...] = ()  # the levels asked for, and each one's factors (L, 12) on
    level_scale: np.ndarray | None = None  # every agent's sigmas


class ModelRunner(Protocol):
    """What the batcher runs jobs on (service/engine.py's Engine)."""

    def run(self, jobs: list[Job]) -> list[Forecast]:
        """Forecasts of the jobs, in their order, in one go."""
        ...

    def start_windows(self, jobs: list[WindowJob]) -> Any:
        """A batch of windows to observe a few steps at a time (its `steps_left`)."""
        ...

    def advance(self, run: Any, steps: int) -> None:
        """Observe up to `steps` more steps of a started batch."""
        ...

    def finish(self, run: Any) -> list[Forecast]:
        """The rest of the steps, and the batch's forecasts."""
        ...

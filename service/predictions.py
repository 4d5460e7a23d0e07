"""Windows to engine jobs, and engine forecasts to predictions by agent id."""

from __future__ import annotations

import asyncio
import concurrent.futures
from collections.abc import Callable
from typing import TypeVar

import numpy as np
from sattn.service.jobs import Forecast, WindowJob
from sattn_client.errors import InvalidArgument
from sattn_client.types import (
    DT,
    OBS_LEN,
    AgentPrediction,
    Level,
    Mode,
    Prediction,
    Window,
)

__all__ = ["check_forecast", "heavy", "heavy_forecast", "off_loop", "to_prediction",
           "window_job"]

T = TypeVar("T")

# A prediction of this many futures (each pedestrian's most-likely one, its samples and its
# modes) or more is converted and encoded off the event loop: 128 pedestrians with 20 samples
# and 20 modes took about 0.6 s of pure Python to convert and answer, which every other client
# of the process waited out (research/service/probe_answer_cost.py); below it a thread costs
# more than it spares. A thread still holds the GIL while it runs, but gives it back every
# millisecond (server.GIL_SWITCH_S), so the loop goes on.
HEAVY_FUTURES = 256


def heavy(p: Prediction) -> bool:
    """Whether p is big enough to convert or encode off the event loop."""
    if not p.agents:
        return False
    a = p.agents[0]
    return len(p.agents) * (1 + len(a.samples) + len(a.modes)) >= HEAVY_FUTURES


def heavy_forecast(f: Forecast) -> bool:
    n = f.mean.shape[1]
    modes = 0 if f.mode_p is None else f.mode_p.shape[0]
    return n * (1 + f.samples.shape[0] + modes) >= HEAVY_FUTURES


# One worker for them all: conversions are pure Python, so several threads would only take the
# GIL from each other (and from the event loop) at once.
_CONVERTER = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="sattn-convert")


async def off_loop(is_heavy: bool, fn: Callable[..., T], *args: object) -> T:
    """fn(*args), in the converter thread when is_heavy."""
    if not is_heavy:
        return fn(*args)
    return await asyncio.get_running_loop().run_in_executor(_CONVERTER, fn, *args)


def window_job(w: Window) -> WindowJob:
    """The window (its rules passed: rules.check_agents) as arrays (8, N, 2) float64 metres
    (the engine takes them about an origin of their own), right-aligned in time."""
    n = len(w.agents)
    pos = np.zeros((OBS_LEN, n, 2))
    present = np.zeros((OBS_LEN, n), bool)
    for a_i, a in enumerate(w.agents):
        for k, p in enumerate(a.positions, OBS_LEN - len(a.positions)):
            if p is not None:
                pos[k, a_i] = p
                present[k, a_i] = True
    return WindowJob(pos, present, w.samples, w.modes, w.levels)


def check_forecast(f: Forecast, where: str) -> None:
    """Refuse a forecast with a number that is not finite (the model's inputs were too odd)."""
    arrays = [f.mean, f.sigma, f.rho, f.attention, f.samples]
    arrays += [a for a in (f.mode_p, f.mode_mean, f.mode_sigma, f.mode_rho) if a is not None]
    if not all(np.isfinite(a).all() for a in arrays):
        raise InvalidArgument(f"{where}: the model's prediction from these positions is not "
                              "finite; the request was refused and changed nothing", where)


def to_prediction(ids: list[str], f: Forecast, t0: float) -> Prediction:
    """The forecast of agents `ids` (in the forecast's order), made at t0 seconds."""
    times = tuple(round(t0 + DT * (k + 1), 9) for k in range(f.mean.shape[0]))
    mean, sigma, rho = f.mean.tolist(), f.sigma.tolist(), f.rho.tolist()  # (S, N, ...)
    samples = f.samples.tolist()  # (K, S, N, 2)
    attn = f.attention.tolist()  # (N, N)
    modes: list[list[Mode]] = [[] for _ in ids]
    if f.mode_p is not None:
        assert f.mode_mean is not None and f.mode_sigma is not None and f.mode_rho is not None
        mp, mm = f.mode_p.tolist(), f.mode_mean.tolist()  # (M, N), (M, S, N, 2)
        ms, mr = f.mode_sigma.tolist(), f.mode_rho.tolist()
        for j in range(len(mp)):
            for v in range(len(ids)):
                modes[v].append(Mode(mp[j][v], tuple((q[v][0], q[v][1]) for q in mm[j]),
                                     tuple((q[v][0], q[v][1]) for q in ms[j]),
                                     tuple(r[v] for r in mr[j])))
    levels: tuple[Level, ...] = ()  # (one factor per step, the same for every agent)
    if f.level_scale is not None:
        levels = tuple(Level(p, tuple(k)) for p, k in zip(f.levels, f.level_scale.tolist(),
                                                          strict=True))
    agents = []
    for v, i in enumerate(ids):
        agents.append(AgentPrediction(
            i, times, tuple((m[v][0], m[v][1]) for m in mean),
            tuple((s[v][0], s[v][1]) for s in sigma), tuple(r[v] for r in rho),
            tuple(tuple((p[v][0], p[v][1]) for p in smp) for smp in samples),
            {u: attn[v][k] for k, u in enumerate(ids) if k != v and attn[v][k] > 0},
            tuple(modes[v]), levels))
    return Prediction(t0, DT, tuple(agents))

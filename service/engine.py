"""The model side of the service: padded batches of window and step jobs on one device.

The only service module that imports torch. Jobs and forecasts carry numpy arrays; a session's
recurrent state is an opaque value (a CrowdState of one crowd, on the device, and its origin)
that the session keeps and hands back with its next step.

The model runs in float32, which resolves 1 mm only within about 8 km of the origin and whose
velocities lose more: a crowd 9 km out was predicted up to 1.5 cm off. So positions enter the
model relative to an origin of their own, taken in float64 (crowd_origin: a pedestrian at the
crowd's median; a session's state is moved over to each step's), and the forecasts leave it with
that origin added back in float64. A model that reads absolute positions (node_input
"position") keeps origin 0.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from sattn.model.checkpoint import LevelScales, load_levels, load_model
from sattn.model.data import crowd_origin
from sattn.model.network import CrowdModel, CrowdState, Rollout, StepOutput, draw_gaussian
from sattn.service.jobs import Forecast, Job, StepJob, WindowJob

from sattn.defaults import PRED_LEN as HORIZON

__all__ = ["Engine", "Forecast", "Job", "SessionState", "StepJob", "WindowJob", "WindowRun",
           "pick_device"]


def pick_device(name: str) -> torch.device:
    """'auto' is cuda when there is one, else cpu."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device cuda asked for, but torch sees no CUDA device")
    return torch.device(name)


@dataclass(frozen=True)
class SessionState:
    """What a session keeps between steps: its crowd's recurrent state and the origin (2,)
    float64 metres its positions are taken from."""

    crowd: CrowdState
    origin: np.ndarray


class WindowRun:
    """Windows observed together, step by step (Engine.start_windows, advance, finish)."""

    def __init__(self, jobs: list[WindowJob], pos: torch.Tensor, present: torch.Tensor,
                 state: CrowdState, origins: np.ndarray) -> None:
        self.jobs = jobs
        self.pos, self.present = pos, present  # (B, T, N, 2) about origins (B, 2), (B, T, N)
        self.origins = origins
        self.state = state
        self.last: StepOutput | None = None
        self.t = 0  # steps observed

    @property
    def steps_left(self) -> int:
        return int(self.pos.shape[1]) - self.t


class Engine:
    """Runs lists of jobs as at most two padded batches (windows, steps), or windows a few
    steps at a time (start_windows, advance, finish); not thread-safe."""

    def __init__(self, model: CrowdModel, device: torch.device, seed: int = 0,
                 bf16: bool = False, levels: LevelScales | None = None) -> None:
        self.model = model.to(device).eval()
        self.levels = levels  # the checkpoint's conformal factors (None: it has none)
        self.device = device
        self.bf16 = bf16  # the model's matmuls in bfloat16 (autocast); states and outputs fp32
        self.generator = torch.Generator(device=device).manual_seed(seed)
        self.relative = model.cfg.node_input != "position"  # whether it may move the origin

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str = "auto", threads: int = 0,
             bf16: bool = False) -> Engine:
        if threads > 0:
            torch.set_num_threads(threads)
        dev = pick_device(device)
        return cls(load_model(path, dev), dev, bf16=bf16, levels=load_levels(path))

    def _precision(self) -> Any:
        if not self.bf16:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=torch.bfloat16)

    @torch.no_grad()
    def run(self, jobs: list[Job]) -> list[Forecast]:
        """Forecasts in the order of the jobs."""
        with self._precision():
            return self._run(jobs)

    def _run(self, jobs: list[Job]) -> list[Forecast]:
        out: list[Forecast | None] = [None] * len(jobs)
        windows = [i for i, j in enumerate(jobs) if isinstance(j, WindowJob)]
        steps = [i for i, j in enumerate(jobs) if isinstance(j, StepJob)]
        if windows:
            for i, f in zip(windows, self._windows([jobs[i] for i in windows]), strict=True):
                out[i] = f
        if steps:
            for i, f in zip(steps, self._steps([jobs[i] for i in steps]), strict=True):
                out[i] = f
        return [f for f in out if f is not None]

    def warm_up(self) -> None:
        """One window and one step, so that the first request does not pay for allocation."""
        (f,) = self.run([WindowJob(np.zeros((8, 2, 2), np.float32), np.ones((8, 2), bool), 2)])
        self.run([StepJob(f.state, np.array([0, 1, -1]), np.zeros((3, 2), np.float32), 2)])

    def _windows(self, jobs: list[Any]) -> list[Forecast]:
        return self.finish(self.start_windows(jobs))

    @torch.no_grad()
    def start_windows(self, jobs: list[WindowJob]) -> WindowRun:
        """Windows padded into one batch, none of their steps observed yet."""
        t = max(j.positions.shape[0] for j in jobs)
        n = max(j.agents for j in jobs)
        pos = np.zeros((len(jobs), t, n, 2), np.float32)
        present = np.zeros((len(jobs), t, n), bool)
        origins = np.zeros((len(jobs), 2))
        for b, j in enumerate(jobs):  # right-aligned in time: the last step is the present
            xy = np.asarray(j.positions, np.float64)
            if self.relative and j.agents and j.present[-1].any():
                origins[b] = crowd_origin(xy[-1, j.present[-1]])
            rel = np.where(j.present[..., None], xy - origins[b], 0.0)
            pos[b, t - j.positions.shape[0]:, :j.agents] = rel
            present[b, t - j.positions.shape[0]:, :j.agents] = j.present
        pos_t = self._tensor(pos)
        state = self.model.initial_state(len(jobs), n, self.device).to(pos_t.dtype)
        return WindowRun(jobs, pos_t, self._tensor(present), state, origins)

    @torch.no_grad()
    def advance(self, run: WindowRun, steps: int) -> None:
        """Observe up to `steps` more steps of the windows."""
        with self._precision():
            for _ in range(min(steps, run.steps_left)):
                run.state, run.last = self.model.step(
                    run.state, run.pos[:, run.t], run.present[:, run.t])
                run.t += 1

    @torch.no_grad()
    def finish(self, run: WindowRun) -> list[Forecast]:
        """The windows' forecasts, once every step is observed."""
        self.advance(run, run.steps_left)
        assert run.last is not None
        with self._precision():
            return self._forecasts(run.jobs, run.state, run.last, run.origins, keep_state=False)

    def _steps(self, jobs: list[Any]) -> list[Forecast]:
        n = max(j.agents for j in jobs)
        cfg = self.model.cfg
        states, pos = [], np.zeros((len(jobs), n, 2), np.float32)
        present = np.zeros((len(jobs), n), bool)
        origins = np.zeros((len(jobs), 2))
        for b, j in enumerate(jobs):
            xy = np.asarray(j.positions, np.float64).reshape(-1, 2)
            present[b, :j.agents] = True
            if self.relative and j.agents:  # the origin follows the crowd, step by step
                origins[b] = crowd_origin(xy)
            pos[b, :j.agents] = xy - origins[b]
            held: SessionState | None = j.state
            if held is None or held.crowd.pos.shape[1] == 0 or not (j.index >= 0).any():
                states.append(CrowdState.empty(cfg, 1, n, self.device))
                continue
            shift = torch.as_tensor(held.origin - origins[b], dtype=held.crowd.pos.dtype,
                                    device=self.device)  # (the last positions, moved over)
            old = dataclasses.replace(held.crowd, pos=held.crowd.pos + shift)
            index = np.zeros(n, np.int64)
            valid = np.zeros(n, bool)
            index[:j.agents] = np.maximum(j.index, 0)
            valid[:j.agents] = j.index >= 0
            states.append(old.take(self._tensor(index)[None], self._tensor(valid)[None]))
        state, last = self.model.step(
            CrowdState.cat(states), self._tensor(pos), self._tensor(present))
        return self._forecasts(jobs, state, last, origins, keep_state=True)

    @property
    def modes_max(self) -> int:
        """How many modes a request may ask for: the model's K (0 without the modes head)."""
        return self.model.cfg.modes if self.model.modes_head is not None else 0

    def _forecasts(
        self, jobs: list[Any], state: CrowdState, last: StepOutput, origins: np.ndarray,
        keep_state: bool
    ) -> list[Forecast]:
        """Each job's forecast, its positions about origins[b] (B, 2) made absolute (float64),
        with the factors of the levels it asked for."""
        out = (self._mode_forecasts if self.model.modes_head is not None else self._rollouts)(
            jobs, state, last, origins, keep_state)
        for j, f in zip(jobs, out, strict=True):
            if j.levels:
                assert self.levels is not None  # (the rules refuse levels without factors)
                f.levels, f.level_scale = j.levels, np.asarray(self.levels.at(j.levels))
        return out

    def _rollouts(
        self, jobs: list[Any], state: CrowdState, last: StepOutput, origins: np.ndarray,
        keep_state: bool
    ) -> list[Forecast]:
        """The paper's rollout head: its most-likely rollout's Gaussians; samples drawn from
        them."""
        ml = self.model.rollout(state, last, HORIZON)  # (B, S, N, ...)
        mean, sigma = ml.mean.float().cpu().numpy(), ml.sigma.float().cpu().numpy()
        rho, attn = ml.rho.float().cpu().numpy(), last.attention.float().cpu().numpy()
        result = []
        for b, j in enumerate(jobs):
            n = j.agents
            samples = np.zeros((0, HORIZON, n, 2), np.float32)
            if j.samples:
                r = slice(b, b + 1)
                row = Rollout(ml.positions[r, :, :n], ml.mean[r, :, :n], ml.sigma[r, :, :n],
                              ml.rho[r, :, :n], ml.attention[r])
                samples = row.sample(j.samples, self.generator).positions[0].float().cpu().numpy()
            o = origins[b]
            result.append(Forecast(
                self._held(state, b, n, o) if keep_state else None, mean[b, :, :n] + o,
                sigma[b, :, :n], rho[b, :, :n], attn[b, :n, :n], samples + o))
        return result

    def _mode_forecasts(
        self, jobs: list[Any], state: CrowdState, last: StepOutput, origins: np.ndarray,
        keep_state: bool
    ) -> list[Forecast]:
        """The modes head: the most-likely future the checkpoint chose on val, with the
        mixture's Gaussian about it; modes most probable first (a checkpoint with spread_m:
        distinct endpoints first); samples drawn from the mixture."""
        m = self.model.modes(state).spread(self.model.cfg.spread_m)  # (B, K, [S,] N, ...)
        prob, mean, sigma, rho = m.prob, m.mean, m.sigma, m.rho
        ml = m.most_likely(self.model.cfg.most_likely)  # (B, S, N, 2)
        ml_sigma, ml_rho = m.gaussian_about(ml, self.model.cfg.ellipse_scale)  # mixture's spread
        np_ = lambda t: t.float().cpu().numpy()  # noqa: E731
        ml_n, prob_n, mean_n, sigma_n, rho_n = map(np_, (ml, prob, mean, sigma, rho))
        ml_sigma_n, ml_rho_n = np_(ml_sigma), np_(ml_rho)
        attn = np_(last.attention)
        result = []
        for b, j in enumerate(jobs):
            n = j.agents
            samples = np.zeros((0, HORIZON, n, 2), np.float32)
            if j.samples:  # a mode per future and agent by its probability, then its Gaussians
                weights = torch.nan_to_num(prob[b, :, :n].T.float(), nan=1.0).clamp(min=0)
                pick = torch.multinomial(weights, j.samples, replacement=True,  # (a non-finite
                                         generator=self.generator).T  # forecast is refused later)
                agent = torch.arange(n, device=pick.device)[None, :]
                mm = mean[b].movedim(2, 1)[pick, agent]  # (K', n, S, 2)
                ss = sigma[b].movedim(2, 1)[pick, agent]
                rr = rho[b].movedim(2, 1)[pick, agent]  # (K', n, S)
                z = torch.randn(j.samples, n, 1, 2, generator=self.generator,
                                device=mm.device, dtype=mm.dtype).expand_as(mm)
                samples = np_(draw_gaussian(mm, ss, rr, z).permute(0, 2, 1, 3))  # (K', S, n, 2)
            top, o = slice(0, j.modes), origins[b]
            result.append(Forecast(
                self._held(state, b, n, o) if keep_state else None, ml_n[b, :, :n] + o,
                ml_sigma_n[b, :, :n], ml_rho_n[b, :, :n], attn[b, :n, :n], samples + o,
                prob_n[b, top, :n] if j.modes else None,
                mean_n[b, top, :, :n] + o if j.modes else None,
                sigma_n[b, top, :, :n] if j.modes else None,
                rho_n[b, top, :, :n] if j.modes else None))
        return result

    @staticmethod
    def _held(state: CrowdState, b: int, n: int, origin: np.ndarray) -> SessionState:
        return SessionState(state.crowd(b, n), origin.copy())

    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(a).to(self.device)

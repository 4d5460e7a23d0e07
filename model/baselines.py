"""The paper's two baselines on Social Attention's harness: the same node LSTM (128), input
embedding, 5-d Gaussian head, loss and rollout; they differ only in what a pedestrian hears
of its neighbours.

- LSTM: nothing; every pedestrian is an independent LSTM.
- Social LSTM (Alahi et al., CVPR 2016): at each step the hidden states (previous step) of the
  neighbours are summed per cell of a grid centred on the pedestrian, axis-aligned in the world
  frame as in the original; the G*G*Hn tensor is embedded (ReLU, 64) next to the input.

Shapes as in network.py: B batch, N agents, E embedding, Hn node hidden, G cells per side.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from sattn.model.network import (
    CrowdModel,
    CrowdState,
    Frame,
    LSTMCell,
    ModelConfig,
    ModesHead,
    SocialAttention,
    StepOutput,
    _full,
    gaussian_head,
    motion,
    start_at_constant_velocity,
    update_heading,
)
from torch import Tensor, nn

__all__ = ["IndependentLSTM", "SocialLSTM", "build_model", "grid_cells"]


def grid_cells(rel: Tensor, pair: Tensor, cells: int, size: float) -> Tensor:
    """Cell (row-major, y then x) of each neighbour u around v, -1 when outside the grid or not
    a pair. rel (B, N, N, 2) = pos_u - pos_v metres, pair (B, N, N) -> (B, N, N) long."""
    ij = torch.floor((rel + size / 2) / (size / cells)).long()  # (B, N, N, 2) column, row
    inside = ((ij >= 0) & (ij < cells)).all(-1) & pair  # (B, N, N)
    return torch.where(inside, ij[..., 1] * cells + ij[..., 0], torch.full_like(ij[..., 0], -1))


def social_pool(h: Tensor, cell: Tensor, cells: int) -> Tensor:
    """Sum of the neighbours' hidden states h (B, N, Hn) per cell (B, N, N) -> (B, N, G*G*Hn)."""
    b, n, hn = h.shape
    onehot = F.one_hot(cell.clamp(min=0), cells * cells).to(h.dtype)  # (B, N, N, G*G)
    onehot = onehot * (cell >= 0)[..., None].to(h.dtype)  # outside the grid counts nowhere
    pooled = torch.einsum("bvug,buh->bvgh", onehot, h)  # (B, N, G*G, Hn)
    return pooled.reshape(b, n, cells * cells * hn)


class IndependentLSTM(CrowdModel):
    """e_v = ReLU(Linear 2->E)(x_v), h_v = LSTM(Hn)(e_v), head Linear Hn->5."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.embed = nn.Linear(2, cfg.embed)
        self.cell = LSTMCell(cfg.embed, cfg.node_hidden)
        self.head = nn.Linear(cfg.node_hidden, 5)
        start_at_constant_velocity(cfg, self.head)
        self.modes_head = ModesHead(cfg) if cfg.head == "modes" else None

    def social(self, state: CrowdState, pos: Tensor, present: Tensor, h: Tensor) -> Tensor | None:
        """What v hears of its neighbours (B, N, E); none for the independent LSTM."""
        return None

    def step(
        self, state: CrowdState, pos: Tensor, present: Tensor
    ) -> tuple[CrowdState, StepOutput]:
        """Observe positions (B, N, 2) metres of the agents `present` (B, N)."""
        cfg, s = self.cfg, self.cfg.input_scale
        b, n, _ = pos.shape
        pos, keep, vel = motion(state, pos, present)
        heading = update_heading(state.heading, vel, keep)
        frame = Frame.of(heading) if cfg.agent_frame else None
        m, km = present[..., None].float(), keep[..., None].float()  # (B, N, 1)
        h, c = state.node_h * km, state.node_c * km  # newcomers start from zero
        own = frame.into(vel) if frame is not None else vel
        x_v = own if cfg.node_input == "velocity" else pos
        e = F.relu(self.embed(x_v * s))  # (B, N, E)
        a = self.social(state, pos, present, h)
        h, c = self.cell(e if a is None else torch.cat([e, a.to(e.dtype)], -1), h, c)  # (B, N, Hn)
        h, c = h * m, c * m
        mean, sigma, rho = gaussian_head(cfg, _full(self.head(h)), pos, vel, present, frame)
        new = CrowdState(h, c, state.temporal_h, state.temporal_c, state.edge_h, state.edge_c,
                         pos, vel, present, heading)  # edge and temporal states are (..., 0)
        attention = torch.zeros(b, n, n, device=pos.device, dtype=mean.dtype)  # nobody attends
        return new, StepOutput(mean, sigma, rho, attention, present)


class SocialLSTM(IndependentLSTM):
    """Adds a_v = ReLU(Linear G*G*Hn->E)(social pooling of the neighbours' h) to the input."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.cell = LSTMCell(2 * cfg.embed, cfg.node_hidden)
        self.embed_grid = nn.Linear(cfg.grid_cells**2 * cfg.node_hidden, cfg.embed)

    def social(self, state: CrowdState, pos: Tensor, present: Tensor, h: Tensor) -> Tensor | None:
        n = pos.shape[1]
        eye = torch.eye(n, dtype=torch.bool, device=pos.device)
        pair = present[:, :, None] & present[:, None, :] & ~eye  # (B, N, N)
        rel = pos[:, None, :, :] - pos[:, :, None, :]  # (B, N, N, 2) pos_u - pos_v, metres
        cell = grid_cells(rel, pair, self.cfg.grid_cells, self.cfg.grid_size)  # (B, N, N)
        pooled = social_pool(h, cell, self.cfg.grid_cells)  # (B, N, G*G*Hn)
        return F.relu(self.embed_grid(pooled))  # (B, N, E)


def build_model(cfg: ModelConfig) -> CrowdModel:
    """The architecture the config names."""
    if cfg.arch == "social-attention":
        return SocialAttention(cfg)
    if cfg.arch == "social-lstm":
        return SocialLSTM(cfg)
    if cfg.arch == "lstm":
        return IndependentLSTM(cfg)
    raise ValueError(f"unknown architecture {cfg.arch!r}")

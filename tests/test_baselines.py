"""The baselines: Social LSTM's occupancy grid and pooling, and what each one hears of others."""

from __future__ import annotations

import math

import pytest
import torch
from sattn.model.baselines import IndependentLSTM, SocialLSTM, build_model, grid_cells, social_pool
from sattn.model.network import ModelConfig, SocialAttention

SMALL = dict(embed=8, node_hidden=6)


def test_grid_cells_of_hand_placed_neighbours() -> None:
    # agent 0 at the origin; a 4x4 grid over an 8 m square: cells of 2 m, x from -4 to 4 m
    pos = torch.tensor([[
        [0.0, 0.0],
        [0.5, 0.5],  # column 2, row 2 -> 10
        [-3.9, -3.9],  # the lower-left corner cell -> 0
        [3.9, -1.0],  # column 3, row 1 -> 7
        [4.1, 0.0],  # beyond the right edge: nowhere
        [0.0, -4.0],  # exactly on the lower edge: inside, row 0, column 2 -> 2
        [0.0, 4.0],  # exactly on the upper edge: outside (cells are [lo, hi))
        [-1.0, 1.0],  # absent: nowhere
    ]])
    present = torch.tensor([[True] * 7 + [False]])
    pair = present[:, :, None] & present[:, None, :] & ~torch.eye(8, dtype=torch.bool)
    rel = pos[:, None, :, :] - pos[:, :, None, :]
    cell = grid_cells(rel, pair, cells=4, size=8.0)
    assert cell[0, 0].tolist() == [-1, 10, 0, 7, -1, 2, -1, -1]
    assert cell[0, 1, 0] == 5  # seen from agent 1, the origin is at (-0.5, -0.5): column 1, row 1


def test_social_pool_sums_hidden_states_per_cell() -> None:
    h = torch.tensor([[[1.0, 0.0], [2.0, 3.0], [10.0, 20.0], [5.0, 5.0]]])  # (1, 4, 2)
    cell = torch.tensor([[[-1, 3, 3, -1], [0, -1, -1, -1], [-1, -1, -1, -1], [-1, 1, -1, -1]]])
    pooled = social_pool(h, cell, cells=2).view(1, 4, 4, 2)  # (B, N, G*G, Hn)
    assert pooled[0, 0, 3].tolist() == [12.0, 23.0]  # agents 1 and 2 share cell 3
    assert pooled[0, 0, :3].abs().sum() == 0
    assert pooled[0, 1, 0].tolist() == [1.0, 0.0]
    assert pooled[0, 2].abs().sum() == 0  # nobody around agent 2
    assert pooled[0, 3, 1].tolist() == [2.0, 3.0]


def _walk(neighbour_offset: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Agent 0 walks along x; agent 1 walks beside it at `neighbour_offset` metres in y."""
    t = torch.arange(8, dtype=torch.double)[:, None]
    a = torch.cat([0.5 * t, 0 * t], -1)
    b = torch.cat([0.4 * t + 0.3, 0 * t + neighbour_offset], -1)
    return torch.stack([a, b], 1)[None], torch.ones(1, 8, 2, dtype=torch.bool)


def _prediction(m: torch.nn.Module, pos: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        state, out = m.observe(pos, present)
        return m.rollout(state, out, 12).positions[0, :, 0]  # agent 0's future (12, 2)


def _model(arch: str) -> torch.nn.Module:
    torch.manual_seed(0)
    m = build_model(ModelConfig(**SMALL, arch=arch)).double().eval()
    with torch.no_grad():  # non-zero head: the prediction depends on the hidden state
        m.head.weight.normal_(0, 0.3)
    return m


def _cell(lin: torch.nn.Linear, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor):
    z = lin.weight @ torch.cat([x, h]) + lin.bias
    i, f, g, o = z.chunk(4)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


def _reference(m, pos: torch.Tensor, present: torch.Tensor, cells: int = 4, size: float = 8.0):
    """Per agent and neighbour, as Alahi et al. write it: the neighbours' hidden states of the
    previous step (zero for a newcomer) summed into the cell of a world-aligned grid, side
    `size`, around the agent; means (T, N, 2) and sigmas; NaN where absent."""
    t_n, n_n, _ = pos.shape
    hn = m.cfg.node_hidden
    hv: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    last: dict[int, torch.Tensor] = {}
    means = torch.full((t_n, n_n, 2), float("nan"), dtype=pos.dtype)
    sigmas = means.clone()
    heard = 0
    for t in range(t_n):
        here = [v for v in range(n_n) if present[t, v]]
        new = {}
        for v in here:
            vel = pos[t, v] - last[v] if v in last else torch.zeros(2, dtype=pos.dtype)
            z = torch.zeros(hn, dtype=pos.dtype)
            h0, c0 = hv[v] if v in last else (z, z)
            x = torch.relu(m.embed(vel))
            if isinstance(m, SocialLSTM):
                grid = torch.zeros(cells, cells, hn, dtype=pos.dtype)
                for u in here:
                    if u == v:
                        continue
                    dx, dy = (float(d) for d in pos[t, u] - pos[t, v])
                    col = math.floor((dx + size / 2) / (size / cells))
                    row = math.floor((dy + size / 2) / (size / cells))
                    if 0 <= col < cells and 0 <= row < cells:
                        grid[row, col] += hv[u][0] if u in last else z
                        heard += 1
                x = torch.cat([x, torch.relu(m.embed_grid(grid.reshape(-1)))])
            new[v] = _cell(m.cell.linear, x, h0, c0)
            o = m.head(new[v][0])
            means[t, v] = pos[t, v] + vel + o[:2]
            sigmas[t, v] = torch.exp(o[2:4]) + m.cfg.sigma_min
        hv, last = new, {v: pos[t, v] for v in here}
    return means, sigmas, heard


def _crowd() -> tuple[torch.Tensor, torch.Tensor]:
    """Six walkers within a few metres (some in the grid of others, some outside), one entering,
    one leaving, one with a gap."""
    g = torch.Generator().manual_seed(4)
    pos = torch.cumsum(torch.randn(8, 6, 2, generator=g, dtype=torch.double) * 0.3, 0) + 2.5 * (
        torch.randn(1, 6, 2, generator=g, dtype=torch.double))
    present = torch.ones(8, 6, dtype=torch.bool)
    present[:3, 1] = False
    present[5:, 2] = False
    present[4, 3] = False
    return pos, present


@pytest.mark.parametrize("arch", ["social-lstm", "lstm"])
def test_each_step_matches_the_per_agent_reference(arch: str) -> None:
    m = _model(arch)
    pos, present = _crowd()
    means, sigmas, heard = _reference(m, pos, present)
    if arch == "social-lstm":
        assert heard == 136  # of the 170 ordered pairs: some in the grid, some outside it
    with torch.no_grad():
        state = m.initial_state(1, 6).to(torch.double)
        for t in range(8):
            state, out = m.step(state, pos[None, t], present[None, t])
            p = present[t]
            torch.testing.assert_close(out.mean[0, p], means[t, p])
            torch.testing.assert_close(out.sigma[0, p], sigmas[t, p])
            assert (out.mean[0, ~p] == 0).all()


@pytest.mark.parametrize("arch", ["social-lstm", "lstm"])
def test_what_a_neighbour_changes(arch: str) -> None:
    m = _model(arch)
    near, far = _walk(1.5), _walk(30.0)
    alone = near[0][:, :, :1], near[1][:, :, :1]
    p_near, p_far, p_alone = (_prediction(m, *x) for x in (near, far, alone))
    # outside the grid, or no interaction: as if alone
    torch.testing.assert_close(p_far, p_alone)
    if arch == "social-lstm":  # inside the grid: the reference hears it as Alahi et al. do
        pos, present = near[0][0], near[1][0]
        means, _, heard = _reference(m, pos, present)
        assert heard == 16  # both hear each other at all 8 steps
        with torch.no_grad():
            state, out = m.observe(*near)
        torch.testing.assert_close(out.mean[0], means[-1])
    else:
        torch.testing.assert_close(p_near, p_alone)


def test_build_model_picks_the_architecture() -> None:
    assert isinstance(build_model(ModelConfig(**SMALL)), SocialAttention)
    assert type(build_model(ModelConfig(**SMALL, arch="lstm"))) is IndependentLSTM
    assert isinstance(build_model(ModelConfig(**SMALL, arch="social-lstm")), SocialLSTM)
    with pytest.raises(ValueError, match="unknown architecture"):
        build_model(ModelConfig(**SMALL, arch="gru"))  # type: ignore[arg-type]


def test_baselines_hold_no_edge_state_and_attend_to_nobody() -> None:
    m = build_model(ModelConfig(**SMALL, arch="social-lstm")).eval()
    pos, present = _walk(1.0)
    with torch.no_grad():
        state, out = m.observe(pos.float(), present)
    assert state.edge_h.shape == (1, 2, 2, 0) and state.temporal_h.shape == (1, 2, 0)
    assert (out.attention == 0).all()

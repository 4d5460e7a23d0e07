"""The baselines: Social LSTM's occupancy grid and pooling, and what each one hears of others."""

from __future__ import annotations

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


@pytest.mark.parametrize("arch", ["social-lstm", "lstm"])
def test_what_a_neighbour_changes(arch: str) -> None:
    torch.manual_seed(0)
    m = build_model(ModelConfig(**SMALL, arch=arch)).double().eval()
    with torch.no_grad():
        m.head.weight.normal_(0, 0.3)
    near, far, farther = _walk(1.5), _walk(30.0), _walk(60.0)
    p_near, p_far, p_farther = (_prediction(m, *x) for x in (near, far, farther))
    torch.testing.assert_close(p_far, p_farther)  # outside the grid, or no interaction: no effect
    if arch == "social-lstm":
        assert (p_near - p_far).abs().max() > 1e-4  # inside the grid it is heard
    else:
        torch.testing.assert_close(p_near, p_far)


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

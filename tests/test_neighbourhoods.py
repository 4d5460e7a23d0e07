"""Neighbourhoods (ModelConfig.neighbours, radius_m): the dense model when they hold everyone,
no influence from beyond the radius, and states that survive renumbering and batching."""

from __future__ import annotations

import torch
from sattn.model.network import CrowdState, ModelConfig, SocialAttention

SMALL = dict(embed=8, edge_hidden=12, node_hidden=10, attn_dim=6, agent_frame=True,
             head="modes")


def models(**neighbourhood: float) -> tuple[SocialAttention, SocialAttention]:
    """A dense model with non-trivial weights, and the same weights with neighbourhoods."""
    torch.manual_seed(0)
    dense = SocialAttention(ModelConfig(**SMALL)).eval()  # type: ignore[arg-type]
    with torch.no_grad():
        for p in dense.parameters():
            p.normal_(0, 0.3)
    sparse = SocialAttention(ModelConfig(**SMALL, **neighbourhood)).eval()  # type: ignore[arg-type]
    sparse.load_state_dict(dense.state_dict())
    return dense, sparse


def scene(b: int = 3, t: int = 9, n: int = 8, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pos = torch.cumsum(torch.randn(b, t, n, 2, generator=g) * 0.4, 1) + 3 * torch.randn(
        b, 1, n, 2, generator=g)
    present = torch.rand(b, t, n, generator=g) > 0.25  # comings, goings and gaps
    return pos, present


def test_neighbourhoods_holding_everyone_are_the_dense_model() -> None:
    dense, sparse = models(neighbours=7)  # k >= N - 1, no radius
    pos, present = scene()
    with torch.no_grad():
        sd, od = dense.observe(pos, present)
        ss, os_ = sparse.observe(pos, present)
        md, ms = dense.modes(sd), sparse.modes(ss)
    assert ss.edge_to is not None and ss.edge_h.shape[2] == 7
    for a, b in [(od.mean, os_.mean), (od.sigma, os_.sigma), (od.attention, os_.attention),
                 (md.mean, ms.mean), (md.prob, ms.prob), (sd.node_h, ss.node_h)]:
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_a_neighbour_beyond_the_radius_gets_no_weight_and_changes_nothing() -> None:
    _, sparse = models(neighbours=4, radius_m=3.0)
    pos, present = scene(b=1, n=5)
    present[:] = True
    far = pos[:, :, :1] + 50.0  # a sixth walker 50 m from everyone, all along
    with torch.no_grad():
        _, alone = sparse.observe(pos, present)
        _, beside = sparse.observe(torch.cat([pos, far], 2),
                                   torch.cat([present, present[:, :, :1]], 2))
    assert (beside.attention[0, :5, 5] == 0).all() and (beside.attention[0, 5] == 0).all()
    torch.testing.assert_close(beside.mean[:, :5], alone.mean, atol=1e-6, rtol=0)
    torch.testing.assert_close(beside.attention[:, :5, :5], alone.attention, atol=1e-6, rtol=0)
    # and within the radius it would matter
    near = pos[:, :, :1] + 0.5
    with torch.no_grad():
        _, crowded = sparse.observe(torch.cat([pos, near], 2),
                                    torch.cat([present, present[:, :, :1]], 2))
    assert (crowded.mean[:, :5] - alone.mean).abs().max() > 1e-3


def test_a_renumbered_neighbourhood_state_steps_as_the_original() -> None:
    """take() (the service's per-session slots), padding to more slots and batching with
    another crowd (CrowdState.cat) change no prediction."""
    _, sparse = models(neighbours=3, radius_m=5.0)
    pos, present = scene(b=2)
    present[:, -2:] = True
    with torch.no_grad():
        st, _ = sparse.observe(pos[:, :-1], present[:, :-1])
        _, want = sparse.step(st, pos[:, -1], present[:, -1])
        perm = torch.tensor([[5, 0, 7, 1, 2, 6, 3, 4], [1, 4, 0, 2, 3, 7, 6, 5]])
        every = torch.ones(2, 8, dtype=torch.bool)
        moved = st.take(perm, every)
        rows = torch.arange(2)[:, None]
        one = CrowdState.cat([moved.crowd(0, 8).with_slots(6), moved.crowd(1, 8)])
        _, got = sparse.step(one, pos[:, -1][rows, perm], present[:, -1][rows, perm])
    torch.testing.assert_close(got.mean, want.mean[rows, perm], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got.attention, want.attention[rows[..., None], perm[..., None],
                                                             perm[:, None]], atol=1e-5, rtol=1e-5)


def test_an_agent_new_to_a_renumbered_state_starts_without_edges() -> None:
    """A slot that take() marks not valid (a newcomer) keeps nothing of the agent it copied."""
    _, sparse = models(neighbours=3)
    pos, present = scene(b=1, n=4)
    present[:] = True
    with torch.no_grad():
        st, _ = sparse.observe(pos[:, :-1], present[:, :-1])
        index = torch.tensor([[0, 1, 2, 0]])  # the fourth is new (its index is a placeholder)
        valid = torch.tensor([[True, True, True, False]])
        moved = st.take(index, valid)
        assert moved.edge_to is not None
        assert (moved.edge_to[0, 3] >= 4).all()  # no slot
        assert not (moved.edge_to[0, :3] == 3).any()  # nobody's neighbour yet

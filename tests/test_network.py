"""The vectorised network against the paper's equations, masking, padding and permutation."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch
from sattn.model.baselines import build_model
from sattn.model.network import CrowdModel, ModelConfig, SocialAttention, gaussian_nll

torch.set_default_dtype(torch.float32)
SMALL = dict(embed=8, edge_hidden=12, node_hidden=10, attn_dim=6)
# every architecture, and the paper's variant of Social Attention
CONFIGS = {
    "social-attention": ModelConfig(**SMALL),
    "paper": ModelConfig(**SMALL, node_input="position", attention_scale="paper", residual=False),
    "social-lstm": ModelConfig(**SMALL, arch="social-lstm"),
    "lstm": ModelConfig(**SMALL, arch="lstm"),
}


def make(cfg: ModelConfig, seed: int = 0) -> Any:
    torch.manual_seed(seed)
    m = build_model(cfg).double().eval()
    head = m.node.head if isinstance(m, SocialAttention) else m.head
    with torch.no_grad():  # non-zero head so that the residual path is exercised
        head.weight.normal_(0, 0.3)
    return m


def scene(b: int = 2, t: int = 6, n: int = 5, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    pos = torch.cumsum(torch.randn(b, t, n, 2, generator=g, dtype=torch.double) * 0.4, 1) + 3 * (
        torch.randn(b, 1, n, 2, generator=g, dtype=torch.double))
    present = torch.ones(b, t, n, dtype=torch.bool)
    present[0, :2, 1] = False  # enters at step 2
    present[0, 4:, 3] = False  # leaves at step 4
    present[1, :, 4] = False  # never there (padding)
    present[1, 3, 2] = False  # a gap: leaves and comes back fresh
    return pos, present


def cell(lin: torch.nn.Linear, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor):
    """LSTM equations on one vector: gates i, f, g, o from W [x; h] + b."""
    z = lin.weight @ torch.cat([x, h]) + lin.bias
    i, f, g, o = z.chunk(4)
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


def neighbours_of(cfg: ModelConfig, pos: torch.Tensor, v: int, here: list[int]) -> list[int]:
    """v's spatial neighbours among `here`: everyone else, or (cfg.neighbours) its k nearest
    within cfg.radius_m."""
    others = [u for u in here if u != v]
    if cfg.neighbours <= 0:
        return others
    dist = {u: float((pos[u] - pos[v]).norm()) for u in others}
    near = sorted((u for u in others if cfg.radius_m <= 0 or dist[u] <= cfg.radius_m),
                  key=dist.__getitem__)
    return near[:cfg.neighbours]


def reference(m: SocialAttention, pos: torch.Tensor, present: torch.Tensor):
    """Per-agent, per-edge loops over the paper's equations: means, sigmas, rhos, weights. With
    neighbourhoods, an edge exists to v's neighbours only, and continues while it stays one."""
    cfg = m.cfg
    b_n, t_n, n_n, _ = pos.shape
    relu = torch.relu
    outs = []
    for b in range(b_n):
        hv: dict[int, tuple] = {}
        hvv: dict[int, tuple] = {}
        huv: dict[tuple, tuple] = {}
        last: dict[int, torch.Tensor] = {}
        per_t = []
        for t in range(t_n):
            here = [v for v in range(n_n) if present[b, t, v]]
            new_hv, new_hvv, new_huv, res = {}, {}, {}, {}
            for v in here:
                cont = v in last
                vel = pos[b, t, v] - last[v] if cont else torch.zeros(2, dtype=pos.dtype)
                z = torch.zeros(cfg.edge_hidden, dtype=pos.dtype)
                h0, c0 = hvv[v] if cont else (z, z)
                e = relu(m.temporal.embed(vel))
                new_hvv[v] = cell(m.temporal.cell.linear, e, h0, c0)
                for u in neighbours_of(cfg, pos[b, t], v, here):
                    h0, c0 = huv[(v, u)] if (cont and u in last and (v, u) in huv) else (z, z)
                    e = relu(m.spatial.embed(pos[b, t, u] - pos[b, t, v]))
                    new_huv[(v, u)] = cell(m.spatial.cell.linear, e, h0, c0)
            for v in here:
                nbrs = neighbours_of(cfg, pos[b, t], v, here)
                q = m.attention.w1.weight @ new_hvv[v][0]
                w = torch.zeros(n_n, dtype=pos.dtype)
                agg = torch.zeros(cfg.edge_hidden, dtype=pos.dtype)
                if nbrs:
                    scale = 1 / math.sqrt(cfg.attn_dim)
                    if cfg.attention_scale == "paper":
                        scale *= len(nbrs)
                    s = torch.stack([scale * q @ (m.attention.w2.weight @ new_huv[(v, u)][0])
                                     for u in nbrs])
                    a = torch.softmax(s, 0)
                    for k, u in enumerate(nbrs):
                        w[u] = a[k]
                        agg = agg + a[k] * new_huv[(v, u)][0]
                cont = v in last
                vel = pos[b, t, v] - last[v] if cont else torch.zeros(2, dtype=pos.dtype)
                x = vel if cfg.node_input == "velocity" else pos[b, t, v]
                e = relu(m.node.embed(x))
                a_v = relu(m.node.embed_edges(torch.cat([new_hvv[v][0], agg])))
                z = torch.zeros(cfg.node_hidden, dtype=pos.dtype)
                h0, c0 = hv[v] if cont else (z, z)
                new_hv[v] = cell(m.node.cell.linear, torch.cat([e, a_v]), h0, c0)
                o = m.node.head(new_hv[v][0])
                base = {True: pos[b, t, v] + vel, False: pos[b, t, v]}[cfg.residual]
                if not cfg.residual and cfg.node_input == "position":
                    base = torch.zeros(2, dtype=pos.dtype)
                res[v] = (base + o[:2], torch.exp(o[2:4]) + cfg.sigma_min,
                          0.99 * torch.tanh(o[4]), w)
            hv, hvv, huv = new_hv, new_hvv, new_huv
            last = {v: pos[b, t, v] for v in here}
            per_t.append(res)
        outs.append(per_t)
    return outs


@pytest.mark.parametrize("cfg", [ModelConfig(**SMALL), ModelConfig(**{**SMALL, **{
    "node_input": "position", "attention_scale": "paper", "residual": False}}),
    ModelConfig(**SMALL, neighbours=2), ModelConfig(**SMALL, neighbours=3, radius_m=4.0)],
    ids=["ours", "paper", "2-nearest", "3-nearest-within-4m"])
def test_step_matches_per_edge_reference(cfg: ModelConfig) -> None:
    m = make(cfg)
    pos, present = scene(t=10)
    ref = reference(m, pos, present)
    state = m.initial_state(pos.shape[0], pos.shape[2]).to(torch.double)
    with torch.no_grad():
        for t in range(pos.shape[1]):
            state, out = m.step(state, pos[:, t], present[:, t])
            for b in range(pos.shape[0]):
                for v in range(pos.shape[2]):
                    if not present[b, t, v]:
                        assert (out.attention[b, v] == 0).all()
                        continue
                    mu, sig, rho, w = ref[b][t][v]
                    torch.testing.assert_close(out.mean[b, v], mu, atol=1e-5, rtol=1e-5)
                    torch.testing.assert_close(out.sigma[b, v], sig, atol=1e-5, rtol=1e-5)
                    torch.testing.assert_close(out.rho[b, v], rho, atol=1e-5, rtol=1e-5)
                    torch.testing.assert_close(out.attention[b, v], w, atol=1e-5, rtol=1e-5)


def run(m: CrowdModel, pos: torch.Tensor, present: torch.Tensor, samples: int = 0):
    with torch.no_grad():
        st, out = m.observe(pos, present)
        return m.rollout(st, out, 12, samples, torch.Generator().manual_seed(3))


@pytest.mark.parametrize("name", CONFIGS)
def test_permuting_agents_permutes_outputs(name: str) -> None:
    m = make(CONFIGS[name])
    pos, present = scene()
    perm = torch.tensor([3, 0, 4, 1, 2])
    a = run(m, pos, present)
    b = run(m, pos[:, :, perm], present[:, :, perm])
    torch.testing.assert_close(a.positions[:, :, perm], b.positions)
    torch.testing.assert_close(a.sigma[:, :, perm], b.sigma)
    torch.testing.assert_close(a.attention[:, :, perm][..., perm], b.attention)


@pytest.mark.parametrize("name", CONFIGS)
def test_padding_with_absent_agents_changes_nothing(name: str) -> None:
    m = make(CONFIGS[name])
    pos, present = scene()
    extra = torch.randn(2, pos.shape[1], 3, 2, dtype=torch.double) * 50
    pos2 = torch.cat([pos[:, :, :2], extra, pos[:, :, 2:]], 2)
    pres2 = torch.cat([present[:, :, :2], torch.zeros(2, pos.shape[1], 3, dtype=torch.bool),
                       present[:, :, 2:]], 2)
    keep = torch.tensor([0, 1, 5, 6, 7])
    a = run(m, pos, present, samples=0)
    b = run(m, pos2, pres2, samples=0)
    torch.testing.assert_close(a.positions, b.positions[:, :, keep])
    torch.testing.assert_close(a.sigma, b.sigma[:, :, keep])
    torch.testing.assert_close(a.attention, b.attention[:, :, keep][..., keep])
    assert (b.attention[..., 2:5] == 0).all()


def test_attention_weights_sum_to_one_over_present_neighbours() -> None:
    m = make(ModelConfig(**SMALL))
    pos, present = scene()
    with torch.no_grad():
        state = m.initial_state(2, 5).to(torch.double)
        for t in range(pos.shape[1]):
            state, out = m.step(state, pos[:, t], present[:, t])
            p = present[:, t]
            pair = p[:, :, None] & p[:, None, :] & ~torch.eye(5, dtype=torch.bool)
            sums = out.attention.sum(-1)
            has = pair.any(-1)
            torch.testing.assert_close(sums[has], torch.ones_like(sums[has]).double())
            assert (out.attention[~pair] == 0).all()
            assert (sums[~has] == 0).all()  # lone or absent agents: no weights


def test_a_lone_agent_rolls_out_as_the_reference_says() -> None:
    """No neighbour: no weight, an all-zero aggregate; each rolled-out step is the reference's
    prediction when the previous means are fed back as observations."""
    m = make(ModelConfig(**SMALL))
    obs = torch.cumsum(torch.randn(1, 8, 1, 2, generator=torch.Generator().manual_seed(2),
                                   dtype=torch.double) * 0.4, 1)
    r = run(m, obs, torch.ones(1, 8, 1, dtype=torch.bool))
    fed = torch.cat([obs, r.positions[:, :11]], 1)  # (1, 19, 1, 2)
    ref = reference(m, fed, torch.ones(1, 19, 1, dtype=torch.bool))
    for s in range(12):
        mu, sig, rho, w = ref[0][7 + s][0]
        torch.testing.assert_close(r.mean[0, s, 0], mu)
        torch.testing.assert_close(r.positions[0, s, 0], mu)
        torch.testing.assert_close(r.sigma[0, s, 0], sig)
        torch.testing.assert_close(r.rho[0, s, 0], rho)
        assert w.tolist() == [0.0] and r.attention[0, s].tolist() == [[0.0]]


def test_attention_on_a_hand_made_case() -> None:
    """score(v, u) = <W1 h_vv, W2 h_vu> / sqrt(D) (paper: times m), softmax over v's present
    neighbours, H_v = sum_u w_vu h_vu; with W1 = I and W2 = diag(2, 1) on the first two of
    D = 4 dimensions."""
    from sattn.model.network import Attention

    for scale, factor in (("sqrt", 1), ("paper", 2)):
        att = Attention(ModelConfig(edge_hidden=2, attn_dim=4, attention_scale=scale)).double()
        with torch.no_grad():
            att.w1.weight.copy_(torch.tensor([[1.0, 0], [0, 1], [0, 0], [0, 0]]))
            att.w2.weight.copy_(torch.tensor([[2.0, 0], [0, 1], [0, 0], [0, 0]]))
        h_vv = torch.tensor([[[1.0, 0.5], [0, 0], [0, 0], [0, 0]]], dtype=torch.double)
        h_vu = torch.zeros(1, 4, 4, 2, dtype=torch.double)
        h_vu[0, 0, 1] = torch.tensor([1.0, 2.0])  # score (2 * 1 + 0.5 * 2) / 2 = 1.5
        h_vu[0, 0, 2] = torch.tensor([0.5, -1.0])  # score (2 * 0.5 - 0.5) / 2 = 0.25
        h_vu[0, 0, 3] = torch.tensor([100.0, 100.0])  # agent 3 is absent: never read
        here = torch.tensor([True, True, True, False])
        pair = here[None, :, None] & here[None, None, :] & ~torch.eye(4, dtype=torch.bool)
        agg, w = att(h_vv, h_vu, pair)
        w1 = 1 / (1 + math.exp(-(1.5 - 0.25) * factor))  # softmax of two scores
        assert w[0, 0].tolist() == pytest.approx([0.0, w1, 1 - w1, 0.0], abs=1e-12)
        want = w1 * torch.tensor([1.0, 2.0]) + (1 - w1) * torch.tensor([0.5, -1.0])
        torch.testing.assert_close(agg[0, 0], want.double())
        assert (w[0, 3] == 0).all() and (w[0, :, 3] == 0).all()


@pytest.mark.parametrize("name", CONFIGS)
def test_rollout_feeds_its_means_back_step_by_step(name: str) -> None:
    m = make(CONFIGS[name])
    pos, present = scene()
    r = run(m, pos, present)
    with torch.no_grad():
        st, out = m.observe(pos, present)
        here = out.present
        for s in range(12):
            torch.testing.assert_close(r.mean[:, s], out.mean)
            torch.testing.assert_close(r.positions[:, s], out.mean)
            torch.testing.assert_close(r.sigma[:, s], out.sigma)
            torch.testing.assert_close(r.attention[:, s], out.attention)
            st, out = m.step(st, out.mean, here)


@pytest.mark.parametrize("name", CONFIGS)
def test_a_batch_of_crowds_equals_each_crowd_alone(name: str) -> None:
    m = make(CONFIGS[name])
    pos, present = scene()
    both = run(m, pos, present)
    for b, n in ((0, 5), (1, 4)):  # crowd 1 alone without its padding agent
        one = run(m, pos[b:b + 1, :, :n], present[b:b + 1, :, :n])
        torch.testing.assert_close(one.positions[0], both.positions[b, :, :n])
        torch.testing.assert_close(one.sigma[0], both.sigma[b, :, :n])
        torch.testing.assert_close(one.rho[0], both.rho[b, :, :n])
        torch.testing.assert_close(one.attention[0], both.attention[b, :, :n, :n])


@pytest.mark.parametrize("name", ["social-attention", "social-lstm", "lstm", "agent-frame"])
def test_moving_the_whole_scene_moves_the_prediction(name: str) -> None:
    """Velocity inputs and relative positions (the grid's too), in the world frame or each
    agent's: translation equivariant. (The paper's variant reads absolute positions; rotation
    equivariance, with agent frames only, is tests/test_modes.py's.)"""
    cfg = ModelConfig(**SMALL, agent_frame=True) if name == "agent-frame" else CONFIGS[name]
    m = make(cfg)
    pos, present = scene()
    shift = torch.tensor([12.5, -7.25], dtype=torch.double)
    a = run(m, pos, present)
    b = run(m, pos + shift, present)
    here = present[:, -1][:, None, :, None]  # absent agents' outputs are zero in both
    torch.testing.assert_close(b.positions, (a.positions + shift) * here)
    torch.testing.assert_close(b.sigma, a.sigma)
    torch.testing.assert_close(b.rho, a.rho)
    torch.testing.assert_close(b.attention, a.attention)


@pytest.mark.parametrize("name", ["social-attention", "social-lstm", "lstm"])
def test_residual_model_starts_at_constant_velocity(name: str) -> None:
    torch.manual_seed(0)
    m = build_model(CONFIGS[name]).double().eval()
    pos, present = scene()
    present[:] = True
    r = run(m, pos, present)
    vel = pos[:, -1] - pos[:, -2]
    cv = pos[:, -1][:, None] + torch.arange(1, 13, dtype=torch.double)[None, :, None, None] * vel[
        :, None]
    torch.testing.assert_close(r.positions, cv)


def test_samples_are_k_rollouts_and_reproducible() -> None:
    """Marginal samples: mean + (sx z0, sy (rho z0 + sqrt(1 - rho^2) z1)) of each step's
    Gaussian, z (B, K, 1, N, 2) the generator's standard-normal draws, one per future."""
    m = make(ModelConfig(**SMALL))
    pos, present = scene()
    a = run(m, pos, present, samples=4)
    b = run(m, pos, present, samples=4)
    ml = run(m, pos, present)
    assert a.positions.shape == (2, 4, 12, 5, 2)
    torch.testing.assert_close(a.positions, b.positions, rtol=0, atol=0)
    z = torch.randn(2, 4, 1, 5, 2, generator=torch.Generator().manual_seed(3), dtype=torch.double)
    mean, sx, sy, rho = ml.mean[:, None], ml.sigma[:, None, ..., 0], ml.sigma[:, None, ..., 1], \
        ml.rho[:, None]
    want = torch.stack([mean[..., 0] + sx * z[..., 0],
                        mean[..., 1] + sy * (rho * z[..., 0] + (1 - rho**2).sqrt() * z[..., 1])],
                       -1)
    torch.testing.assert_close(a.positions, want)
    torch.testing.assert_close(a.mean, ml.mean[:, None].expand_as(a.mean))


def test_clone_is_independent() -> None:
    m = make(ModelConfig(**SMALL))
    pos, present = scene()
    with torch.no_grad():
        st, out = m.observe(pos, present)
        copy = st.clone()
        st.edge_h.add_(1.0)
        st2, _ = m.observe(pos, present)
    torch.testing.assert_close(copy.edge_h, st2.edge_h)


def test_gaussian_nll_matches_torch_distributions() -> None:
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(50, 2, generator=g)
    sigma = torch.rand(50, 2, generator=g) + 0.1
    rho = torch.rand(50, generator=g) * 1.8 - 0.9
    x = torch.randn(50, 2, generator=g)
    cov = torch.stack([torch.stack([sigma[:, 0] ** 2, rho * sigma[:, 0] * sigma[:, 1]], -1),
                       torch.stack([rho * sigma[:, 0] * sigma[:, 1], sigma[:, 1] ** 2], -1)], -2)
    want = -torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(x)
    torch.testing.assert_close(gaussian_nll(x, mean, sigma, rho), want, atol=1e-5, rtol=1e-5)


def test_bf16_autocast_step_is_close_to_fp32() -> None:
    torch.manual_seed(0)
    m = SocialAttention(ModelConfig()).eval()
    pos, present = scene()
    pos = pos.float()
    a = run(m, pos, present)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        b = run(m, pos, present)
    assert torch.isfinite(b.positions).all()
    assert (a.positions - b.positions.float()).abs().max() < 0.05


def test_take_reorders_agents_and_drops_the_absent_without_changing_the_rest() -> None:
    m = make(ModelConfig(**SMALL))
    pos, present = scene()
    with torch.no_grad():
        st, out = m.observe(pos, present)
        full = m.rollout(st, out, 12)
        perm = torch.tensor([[3, 0, 4, 1, 2], [1, 4, 0, 2, 3]])
        every = torch.ones(2, 5, dtype=torch.bool)
        permuted = m.rollout(st.take(perm, every), out.take(perm, every), 12)
        # agents present now, the absent ones (crowd 0: 3, crowd 1: 4) left out
        here = torch.tensor([[0, 1, 2, 4], [0, 1, 2, 3]])
        valid = torch.ones(2, 4, dtype=torch.bool)
        kept = m.rollout(st.take(here, valid), out.take(here, valid), 12)
    rows = torch.arange(2)[:, None]
    torch.testing.assert_close(permuted.positions, full.positions.transpose(1, 2)[rows, perm]
                               .transpose(1, 2))
    torch.testing.assert_close(kept.positions, full.positions.transpose(1, 2)[rows, here]
                               .transpose(1, 2))
    torch.testing.assert_close(kept.attention.sum(-1), full.attention.sum(-1)
                               .transpose(1, 2)[rows, here].transpose(1, 2))


def test_marginal_samples_follow_each_steps_gaussian() -> None:
    m = make(ModelConfig(**SMALL))
    pos, present = scene()
    r = run(m, pos, present)
    s = r.sample(4000, torch.Generator().manual_seed(0))
    assert s.positions.shape == (2, 4000, 12, 5, 2)
    ok = present[:, -1]  # agents present now
    emp_mean = s.positions.mean(1)
    emp_std = s.positions.std(1)
    for b in range(2):
        a = ok[b]
        torch.testing.assert_close(emp_mean[b][:, a], r.mean[b][:, a], atol=0.1, rtol=0.05)
        torch.testing.assert_close(emp_std[b][:, a], r.sigma[b][:, a], atol=0.02,
                                   rtol=0.06)
    # one draw per future: its standardised offset is the same at every step
    z = (s.positions[..., 0] - s.mean[..., 0]) / s.sigma[..., 0]  # (B, K, S, N)
    torch.testing.assert_close(z[:, :, 0], z[:, :, -1], atol=1e-4, rtol=1e-4)


def test_feedback_samples_feed_each_draw_back() -> None:
    """Each of K futures draws its next position from the current step's Gaussian (z from the
    generator, one (B*K, N, 2) draw per step) and feeds that draw back as the next input."""
    m = make(ModelConfig(**SMALL))
    pos, present = scene()
    k = 3
    with torch.no_grad():
        st, out = m.observe(pos, present)
        r = m.rollout(st, out, 12, k, torch.Generator().manual_seed(0), "feedback")
        assert r.positions.shape == (2, k, 12, 5, 2)
        g = torch.Generator().manual_seed(0)
        here = out.present.repeat_interleave(k, 0)  # (B*K, N): row b*K + j is future j of b
        st = st.repeat(k)
        mean, sigma, rho = (t.repeat_interleave(k, 0) for t in (out.mean, out.sigma, out.rho))
        for s in range(12):
            z = torch.randn(mean.shape, generator=g)
            sx, sy = sigma[..., 0], sigma[..., 1]
            draw = torch.stack([mean[..., 0] + sx * z[..., 0], mean[..., 1] + sy * (
                rho * z[..., 0] + (1 - rho**2).sqrt() * z[..., 1])], -1) * here[..., None]
            torch.testing.assert_close(r.mean[:, :, s].reshape(2 * k, 5, 2), mean)
            torch.testing.assert_close(r.positions[:, :, s].reshape(2 * k, 5, 2), draw)
            st, o = m.step(st, draw, here)
            mean, sigma, rho = o.mean, o.sigma, o.rho

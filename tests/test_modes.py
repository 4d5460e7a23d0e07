"""The agent frame (rotation-equivariance by construction) and the multimodal head."""

from __future__ import annotations

import math

import pytest
import torch
from sattn.model.baselines import build_model
from sattn.model.modes_train import modes_loss
from sattn.model.network import Frame, ModelConfig, Modes

THETA, SHIFT = 0.7, torch.tensor([3.0, -2.0], dtype=torch.float64)
ROT = torch.tensor([[math.cos(THETA), -math.sin(THETA)], [math.sin(THETA), math.cos(THETA)]],
                   dtype=torch.float64)


def scene(seed: int = 0, n: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """8 steps of n walkers (1, 8, n, 2) metres, all present."""
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(1, 1, n, 2, generator=g, dtype=torch.float64) * 6
    vel = (torch.rand(1, 1, n, 2, generator=g, dtype=torch.float64) - 0.5) * 0.8
    noise = torch.randn(1, 8, n, 2, generator=g, dtype=torch.float64) * 0.03
    steps = torch.arange(8, dtype=torch.float64)[None, :, None, None]
    return start + steps * vel + noise.cumsum(1), torch.ones(1, 8, n, dtype=torch.bool)


def moved(x: torch.Tensor) -> torch.Tensor:
    return x @ ROT.T + SHIFT


def covariance(sigma: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
    sx, sy = sigma[..., 0], sigma[..., 1]
    cxy = rho * sx * sy
    return torch.stack([torch.stack([sx * sx, cxy], -1), torch.stack([cxy, sy * sy], -1)], -2)


def model(arch: str = "social-attention", **kw) -> torch.nn.Module:
    torch.manual_seed(1)
    m = build_model(ModelConfig(arch=arch, **kw)).double().eval()
    with torch.no_grad():  # a trained model's head is not zero: perturb every weight
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return m


@pytest.mark.parametrize("arch", ["social-attention", "lstm"])
def test_the_rollout_with_agent_frames_rotates_with_the_scene(arch):
    m = model(arch, agent_frame=True)
    pos, present = scene()
    with torch.no_grad():
        a = m.rollout(*m.observe(pos, present), 12)
        b = m.rollout(*m.observe(moved(pos), present), 12)
    torch.testing.assert_close(b.mean, moved(a.mean), atol=1e-5, rtol=0)
    ca, cb = covariance(a.sigma, a.rho), covariance(b.sigma, b.rho)
    torch.testing.assert_close(cb, ROT @ ca @ ROT.T, atol=1e-5, rtol=0)
    torch.testing.assert_close(b.attention, a.attention, atol=1e-6, rtol=0)


def test_without_agent_frames_the_model_is_not_equivariant():
    m = model()
    pos, present = scene()
    with torch.no_grad():
        a = m.rollout(*m.observe(pos, present), 12)
        b = m.rollout(*m.observe(moved(pos), present), 12)
    assert (b.mean - moved(a.mean)).abs().max() > 1e-3  # (so the test above can fail)


def _modes_model(arch: str = "social-attention", agent_frame: bool = True, **kw
                 ) -> torch.nn.Module:
    m = model(arch, agent_frame=agent_frame, head="modes", modes=5, anchor_bins=2, **kw)
    g = torch.Generator().manual_seed(3)
    m.modes_head.set_anchors(torch.tensor([0.0, 0.2, math.inf], dtype=torch.float64),
                             torch.randn(2, 5, 12, 2, generator=g, dtype=torch.float64))
    return m


@pytest.mark.parametrize("arch,decoder", [
    ("social-attention", "linear"), ("lstm", "linear"), ("social-lstm", "linear"),
    ("social-attention", "anchor")])
def test_the_modes_rotate_with_the_scene(arch, decoder):
    m = _modes_model(arch, decoder=decoder, heading_decay=0.3)
    pos, present = scene(seed=4)
    with torch.no_grad():
        a = m.modes(m.observe(pos, present)[0])
        b = m.modes(m.observe(moved(pos), present)[0])
    if arch == "social-lstm":  # its pooling grid is world-aligned, as in the original
        assert (b.mean - moved(a.mean)).abs().max() > 1e-4
        return
    torch.testing.assert_close(b.prob, a.prob, atol=1e-6, rtol=0)
    torch.testing.assert_close(b.mean, moved(a.mean), atol=1e-5, rtol=0)
    torch.testing.assert_close(b.best, moved(a.best), atol=1e-5, rtol=0)
    ca, cb = covariance(a.sigma, a.rho), covariance(b.sigma, b.rho)
    torch.testing.assert_close(cb, ROT @ ca @ ROT.T, atol=1e-5, rtol=0)


@pytest.mark.parametrize("decoder", ["linear", "anchor"])
def test_a_fresh_modes_head_gives_constant_velocity_plus_the_anchors(decoder):
    m = build_model(ModelConfig(arch="lstm", agent_frame=True, head="modes", modes=3,
                                anchor_bins=2, decoder=decoder)).double().eval()
    centres = torch.zeros(2, 3, 12, 2, dtype=torch.float64)
    centres[1, 2, :, 1] = torch.arange(1, 13, dtype=torch.float64) * 0.1  # veer left 0.1 m/step
    m.modes_head.set_anchors(torch.tensor([0.0, 0.2, math.inf], dtype=torch.float64), centres)
    pos = torch.zeros(1, 8, 1, 2, dtype=torch.float64)
    pos[0, :, 0, 1] = torch.arange(8, dtype=torch.float64) * 0.4  # north at 0.4 m per step
    with torch.no_grad():
        out = m.modes(m.observe(pos, torch.ones(1, 8, 1, dtype=torch.bool))[0])
    cv = torch.stack([torch.zeros(12), 2.8 + 0.4 * torch.arange(1, 13)], -1).double()
    torch.testing.assert_close(out.best[0, :, 0], cv)  # deterministic output: CV
    torch.testing.assert_close(out.mean[0, 0, :, 0], cv)
    # "left" of a walker heading north is west (-x): the anchor turns with the walker
    veer = cv + torch.stack([-0.1 * torch.arange(1, 13), torch.zeros(12)], -1).double()
    torch.testing.assert_close(out.mean[0, 2, :, 0], veer)
    torch.testing.assert_close(out.prob.sum(1), torch.ones(1, 1, dtype=torch.float64))
    torch.testing.assert_close(out.anchor, out.mean)  # unrefined, the modes are the anchors
    if decoder == "anchor":  # the scores start even too
        torch.testing.assert_close(out.prob, torch.full_like(out.prob, 1 / 3))


def test_anchor_assignment_trains_the_mode_whose_anchor_is_nearest():
    s, n = 12, 1
    truth = torch.zeros(1, s, n, 2)
    anchor = torch.stack([torch.full((s, n, 2), 0.1), torch.full((s, n, 2), 1.0)])[None]
    mean = torch.stack([torch.full((s, n, 2), 0.5), torch.full((s, n, 2), 0.05)])[None]
    logits = torch.zeros(1, 2, n, requires_grad=True)
    modes = Modes(logits, logits.softmax(1), mean, torch.ones(1, 2, s, n, 2),
                  torch.zeros(1, 2, s, n), torch.zeros(1, s, n, 2), anchor)
    valid = torch.ones(1, n, dtype=torch.bool)
    for assign, winner in (("anchor", 0), ("mode", 1)):  # anchor 0 is nearest, mode 1 is
        logits.grad = None
        modes_loss(modes, truth, valid, assign).backward()
        assert logits.grad is not None and logits.grad[0, winner, 0] < 0  # its score goes up


def test_most_likely_is_the_output_the_config_names():
    k, s, n = 3, 12, 2
    mean = torch.randn(1, k, s, n, 2)
    prob = torch.tensor([[[0.2, 0.5], [0.7, 0.1], [0.1, 0.4]]])  # (1, K, N)
    modes = Modes(prob.log(), prob, mean, torch.ones(1, k, s, n, 2), torch.zeros(1, k, s, n),
                  torch.zeros(1, s, n, 2), mean)
    torch.testing.assert_close(modes.most_likely("best"), modes.best)
    top = modes.most_likely("top")
    torch.testing.assert_close(top[0, :, 0], mean[0, 1, :, 0])
    torch.testing.assert_close(top[0, :, 1], mean[0, 0, :, 1])
    ref = sum(prob[0, j][None, :, None] * mean[0, j] for j in range(k))
    torch.testing.assert_close(modes.most_likely("mean")[0], ref)


def test_a_pedestrian_standing_still_hears_its_neighbours_by_distance():
    f = Frame.of(torch.tensor([[[0.0, 0.0], [0.3, 0.4]]]))  # (1, 2, 2): still, moving
    rel = torch.tensor([[[[1.0, 1.0], [0.0, 2.0]], [[3.0, 4.0], [0.6, 0.8]]]])  # (1, 2, 2, 2)
    got = f.into(rel)
    torch.testing.assert_close(got[0, 0], torch.tensor([[math.sqrt(2), 0.0], [2.0, 0.0]]))
    torch.testing.assert_close(got[0, 1, 1], torch.tensor([1.0, 0.0]))  # along its heading
    torch.testing.assert_close(f.out_of(f.into(rel))[0, 1], rel[0, 1])


def test_spread_puts_a_mode_ending_near_a_more_probable_one_after_the_distinct_ones():
    s, n = 12, 1
    ends = torch.tensor([0.0, 0.1, 3.0, 0.2])  # x of each mode's endpoint, metres
    mean = ends[None, :, None, None, None].expand(1, 4, s, n, 1)
    mean = torch.cat([mean, torch.zeros_like(mean)], -1)  # (1, K, S, N, 2)
    prob = torch.tensor([0.4, 0.3, 0.2, 0.1])[None, :, None]
    modes = Modes(prob.log(), prob, mean, torch.ones(1, 4, s, n, 2), torch.zeros(1, 4, s, n),
                  torch.zeros(1, s, n, 2), mean)
    order = lambda m: m.mean[0, :, -1, 0, 0].tolist()  # noqa: E731
    assert order(modes.spread(0.0)) == pytest.approx([0.0, 0.1, 3.0, 0.2])  # by probability
    # 0.15 m: only 0.1 is near a mode taken before it (0.0); 0.2 is kept since 0.1 was not
    assert order(modes.spread(0.15)) == pytest.approx([0.0, 3.0, 0.2, 0.1])
    assert order(modes.spread(0.5)) == pytest.approx([0.0, 3.0, 0.1, 0.2])  # 0.1, 0.2 both near
    spread = modes.spread(0.5)
    assert spread.prob[0, :, 0].tolist() == pytest.approx([0.4, 0.2, 0.3, 0.1])

"""The modes head's relaxed base: a walker faster than v* slows toward it; fitted on the
training futures, stored in the checkpoint, rotation-equivariant."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from sattn.model.baselines import build_model
from sattn.model.checkpoint import load_model, save_checkpoint
from sattn.model.modes_train import fit_relax
from sattn.model.network import ModelConfig, relaxed_path

from .test_modes import ROT, moved, scene

K = torch.arange(1, 13, dtype=torch.float64)


def test_without_relaxation_the_base_is_constant_velocity():
    own = torch.tensor([[0.3, -0.1], [0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(relaxed_path(own, 12), K[:, None] * own[:, None, :])


def test_a_fast_walker_slows_toward_v_star_and_a_slow_one_keeps_its_speed():
    relax = torch.tensor([0.4, 10.0], dtype=torch.float64)
    own = torch.tensor([[0.0, 0.9], [0.3, 0.0], [0.0, 0.0]], dtype=torch.float64)
    path = relaxed_path(own, 12, relax)
    speeds = torch.diff(path[0, :, 1], prepend=torch.zeros(1, dtype=torch.float64))
    torch.testing.assert_close(speeds, 0.4 + 0.5 * torch.exp(-K / 10))  # each step's speed
    torch.testing.assert_close(path[0, :, 0], torch.zeros(12, dtype=torch.float64))  # heading kept
    torch.testing.assert_close(path[1], K[:, None] * own[1])  # slower than v*: constant velocity
    torch.testing.assert_close(path[2], torch.zeros(12, 2, dtype=torch.float64))  # standing


def test_the_relaxed_path_turns_with_the_walker():
    relax = torch.tensor([0.3, 5.0], dtype=torch.float64)
    own = torch.tensor([[0.7, 0.2], [0.1, 0.05]], dtype=torch.float64)
    torch.testing.assert_close(relaxed_path(own @ ROT.T, 12, relax),
                               relaxed_path(own, 12, relax) @ ROT.T)


def test_fit_relax_recovers_the_relaxation_the_futures_follow():
    g = np.random.default_rng(0)
    own = np.stack([g.uniform(0, 1.0, 400), np.zeros(400)], -1)  # walkers along x
    fut = relaxed_path(torch.as_tensor(own), 12, torch.tensor([0.45, 15.0], dtype=torch.float64))
    noisy = fut.numpy() + g.normal(0, 0.02, fut.shape)
    assert fit_relax(noisy, own) == (0.45, 15.0)


def _relaxed_model(**kw) -> torch.nn.Module:
    m = build_model(ModelConfig(arch="social-attention", agent_frame=True, head="modes",
                                modes=3, anchor_bins=2, base="relax", **kw)).double().eval()
    m.modes_head.relax.copy_(torch.tensor([0.3, 8.0]))
    return m


def test_a_fresh_relaxed_head_predicts_the_relaxed_path_and_it_rotates_with_the_scene():
    m = _relaxed_model()
    pos = torch.zeros(1, 8, 1, 2, dtype=torch.float64)
    pos[0, :, 0, 0] = torch.arange(8, dtype=torch.float64) * 0.6  # east at 0.6 m per step
    with torch.no_grad():
        out = m.modes(m.observe(pos, torch.ones(1, 8, 1, dtype=torch.bool))[0])
    east = torch.cumsum(0.3 + 0.3 * torch.exp(-K / 8), 0)
    torch.testing.assert_close(out.best[0, :, 0, 0], 4.2 + east)
    torch.testing.assert_close(out.mean[0, 0, :, 0], out.best[0, :, 0])  # zero anchors
    with torch.no_grad():  # and with trained-looking weights, the whole head is equivariant
        for p in m.parameters():
            p.add_(torch.randn_like(p) * 0.05)
        pos, present = scene(seed=5)
        a = m.modes(m.observe(pos, present)[0])
        b = m.modes(m.observe(moved(pos), present)[0])
    torch.testing.assert_close(b.best, moved(a.best), atol=1e-5, rtol=0)
    torch.testing.assert_close(b.mean, moved(a.mean), atol=1e-5, rtol=0)


def test_the_checkpoint_carries_the_relaxation(tmp_path):
    m = _relaxed_model()
    save_checkpoint(tmp_path / "r.pt", m.float(), fold="eth")
    back = load_model(tmp_path / "r.pt")
    assert back.cfg.base == "relax"
    torch.testing.assert_close(back.modes_head.relax, torch.tensor([0.3, 8.0]))


@pytest.mark.parametrize("base", ["cv", "relax"])
def test_a_constant_velocity_head_has_no_relaxation_to_load(base):
    m = build_model(ModelConfig(head="modes", base=base))
    assert ("modes_head.relax" in m.state_dict()) == (base == "relax")
    if base == "relax":  # a head never fitted is constant velocity
        assert math.isinf(float(m.modes_head.relax[0]))

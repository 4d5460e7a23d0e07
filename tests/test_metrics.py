"""ADE, FDE, best-of-K (both conventions), constant velocity, mixture NLL and ellipse
calibration on hand-computed cases and reference computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from sattn.model.metrics import (
    ELLIPSE_CALIBRATED,
    ade_fde,
    best_of_k,
    best_of_k_field,
    calibrating_scales,
    constant_velocity,
    ellipse_shares,
    mixture_levels,
    mixture_nll,
)
from sattn.model.network import gaussian_nll


def test_ade_fde_hand_computed() -> None:
    truth = np.zeros((2, 3, 2))
    pred = np.array([[[3, 4], [0, 0], [0, 1]], [[1, 0], [1, 0], [1, 0]]], dtype=float)
    ade, fde = ade_fde(pred, truth, np.ones((2, 3), dtype=bool))
    np.testing.assert_allclose(ade, [2.0, 1.0])
    np.testing.assert_allclose(fde, [1.0, 1.0])


def test_ade_fde_use_only_valid_steps_and_the_last_valid_one() -> None:
    truth = np.zeros((1, 4, 2))
    pred = np.array([[[1, 0], [2, 0], [9, 9], [9, 9]]], dtype=float)
    valid = np.array([[True, True, False, False]])
    ade, fde = ade_fde(pred, truth, valid)
    np.testing.assert_allclose(ade, [1.5])
    np.testing.assert_allclose(fde, [2.0])
    with pytest.raises(ValueError):
        ade_fde(pred, truth, np.zeros((1, 4), dtype=bool))


def test_best_of_k_takes_least_ade_sample_and_its_own_fde() -> None:
    truth = np.zeros((1, 2, 2))
    samples = np.array([[[[1, 0], [1, 0]],  # ADE 1, FDE 1
                         [[0, 0], [1.5, 0]],  # ADE 0.75, FDE 1.5 (best ADE)
                         [[2, 0], [0.1, 0]]]])  # ADE 1.05, FDE 0.1 (best FDE, not chosen)
    ade, fde = best_of_k(samples, truth, np.ones((1, 2), dtype=bool))
    np.testing.assert_allclose(ade, [0.75])
    np.testing.assert_allclose(fde, [1.5])


def test_constant_velocity_repeats_last_displacement() -> None:
    obs = np.array([[[0, 0], [1, 0], [3, 1]]], dtype=float)
    pred = constant_velocity(obs, np.ones((1, 3), dtype=bool), steps=3)
    np.testing.assert_allclose(pred[0], [[5, 2], [7, 3], [9, 4]])


def test_constant_velocity_agent_seen_once_stands_still() -> None:
    obs = np.array([[[0, 0], [4, 4]]], dtype=float)
    pred = constant_velocity(obs, np.array([[False, True]]), steps=2)
    np.testing.assert_allclose(pred[0], [[4, 4], [4, 4]])


def test_best_of_k_field_takes_least_ade_and_least_fde_separately() -> None:
    truth = np.zeros((1, 2, 2))
    samples = np.array([[[[1, 0], [1, 0]], [[0, 0], [1.5, 0]], [[2, 0], [0.1, 0]]]])
    ade, fde = best_of_k_field(samples, truth, np.ones((1, 2), dtype=bool))
    np.testing.assert_allclose(ade, [0.75])
    np.testing.assert_allclose(fde, [0.1])  # from another sample than the least ADE


def test_best_of_k_field_matches_a_loop_and_bounds_ours() -> None:
    rng = np.random.default_rng(0)
    a, k, s = 30, 6, 5
    samples, truth = rng.normal(size=(a, k, s, 2)), rng.normal(size=(a, s, 2))
    valid = rng.random((a, s)) < 0.7
    valid[:, 0] = True
    ade, fde = best_of_k_field(samples, truth, valid)
    for i in range(a):
        steps = [t for t in range(s) if valid[i, t]]
        errs = [[math.dist(samples[i, j, t], truth[i, t]) for t in steps] for j in range(k)]
        assert ade[i] == pytest.approx(min(sum(e) / len(e) for e in errs))
        assert fde[i] == pytest.approx(min(e[-1] for e in errs))
    ours_ade, ours_fde = best_of_k(samples, truth, valid)
    np.testing.assert_allclose(ade, ours_ade)
    assert (fde <= ours_fde).all() and (fde < ours_fde).any()


def _gaussian(rng: np.random.Generator, shape: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    """Random mean (*shape, 2), sigma (*shape, 2), rho (*shape)."""
    return (rng.normal(0, 2, (*shape, 2)), rng.uniform(0.1, 1.5, (*shape, 2)),
            rng.uniform(-0.9, 0.9, shape))


def _nll_by_hand(x: np.ndarray, mean: np.ndarray, sigma: np.ndarray, rho: float) -> float:
    """-log N(x; mean, Sigma) from the covariance matrix, nats."""
    sx, sy = sigma
    cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    d = x - mean
    return float(0.5 * d @ np.linalg.inv(cov) @ d + math.log(2 * math.pi)
                 + 0.5 * math.log(np.linalg.det(cov)))


def test_mixture_nll_of_one_mode_is_the_mean_per_step_gaussian_nll() -> None:
    rng = np.random.default_rng(1)
    a, s = 8, 12
    truth = rng.normal(0, 2, (a, s, 2))
    mean, sigma, rho = _gaussian(rng, (a, 1, s))
    valid = rng.random((a, s)) < 0.6
    valid[:, 3] = True
    nll = mixture_nll(truth, np.ones((a, 1)), mean, sigma, rho, valid)
    for i in range(a):
        per_step = [_nll_by_hand(truth[i, t], mean[i, 0, t], sigma[i, 0, t], rho[i, 0, t])
                    for t in range(s) if valid[i, t]]
        assert nll[i] == pytest.approx(np.mean(per_step), rel=1e-10)
    torch_nll = gaussian_nll(*(torch.from_numpy(v) for v in (truth, mean[:, 0], sigma[:, 0],
                                                              rho[:, 0]))).numpy()  # (A, S)
    np.testing.assert_allclose(nll, (torch_nll * valid).sum(1) / valid.sum(1), rtol=1e-5)


def test_mixture_nll_combines_modes_and_rewards_a_mode_on_the_truth() -> None:
    rng = np.random.default_rng(2)
    a, s = 5, 12
    truth = rng.normal(0, 2, (a, s, 2))
    valid = np.ones((a, s), dtype=bool)
    mean, sigma, rho = _gaussian(rng, (a, 2, s))
    p = np.full((a, 2), 0.5)
    before = mixture_nll(truth, p, mean, sigma, rho, valid)
    onto = mean.copy()
    onto[:, 1] = truth
    after = mixture_nll(truth, p, onto, sigma, rho, valid)
    assert (after < before).all()
    # the mixture: -log(p1 L1 + p2 L2) / S, each L a product over the steps (in logs: far modes
    # have likelihoods under the smallest float)
    log_lik = [-s * mixture_nll(truth, np.ones((a, 1)), mean[:, [j]], sigma[:, [j]], rho[:, [j]],
                                valid) for j in range(2)]
    np.testing.assert_allclose(before, -np.logaddexp(*(np.log(0.5) + ll for ll in log_lik)) / s,
                               rtol=1e-9)
    # a mode of probability 0 changes nothing; two copies of a mode are that mode
    one = mixture_nll(truth, np.ones((a, 1)), mean[:, :1], sigma[:, :1], rho[:, :1], valid)
    np.testing.assert_allclose(mixture_nll(truth, np.array([[1.0, 0.0]] * a), mean, sigma, rho,
                                           valid), one, rtol=1e-12)
    twice = lambda x: np.concatenate([x[:, :1], x[:, :1]], 1)  # noqa: E731
    np.testing.assert_allclose(mixture_nll(truth, p, twice(mean), twice(sigma), twice(rho),
                                           valid), one, rtol=1e-12)


def test_mixture_nll_is_finite_far_from_every_mode() -> None:
    truth = np.full((1, 12, 2), 1e3)
    mean, sigma, rho = np.zeros((1, 3, 12, 2)), np.full((1, 3, 12, 2), 0.01), np.zeros((1, 3, 12))
    nll = mixture_nll(truth, np.full((1, 3), 1 / 3), mean, sigma, rho, np.ones((1, 12), bool))
    assert np.isfinite(nll).all() and nll[0] > 1e9


def test_ellipse_shares_of_draws_from_the_gaussian_itself() -> None:
    rng = np.random.default_rng(3)
    a, s = 200_000, 12
    mean = np.broadcast_to(np.linspace([1.0, -2.0], [5.0, 3.0], s), (a, s, 2))
    sigma = np.broadcast_to(np.linspace([0.1, 0.3], [2.0, 0.8], s), (a, s, 2))
    rho = np.broadcast_to(np.linspace(-0.8, 0.7, s), (a, s))
    z = rng.standard_normal((a, s, 2))
    truth = np.stack([mean[..., 0] + sigma[..., 0] * z[..., 0],
                      mean[..., 1] + sigma[..., 1] * (rho * z[..., 0]
                                                      + np.sqrt(1 - rho**2) * z[..., 1])], -1)
    shares = ellipse_shares(truth, mean, sigma, rho, np.ones((a, s), bool))
    assert set(shares) == {2, 5, 11}
    for step in shares.values():
        assert step[1] == pytest.approx(ELLIPSE_CALIBRATED[1], abs=0.005)  # 0.5 points
        assert step[2] == pytest.approx(ELLIPSE_CALIBRATED[2], abs=0.005)
    assert ELLIPSE_CALIBRATED[1] == pytest.approx(0.3935, abs=1e-4)
    assert ELLIPSE_CALIBRATED[2] == pytest.approx(0.8647, abs=1e-4)
    narrow = ellipse_shares(truth, mean, sigma / 2, rho, np.ones((a, s), bool), steps=(11,))
    assert narrow[11][1] < 0.2  # overconfident: too few truths inside


def test_ellipse_shares_hand_made() -> None:
    mean, sigma, rho = np.zeros((4, 3, 2)), np.ones((4, 3, 2)), np.zeros((4, 3))
    truth = np.zeros((4, 3, 2))
    truth[:, 2, 0] = [0.5, 1.0, 1.5, 3.0]  # squared distances 0.25, 1, 2.25, 9
    valid = np.ones((4, 3), bool)
    valid[3, 1] = False
    valid[:, 0] = False
    shares = ellipse_shares(truth, mean, sigma, rho, valid, steps=(0, 1, 2))
    assert math.isnan(shares[0][1]) and math.isnan(shares[0][2])  # no valid truth
    assert shares[1] == {1: 1.0, 2: 1.0}
    assert shares[2] == {1: 0.5, 2: 0.75}
    rho[:, 2] = 0.5  # correlated: squared distances 1/3, 4/3, 4 (on the edge) and 16/3
    truth[:, 2] = [[0.5, 0.5], [1.0, 1.0], [1.0, -1.0], [2.0, 0.0]]
    assert ellipse_shares(truth, mean, sigma, rho, valid, steps=(2,)) == {2: {1: 0.25, 2: 0.75}}


def test_calibrating_scales_undo_a_served_gaussian_too_wide_step_by_step() -> None:
    rng = np.random.default_rng(4)
    a, s = 100_000, 3
    mean, rho = np.zeros((a, s, 2)), np.full((a, s), 0.4)
    sigma = np.broadcast_to(np.array([0.5, 1.0]), (a, s, 2))
    z = rng.standard_normal((a, s, 2))
    truth = np.stack([sigma[..., 0] * z[..., 0],
                      sigma[..., 1] * (0.4 * z[..., 0] + np.sqrt(1 - 0.16) * z[..., 1])], -1)
    valid = np.ones((a, s), bool)
    wide = sigma * np.array([2.5, 1.0, 0.5])[None, :, None]  # too wide, right, too narrow
    c = calibrating_scales(truth, mean, wide, rho, valid)
    np.testing.assert_allclose(c, [0.4, 1.0, 2.0], rtol=0.02)
    shares = ellipse_shares(truth, mean, c[None, :, None] * wide, rho, valid, steps=(0, 1, 2))
    for step in shares.values():  # a Gaussian error: both radii right at once
        assert step[1] == pytest.approx(ELLIPSE_CALIBRATED[1], abs=0.01)
        assert step[2] == pytest.approx(ELLIPSE_CALIBRATED[2], abs=0.01)
    valid[:, 1] = False  # a step with no valid truth keeps its sigmas
    assert calibrating_scales(truth, mean, wide, rho, valid)[1] == 1.0


def test_calibrating_scales_of_a_heavy_tailed_error_miss_both_radii_alike() -> None:
    rng = np.random.default_rng(5)
    a = 100_000
    z = rng.standard_normal((a, 1, 2)) * np.where(rng.random((a, 1, 1)) < 0.8, 0.3, 3.0)
    mean, sigma, rho = np.zeros((a, 1, 2)), np.ones((a, 1, 2)), np.zeros((a, 1))
    valid = np.ones((a, 1), bool)
    c = calibrating_scales(z, mean, sigma, rho, valid)
    shares = ellipse_shares(z, mean, c[None, :, None] * sigma, rho, valid, steps=(0,))[0]
    miss1, miss2 = shares[1] - ELLIPSE_CALIBRATED[1], shares[2] - ELLIPSE_CALIBRATED[2]
    assert miss1 > 0.02 and miss2 < -0.02  # peaked: too many near, too few at 2 sigma
    assert abs(miss1) == pytest.approx(abs(miss2), abs=0.01)  # the larger miss made least


def test_mixture_levels_of_truths_drawn_from_the_mixture_are_uniform() -> None:
    rng = np.random.default_rng(6)
    a, s = 20_000, 3
    p = np.tile([0.7, 0.3], (a, 1))
    mean = np.zeros((a, 2, s, 2))
    mean[:, 1, :, 0] = 3.0  # two modes 3 m apart
    sigma = np.broadcast_to(np.array([0.5, 1.0]), (a, 2, s, 2)).copy()
    rho = np.full((a, 2, s), 0.3)
    mode = (rng.random(a) > 0.7).astype(int)
    mu, sd = mean[np.arange(a), mode], sigma[np.arange(a), mode]
    z = rng.standard_normal((a, s, 2))
    truth = np.stack([mu[..., 0] + sd[..., 0] * z[..., 0],
                      mu[..., 1] + sd[..., 1] * (0.3 * z[..., 0] + np.sqrt(0.91) * z[..., 1])], -1)
    levels = mixture_levels(truth, p, mean, sigma, rho, steps=(0, 2), draws=200)
    assert levels.shape == (a, 2)
    for q in (0.1, 0.393, 0.5, 0.865):  # calibrated: a share q inside the smallest q region
        assert (levels <= q).mean() == pytest.approx(q, abs=0.015)
    wide = mixture_levels(truth, p, mean, 2 * sigma, rho, steps=(0,), draws=200)
    assert (wide <= 0.393).mean() > 0.6  # too wide a mixture holds too many
    one = mixture_levels(truth, np.tile([1.0, 0.0], (a, 1)), mean, sigma, rho, steps=(0,))
    assert (one <= 0.865).mean() < 0.75  # missing a mode leaves its futures outside

"""Split-conformal levels: the factors, their interpolation, how the checkpoints store them and
which held-out scenes fitted each, and the shares `sattn evaluate` reports."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from sattn.model.baselines import build_model
from sattn.model.checkpoint import (
    LEVEL_GRID,
    LevelScales,
    default_checkpoint,
    load_checkpoint,
    load_levels,
    save_checkpoint,
    store_levels,
)
from sattn.model.data import FOLDS, split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.metrics import conformal_scales, level_shares
from sattn.model.network import ModelConfig


def _draws(a: int, s: int, seed: int) -> tuple[np.ndarray, ...]:
    """Truths (A, S, 2) drawn from the Gaussian (0, sigma, rho = 0.4)."""
    rng = np.random.default_rng(seed)
    mean, rho = np.zeros((a, s, 2)), np.full((a, s), 0.4)
    sigma = np.broadcast_to(np.array([0.5, 1.0]), (a, s, 2)).copy()
    z = rng.standard_normal((a, s, 2))
    truth = np.stack([sigma[..., 0] * z[..., 0],
                      sigma[..., 1] * (0.4 * z[..., 0] + np.sqrt(1 - 0.16) * z[..., 1])], -1)
    return truth, mean, sigma, rho, np.ones((a, s), bool)


def test_conformal_factors_of_a_right_gaussian_are_its_radii_and_undo_a_wrong_one() -> None:
    truth, mean, sigma, rho, valid = _draws(100_000, 3, 1)
    levels = np.array([0.5, 0.9, 0.95])
    radius = np.sqrt(-2 * np.log1p(-levels))  # a bivariate Gaussian's
    k = conformal_scales(truth, mean, sigma, rho, valid, levels)
    np.testing.assert_allclose(k, np.repeat(radius[:, None], 3, 1), rtol=0.02)
    wide = sigma * np.array([2.0, 1.0, 0.5])[None, :, None]
    k = conformal_scales(truth, mean, wide, rho, valid, levels)
    np.testing.assert_allclose(k, radius[:, None] * [0.5, 1.0, 2.0], rtol=0.02)
    # the shares inside those regions, on fresh draws: the levels
    t2, *_ = _draws(100_000, 3, 2)
    np.testing.assert_allclose(level_shares(t2, mean, wide, rho, valid, k, (0, 1, 2)),
                               np.repeat(levels[:, None], 3, 1), atol=0.01)


def test_conformal_factors_take_the_finite_sample_rank_and_only_valid_truths() -> None:
    truth = np.zeros((4, 1, 2))
    truth[:, 0, 0] = [1.0, 2.0, 3.0, 100.0]
    mean, sigma, rho = np.zeros((4, 1, 2)), np.ones((4, 1, 2)), np.zeros((4, 1))
    valid = np.array([[True], [True], [True], [False]])  # the far one does not count
    k = conformal_scales(truth, mean, sigma, rho, valid, np.array([0.2, 0.5, 0.9]))
    np.testing.assert_allclose(k[:, 0], [1.0, 2.0, 3.0])  # ranks ceil(4 p), at most 3
    none = conformal_scales(truth, mean, sigma, rho, np.zeros((4, 1), bool), np.array([0.5]))
    assert math.isnan(none[0, 0])


def _table() -> LevelScales:
    grid = np.asarray(LEVEL_GRID)
    radius = np.sqrt(-2 * np.log1p(-grid))
    return LevelScales(LEVEL_GRID, tuple(tuple(r * f for f in (1.0, 2.0)) for r in radius),
                       "test")


def test_levels_between_and_beyond_the_grid_follow_a_gaussian_shape() -> None:
    t = _table()
    np.testing.assert_allclose(t.at([0.9, 0.5]), [t.scale[89], t.scale[49]], rtol=1e-12)
    # a Gaussian's own radii come back at any level, inside the grid or past either end
    for p in (0.123, 0.001, 0.9975, 0.9999):
        r = math.sqrt(-2 * math.log1p(-p))
        np.testing.assert_allclose(t.at([p])[0], [r, 2 * r], rtol=1e-9)
    k = np.array(t.at(np.linspace(0.001, 0.999, 200)))[:, 0]
    assert (np.diff(k) > 0).all()


def test_factors_are_stored_beside_the_weights_which_stay_as_they_were(tmp_path: Path) -> None:
    path = tmp_path / "m.pt"
    model = build_model(ModelConfig(head="modes", modes=4, anchor_bins=2))
    save_checkpoint(path, model, fold="test")
    assert load_levels(path) is None
    before = load_checkpoint(path)
    store_levels(path, _table())
    after = load_checkpoint(path)
    assert load_levels(path) == _table()
    assert after["config"] == before["config"] and after["fold"] == "test"
    for name, w in before["state_dict"].items():
        assert torch.equal(after["state_dict"][name], w)
    bad = LevelScales((0.5,), ((math.nan,),), "test")
    with pytest.raises(ValueError):
        store_levels(path, bad)


def test_no_shipped_checkpoint_is_calibrated_on_its_own_test_scene() -> None:
    for fold in FOLDS:
        levels = load_levels(default_checkpoint(fold))
        assert levels is not None and levels.p == LEVEL_GRID
        used = levels.fitted_on.split(": ")[1].split(", ")
        assert sorted(used) == sorted(f for f in FOLDS if f != fold)
        assert len(levels.scale) == len(LEVEL_GRID) and len(levels.scale[0]) == 12
    served = load_levels(default_checkpoint("all"))
    assert served is not None and sorted(served.fitted_on.split(": ")[1].split(", ")) == sorted(
        FOLDS)
    k = np.asarray(served.scale)
    assert (np.diff(k, axis=0) >= 0).all() and (k > 0).all()


def test_evaluate_reports_the_share_inside_each_level() -> None:
    path = default_checkpoint("zara1")
    windows = split_windows("zara1", "test", "sgan", stride=20)
    from sattn.model.checkpoint import load_model

    model, levels = load_model(path), load_levels(path)
    assert levels is not None
    g: dict[str, np.ndarray] = {}
    r = evaluate_windows(model, windows, samples=0, mixture_draws=0, levels=levels,
                         collect=g)["model"]
    want = level_shares(g["truth"], g["mean"], g["sigma"], g["rho"], g["valid"],
                        np.asarray(levels.at([0.5, 0.9, 0.95])))
    for i, p in enumerate((0.5, 0.9, 0.95)):
        for j, t in enumerate(("1.2", "2.4", "4.8")):
            assert r[f"level{p:g}_{t}s"] == pytest.approx(want[i, j])
    assert "level0.9_1.2s" not in evaluate_windows(model, windows, samples=0,
                                                   mixture_draws=0)["model"]

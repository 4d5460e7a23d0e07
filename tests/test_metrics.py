"""ADE, FDE, best-of-K and constant velocity on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from sattn.model.metrics import ade_fde, best_of_k, constant_velocity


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

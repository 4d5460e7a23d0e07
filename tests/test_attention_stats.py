"""The attention statistics on hand-built scenes where the answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from tests.script_loader import load_script

stats = load_script("research/attention/attention_stats.py")
Pairs, binned_mean, pair_features = stats.Pairs, stats.binned_mean, stats.pair_features
spearman, summarize = stats.spearman, stats.summarize


def test_pair_features_of_a_hand_built_scene() -> None:
    t = np.arange(8, dtype=float)[:, None]
    a = np.concatenate([0 * t, 0 * t], 1)  # stands at the origin
    b = np.concatenate([5 + 0.4 * (7 - t), 0 * t], 1)  # walks towards a at 1 m/s, 5 m away now
    c = np.concatenate([0 * t, 3 - 0.2 * (7 - t)], 1)  # walks away from a at 0.5 m/s, 3 m away
    d = np.concatenate([0 * t + 1, 0 * t + 1], 1)  # only seen at the present
    obs = np.stack([a, b, c, d], 1)  # (8, 4, 2)
    present = np.ones((8, 4), bool)
    present[:7, 3] = False
    dist, closing, speed = pair_features(obs, present)
    assert dist[0, 1] == pytest.approx(5.0) and dist[0, 2] == pytest.approx(3.0)
    assert closing[0, 1] == pytest.approx(1.0)  # b approaches a
    assert closing[1, 0] == pytest.approx(1.0)  # symmetric
    assert closing[0, 2] == pytest.approx(-0.5)  # c recedes
    assert speed[:3] == pytest.approx([0.0, 1.0, 0.5])
    assert np.isnan(speed[3]) and np.isnan(closing[0, 3])  # no velocity for a newcomer
    assert dist[0, 3] == pytest.approx(np.sqrt(2))


def test_spearman_with_ties_and_nan() -> None:
    assert spearman(np.array([1.0, 2, 3, 4]), np.array([10.0, 9, 1, 0])) == pytest.approx(-1.0)
    # ranks x (0, 1.5, 1.5, 3), y (0, 1, 2, 3): r = 4.5 / sqrt(4.5 * 5)
    r = spearman(np.array([1.0, 2, 2, 3, np.nan]), np.array([1.0, 2, 3, 4, 5]))
    assert r == pytest.approx(4.5 / np.sqrt(22.5))
    assert np.isnan(spearman(np.array([1.0, 1.0]), np.array([1.0, 2.0])))


def test_binned_mean() -> None:
    rows = binned_mean(np.array([0.5, 1.5, 1.7, 5.0]), np.array([1.0, 2.0, 4.0, 8.0]),
                       [0, 1, 2, np.inf])
    assert [r["n"] for r in rows] == [1, 2, 1]
    assert [r["mean"] for r in rows] == [1.0, 3.0, 8.0]


def _pairs(rows: list[tuple[int, int, float, float, float, float]]) -> Pairs:
    """rows of (window, target, weight, distance, closing, speed); the count is per target."""
    a = np.array(rows, dtype=float)
    key = a[:, 0] * 1000 + a[:, 1]
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    return Pairs(a[:, 0].astype(int), a[:, 1].astype(int), np.arange(len(a)), a[:, 2],
                 counts[inv], a[:, 3], a[:, 4], a[:, 5], np.full(len(a), 20),
                 np.ones(len(a)))


def test_summary_of_a_scene_where_near_movers_get_the_weight() -> None:
    p = _pairs([
        # window 0, target 1: three neighbours, weight falls with distance; the stationary one
        # (speed 0.05) is the farthest
        (0, 1, 0.6, 1.0, 0.5, 1.0), (0, 1, 0.3, 3.0, 0.0, 1.2), (0, 1, 0.1, 6.0, -1.0, 0.05),
        # window 1, target 2: the same pattern, with a far approaching neighbour above a far
        # receding one
        (1, 2, 0.5, 2.0, 0.2, 1.0), (1, 2, 0.3, 5.0, 1.0, 1.0), (1, 2, 0.2, 7.0, -0.5, 0.0),
    ])
    s = summarize(p)
    assert s["targets"] == 2 and s["pairs"] == 6
    assert s["spearman_distance_within"] == pytest.approx(-1.0)
    assert s["spearman_distance"] < -0.8
    assert s["stationary"]["n"] == 2 and s["moving"]["n"] == 4
    assert s["stationary"]["mean"] == pytest.approx(np.mean([0.3, 0.6]))  # w * m, m = 3
    assert s["stationary_below_moving"] == {"targets": 2, "fraction": 1.0}
    assert s["near_stationary"]["n"] == 0 and s["near_moving"]["n"] == 2  # under 3 m
    assert s["far_approaching"]["n"] == 1 and s["far_approaching"]["mean"] == pytest.approx(0.9)
    assert s["far_receding"]["n"] == 2
    assert s["far_receding_below_approaching"] == {"targets": 1, "fraction": 1.0}
    assert [r["n"] for r in s["by_distance"]][:4] == [0, 1, 1, 1]  # [0, 1), [1, 2), ... m

"""Agent frame, residual futures, k-means anchors: hand-made cases, equivariance, real ETH data."""

from __future__ import annotations

import dataclasses
import io
import math
from typing import get_args

import numpy as np
import pytest
import torch
from sattn.model.anchors import (
    BINS,
    MIN_HEADING_M,
    Anchors,
    Heading,
    agent_frame,
    anchor_futures,
    constant_velocity_agent,
    fit_anchors,
    kmeans,
    residual_futures,
    scored_tracks,
    to_agent,
    to_world,
)
from sattn.model.data import OBS_LEN, PRED_LEN, SEQ_LEN, Window, split_windows
from sattn.model.metrics import ade_fde, best_of_k, best_of_k_field, constant_velocity

HEADINGS: tuple[Heading, ...] = get_args(Heading)


def window(positions: np.ndarray, present: np.ndarray | None = None,
           scored: np.ndarray | None = None) -> Window:
    """A window from positions (20, N, 2) metres."""
    n = positions.shape[1]
    present = np.ones((SEQ_LEN, n), bool) if present is None else present
    scored = np.ones(n, bool) if scored is None else scored
    return Window("hand", 0, np.arange(n), positions, present, scored)


def rotation(theta: float) -> np.ndarray:
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


@pytest.mark.parametrize("heading", HEADINGS)
def test_walking_along_y_has_zero_residual(heading: Heading) -> None:
    t = np.arange(SEQ_LEN, dtype=float)
    pos = np.stack([np.full(SEQ_LEN, 3.0), -2.0 + 0.45 * t], -1)[:, None]  # (20, 1, 2): +y
    origin, rot, speed = agent_frame(pos[:OBS_LEN].transpose(1, 0, 2),
                                     np.ones((1, OBS_LEN), bool), heading)
    np.testing.assert_allclose(origin, [[3.0, -2.0 + 0.45 * 7]])
    np.testing.assert_allclose(rot[0], [[0, 1], [-1, 0]], atol=1e-15)  # +y becomes +x
    np.testing.assert_allclose(speed, [0.45])
    res, sp = residual_futures([window(pos)], heading)
    assert res.shape == (1, PRED_LEN, 2)
    np.testing.assert_allclose(res, 0.0, atol=1e-12)
    np.testing.assert_allclose(sp, [0.45])


def test_agent_frame_puts_the_heading_on_x_and_the_present_at_the_origin() -> None:
    rng = np.random.default_rng(1)
    obs = np.cumsum(rng.normal(0.3, 0.2, (50, OBS_LEN, 2)), axis=1)
    valid = np.ones((50, OBS_LEN), bool)
    valid[:10, :3] = False  # late arrivals: the heading starts at their first valid step
    obs[~valid] = 1e6  # what is not observed must not matter
    origin, rot, speed = agent_frame(obs, valid)
    first = valid.argmax(1)
    d = obs[:, -1] - obs[np.arange(50), first]
    np.testing.assert_allclose(np.einsum("aij,aj->ai", rot, d)[:, 1], 0.0, atol=1e-12)
    assert (np.einsum("aij,aj->ai", rot, d)[:, 0] > 0).all()
    np.testing.assert_allclose(np.einsum("aij,akj->aik", rot, rot), np.eye(2)[None].repeat(50, 0),
                               atol=1e-12)  # orthonormal
    np.testing.assert_allclose(np.linalg.det(rot), 1.0)  # a rotation, no reflection
    np.testing.assert_allclose(to_agent(obs[:, -1], origin, rot), 0.0, atol=1e-9)
    np.testing.assert_allclose(speed, np.linalg.norm(obs[:, -1] - obs[:, -2], axis=-1))


def test_last_heading_gives_metrics_constant_velocity() -> None:
    rng = np.random.default_rng(2)
    obs = np.cumsum(rng.normal(0.0, 0.4, (40, OBS_LEN, 2)), axis=1)
    valid = np.ones((40, OBS_LEN), bool)
    zero = Anchors(np.array(BINS), np.zeros((len(BINS) - 1, 3, PRED_LEN, 2)), "last")
    fut = anchor_futures(zero, obs, valid)  # (40, 3, 12, 2)
    for j in range(3):
        np.testing.assert_allclose(fut[:, j], constant_velocity(obs, valid), atol=1e-12)


def test_slow_walker_rule_identity_below_a_millimetre() -> None:
    obs = np.zeros((3, OBS_LEN, 2))
    obs[0] = [5.0, 5.0]  # standing still
    obs[1] = [1.0, 2.0]
    obs[1, -1] += [0.0, 0.5 * MIN_HEADING_M]  # moved under a millimetre
    obs[2] = [7.0, 7.0]  # seen once, at the present
    valid = np.ones((3, OBS_LEN), bool)
    valid[2, :-1] = False
    for heading in HEADINGS:
        origin, rot, speed = agent_frame(obs, valid, heading)
        np.testing.assert_array_equal(rot, np.eye(2)[None].repeat(3, 0))
        np.testing.assert_allclose(speed, [0.0, 0.5 * MIN_HEADING_M, 0.0])
        np.testing.assert_allclose(origin, obs[:, -1])
    with pytest.raises(ValueError):
        agent_frame(obs, ~valid)  # the present must be observed


def test_to_world_inverts_to_agent() -> None:
    rng = np.random.default_rng(3)
    obs = rng.normal(0, 3, (7, OBS_LEN, 2))
    origin, rot, _ = agent_frame(obs, np.ones((7, OBS_LEN), bool))
    x = rng.normal(0, 10, (7, 4, 5, 2))  # (A, ..., 2)
    np.testing.assert_allclose(to_world(to_agent(x, origin, rot), origin, rot), x, atol=1e-12)
    np.testing.assert_allclose(to_agent(to_world(x, origin, rot), origin, rot), x, atol=1e-12)
    np.testing.assert_allclose(to_world(x[:, 0, 0], origin, rot),
                               to_world(x, origin, rot)[:, 0, 0])  # (A, 2) works too


def test_residual_futures_keep_scored_agents_present_now_and_in_all_future_steps() -> None:
    t = np.arange(SEQ_LEN, dtype=float)
    pos = np.stack([np.stack([0.4 * t, np.full(SEQ_LEN, float(i))], -1) for i in range(4)], 1)
    present = np.ones((SEQ_LEN, 4), bool)
    present[OBS_LEN + 3, 1] = False  # misses a future step
    present[OBS_LEN - 1, 2] = False  # not seen at the present
    scored = np.array([True, True, True, False])  # agent 3 is context only
    obs, valid, fut = scored_tracks([window(pos, present, scored)])
    assert obs.shape == (1, OBS_LEN, 2) and valid.shape == (1, OBS_LEN)
    assert fut.shape == (1, PRED_LEN, 2)
    np.testing.assert_allclose(fut[0], pos[OBS_LEN:, 0])
    res, speeds = residual_futures([window(pos, present, scored)] * 3)
    assert res.shape == (3, PRED_LEN, 2) and speeds.shape == (3,)
    res, speeds = residual_futures([])
    assert res.shape == (0, PRED_LEN, 2) and speeds.shape == (0,)


@pytest.fixture(scope="module")
def eth_val() -> list[Window]:
    return split_windows("eth", "val", "sgan", stride=4)


@pytest.mark.parametrize("heading", HEADINGS)
def test_rotating_a_window_rotates_anchor_futures_and_keeps_residuals(
    eth_val: list[Window], heading: Heading
) -> None:
    windows = [dataclasses.replace(w, positions=w.positions.astype(np.float64)) for w in eth_val]
    r, shift = rotation(2.1), np.array([-40.0, 13.0])
    turned = [dataclasses.replace(w, positions=w.positions @ r.T + shift) for w in windows]
    res, speeds = residual_futures(windows, heading)
    res_t, speeds_t = residual_futures(turned, heading)
    obs, valid, _ = scored_tracks(windows)
    moved = np.linalg.norm(obs[:, -1] - obs[:, 0], axis=-1) >= MIN_HEADING_M  # the slow-walker
    assert 0.9 < moved.mean() < 1.0  # rule keeps standing people in the world frame
    np.testing.assert_allclose(res_t[moved], res[moved], atol=1e-9)
    np.testing.assert_allclose(speeds_t, speeds, atol=1e-9)
    anchors = fit_anchors(res, speeds, k=5, heading=heading, iters=10)
    fut = anchor_futures(anchors, obs, valid)  # (A, 5, 12, 2)
    fut_t = anchor_futures(anchors, *scored_tracks(turned)[:2])
    np.testing.assert_allclose(fut_t[moved], fut[moved] @ r.T + shift, atol=1e-9)


def test_kmeans_finds_two_separated_blobs() -> None:
    rng = np.random.default_rng(4)
    a = rng.normal([0.0, 0.0, 1.0], 0.1, (300, 3))
    b = rng.normal([10.0, -5.0, 2.0], 0.1, (200, 3))
    x = rng.permutation(np.concatenate([a, b]))
    centres, labels = kmeans(x, 2, np.random.default_rng(0))
    first = int(np.argmin(np.linalg.norm(centres - a.mean(0), axis=-1)))
    np.testing.assert_allclose(centres[first], a.mean(0), atol=1e-12)
    np.testing.assert_allclose(centres[1 - first], b.mean(0), atol=1e-12)
    assert np.bincount(labels).tolist() == sorted([300, 200], reverse=first == 0)
    again, _ = kmeans(x, 2, np.random.default_rng(0))
    np.testing.assert_array_equal(again, centres)  # fixed by the seed
    with pytest.raises(ValueError):
        kmeans(x[:1], 2, np.random.default_rng(0))


def test_fit_anchors_per_bin_sorted_by_share_and_flipped() -> None:
    rng = np.random.default_rng(5)
    up = np.zeros((PRED_LEN, 2))
    up[:, 1] = np.linspace(0.1, 1.2, PRED_LEN)  # drifts left
    ahead = np.zeros((PRED_LEN, 2))
    ahead[:, 0] = np.linspace(-0.2, -2.4, PRED_LEN)  # slows down
    res = np.concatenate([up + rng.normal(0, 0.01, (60, PRED_LEN, 2)),
                          ahead + rng.normal(0, 0.01, (40, PRED_LEN, 2)),
                          3 * up + rng.normal(0, 0.01, (30, PRED_LEN, 2))])
    speeds = np.concatenate([np.full(100, 0.05), np.full(30, 0.4)])
    a = fit_anchors(res, speeds, k=2, bins=(0.0, 0.1, np.inf), flip=False)
    assert a.centres.shape == (2, 2, PRED_LEN, 2) and a.k == 2
    np.testing.assert_allclose(a.centres[0, 0], res[:60].mean(0), atol=1e-12)  # 60 before 40
    np.testing.assert_allclose(a.centres[0, 1], res[60:100].mean(0), atol=1e-12)
    flipped = fit_anchors(res[100:], speeds[100:], k=2, bins=(0.0, 0.1, np.inf)[1:], flip=True)
    c = flipped.centres[0]  # +y drift and its mirror image
    np.testing.assert_allclose(c[0] * [1, -1], c[1], atol=1e-12)
    np.testing.assert_allclose(np.abs(c[0]), np.abs(res[100:].mean(0)), atol=1e-12)
    with pytest.raises(ValueError, match="fewer than k"):
        fit_anchors(res, speeds, k=2, bins=(0.0, 0.1, 0.2, np.inf))  # an empty middle bin


def test_for_speeds_picks_bins_at_the_edges() -> None:
    edges = np.array(BINS)
    centres = np.arange(len(edges) - 1, dtype=float)[:, None, None, None] * np.ones((1, 3, 12, 2))
    a = Anchors(edges, centres)
    speeds = np.array([0.0, 0.0999, 0.1, 0.1001, 0.3, 0.3001, 0.6, 0.6001, 7.0, -0.5])
    bins = [0, 0, 0, 1, 1, 2, 2, 3, 3, 0]  # an inner edge belongs to the bin below it
    np.testing.assert_array_equal(a.bin_of(speeds), bins)
    np.testing.assert_array_equal(a.for_speeds(speeds)[:, 0, 0, 0], bins)
    assert a.for_speeds(speeds).shape == (10, 3, 12, 2)
    # the modes head (network.py) bins by torch.bucketize over the inner edges: the same bins
    inner = torch.as_tensor(edges[1:-1])
    np.testing.assert_array_equal(torch.bucketize(torch.as_tensor(speeds), inner).numpy(), bins)


def test_anchors_round_trip_a_torch_checkpoint_and_are_frozen() -> None:
    a = Anchors(np.array(BINS), np.random.default_rng(6).normal(size=(4, 20, 12, 2)), "last")
    buf = io.BytesIO()
    torch.save({"anchors": a.to_dict()}, buf)
    buf.seek(0)
    b = Anchors.from_dict(torch.load(buf, weights_only=True)["anchors"])
    np.testing.assert_array_equal(b.edges, a.edges)
    np.testing.assert_array_equal(b.centres, a.centres)
    assert b.heading == "last" and math.isinf(b.edges[-1])
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.edges = np.zeros(2)  # type: ignore[misc]
    given = np.zeros((4, 1, 12, 2))
    c = Anchors(np.array(BINS), given)
    given[:] = 1.0
    assert (c.centres == 0).all()  # holds its own copy
    with pytest.raises(ValueError):
        Anchors(np.array([0.0, 0.5, 0.2]), np.zeros((2, 1, 12, 2)))  # edges must increase
    with pytest.raises(ValueError):
        Anchors(np.array(BINS), np.zeros((3, 1, 12, 2)))  # one centre set per bin


def test_constant_velocity_agent() -> None:
    cv = constant_velocity_agent(np.array([0.5, 0.0]), 3)
    np.testing.assert_allclose(cv, np.array([[[0.5, 0], [1.0, 0], [1.5, 0]], [[0, 0]] * 3]))


def test_eth_anchors_beat_constant_velocity_on_val() -> None:
    """20 anchors from eth's train split: best-of-20 on val well below CV (0.45/0.99 m)."""
    res, speeds = residual_futures(split_windows("eth", "train", "sgan", stride=2))
    anchors = fit_anchors(res, speeds)
    assert anchors.centres.shape == (len(BINS) - 1, 20, PRED_LEN, 2)
    obs, valid, fut = scored_tracks(split_windows("eth", "val", "sgan"))
    v = np.ones(fut.shape[:2], bool)
    cv_ade, cv_fde = ade_fde(constant_velocity(obs, valid), fut, v)
    samples = anchor_futures(anchors, obs, valid)
    ade, fde = best_of_k_field(samples, fut, v)
    ours_ade, ours_fde = best_of_k(samples, fut, v)
    assert ade.mean() < 0.5 * cv_ade.mean() and fde.mean() < 0.4 * cv_fde.mean()
    assert ade.mean() < 0.22 and fde.mean() < 0.38  # measured 0.204/0.359 at stride 1
    np.testing.assert_allclose(ours_ade, ade)
    assert ours_fde.mean() > fde.mean()

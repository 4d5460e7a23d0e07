"""Displacement metrics in metres: pure functions over numpy arrays."""

from __future__ import annotations

import numpy as np

__all__ = ["ade_fde", "best_of_k", "constant_velocity"]


def ade_fde(
    pred: np.ndarray, truth: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """pred, truth (A, S, 2), valid (A, S) -> ADE (A,) over valid steps, FDE (A,) at the last."""
    err = np.linalg.norm(pred - truth, axis=-1)  # (A, S)
    n = valid.sum(-1)
    if (n == 0).any():
        raise ValueError("every agent needs at least one valid future step")
    ade = (err * valid).sum(-1) / n
    last = valid.shape[-1] - 1 - np.argmax(valid[:, ::-1], axis=-1)  # (A,) index of last valid step
    fde = np.take_along_axis(err, last[:, None], axis=-1)[:, 0]
    return ade, fde


def best_of_k(
    samples: np.ndarray, truth: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """samples (A, K, S, 2) -> per agent the least ADE over K (A,) and that sample's FDE (A,)."""
    a, k = samples.shape[:2]
    rep = lambda x: np.repeat(x[:, None], k, axis=1).reshape(a * k, *x.shape[1:])  # noqa: E731
    ade, fde = ade_fde(samples.reshape(a * k, *samples.shape[2:]), rep(truth), rep(valid))
    ade, fde = ade.reshape(a, k), fde.reshape(a, k)
    best = ade.argmin(-1)[:, None]  # (A, 1)
    return np.take_along_axis(ade, best, -1)[:, 0], np.take_along_axis(fde, best, -1)[:, 0]


def constant_velocity(obs: np.ndarray, obs_valid: np.ndarray, steps: int = 12) -> np.ndarray:
    """Repeat the last observed step displacement: obs (A, T, 2), valid (A, T) -> (A, steps, 2).

    The last observed step must be valid; an agent seen only once stands still.
    """
    if not obs_valid[:, -1].all():
        raise ValueError("every agent must be observed at the last observed step")
    last = obs[:, -1]
    if obs.shape[1] > 1:
        vel = np.where(obs_valid[:, -2, None], last - obs[:, -2], 0.0)  # (A, 2)
    else:
        vel = np.zeros_like(last)
    k = np.arange(1, steps + 1, dtype=obs.dtype)[None, :, None]
    return last[:, None] + k * vel[:, None]

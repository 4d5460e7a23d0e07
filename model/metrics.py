"""Displacement, likelihood and calibration metrics in metres: pure functions over numpy arrays.

A agents, K modes or samples, S future steps; positions in metres, log-likelihoods in nats.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "ELLIPSE_CALIBRATED",
    "ade_fde",
    "best_of_k",
    "best_of_k_field",
    "calibrating_scales",
    "conformal_scales",
    "constant_velocity",
    "ellipse_shares",
    "gaussian_log_density",
    "level_shares",
    "mixture_levels",
    "mixture_nll",
]

# Shares of a bivariate Gaussian's draws inside its 1- and 2-sigma ellipses: 1 - exp(-r^2 / 2).
ELLIPSE_CALIBRATED = {1: 1 - math.exp(-0.5), 2: 1 - math.exp(-2.0)}  # 0.393, 0.865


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


def best_of_k_field(
    samples: np.ndarray, truth: np.ndarray, valid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """samples (A, K, S, 2) -> per agent the least ADE (A,) and, separately, the least FDE (A,)
    over K: the field's best-of-K (the two minima may come from different samples)."""
    a, k = samples.shape[:2]
    rep = lambda x: np.repeat(x[:, None], k, axis=1).reshape(a * k, *x.shape[1:])  # noqa: E731
    ade, fde = ade_fde(samples.reshape(a * k, *samples.shape[2:]), rep(truth), rep(valid))
    return ade.reshape(a, k).min(-1), fde.reshape(a, k).min(-1)


def _mahalanobis2(
    truth: np.ndarray, mean: np.ndarray, sigma: np.ndarray, rho: np.ndarray
) -> np.ndarray:
    """Squared Mahalanobis distance (...) of truth (..., 2) under the bivariate Gaussian."""
    d = (truth - mean) / sigma  # (..., 2)
    z = d[..., 0] ** 2 + d[..., 1] ** 2 - 2 * rho * d[..., 0] * d[..., 1]
    return z / (1 - rho**2)


def gaussian_log_density(
    truth: np.ndarray, mean: np.ndarray, sigma: np.ndarray, rho: np.ndarray
) -> np.ndarray:
    """log N(truth; mean, sigma, rho) (...) nats for points (..., 2) metres, sigma (..., 2) > 0,
    |rho| < 1."""
    log_norm = np.log(2 * math.pi * sigma[..., 0] * sigma[..., 1]) + 0.5 * np.log(1 - rho**2)
    return -0.5 * _mahalanobis2(truth, mean, sigma, rho) - log_norm


def mixture_nll(
    truth: np.ndarray,
    p: np.ndarray,
    mean: np.ndarray,
    sigma: np.ndarray,
    rho: np.ndarray,
    valid: np.ndarray,
) -> np.ndarray:
    """Negative log-likelihood per valid step (A,), nats, of each whole true future (A, S, 2)
    under a mixture of K modes: p (A, K) mode probabilities (summing to 1), each mode a product
    over the valid steps (A, S) of bivariate Gaussians mean, sigma (A, K, S, 2), rho (A, K, S).

    -log sum_k p_k prod_s N(truth_s; mode k, step s), by log-sum-exp over the modes, divided by
    each agent's number of valid steps (so one mode gives the mean per-step Gaussian NLL).
    """
    n = valid.sum(-1)  # (A,)
    if (n == 0).any():
        raise ValueError("every agent needs at least one valid future step")
    logp = gaussian_log_density(truth[:, None], mean, sigma, rho)  # (A, K, S)
    with np.errstate(divide="ignore"):
        log_mode = np.log(p) + np.where(valid[:, None], logp, 0.0).sum(-1)  # (A, K)
    return -_logsumexp(log_mode) / n


def _logsumexp(x: np.ndarray) -> np.ndarray:
    """log sum exp over the last axis, stable: (..., K) -> (...)."""
    top = x.max(-1, keepdims=True)
    return top[..., 0] + np.log(np.exp(x - top).sum(-1))


def _mixture_log_density(x: np.ndarray, p: np.ndarray, mean: np.ndarray, sigma: np.ndarray,
                         rho: np.ndarray) -> np.ndarray:
    """log sum_k p_k N(x; mode k) (A, D) for points x (A, D, 2) under each agent's one-step
    mixture p (A, K), mean, sigma (A, K, 2), rho (A, K)."""
    logp = gaussian_log_density(x[:, :, None], mean[:, None], sigma[:, None], rho[:, None])
    with np.errstate(divide="ignore"):
        logp = logp + np.log(p)[:, None]  # (A, D, K)
    return _logsumexp(logp)


def _take_modes(t: np.ndarray, mode: np.ndarray) -> np.ndarray:
    """t (A, K, ...) at the modes (A, D) -> (A, D, ...)."""
    return np.take_along_axis(t, mode.reshape(*mode.shape, *([1] * (t.ndim - 2))), axis=1)


def mixture_levels(
    truth: np.ndarray,
    p: np.ndarray,
    mean: np.ndarray,
    sigma: np.ndarray,
    rho: np.ndarray,
    steps: tuple[int, ...] = (2, 5, 11),
    draws: int = 200,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Where each true position (A, S, 2) lies in its step's mixture of K modes, p (A, K), mean,
    sigma (A, K, S, 2), rho (A, K, S): the mixture's mass where its density is higher than at
    the truth, estimated from `draws` draws (A, len(steps)). The truth lies in the smallest
    region holding a share q of the mixture (its highest-density region) when that level is at
    most q; for a calibrated mixture the levels are uniform, so a share q of truths is inside."""
    rng = rng if rng is not None else np.random.default_rng(0)
    a, k = p.shape
    out = np.zeros((a, len(steps)))
    for j, s in enumerate(steps):
        m, sd, r = mean[:, :, s], sigma[:, :, s], rho[:, :, s]  # (A, K, 2), (A, K)
        u = rng.random((a, draws))
        mode = (u[..., None] > np.cumsum(p, -1)[:, None, :-1]).sum(-1)  # (A, D) by p
        mu, sg, rr = (_take_modes(t, mode) for t in (m, sd, r))  # (A, D, 2), (A, D, 2), (A, D)
        z = rng.standard_normal((a, draws, 2))
        x = np.stack([mu[..., 0] + sg[..., 0] * z[..., 0],
                      mu[..., 1] + sg[..., 1] * (rr * z[..., 0] + np.sqrt(1 - rr**2) * z[..., 1])],
                     -1)
        at_draws = _mixture_log_density(x, p, m, sd, r)  # (A, D)
        at_truth = _mixture_log_density(truth[:, s, None], p, m, sd, r)  # (A, 1)
        out[:, j] = (at_draws > at_truth).mean(1)
    return out


def ellipse_shares(
    truth: np.ndarray,
    mean: np.ndarray,
    sigma: np.ndarray,
    rho: np.ndarray,
    valid: np.ndarray,
    steps: tuple[int, ...] = (2, 5, 11),
) -> dict[int, dict[int, float]]:
    """Calibration: {step index: {1: share, 2: share}} of the valid true positions (A, S, 2)
    inside the 1-sigma and 2-sigma ellipses (squared Mahalanobis distance <= 1 and <= 4) of
    that step's bivariate Gaussian mean, sigma (A, S, 2), rho (A, S).

    Step indices count from 0: 2, 5 and 11 are 1.2, 2.4 and 4.8 s ahead. A calibrated Gaussian
    gives ELLIPSE_CALIBRATED (39.3 % and 86.5 %); a step with no valid truth gives NaN.
    """
    m2 = _mahalanobis2(truth, mean, sigma, rho)  # (A, S)
    out: dict[int, dict[int, float]] = {}
    for s in steps:
        v = valid[:, s]
        n = int(v.sum())
        out[s] = {r: float((m2[v, s] <= r * r).sum() / n) if n else math.nan for r in (1, 2)}
    return out


def calibrating_scales(
    truth: np.ndarray, mean: np.ndarray, sigma: np.ndarray, rho: np.ndarray, valid: np.ndarray
) -> np.ndarray:
    """Per step, the factor on its sigmas (A, S, 2) that brings the shares of the valid true
    positions (A, S, 2) inside the 1- and 2-sigma ellipses nearest ELLIPSE_CALIBRATED: the least
    of the two misses made as small as it can be (one Gaussian cannot match a peaked,
    heavy-tailed error at both radii). (S,); 1 for a step with no valid truth."""
    m = np.sqrt(_mahalanobis2(truth, mean, sigma, rho))  # (A, S)
    grid = np.geomspace(0.02, 20.0, 1200)  # candidate factors
    out = np.ones(m.shape[1])
    for s in range(m.shape[1]):
        d = np.sort(m[valid[:, s], s])
        if not len(d):
            continue
        share = {r: np.searchsorted(d, r * grid, side="right") / len(d) for r in (1, 2)}
        miss = np.maximum(*(np.abs(share[r] - ELLIPSE_CALIBRATED[r]) for r in (1, 2)))
        out[s] = grid[int(np.argmin(miss))]
    return out


def conformal_scales(
    truth: np.ndarray, mean: np.ndarray, sigma: np.ndarray, rho: np.ndarray, valid: np.ndarray,
    levels: np.ndarray,
) -> np.ndarray:
    """Split conformal: per level p (L,) and step, the factor k on the sigmas (A, S, 2) whose
    ellipse holds share p of the valid true positions (A, S, 2): the empirical p-quantile of the
    Mahalanobis distance (the finite-sample rank ceil((n + 1) p), at most n). (L, S); NaN for a
    step with no valid truth."""
    m = np.sqrt(_mahalanobis2(truth, mean, sigma, rho))  # (A, S)
    out = np.full((len(levels), m.shape[1]), math.nan)
    for s in range(m.shape[1]):
        d = np.sort(m[valid[:, s], s])
        if len(d):
            rank = np.minimum(np.ceil((len(d) + 1) * np.asarray(levels)), len(d)).astype(int)
            out[:, s] = d[rank - 1]
    return out


def level_shares(
    truth: np.ndarray, mean: np.ndarray, sigma: np.ndarray, rho: np.ndarray, valid: np.ndarray,
    scales: np.ndarray, steps: tuple[int, ...] = (2, 5, 11),
) -> np.ndarray:
    """The share of the valid true positions (A, S, 2) inside each level's region, the ellipse
    of (sigma * k, rho) for its factors scales (L, S): (L, len(steps)); NaN with no valid
    truth."""
    m = np.sqrt(_mahalanobis2(truth, mean, sigma, rho))  # (A, S)
    out = np.full((len(scales), len(steps)), math.nan)
    for j, s in enumerate(steps):
        v = valid[:, s]
        if v.any():
            out[:, j] = (m[v, s][None] <= np.asarray(scales)[:, s, None]).mean(-1)
    return out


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

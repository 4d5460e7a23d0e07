"""Anchor futures for a multimodal head: k-means of each fold's training futures in the agent frame.

The agent frame of a pedestrian has its origin at the present (last observed) position and x
along its heading. In that frame a future is split into constant velocity along x,
(k+1) * [speed, 0] at future step k, plus a residual; the residuals of a fold's training windows
are clustered per speed bin, and an agent's anchors are constant velocity plus its bin's
centres, mapped back to the world. Pure numpy: A agents, T observed steps, S future steps,
B speed bins, k anchors a bin; positions in metres, speeds in metres per step (0.4 s).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
from sattn.model.data import Window

from sattn.defaults import OBS_LEN, PRED_LEN

__all__ = [
    "BINS",
    "MIN_HEADING_M",
    "Heading",
    "Anchors",
    "agent_frame",
    "anchor_futures",
    "constant_velocity_agent",
    "fit_anchors",
    "kmeans",
    "residual_futures",
    "scored_tracks",
    "to_agent",
    "to_world",
]

MIN_HEADING_M = 1e-3  # metres of observed displacement below which the heading is undefined

# Which displacement gives the heading: "observed", the last valid minus the first valid observed
# position (the default), or "last", the last step's (falling back to "observed" when that step
# is shorter than MIN_HEADING_M or starts unobserved). With "last", constant velocity in the agent
# frame is exactly metrics.constant_velocity. On the five folds' sgan val splits, CV + 20 anchors
# best-of-20 (field) is 0.203/0.357 m with "observed" and 0.182/0.331 m with "last".
Heading = Literal["observed", "last"]

# Speed-bin edges, metres per step (0.1 m/step = 0.25 m/s). On a fold's sgan train split (eth:
# 29.8k futures at stride 1) the last-step speed has quantiles 10 % 0.007, 25 % 0.045, 50 % 0.23,
# 75 % 0.39, 90 % 0.49. The edges follow how people move rather than quantiles: standing and
# shuffling (< 0.1, about 32 %; heading mostly noise, futures barely move), slow walkers and
# people starting or stopping (0.1-0.3, 30 %), walking (0.3-0.6 = 0.75-1.5 m/s, 36 %) and fast
# walkers (> 0.6, 2 %; at least 529 futures in every fold, 1058 with flips, enough for 20
# centres; ETH's resampled test split has 44 % of its walkers here). On the five val splits
# these edges gave the best fold mean of the sets tried (0.203/0.357 m; quartile edges 0.05,
# 0.23, 0.39 gave 0.205/0.362, five bins 0.204/0.360, one bin 0.214/0.384).
BINS: tuple[float, ...] = (0.0, 0.1, 0.3, 0.6, float("inf"))


def agent_frame(
    obs: np.ndarray, obs_valid: np.ndarray, heading: Heading = "observed"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """obs (A, T, 2) metres, obs_valid (A, T) -> origin (A, 2), rotation (A, 2, 2), speed (A,).

    origin: the position at the last observed step, which must be valid for every agent.
    rotation: maps world offsets into the agent frame (x along the heading). The heading is the
    direction of the last valid minus the first valid observed position ("observed"; steadier
    than one step), or of the last step ("last", see Heading); both rotate with the scene, so
    the agent-frame quantities of anyone who moved are rotation-invariant.
    Slow-walker rule: when that displacement is shorter than MIN_HEADING_M (1 mm: nobody moved,
    or the agent was seen once) the heading is undefined and the rotation is the identity (the
    world frame), so a standing pedestrian's anchors do not turn with the scene. Above it, a
    shuffling pedestrian's heading is mostly noise; the slowest speed bin's anchors, fit on such
    people, carry that spread.
    speed: metres per step of the last step's displacement; 0 when the step before the last is
    not observed (or T is 1).
    """
    obs = np.asarray(obs, dtype=np.float64)
    obs_valid = np.asarray(obs_valid, dtype=bool)
    if obs.ndim != 3 or obs.shape[-1] != 2 or obs_valid.shape != obs.shape[:2]:
        raise ValueError(f"expected obs (A, T, 2) and obs_valid (A, T), got {obs.shape} and "
                         f"{obs_valid.shape}")
    if heading not in get_args(Heading):
        raise ValueError(f"heading must be one of {get_args(Heading)}, got {heading!r}")
    if not obs_valid[:, -1].all():
        raise ValueError("every agent must be observed at the last observed step")
    origin = obs[:, -1]  # (A, 2)
    first = np.argmax(obs_valid, axis=1)  # (A,) first valid step
    d = origin - np.take_along_axis(obs, first[:, None, None], axis=1)[:, 0]  # (A, 2)
    if obs.shape[1] > 1:
        last = np.where(obs_valid[:, -2, None], origin - obs[:, -2], 0.0)  # (A, 2)
        speed = np.linalg.norm(last, axis=-1)  # (A,)
    else:
        last, speed = np.zeros_like(origin), np.zeros(len(obs))
    if heading == "last":
        d = np.where((speed >= MIN_HEADING_M)[:, None], last, d)
    length = np.linalg.norm(d, axis=-1)  # (A,)
    moved = length >= MIN_HEADING_M
    c = np.where(moved, d[:, 0] / np.where(moved, length, 1.0), 1.0)  # (A,) cos of the heading
    s = np.where(moved, d[:, 1] / np.where(moved, length, 1.0), 0.0)  # (A,) sin
    rotation = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)  # (A, 2, 2)
    return origin, rotation, speed


def _expand(origin: np.ndarray, ndim: int) -> np.ndarray:
    """origin (A, 2) -> (A, 1, ..., 1, 2) with ndim dimensions in all."""
    return origin.reshape(origin.shape[0], *([1] * (ndim - 2)), 2)


def to_agent(points: np.ndarray, origin: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """World points (A, ..., 2) metres -> each agent's frame (A, ..., 2)."""
    rel = np.asarray(points, dtype=np.float64) - _expand(origin, np.ndim(points))
    return np.einsum("aij,a...j->a...i", rotation, rel)  # R @ (p - o)


def to_world(points: np.ndarray, origin: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Agent-frame points (A, ..., 2) metres -> the world (A, ..., 2); the inverse of to_agent."""
    world = np.einsum("aji,a...j->a...i", rotation, np.asarray(points, dtype=np.float64))
    return world + _expand(origin, np.ndim(points))  # R^T @ p + o


def constant_velocity_agent(speed: np.ndarray, steps: int = PRED_LEN) -> np.ndarray:
    """speed (A,) metres per step -> (A, steps, 2): (k+1) * [speed, 0] at future step k.

    Constant velocity along the heading at the last step's speed; with heading "observed" it
    differs from metrics.constant_velocity (the last displacement repeated) when the last step
    turns away from the heading, and the residuals carry that difference.
    """
    k = np.arange(1, steps + 1, dtype=np.float64)  # (S,)
    out = np.zeros((len(speed), steps, 2))
    out[..., 0] = np.asarray(speed, dtype=np.float64)[:, None] * k
    return out


def scored_tracks(windows: Sequence[Window]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scored agents of every window present at the last observed step and at every future
    step: obs (A, OBS_LEN, 2) metres, obs_valid (A, OBS_LEN), future (A, PRED_LEN, 2) metres."""
    obs, valid, fut = [], [], []
    for w in windows:
        keep = w.scored & w.present[OBS_LEN - 1] & w.present[OBS_LEN:].all(0)  # (N,)
        pos = w.positions.astype(np.float64).transpose(1, 0, 2)[keep]  # (n, 20, 2)
        obs.append(pos[:, :OBS_LEN])
        valid.append(w.present.T[keep, :OBS_LEN])
        fut.append(pos[:, OBS_LEN:])
    if not obs:
        return np.zeros((0, OBS_LEN, 2)), np.zeros((0, OBS_LEN), bool), np.zeros((0, PRED_LEN, 2))
    return np.concatenate(obs), np.concatenate(valid), np.concatenate(fut)


def residual_futures(
    windows: Sequence[Window], heading: Heading = "observed"
) -> tuple[np.ndarray, np.ndarray]:
    """Agent-frame futures minus constant velocity along the heading, of the agents that
    scored_tracks keeps: residuals (A, PRED_LEN, 2) metres and last-step speeds (A,) m/step."""
    obs, valid, fut = scored_tracks(windows)
    if len(obs) == 0:
        return np.zeros((0, PRED_LEN, 2)), np.zeros(0)
    origin, rotation, speed = agent_frame(obs, valid, heading)
    res = to_agent(fut, origin, rotation) - constant_velocity_agent(speed, fut.shape[1])
    return res, speed


def _sq_dist(x: np.ndarray, c: np.ndarray, x2: np.ndarray | None = None) -> np.ndarray:
    """Squared distances (n, k) between rows of x (n, d) and c (k, d); x2 (n,) = |x|^2."""
    x2 = (x**2).sum(1) if x2 is None else x2
    return np.maximum(x2[:, None] - 2 * x @ c.T + (c**2).sum(1)[None], 0.0)


def kmeans(
    x: np.ndarray, k: int, rng: np.random.Generator, iters: int = 100
) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd's k-means with k-means++ seeding: x (n, d) -> centres (k, d), labels (n,).

    Stops when no label changes or after `iters` updates; an emptied cluster is moved onto the
    point farthest from its centre. Deterministic for a given rng state.
    """
    x = np.asarray(x, dtype=np.float64)
    n, x2 = len(x), (x**2).sum(1)
    if n < k:
        raise ValueError(f"k-means of {n} points into {k} clusters")
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    d2 = _sq_dist(x, centres[:1], x2)[:, 0]  # (n,) to the nearest chosen centre
    for j in range(1, k):
        total = d2.sum()
        i = rng.choice(n, p=d2 / total) if total > 0 else rng.integers(n)
        centres[j] = x[i]
        d2 = np.minimum(d2, _sq_dist(x, centres[j : j + 1], x2)[:, 0])
    labels = np.full(n, -1)
    for _ in range(iters):
        d = _sq_dist(x, centres, x2)  # (n, k)
        new = d.argmin(1)  # (n,)
        if (new == labels).all():
            break
        labels = new
        onehot = np.zeros((n, k))
        onehot[np.arange(n), labels] = 1.0
        count = onehot.sum(0)  # (k,)
        sums = onehot.T @ x  # (k, d)
        centres = np.where(count[:, None] > 0, sums / np.maximum(count, 1)[:, None], centres)
        for e in np.flatnonzero(count == 0):  # rare: reseed on the worst-served point
            far = int(d[np.arange(n), labels].argmax())
            centres[e] = x[far]
            labels[far] = e
            d[far] = 0.0
    return centres, labels


@dataclass(frozen=True, eq=False)
class Anchors:
    """Per speed bin, k agent-frame residual futures: edges (B+1,) m/step, centres (B, k, S, 2)
    metres, in the agent frame of `heading`. Bin b holds speeds in (edges[b], edges[b+1]], as
    torch.bucketize(speed, edges[1:-1]) bins them (a speed on an inner edge is in the lower
    bin); speeds outside the edges fall in the outer bins. Within a bin the centres are sorted by
    their share of the training futures, largest first."""

    edges: np.ndarray
    centres: np.ndarray
    heading: Heading = "observed"

    def __post_init__(self) -> None:
        edges = np.array(self.edges, dtype=np.float64)  # own copies (left writable: torch warns
        centres = np.array(self.centres, dtype=np.float64)  # on read-only arrays)
        if edges.ndim != 1 or len(edges) < 2 or not (np.diff(edges) > 0).all():
            raise ValueError(f"edges must be (B+1,) increasing, got {edges}")
        if centres.ndim != 4 or centres.shape[0] != len(edges) - 1 or centres.shape[-1] != 2:
            raise ValueError(f"centres must be ({len(edges) - 1}, k, S, 2), got {centres.shape}")
        if self.heading not in get_args(Heading):
            raise ValueError(f"heading must be one of {get_args(Heading)}, got {self.heading!r}")
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "centres", centres)

    @property
    def k(self) -> int:
        return int(self.centres.shape[1])

    def bin_of(self, speeds: np.ndarray) -> np.ndarray:
        """speeds (A,) m/step -> bin index (A,) int."""
        b = np.searchsorted(self.edges, np.asarray(speeds, dtype=np.float64), side="left") - 1
        return np.clip(b, 0, len(self.edges) - 2)

    def for_speeds(self, speeds: np.ndarray) -> np.ndarray:
        """speeds (A,) m/step -> each agent's bin's centres (A, k, S, 2) metres, agent frame."""
        return self.centres[self.bin_of(speeds)]

    def to_dict(self) -> dict[str, Any]:
        """Plain lists of floats (edges may hold inf) and the heading, for a torch checkpoint."""
        return {"edges": self.edges.tolist(), "centres": self.centres.tolist(),
                "heading": self.heading}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Anchors:
        return cls(np.asarray(d["edges"], dtype=np.float64), np.asarray(d["centres"]),
                   d.get("heading", "observed"))


def fit_anchors(
    residuals: np.ndarray,
    speeds: np.ndarray,
    k: int = 20,
    bins: Sequence[float] = BINS,
    seed: int = 0,
    flip: bool = True,
    iters: int = 100,
    heading: Heading = "observed",
) -> Anchors:
    """k-means, per speed bin, of residual futures (A, S, 2) metres flattened to 2S-d.

    speeds (A,) m/step pick each residual's bin (edges `bins`; see BINS for why those edges).
    flip: add each residual mirrored in y (walking left and right are alike), so every bin's
    centres come out symmetric up to k-means' local optimum. Each bin has its own generator,
    seeded by (seed, bin), so the result is fixed by the data and the seed. heading: the
    agent frame the residuals were computed in (residual_futures' heading), kept in the Anchors.
    """
    residuals = np.asarray(residuals, dtype=np.float64)
    a, s, _ = residuals.shape
    probe = Anchors(np.asarray(bins), np.zeros((len(bins) - 1, k, s, 2)), heading)
    which = probe.bin_of(speeds)  # (A,)
    centres = np.empty_like(probe.centres)  # (B, k, S, 2)
    for b in range(len(bins) - 1):
        x = residuals[which == b]  # (n, S, 2)
        if flip:
            x = np.concatenate([x, x * np.array([1.0, -1.0])])
        if len(x) < k:
            raise ValueError(f"speed bin [{bins[b]}, {bins[b + 1]}) holds {len(x)} futures "
                             f"(with flips), fewer than k = {k}")
        c, labels = kmeans(x.reshape(len(x), -1), k, np.random.default_rng((seed, b)), iters)
        order = np.argsort(-np.bincount(labels, minlength=k), kind="stable")
        centres[b] = c[order].reshape(k, s, 2)
    return Anchors(probe.edges, centres, heading)


def anchor_futures(anchors: Anchors, obs: np.ndarray, obs_valid: np.ndarray) -> np.ndarray:
    """obs (A, T, 2) metres, obs_valid (A, T) -> k world-frame futures (A, k, S, 2) metres:
    constant velocity along the heading plus the centres of the agent's speed bin, in the agent
    frame the anchors were fit in."""
    origin, rotation, speed = agent_frame(obs, obs_valid, anchors.heading)
    res = anchors.for_speeds(speed)  # (A, k, S, 2)
    cv = constant_velocity_agent(speed, res.shape[2])  # (A, S, 2)
    return to_world(cv[:, None] + res, origin, rotation)

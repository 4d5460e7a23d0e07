"""What the attention learned: each pedestrian's weight over each neighbour at the present step,
against the neighbour's distance, closing speed and whether it stands still.

A weight is read as a relative weight r = w * m (m = the pedestrian's neighbour count), so that
r = 1 is a uniform share whatever the crowd size. Pure functions over arrays, except
`collect_pairs`, which runs the model.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
from sattn.model.data import OBS_LEN, STEP_S, Window, collate
from sattn.model.evaluate import autocast, observable, size_batches
from sattn.model.network import CrowdModel
from tqdm import tqdm

__all__ = [
    "STATIONARY_MPS",
    "Pairs",
    "binned_mean",
    "collect_pairs",
    "format_summaries",
    "pair_features",
    "spearman",
    "summarize",
    "target_groups",
]

STATIONARY_MPS = 0.1  # a neighbour slower than this is stationary
SPEED_STEPS = 3  # velocities over up to this many steps (1.2 s), to smooth annotation noise
DISTANCE_BINS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, np.inf)  # metres
CLOSING_BINS = (-np.inf, -1.0, -0.5, -0.1, 0.1, 0.5, 1.0, np.inf)  # m/s, > 0 approaching
FAR_M, APPROACH_MPS = 4.0, 0.5
NEAR_M = 3.0  # "in the local neighbourhood", for stationary against moving at similar distances


def pair_features(obs: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, ...]:
    """At the last of T observed steps (T, N, 2) metres / (T, N): distance (N, N) metres,
    closing speed (N, N) m/s (> 0 when u and v get closer; NaN without both velocities) and
    speed (N,) m/s (NaN for an agent seen only now)."""
    t, n, _ = obs.shape
    vel = np.full((n, 2), np.nan)
    for a in range(n):
        k = 0
        while k < min(SPEED_STEPS, t - 1) and present[t - 2 - k, a] and present[t - 1, a]:
            k += 1
        if k:
            vel[a] = (obs[t - 1, a] - obs[t - 1 - k, a]) / (k * STEP_S)
    pos = obs[t - 1]
    rel = pos[None, :, :] - pos[:, None, :]  # (N, N, 2) pos_u - pos_v
    dist = np.linalg.norm(rel, axis=-1)  # (N, N)
    rel_vel = vel[None, :, :] - vel[:, None, :]  # (N, N, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        closing = -(rel * rel_vel).sum(-1) / dist  # (N, N)
    return dist, closing, np.linalg.norm(vel, axis=-1)


@dataclass
class Pairs:
    """One row per (window, target, neighbour present at the present step)."""

    window: np.ndarray  # (P,) index into the windows given to collect_pairs
    target: np.ndarray  # (P,) pedestrian id of the attending pedestrian
    neighbour: np.ndarray  # (P,) pedestrian id of the attended one
    weight: np.ndarray  # (P,) attention weight; a target's weights sum to 1
    count: np.ndarray  # (P,) the target's neighbour count m
    distance: np.ndarray  # (P,) metres
    closing: np.ndarray  # (P,) m/s, > 0 approaching; NaN when a velocity is unknown
    speed: np.ndarray  # (P,) the neighbour's speed, m/s; NaN when unknown
    target_steps: np.ndarray  # (P,) how many of the window's 20 steps the target is seen in
    target_speed: np.ndarray  # (P,) the target's speed, m/s; NaN when unknown

    @property
    def relative(self) -> np.ndarray:
        """w * m: 1 is a uniform share."""
        return self.weight * self.count

    @property
    def stationary(self) -> np.ndarray:
        return self.speed < STATIONARY_MPS

    def select(self, mask: np.ndarray) -> Pairs:
        return Pairs(**{f.name: getattr(self, f.name)[mask] for f in fields(self)})

    @classmethod
    def cat(cls, parts: Sequence[Pairs]) -> Pairs:
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                      for f in fields(cls)})


@torch.no_grad()
def collect_pairs(
    model: CrowdModel, windows: Sequence[Window], bf16: bool = False, max_edges: int = 40_000,
    progress: bool = False,
) -> Pairs:
    """Observe each window's 8 steps; every present pedestrian's weights over its neighbours."""
    device = next(model.parameters()).device
    obs_windows = [observable(w) for w in windows]
    index = {id(w): i for i, w in enumerate(obs_windows)}
    parts: list[Pairs] = []
    batches = list(size_batches(obs_windows, max_edges))
    for group in tqdm(batches, desc="attention", disable=not progress, file=sys.stderr,
                      mininterval=2.0):
        b = collate(group)
        with autocast(bf16, device):
            _, out = model.observe(b.positions[:, :OBS_LEN].to(device),
                                   b.present[:, :OBS_LEN].to(device))
        attn = out.attention.float().cpu().numpy()  # (B, N, N)
        for i, w in enumerate(group):
            n = w.positions.shape[1]
            obs, seen = w.positions[:OBS_LEN].astype(np.float64), w.present[:OBS_LEN]
            now = seen[-1]
            pair = now[:, None] & now[None, :] & ~np.eye(n, dtype=bool)  # (N, N)
            if not pair.any():
                continue
            dist, closing, speed = pair_features(obs, seen)
            v, u = np.nonzero(pair)
            count = pair.sum(1)
            parts.append(Pairs(
                np.full(len(v), index[id(w)]), w.ped_ids[v], w.ped_ids[u], attn[i, v, u],
                count[v], dist[v, u], closing[v, u], speed[u], w.present.sum(0)[v], speed[v]))
    if not parts:
        raise ValueError("no pedestrian has a neighbour in these windows")
    return Pairs.cat(parts)


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks from 0, ties given their mean rank."""
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return (first + (counts - 1) / 2)[inverse]


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation over the pairs where both are finite (NaN if undefined)."""
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2:
        return float("nan")
    rx, ry = _ranks(x[ok]), _ranks(y[ok])
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def binned_mean(x: np.ndarray, y: np.ndarray, edges: Sequence[float]) -> list[dict[str, float]]:
    """Mean of y for x in each bin [lo, hi), with the count."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (x >= lo) & (x < hi) & np.isfinite(y)
        out.append({"lo": float(lo), "hi": float(hi), "n": int(m.sum()),
                    "mean": float(y[m].mean()) if m.any() else float("nan")})
    return out


def target_groups(p: Pairs) -> list[np.ndarray]:
    """Row indices of each (window, target)."""
    key = p.window.astype(np.int64) * (int(p.target.max()) + 1) + p.target.astype(np.int64)
    order = np.argsort(key, kind="stable")
    cuts = np.nonzero(np.diff(key[order]))[0] + 1
    return np.split(order, cuts)


def _within(p: Pairs, groups: list[np.ndarray], x: np.ndarray) -> float:
    """Mean over targets with at least 3 neighbours of Spearman(weight, x) among them."""
    rs = [spearman(x[g], p.weight[g]) for g in groups if len(g) >= 3]
    rs = [r for r in rs if np.isfinite(r)]
    return float(np.mean(rs)) if rs else float("nan")


def _share_below(
    p: Pairs, groups: list[np.ndarray], a: np.ndarray, b: np.ndarray
) -> dict[str, Any]:
    """Over targets with neighbours of both kinds a and b: the fraction where a's mean weight is
    below b's."""
    wins = [p.weight[g][a[g]].mean() < p.weight[g][b[g]].mean()
            for g in groups if a[g].any() and b[g].any()]
    return {"targets": len(wins), "fraction": float(np.mean(wins)) if wins else float("nan")}


def summarize(p: Pairs) -> dict[str, Any]:
    """The relation of the relative weight to distance, closing speed and standing still."""
    r, groups = p.relative, target_groups(p)
    known = np.isfinite(p.speed)
    stationary, moving = known & p.stationary, known & ~p.stationary
    near = p.distance < NEAR_M
    far = p.distance > FAR_M
    approaching = far & (p.closing > APPROACH_MPS)
    receding = far & (p.closing <= 0)
    mean = lambda m: float(r[m].mean()) if m.any() else float("nan")  # noqa: E731
    return {
        "targets": len(groups), "pairs": len(r),
        "spearman_distance": spearman(p.distance, r),
        "spearman_distance_within": _within(p, groups, p.distance),
        "spearman_closing": spearman(p.closing, r),
        "spearman_closing_within": _within(p, groups, p.closing),
        "by_distance": binned_mean(p.distance, r, DISTANCE_BINS),
        "by_closing": binned_mean(p.closing, r, CLOSING_BINS),
        "stationary": {"n": int(stationary.sum()), "mean": mean(stationary)},
        "moving": {"n": int(moving.sum()), "mean": mean(moving)},
        "stationary_below_moving": _share_below(p, groups, stationary, moving),
        "near_stationary": {"n": int((near & stationary).sum()), "mean": mean(near & stationary)},
        "near_moving": {"n": int((near & moving).sum()), "mean": mean(near & moving)},
        "near_stationary_below_moving": _share_below(p, groups, near & stationary, near & moving),
        "far_approaching": {"n": int(approaching.sum()), "mean": mean(approaching)},
        "far_receding": {"n": int(receding.sum()), "mean": mean(receding)},
        "far_receding_below_approaching": _share_below(p, groups, receding, approaching),
    }


def format_summaries(summaries: dict[str, dict[str, Any]]) -> str:
    """A Markdown table, one row per fold."""
    f2 = lambda x: f"{x:+.2f}"  # noqa: E731
    lines = ["| fold | targets | pairs | Spearman r~distance (pooled / within) "
             "| r~closing speed (pooled / within) | mean r stationary / moving "
             "| stationary below moving | within 3 m: mean r stationary / moving, below "
             "| far: mean r approaching / receding "
             "| far receding below approaching |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for fold, s in summaries.items():
        sb, fr = s["stationary_below_moving"], s["far_receding_below_approaching"]
        nb = s["near_stationary_below_moving"]
        lines.append(
            f"| {fold} | {s['targets']} | {s['pairs']} "
            f"| {f2(s['spearman_distance'])} / {f2(s['spearman_distance_within'])} "
            f"| {f2(s['spearman_closing'])} / {f2(s['spearman_closing_within'])} "
            f"| {s['stationary']['mean']:.2f} / {s['moving']['mean']:.2f} "
            f"| {sb['fraction']:.0%} of {sb['targets']} "
            f"| {s['near_stationary']['mean']:.2f} / {s['near_moving']['mean']:.2f}, "
            f"{nb['fraction']:.0%} of {nb['targets']} "
            f"| {s['far_approaching']['mean']:.2f} / {s['far_receding']['mean']:.2f} "
            f"| {fr['fraction']:.0%} of {fr['targets']} |")
    return "\n".join(lines)

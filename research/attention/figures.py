"""Figure 4 of the paper: one pedestrian's attention over its neighbours, drawn on the scene; and
the scene cases it illustrates, found automatically. Needs matplotlib (`pip install sattn[plot]`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from attention_stats import STATIONARY_MPS, Pairs, target_groups
from sattn.model.data import OBS_LEN, PRED_LEN, Window, collate
from sattn.model.evaluate import observable
from sattn.model.network import CrowdModel

__all__ = ["CASES", "DPI", "FIGSIZE_IN", "pick_scene", "plot_scene", "plot_stats"]

FIGSIZE_IN, DPI = 6.4, 100  # 640 x 640 pixels
MOVING_MPS = 0.3
RADIUS_M = 3.0  # circle radius of a neighbour with all the weight


@dataclass(frozen=True)
class Neighbours:
    """One target's neighbours at the present: weight, distance m, speed m/s, closing m/s."""

    w: np.ndarray
    d: np.ndarray
    s: np.ndarray
    c: np.ndarray

    @property
    def m(self) -> int:
        return len(self.w)

    def entropy(self) -> float:
        """Normalised entropy of the weights: 1 is uniform."""
        w = np.clip(self.w, 1e-12, 1)
        return float(-(w * np.log(w)).sum() / np.log(self.m)) if self.m > 1 else 0.0


def _ratio(top: np.ndarray, other: np.ndarray) -> float:
    return float(top.max() / max(other.max(), 1e-9))


def _close_dynamic(n: Neighbours) -> float | None:
    """(a) a moving neighbour within 2 m, others over 4 m away: the near one's weight over the
    largest far one's."""
    near, far = (n.d < 2) & (n.s >= MOVING_MPS), n.d > 4
    return _ratio(n.w[near], n.w[far]) if n.m >= 3 and near.any() and far.any() else None


def _stationary_near_moving_far(n: Neighbours) -> float | None:
    """(b) stationary neighbours within 3 m and a moving one over 4 m away: the far mover's
    weight over the largest near stationary one's."""
    near = (n.d < 3) & (n.s < STATIONARY_MPS)
    far = (n.d > 4) & (n.s >= MOVING_MPS)
    return _ratio(n.w[far], n.w[near]) if near.any() and far.any() else None


def _uniform_far(n: Neighbours) -> float | None:
    """(c) at least 3 neighbours, all moving and over 5 m away: how even their weights are
    (normalised entropy)."""
    if n.m >= 3 and (n.d > 5).all() and (n.s >= MOVING_MPS).all():
        return n.entropy()
    return None


def _fail_far(stationary: bool) -> Callable[[Neighbours], float | None]:
    def score(n: Neighbours) -> float | None:
        far = (n.d > 5) & ((n.s < STATIONARY_MPS) if stationary else (
            (n.s >= MOVING_MPS) & (n.c < 0)))
        near = n.d < 2
        return _ratio(n.w[far], n.w[near]) if far.any() and near.any() else None

    score.__doc__ = (
        "(f) a stationary neighbour over 5 m away and one within 2 m: the far one's weight over "
        "the near one's" if stationary else
        "(d) a neighbour over 5 m away moving off and one within 2 m: the far one's weight over "
        "the near one's")
    return score


def _fail_uniform(n: Neighbours) -> float | None:
    """(e) one neighbour within 1.5 m and approaching, the others over 4 m away: how even the
    weights still are (normalised entropy)."""
    close = (n.d < 1.5) & (n.c > 0.3)
    if n.m >= 3 and close.sum() == 1 and (n.d[~close] > 4).all():
        return n.entropy()
    return None


CASES: dict[str, Callable[[Neighbours], float | None]] = {
    "close-dynamic": _close_dynamic,
    "stationary-near-moving-far": _stationary_near_moving_far,
    "uniform-far": _uniform_far,
    "fail-far-moving": _fail_far(stationary=False),
    "fail-uniform": _fail_uniform,
    "fail-far-stationary": _fail_far(stationary=True),
}


def pick_scene(pairs: Pairs, case: str, window: int | None = None) -> tuple[int, int, float]:
    """(window index, target id, score) of the scene that fits the case best, among walking
    targets seen in all 20 steps (in one window if given). Scores are the cases' ratios or
    entropies: a ratio under 1 means that the model does not do what the case says anywhere."""
    if case not in CASES:
        raise ValueError(f"unknown case {case!r}; choose from {', '.join(CASES)}")
    # targets that walk, seen all along (their past motion and their future show)
    keep = (pairs.target_steps == OBS_LEN + PRED_LEN) & (pairs.target_speed >= MOVING_MPS)
    if window is not None:
        keep &= pairs.window == window
    pairs = pairs.select(keep)
    if not len(pairs.weight):
        raise ValueError("no walking pedestrian seen in all 20 steps has a neighbour here")
    best: tuple[float, int, int] | None = None
    for g in target_groups(pairs):
        n = Neighbours(pairs.weight[g], pairs.distance[g], pairs.speed[g], pairs.closing[g])
        score = CASES[case](n)
        if score is not None and (best is None or score > best[0]):
            best = (score, int(pairs.window[g[0]]), int(pairs.target[g[0]]))
    if best is None:
        raise ValueError(f"no scene here fits the case {case!r}: {CASES[case].__doc__}")
    return best[1], best[2], best[0]


@torch.no_grad()
def plot_scene(
    model: CrowdModel, window: Window, agent: int, out: str | os.PathLike[str],
    samples: int = 5, title: str = "", seed: int = 0,
) -> dict[int, float]:
    """Draw the window at its present step with `agent`'s attention; the weights by pedestrian id.

    The target is red, the others grey; dots are the 8 observed positions, a blue diamond the
    present; a circle of radius 3 m x weight around each neighbour; the target's most-likely
    future and `samples` other futures dashed (the rollout head: draws from its Gaussians; the
    modes head: its first modes, most probable first), its true future dotted.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    w = observable(window)
    ids = [int(i) for i in w.ped_ids]
    now = w.present[OBS_LEN - 1]
    if agent not in ids or not now[ids.index(agent)]:
        here = [i for i, p in zip(ids, now, strict=True) if p]
        raise ValueError(f"pedestrian {agent} is not present at this window's present step; "
                         f"those present are {here}")
    v = ids.index(agent)
    b = collate([w])
    state, last = model.observe(b.positions[:, :OBS_LEN], b.present[:, :OBS_LEN])
    if model.modes_head is not None:
        m = model.modes(state).spread(model.cfg.spread_m)
        path = m.most_likely(model.cfg.most_likely)  # (B, S, N, 2)
        futures = m.mean[:, :samples] if samples else None  # (B, K, S, N, 2)
        label = "most probable modes"
    else:
        ml = model.rollout(state, last, PRED_LEN)
        path = ml.positions
        futures = (ml.sample(samples, torch.Generator().manual_seed(seed)).positions
                   if samples else None)
        label = "sampled futures"
    weights = last.attention[0, v].float().numpy()  # (N,)

    fig, ax = plt.subplots(figsize=(FIGSIZE_IN, FIGSIZE_IN), dpi=DPI)
    pos, seen = w.positions, w.present
    for u in range(len(ids)):
        obs = seen[:OBS_LEN, u]
        if not obs.any():
            continue
        colour = "tab:red" if u == v else "0.55"
        p = pos[:OBS_LEN][obs, u]
        ax.plot(p[:, 0], p[:, 1], "-", color=colour, lw=1, alpha=0.6, zorder=2)
        ax.plot(p[:, 0], p[:, 1], "o", color=colour, ms=3.5, zorder=3)
        if now[u]:
            cur = pos[OBS_LEN - 1, u]
            ax.plot(*cur, "D", color="tab:blue", ms=4, zorder=4)
            if u != v:
                ax.add_patch(Circle(tuple(cur), RADIUS_M * weights[u], fill=False, color="tab:blue",
                                    lw=1.2, zorder=4))
            if u != v and weights[u] >= 0.01:  # fainter ones would only clutter
                ax.annotate(f"{weights[u]:.2f}", cur, textcoords="offset points", xytext=(5, 5),
                            fontsize=7, color="tab:blue")
    fut_seen = seen[OBS_LEN:, v]
    truth = np.concatenate([pos[OBS_LEN - 1:OBS_LEN, v], pos[OBS_LEN:][fut_seen, v]])
    ax.plot(truth[:, 0], truth[:, 1], ":", color="black", lw=1.5, label="true future", zorder=3)
    start = pos[OBS_LEN - 1, v][None]
    if futures is not None:
        for k in range(futures.shape[1]):
            f = np.concatenate([start, futures[0, k, :, v].float().numpy()])
            ax.plot(f[:, 0], f[:, 1], "--", color="tab:red", lw=0.8, alpha=0.35, zorder=3,
                    label=label if k == 0 else None)
    mean = np.concatenate([start, path[0, :, v].float().numpy()])
    ax.plot(mean[:, 0], mean[:, 1], "--", color="tab:red", lw=2, label="predicted mean", zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"pedestrian {agent}", fontsize=9)
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.2)
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return {ids[u]: float(weights[u]) for u in range(len(ids)) if now[u] and u != v}


def plot_stats(summaries: dict[str, dict[str, Any]], out: str | os.PathLike[str]) -> None:
    """Mean relative weight (w * m) by distance, by closing speed, and stationary vs moving,
    one line or bar per fold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    fig, axes = plt.subplots(1, 3, figsize=(13, 4), dpi=DPI)
    for fold, s in summaries.items():
        for ax, key in zip(axes[:2], ("by_distance", "by_closing"), strict=True):
            rows = [r for r in s[key] if r["n"] >= 20]
            labels = [_bin_label(r) for r in rows]
            ax.plot(labels, [r["mean"] for r in rows], "o-", label=fold)
            ax.set_yscale("log")  # relative weights: equal steps are equal ratios
            ax.yaxis.set_major_locator(FixedLocator([0.1, 0.2, 0.5, 1, 2, 5, 10, 20]))
            ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
            ax.yaxis.set_minor_formatter(NullFormatter())
    folds = list(summaries)
    x = np.arange(len(folds))
    for off, kind, colour in ((-0.2, "stationary", "0.6"), (0.2, "moving", "tab:blue")):
        axes[2].bar(x + off, [summaries[f][kind]["mean"] for f in folds], 0.4, color=colour,
                    label=f"{kind} (speed {'<' if kind == 'stationary' else '>='} "
                    f"{STATIONARY_MPS} m/s)")
    axes[2].set_xticks(x, folds)
    titles = ("by distance (m)", "by closing speed (m/s, > 0 approaching)",
              "stationary vs moving neighbours")
    for ax, t in zip(axes, titles, strict=True):
        ax.axhline(1.0, color="black", lw=0.8, ls=":")
        ax.set_title(t, fontsize=10)
        ax.set_ylabel("mean relative weight w * m (1 = uniform)")
        ax.tick_params(axis="x", labelsize=7, rotation=30)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=DPI)
    plt.close(fig)


def _bin_label(r: dict[str, float]) -> str:
    lo, hi = r["lo"], r["hi"]
    if np.isinf(lo):
        return f"< {hi:g}"
    if np.isinf(hi):
        return f">= {lo:g}"
    return f"{lo:g}-{hi:g}"

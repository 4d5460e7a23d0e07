"""Fit the split-conformal factors of the six modes-head checkpoints (`make levels`).

Each leave-one-out checkpoint predicts its own held-out test scene (protocol sgan); the
Mahalanobis distance of each true position under the served Gaussian is one score. all.pt's
factors are the quantiles of all five folds' scores; fold X's of the other four folds' (so X's
own test scene never calibrates X, and its test shares stay honest). Written into the
checkpoints (checkpoint.store_levels).
"""

from __future__ import annotations

import sys

import numpy as np
from sattn.model.checkpoint import (
    LEVEL_GRID,
    LevelScales,
    default_checkpoint,
    load_model,
    store_levels,
)
from sattn.model.data import FOLDS, split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.metrics import conformal_scales


def held_out(fold: str) -> dict[str, np.ndarray]:
    """The fold checkpoint's served Gaussians and truths on its own test scene."""
    model = load_model(default_checkpoint(fold))
    g: dict[str, np.ndarray] = {}
    evaluate_windows(model, split_windows(fold, "test", "sgan"), samples=0, collect=g,
                     mixture_draws=0)
    print(f"[{fold}] {len(g['truth'])} pedestrians", file=sys.stderr)
    return g


def fit(folds: list[str], pool: dict[str, dict[str, np.ndarray]]) -> LevelScales:
    cat = {k: np.concatenate([pool[f][k] for f in folds]) for k in pool[folds[0]]}
    scale = conformal_scales(cat["truth"], cat["mean"], cat["sigma"], cat["rho"], cat["valid"],
                             np.asarray(LEVEL_GRID))
    return LevelScales(LEVEL_GRID, tuple(tuple(float(x) for x in r) for r in scale),
                       "the leave-one-out checkpoints' predictions of their own test scenes "
                       f"(protocol sgan): {', '.join(folds)}")


def main() -> None:
    pool = {f: held_out(f) for f in FOLDS}
    for target in (*FOLDS, "all"):
        levels = fit([f for f in FOLDS if f != target], pool)
        store_levels(default_checkpoint(target), levels)
        k90 = levels.at([0.9])[0]
        print(f"{target}: k(0.9) at 1.2/2.4/4.8 s = {k90[2]:.2f} {k90[5]:.2f} {k90[11]:.2f}")


if __name__ == "__main__":
    main()

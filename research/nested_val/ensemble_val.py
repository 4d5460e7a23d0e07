"""Val ADE / FDE of checkpoint folders and of their ensembles: the mean of the most-likely futures
that each folder's checkpoint of a fold serves, per fold and in the fold mean (a table).

    python research/nested_val/ensemble_val.py model/checkpoints/lstm runs/seeds/s1/lstm \
        runs/seeds/s2/lstm
    python research/nested_val/ensemble_val.py --data runs/nested/data DIR...
        (the nested held-out scenes)
"""

from __future__ import annotations

import argparse

import numpy as np
from sattn.model.checkpoint import load_model
from sattn.model.data import FOLDS, split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.metrics import ade_fde


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+", help="folders of FOLD.pt checkpoints")
    ap.add_argument("--data", help="data root (default: the packaged copy)")
    args = ap.parse_args()
    names = [*args.dirs, *(f"mean of the first {k}" for k in range(2, len(args.dirs) + 1))]
    scores: dict[str, list[tuple[float, float]]] = {n: [] for n in names}
    for fold in FOLDS:
        windows = split_windows(fold, "val", "sgan", 1, args.data)
        paths, got = [], {}
        for d in args.dirs:
            got = {}
            evaluate_windows(load_model(f"{d}/{fold}.pt"), windows, 0, collect=got,
                             mixture_draws=0)
            paths.append(got["mean"])  # the served most-likely future (A, S, 2)
        preds = [*paths, *(np.mean(paths[:k], 0) for k in range(2, len(paths) + 1))]
        for name, p in zip(names, preds, strict=True):
            ade, fde = ade_fde(p, got["truth"], got["valid"])
            scores[name].append((float(ade.mean()), float(fde.mean())))
    print("| checkpoints | mean ADE | mean FDE | " + " | ".join(FOLDS) + " |")
    print("|---|---:|---:|" + "---:|" * len(FOLDS))
    for name, s in scores.items():
        a, f = np.mean(s, 0)
        cells = " | ".join(f"{x:.4f} / {y:.3f}" for x, y in s)
        print(f"| {name} | {a:.4f} | {f:.4f} | {cells} |")


if __name__ == "__main__":
    main()

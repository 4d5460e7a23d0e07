"""Most-likely candidates between the deterministic output and the mixture's mean, scored on
the scenes the nested folds held out (research/nested_val/nested_val.sh): ADE / FDE of
a x deterministic + (1 - a) x mixture mean, for a from 1 (the served rule) to 0.

    python research/nested_val/nested_blend.py --arch lstm --recipe e25
"""

from __future__ import annotations

import argparse

import torch
from sattn.model.checkpoint import load_model
from sattn.model.data import FOLDS, split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.network import Modes

ALPHAS = (1.0, 0.75, 0.5, 0.25, 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arch", default="lstm")
    ap.add_argument("--recipe", default="e25")
    ap.add_argument("--root", default="runs/nested")
    args = ap.parse_args()
    torch.set_num_threads(1)
    blended = Modes.most_likely
    weight = {"a": 1.0}

    def most_likely(self: Modes, which: str) -> torch.Tensor:  # "best" becomes the blend
        if which != "best":
            return blended(self, which)
        return weight["a"] * self.best + (1 - weight["a"]) * blended(self, "mean")

    Modes.most_likely = most_likely  # type: ignore[method-assign]
    print("| nested fold | " + " | ".join(f"a = {a}" for a in ALPHAS) + " |")
    print("|---|" + "---:|" * len(ALPHAS))
    for fold in FOLDS:
        model = load_model(f"{args.root}/{args.recipe}/{args.arch}/{fold}.pt")
        windows = split_windows(fold, "val", "sgan", 1, f"{args.root}/data")
        row = []
        for a in ALPHAS:
            weight["a"] = a
            v = evaluate_windows(model, windows, samples=0, mixture_draws=0)["model"]
            row.append(f"{v['ade_best']:.4f} / {v['fde_best']:.3f}")
        print(f"| {fold} | {' | '.join(row)} |", flush=True)


if __name__ == "__main__":
    main()

"""Val ADE / FDE of checkpoint folders at both time bases: each fold's val split as it is (0.4 s
steps), the same files resampled to biwi_eth's steps (10 / 6 of their own, rate_data.py beside
this) and both together (what finetune_rate.sh selects its epoch on), per fold and in the fold
mean, on both protocols, as markdown tables; then, per protocol and fold, the folder with the
least val ADE at both time bases.

    python research/time_base/time_base_val.py runs/long40/social-attention \
        runs/rate/ft/social-attention
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch
from rate_data import build as build_rate_root  # research/time_base/rate_data.py, beside this one
from sattn.model.checkpoint import load_model
from sattn.model.data import FOLDS, Window, split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.metrics import ade_fde
from sattn.model.network import CrowdModel


def _score(model: CrowdModel, windows: list[Window]) -> tuple[np.ndarray, np.ndarray]:
    """Per-agent ADE and FDE of the served most-likely future."""
    got: dict = {}  # type: ignore[type-arg]
    evaluate_windows(model, windows, 0, collect=got, mixture_draws=0)
    return ade_fde(got["mean"], got["truth"], got["valid"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dirs", nargs="+", help="folders of FOLD.pt checkpoints")
    ap.add_argument("--folds", nargs="+", default=list(FOLDS), choices=[*FOLDS, "all"])
    ap.add_argument("--protocols", nargs="+", default=["sgan", "paper"], choices=["sgan", "paper"],
                    help="both by default: only the paper protocol scores pedestrians seen for "
                    "part of the window, as a served crowd has (research/nested_val/nested_val.md)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    bases = ("0.4 s", "10 / 6 of it", "both")
    # score[protocol][dir][base][fold] = (ade, fde)
    score = {p: {d: {b: {} for b in bases} for d in args.dirs} for p in args.protocols}
    with tempfile.TemporaryDirectory() as tmp:
        build_rate_root(Path(tmp), splits=("val",), only=True)
        for proto in args.protocols:
            for fold in args.folds:
                plain = split_windows(fold, "val", proto, 1)
                fast = split_windows(fold, "val", proto, 1, tmp)
                for d in args.dirs:
                    model = load_model(f"{d}/{fold}.pt")
                    (a0, f0), (a1, f1) = _score(model, plain), _score(model, fast)
                    s = score[proto][d]
                    s["0.4 s"][fold] = (a0.mean(), f0.mean())
                    s["10 / 6 of it"][fold] = (a1.mean(), f1.mean())
                    s["both"][fold] = (np.concatenate([a0, a1]).mean(),
                                       np.concatenate([f0, f1]).mean())
    for proto in args.protocols:
        for b in bases:
            print(f"\nprotocol {proto}, val at {b}: ADE / FDE\n")
            print("| checkpoints | mean | " + " | ".join(args.folds) + " |")
            print("|---|---:|" + "---:|" * len(args.folds))
            for d in args.dirs:
                s = score[proto][d][b]
                a, f = np.mean([s[x] for x in args.folds], 0)
                print(f"| {d} | {a:.4f} / {f:.4f} | "
                      + " | ".join(f"{s[x][0]:.4f} / {s[x][1]:.3f}" for x in args.folds) + " |")
    for proto in args.protocols:
        print(f"\nprotocol {proto}, least val ADE at both time bases, per fold:")
        for fold in args.folds:
            best = min(args.dirs, key=lambda d: score[proto][d]["both"][fold][0])
            print(f"- {fold}: {best}")


if __name__ == "__main__":
    main()

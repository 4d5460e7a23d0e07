"""The tables of research/nested_val/nested_val.sh: each recipe's ADE/FDE on the scene each
nested fold held out of training (at its best epoch there), against constant velocity on the same
windows; then, for each fold F, the recipes' mean over the nested folds whose held-out scene is
not F's test scene (so that the recipe for F is chosen without scoring on F's test scene).

    python research/nested_val/nested_table.py --arch lstm shipped reg ...
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sattn.model.checkpoint import load_checkpoint
from sattn.model.data import FOLDS

# nested fold -> the fold whose test scene it holds out (nested_data.py's HELD_OUT)
HOLDS = {"eth": "hotel", "hotel": "eth", "univ": "zara2", "zara1": "univ", "zara2": "zara1"}


def _mean(xs: list[float]) -> float:
    return sum(xs) / max(len(xs), 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recipes", nargs="+")
    ap.add_argument("--arch", default="lstm")
    ap.add_argument("--root", default="runs/nested")
    args = ap.parse_args()
    scores: dict[str, dict[str, tuple[float, float]]] = {}
    for name in [*args.recipes, "constant velocity"]:
        scores[name] = {}
    for recipe in args.recipes:
        for fold in FOLDS:
            path = Path(args.root, recipe, args.arch, f"{fold}.pt")
            if path.is_file():
                v = load_checkpoint(str(path))["val"]
                scores[recipe][fold] = (v["ade"], v["fde"])
                scores["constant velocity"][fold] = (v["cv_ade"], v["cv_fde"])
    cols = " | ".join(f"{f} (holds out {HOLDS[f]})" for f in FOLDS)
    print(f"{args.arch}, ADE / FDE on the held-out scene\n")
    print(f"| recipe | mean ADE | mean FDE | {cols} |")
    print("|---|---:|---:|" + "---:|" * len(FOLDS))
    for name, s in scores.items():
        row = [f"{s[f][0]:.4f} / {s[f][1]:.3f}" if f in s else "-" for f in FOLDS]
        print(f"| {name} ({len(s)} folds) | {_mean([a for a, _ in s.values()]):.4f} | "
              f"{_mean([b for _, b in s.values()]):.3f} | {' | '.join(row)} |")
    print("\nFor each fold F: mean ADE / FDE over the nested folds that do not hold out F's test "
          "scene\n")
    print("| recipe | " + " | ".join(f"for {f}" for f in FOLDS) + " |")
    print("|---|" + "---:|" * len(FOLDS))
    for name, s in scores.items():
        row = []
        for f in FOLDS:
            use = [s[g] for g in FOLDS if HOLDS[g] != f and g in s]
            row.append(f"{_mean([a for a, _ in use]):.4f} / {_mean([b for _, b in use]):.3f}")
        print(f"| {name} | {' | '.join(row)} |")


if __name__ == "__main__":
    main()

"""Set the neighbourhood (ModelConfig.neighbours, radius_m) of Social Attention checkpoints in
place; the weights are untouched (a model trained on all pairs reads them fine):

    python research/neighbourhood/set_neighbourhood.py --k 8 --radius 6 \
        model/checkpoints/{eth,...,all}.pt

The served values were chosen on val by neighbourhood_val.py beside this (results/speed.md).
"""

from __future__ import annotations

import argparse
import os

import torch
from sattn.model.checkpoint import load_checkpoint


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--k", type=int, required=True, help="nearest neighbours (0: all pairs)")
    p.add_argument("--radius", type=float, required=True, help="metres (0: no limit)")
    p.add_argument("paths", nargs="+")
    a = p.parse_args()
    for path in a.paths:
        blob = load_checkpoint(path)
        if blob["config"].get("arch", "social-attention") != "social-attention":
            raise SystemExit(f"{path}: only Social Attention has spatial edges")
        blob["config"].update(neighbours=a.k, radius_m=a.radius)
        torch.save(blob, f"{path}.tmp")
        os.replace(f"{path}.tmp", path)
        print(f"{path}: neighbours={a.k}, radius_m={a.radius:g}")


if __name__ == "__main__":
    main()

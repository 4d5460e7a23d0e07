"""Constant velocity plus k-means anchors, no network: best-of-20 per fold, protocol sgan.

For each fold, fits 20 anchors per speed bin (model/anchors.py: BINS, y-flips, seed 0) to the
agent-frame residual futures of the fold's train split, and scores CV + anchors on another
split against constant velocity (metrics.constant_velocity). ADE/FDE in metres, fold mean last;
"field": least ADE and least FDE taken separately over the 20; "ours": the FDE of the least-ADE
future.

    python research/modes_search/anchors_baseline.py --split val

Measured (train stride 1, k 20, seed 0, heading "observed", the default; 2 to 7 s a fold on
2 shared CPUs, 12 to 30 s in all):

    val   | CV ADE/FDE  | anchors field | ours
    eth   | 0.447/0.989 | 0.204/0.359   | 0.204/0.424
    hotel | 0.463/1.031 | 0.211/0.373   | 0.211/0.441
    univ  | 0.391/0.860 | 0.171/0.299   | 0.171/0.354
    zara1 | 0.457/1.012 | 0.205/0.359   | 0.205/0.420
    zara2 | 0.500/1.105 | 0.224/0.396   | 0.224/0.463
    mean  | 0.452/0.999 | 0.203/0.357   | 0.203/0.420

    test  | CV ADE/FDE  | anchors field | ours          (run once, for the record)
    eth   | 0.995/2.234 | 0.404/0.635   | 0.404/0.791
    hotel | 0.323/0.617 | 0.141/0.235   | 0.141/0.256
    univ  | 0.524/1.165 | 0.251/0.452   | 0.251/0.521
    zara1 | 0.431/0.960 | 0.216/0.393   | 0.216/0.447
    zara2 | 0.326/0.728 | 0.152/0.271   | 0.152/0.322
    mean  | 0.520/1.141 | 0.232/0.397   | 0.232/0.467

With --heading last (the agent frame along the last step, so that its constant velocity is
metrics.constant_velocity) the anchors' fold means are val 0.182/0.331 field, 0.182/0.388 ours,
and test 0.212/0.369 field, 0.212/0.435 ours (eth 0.384/0.595, hotel 0.133/0.217, univ
0.219/0.414, zara1 0.192/0.366, zara2 0.135/0.252).
"""

from __future__ import annotations

import argparse
import time
from typing import Literal, cast, get_args

import numpy as np
from sattn.model.anchors import (
    BINS,
    Heading,
    anchor_futures,
    fit_anchors,
    residual_futures,
    scored_tracks,
)
from sattn.model.data import FOLDS, Protocol, split_windows
from sattn.model.metrics import ade_fde, best_of_k, best_of_k_field, constant_velocity

Split = Literal["val", "test"]


def evaluate_fold(
    fold: str, split: Split, protocol: Protocol, stride: int, k: int, heading: Heading
) -> dict[str, tuple[float, float]]:
    """{"cv", "field", "ours"} -> (ADE, FDE) metres, means over the split's scored agents."""
    res, speeds = residual_futures(split_windows(fold, "train", protocol, stride), heading)
    anchors = fit_anchors(res, speeds, k, BINS, heading=heading)
    obs, obs_valid, future = scored_tracks(split_windows(fold, split, protocol))
    valid = np.ones(future.shape[:2], dtype=bool)
    samples = anchor_futures(anchors, obs, obs_valid)  # (A, k, 12, 2)
    out = {"cv": ade_fde(constant_velocity(obs, obs_valid, future.shape[1]), future, valid),
           "field": best_of_k_field(samples, future, valid),
           "ours": best_of_k(samples, future, valid)}
    return {name: (float(a.mean()), float(f.mean())) for name, (a, f) in out.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--split", choices=get_args(Split), default="val")
    p.add_argument("--protocol", choices=get_args(Protocol), default="sgan")
    p.add_argument("--stride", type=int, default=1, help="steps between training windows")
    p.add_argument("--k", type=int, default=20, help="anchors per speed bin")
    p.add_argument("--heading", choices=get_args(Heading), default="observed")
    args = p.parse_args()
    heads = {"cv": "CV ADE/FDE", "field": "anchors field", "ours": "ours"}
    line = lambda name, cells: " | ".join([f"{name:5s}", *(  # noqa: E731
        f"{c:{max(len(h), 11)}s}" for c, h in zip(cells, heads.values(), strict=True))]).rstrip()
    print(line(args.split, heads.values()), flush=True)
    rows = []
    for fold in FOLDS:
        t0 = time.perf_counter()
        r = evaluate_fold(fold, cast(Split, args.split), args.protocol, args.stride, args.k,
                          args.heading)
        rows.append([r[c] for c in heads])
        cells = [f"{a:.3f}/{f:.3f}" for a, f in rows[-1]]
        print(line(fold, cells) + f"  ({time.perf_counter() - t0:.1f} s)", flush=True)
    print(line("mean", [f"{a:.3f}/{f:.3f}" for a, f in np.asarray(rows).mean(0)]))

if __name__ == "__main__":
    main()

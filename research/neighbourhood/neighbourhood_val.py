"""The val table that chose the served neighbourhood (ModelConfig.neighbours, radius_m): each
fold's shipped Social Attention checkpoint (trained on all pairs) evaluated on its val split with
spatial edges to the k nearest within R only, against all pairs.

    python research/neighbourhood/neighbourhood_val.py [--folds eth ...]
        [--json research/neighbourhood/neighbourhood_val.json]

Writes the numbers as JSON and prints a Markdown table (ADE/FDE of the most-likely future and
best-of-20 field, fold mean, and the largest per-fold ADE change against all pairs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch
from sattn.model.baselines import build_model
from sattn.model.checkpoint import default_checkpoint, load_checkpoint
from sattn.model.data import FOLDS, split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.network import ModelConfig

KS = (4, 8, 16)
RADII = (0.0, 3.0, 6.0)  # metres; 0: no limit
ADE_TOLERANCE_M = 0.005  # the most a neighbourhood may change a fold's val ADE


def evaluate(fold: str, k: int, radius: float) -> dict[str, float]:
    blob = load_checkpoint(default_checkpoint(fold))
    cfg = dataclasses.replace(ModelConfig.from_dict(blob["config"]), neighbours=k,
                              radius_m=radius)
    model = build_model(cfg)
    model.load_state_dict(blob["state_dict"])
    r = evaluate_windows(model.eval(), split_windows(fold, "val", "sgan"), samples=20)
    m = r["social-attention"] if "social-attention" in r else next(iter(r.values()))
    return {key: float(m[key]) for key in ("ade", "fde", "min_ade_field", "min_fde_field")}


def table(rows: list[dict[str, float]], folds: list[str]) -> str:
    dense = {f: next(r for r in rows if r["fold"] == f and r["k"] == 0) for f in folds}
    out = ["| k | R (m) | ADE | FDE | best-of-20 ADE | best-of-20 FDE | largest fold ADE change |"
           " within 0.005 m |", "|---:|---:|---:|---:|---:|---:|---:|---|"]
    for k, radius in [(0, 0.0)] + [(k, r) for k in KS for r in RADII]:
        mine = [r for r in rows if r["k"] == k and r["radius_m"] == radius]
        if len(mine) != len(folds):
            continue
        mean = {key: sum(r[key] for r in mine) / len(mine)
                for key in ("ade", "fde", "min_ade_field", "min_fde_field")}
        change = max(abs(r["ade"] - dense[str(r["fold"])]["ade"]) for r in mine)
        ok = "yes" if change <= ADE_TOLERANCE_M else "no"
        out.append(f"| {k or 'all'} | {radius or '-'} | {mean['ade']:.4f} | {mean['fde']:.4f} "
                   f"| {mean['min_ade_field']:.4f} | {mean['min_fde_field']:.4f} "
                   f"| {change:.4f} | {ok} |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--folds", nargs="+", default=list(FOLDS))
    p.add_argument("--json", default="research/neighbourhood/neighbourhood_val.json")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    path = Path(a.json)
    rows: list[dict] = json.loads(path.read_text())["rows"] if path.exists() else []
    done = {(r["fold"], r["k"], r["radius_m"]) for r in rows}
    for fold in a.folds:
        for k, radius in [(0, 0.0)] + [(k, r) for k in KS for r in RADII]:
            if (fold, k, radius) in done:  # resumable: what is in the JSON is not redone
                continue
            t = time.perf_counter()
            rows.append({"fold": fold, "k": k, "radius_m": radius, **evaluate(fold, k, radius)})
            path.write_text(json.dumps({"split": "val", "protocol": "sgan", "samples": 20,
                                        "rows": rows}, indent=1) + "\n")
            print(f"{fold} k={k} R={radius}: ADE {rows[-1]['ade']:.4f} "
                  f"({time.perf_counter() - t:.0f} s)", file=sys.stderr, flush=True)
    print(table(rows, [f for f in a.folds]))


if __name__ == "__main__":
    main()

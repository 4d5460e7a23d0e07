"""Calibrate the served Gaussian of modes checkpoints on their fold's val split, in place: set
ModelConfig.ellipse_scale to the factor on its sigmas whose 1-sigma ellipses hold 39.3 % of
the val true positions (all 12 steps pooled); the weights are untouched.

    python scripts/fit_ellipse_scale.py model/checkpoints/{eth,...,zara2,all}.pt

The fold is the checkpoint's own (its `fold` field); `all` uses every scene's val split.
"""

from __future__ import annotations

import argparse
import os

import torch

from sattn.model.checkpoint import load_checkpoint, load_model
from sattn.model.data import split_windows
from sattn.model.evaluate import evaluate_windows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("paths", nargs="+")
    a = p.parse_args()
    torch.set_num_threads(1)
    for path in a.paths:
        blob = load_checkpoint(path)
        model = load_model(path)
        if model.modes_head is None:
            raise SystemExit(f"{path}: only the modes head serves the mixture's Gaussian")
        model.cfg = type(model.cfg).from_dict({**model.cfg.to_dict(), "ellipse_scale": 1.0})
        val = split_windows(blob["fold"], "val", "sgan")
        before = evaluate_windows(model, val, samples=0)["model"]
        scale = before["ellipse_scale_fit"]
        blob["config"]["ellipse_scale"] = scale
        blob.setdefault("val", {})["ellipse_in1_4.8s_unscaled"] = before["in1_4.8s"]
        torch.save(blob, f"{path}.tmp")
        os.replace(f"{path}.tmp", path)
        after = evaluate_windows(load_model(path), val, samples=0)["model"]
        print(f"{path}: ellipse_scale {scale:.3f}; val 1-sigma share at 4.8 s "
              f"{before['in1_4.8s']:.1%} -> {after['in1_4.8s']:.1%}, 2-sigma "
              f"{before['in2_4.8s']:.1%} -> {after['in2_4.8s']:.1%}", flush=True)


if __name__ == "__main__":
    main()

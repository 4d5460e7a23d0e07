"""Calibrate the served Gaussian of modes checkpoints on their fold's val split, in place: set
ModelConfig.ellipse_scale to the factor per future step on its sigmas that brings the shares of
val true positions inside its 1- and 2-sigma ellipses nearest 39.3 % and 86.5 % (the larger
miss made least: metrics.calibrating_scales); the weights are untouched.

    python research/training/fit_ellipse_scale.py model/checkpoints/{eth,...,zara2,all}.pt

The fold is the checkpoint's own (its `fold` field); `all` uses every scene's val split.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import numpy as np
import torch
from sattn.model.checkpoint import load_checkpoint, load_model
from sattn.model.data import split_windows
from sattn.model.evaluate import CALIBRATION_STEPS, evaluate_windows
from sattn.model.metrics import calibrating_scales, ellipse_shares


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("paths", nargs="+")
    a = p.parse_args()
    torch.set_num_threads(1)
    for path in a.paths:
        blob, model = load_checkpoint(path), load_model(path)
        if model.modes_head is None:
            raise SystemExit(f"{path}: only the modes head serves the mixture's Gaussian")
        model.cfg = dataclasses.replace(model.cfg, ellipse_scale=())  # fit from the unscaled
        val = split_windows(blob["fold"], "val", "sgan")
        got: dict[str, np.ndarray] = {}
        evaluate_windows(model, val, samples=0, collect=got, mixture_draws=0)
        truth, mean, sigma, rho, ok = (got[k] for k in ("truth", "mean", "sigma", "rho", "valid"))
        scale = np.round(calibrating_scales(truth, mean, sigma, rho, ok), 4)
        blob["config"]["ellipse_scale"] = tuple(float(x) for x in scale)
        torch.save(blob, f"{path}.tmp")
        os.replace(f"{path}.tmp", path)
        before = ellipse_shares(truth, mean, sigma, rho, ok, CALIBRATION_STEPS)
        after = ellipse_shares(truth, mean, sigma * scale[None, :, None], rho, ok,
                               CALIBRATION_STEPS)
        print(f"{path}: ellipse_scale {np.round(scale, 2).tolist()}; val shares inside "
              "1 / 2 sigma at 1.2, 2.4, 4.8 s: " + ", ".join(
                  f"{100 * before[t][1]:.0f}/{100 * before[t][2]:.0f} % -> "
                  f"{100 * after[t][1]:.0f}/{100 * after[t][2]:.0f} %"
                  for t in CALIBRATION_STEPS), flush=True)


if __name__ == "__main__":
    main()

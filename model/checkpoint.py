"""Checkpoints that carry their own config, fold, metrics and training log."""

from __future__ import annotations

import importlib.resources
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from sattn.model.baselines import build_model
from sattn.model.network import ARCHS, CrowdModel, ModelConfig

__all__ = ["CHECKPOINT_DIR", "HEADS", "LEVEL_GRID", "LevelScales", "default_checkpoint",
           "load_checkpoint", "load_levels", "load_model", "save_checkpoint", "store_levels"]

CHECKPOINT_DIR = Path(str(importlib.resources.files(__package__ or "sattn.model") / "checkpoints"))
FORMAT = 1


HEADS = ("modes", "rollout")


def default_checkpoint(fold: str, arch: str = "social-attention", head: str = "modes") -> Path:
    """The shipped leave-one-out checkpoint of a fold ('all' is the serving model): with the
    modes head (the default) under checkpoints/, the paper's rollout head under
    checkpoints/rollout/; the baselines' in a folder ARCH/ there."""
    if arch not in ARCHS:
        raise ValueError(f"unknown architecture {arch!r}; choose from {', '.join(ARCHS)}")
    if head not in HEADS:
        raise ValueError(f"unknown head {head!r}; choose from {', '.join(HEADS)}")
    root = CHECKPOINT_DIR if head == "modes" else CHECKPOINT_DIR / "rollout"
    if arch == "social-attention":
        return root / f"{fold}.pt"
    return root / arch / f"{fold}.pt"


def save_checkpoint(path: str | os.PathLike[str], model: CrowdModel, **meta: Any) -> None:
    """Write weights (fp32) with the config and any metadata (fold, val, log, args)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().float().clone() for k, v in model.state_dict().items()}
    blob = {"format": FORMAT, "config": model.cfg.to_dict(), "state_dict": state, **meta}
    tmp = Path(f"{path}.tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The raw checkpoint dict; raises a clear error for a missing or foreign file."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no checkpoint at {p}")
    blob = torch.load(p, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or "config" not in blob:
        raise ValueError(f"{p} is not a sattn checkpoint (format {FORMAT})")
    return blob


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> CrowdModel:
    """Rebuild the model from the checkpoint alone, in eval mode."""
    blob = load_checkpoint(path)
    model = build_model(ModelConfig.from_dict(blob["config"]))
    model.load_state_dict(blob["state_dict"])
    return model.to(device).eval()


# The levels a checkpoint's conformal factors are fitted at (scripts/fit_levels.py)
LEVEL_GRID = (*(round(0.01 * i, 2) for i in range(1, 100)), 0.995)


def _gaussian_radius(p: np.ndarray) -> np.ndarray:
    """The Mahalanobis radius whose ellipse holds share p of a bivariate Gaussian."""
    return np.sqrt(-2.0 * np.log1p(-p))


@dataclass(frozen=True)
class LevelScales:
    """A checkpoint's split-conformal factors: at each level p of `p` (ascending) and future
    step, the factor on the served sigmas whose ellipse (sigma * k, rho) about the most-likely
    point held share p of the true positions of places the model never saw."""

    p: tuple[float, ...]
    scale: tuple[tuple[float, ...], ...]  # (L, S)
    fitted_on: str  # what the held-out predictions were

    def at(self, levels: Sequence[float]) -> list[list[float]]:
        """The factors (len(levels), S) at levels in (0, 1): linear in p between the grid's
        levels on the ratio to a Gaussian's radius, which holds its end values beyond the
        grid (so the factor goes to 0 as p does, and grows as a Gaussian's past the last)."""
        grid, q = np.asarray(self.p), np.asarray(levels, float)
        ratio = np.asarray(self.scale) / _gaussian_radius(grid)[:, None]  # (L, S)
        r = np.stack([np.interp(q, grid, ratio[:, s]) for s in range(ratio.shape[1])], -1)
        return (r * _gaussian_radius(q)[:, None]).tolist()

    def to_dict(self) -> dict[str, Any]:
        """Plain floats (numpy's too), so that the checkpoint loads weights-only."""
        return {"p": [float(x) for x in self.p],
                "scale": [[float(x) for x in r] for r in self.scale], "fitted_on": self.fitted_on}


def load_levels(path: str | os.PathLike[str]) -> LevelScales | None:
    """The checkpoint's conformal factors; None for one without."""
    d = load_checkpoint(path).get("levels")
    if d is None:
        return None
    return LevelScales(tuple(float(x) for x in d["p"]),
                       tuple(tuple(float(x) for x in r) for r in d["scale"]), str(d["fitted_on"]))


def store_levels(path: str | os.PathLike[str], levels: LevelScales) -> None:
    """Write the factors into the checkpoint, everything else as it was."""
    if not all(math.isfinite(x) and x > 0 for r in levels.scale for x in r):
        raise ValueError("conformal factors must be finite and positive")
    blob = load_checkpoint(path)
    blob["levels"] = levels.to_dict()
    tmp = Path(f"{path}.tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)

"""Checkpoints that carry their own config, fold, metrics and training log."""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path
from typing import Any

import torch
from sattn.model.baselines import build_model
from sattn.model.network import ARCHS, CrowdModel, ModelConfig

__all__ = ["CHECKPOINT_DIR", "HEADS", "default_checkpoint", "load_checkpoint", "load_model",
           "save_checkpoint"]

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

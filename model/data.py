"""ETH/UCY in the Social-GAN text format: scenes, folds, 20-step windows, batching."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

__all__ = [
    "FOLDS",
    "OBS_LEN",
    "PRED_LEN",
    "SEQ_LEN",
    "STEP_S",
    "Batch",
    "Protocol",
    "Scene",
    "Window",
    "collate",
    "data_dir",
    "load_scene",
    "load_split",
    "make_windows",
    "split_windows",
]

FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
OBS_LEN, PRED_LEN = 8, 12
SEQ_LEN = OBS_LEN + PRED_LEN
STEP_S = 0.4  # seconds between model steps (10 frame ids)
Protocol = Literal["sgan", "paper"]
Split = Literal["train", "val", "test"]


def data_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """The ETH/UCY root: the given path, else $SATTN_DATA, else ../shared/data/eth_ucy."""
    if path is not None:
        root = Path(path)
    elif os.environ.get("SATTN_DATA"):
        root = Path(os.environ["SATTN_DATA"])
    else:
        root = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "eth_ucy"
    if not root.is_dir():
        raise FileNotFoundError(
            f"ETH/UCY data not found at {root}: pass --data or set SATTN_DATA "
            "(`sattn data download` fetches it)"
        )
    return root


@dataclass(frozen=True)
class Scene:
    """One scene file as a dense grid: positions (T, P, 2) in metres, NaN where absent."""

    name: str
    frames: np.ndarray  # (T,) frame ids, sorted, one per 0.4 s step
    ped_ids: np.ndarray  # (P,) pedestrian ids, unique in this file only
    positions: np.ndarray  # (T, P, 2) float64, NaN where the pedestrian is absent

    @property
    def present(self) -> np.ndarray:
        """(T, P) bool."""
        return ~np.isnan(self.positions[..., 0])


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Parse a tab-separated `frame ped x y` file (every column as float)."""
    rows = np.loadtxt(path, delimiter="\t", dtype=np.float64, ndmin=2)
    if rows.shape[1] != 4:
        raise ValueError(f"{path}: expected 4 columns, got {rows.shape[1]}")
    frames, t_idx = np.unique(rows[:, 0], return_inverse=True)
    peds, p_idx = np.unique(rows[:, 1], return_inverse=True)
    pos = np.full((len(frames), len(peds), 2), np.nan)
    pos[t_idx, p_idx] = rows[:, 2:4]
    return Scene(Path(path).stem, frames, peds, pos)


def load_split(fold: str, split: Split, root: str | os.PathLike[str] | None = None) -> list[Scene]:
    """All scenes of one fold's split, sorted by file name. Fold "all": every scene's file of
    that split once (the union over the five folds), for the model that serves."""
    if fold not in (*FOLDS, "all"):
        raise ValueError(f"unknown fold {fold!r}; choose from {', '.join(FOLDS)} or all")
    base = data_dir(root)
    folders = [base / f / split for f in (FOLDS if fold == "all" else (fold,))]
    by_name = {f.name: f for folder in folders for f in sorted(folder.glob("*.txt"))}
    if not by_name:
        raise FileNotFoundError(f"no .txt files in {', '.join(map(str, folders))}")
    return [load_scene(by_name[n]) for n in sorted(by_name)]


@dataclass(frozen=True)
class Window:
    """A 20-step window: positions (20, N, 2) metres (0 where absent), presence, scored agents."""

    scene: str
    start: int  # index of the first step in the scene
    ped_ids: np.ndarray  # (N,)
    positions: np.ndarray  # (20, N, 2) float32
    present: np.ndarray  # (20, N) bool
    scored: np.ndarray  # (N,) bool: agents whose prediction is evaluated


def make_windows(scene: Scene, protocol: Protocol = "sgan", stride: int = 1) -> list[Window]:
    """Windows of SEQ_LEN steps every `stride` steps, filtered by the protocol.

    sgan: only pedestrians present in all 20 steps, windows with at least 2 of them.
    paper: every pedestrian present in the window; those seen at least once in the
    observed 8 steps and once in the 12 future steps are scored.
    """
    present = scene.present
    out: list[Window] = []
    for s in range(0, len(scene.frames) - SEQ_LEN + 1, stride):
        p = present[s : s + SEQ_LEN]  # (20, P)
        if protocol == "sgan":
            keep = p.all(axis=0)
            if keep.sum() < 2:
                continue
            scored: np.ndarray = np.ones(int(keep.sum()), dtype=bool)
        else:
            keep = p.any(axis=0)
            sub = p[:, keep]
            scored = np.asarray(sub[:OBS_LEN].any(axis=0) & sub[OBS_LEN:].any(axis=0))
            if not scored.any():
                continue
        pos = np.nan_to_num(scene.positions[s : s + SEQ_LEN, keep]).astype(np.float32)
        out.append(Window(scene.name, s, scene.ped_ids[keep], pos, p[:, keep].copy(), scored))
    return out


def split_windows(
    fold: str,
    split: Split,
    protocol: Protocol = "sgan",
    stride: int = 1,
    root: str | os.PathLike[str] | None = None,
) -> list[Window]:
    """Windows of every scene in one fold's split."""
    return [
        w for sc in load_split(fold, split, root) for w in make_windows(sc, protocol, stride)
    ]


@dataclass
class Batch:
    """Padded windows: positions (B, T, N, 2) metres, present (B, T, N), scored (B, N)."""

    positions: torch.Tensor
    present: torch.Tensor
    scored: torch.Tensor

    def to(self, device: torch.device | str) -> Batch:
        return Batch(self.positions.to(device), self.present.to(device), self.scored.to(device))


def collate(windows: Sequence[Window]) -> Batch:
    """Pad windows to the largest agent count with absent agents."""
    b, t = len(windows), windows[0].positions.shape[0]
    n = max(w.positions.shape[1] for w in windows)
    pos = torch.zeros(b, t, n, 2)
    present = torch.zeros(b, t, n, dtype=torch.bool)
    scored = torch.zeros(b, n, dtype=torch.bool)
    for i, w in enumerate(windows):
        k = w.positions.shape[1]
        pos[i, :, :k] = torch.from_numpy(w.positions)
        present[i, :, :k] = torch.from_numpy(w.present)
        scored[i, :k] = torch.from_numpy(w.scored)
    return Batch(pos, present, scored)

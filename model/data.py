"""ETH/UCY in the Social-GAN text format: scenes, folds, 20-step windows, batching."""

from __future__ import annotations

import gzip
import importlib.resources
import io
import json
import os
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Literal

import numpy as np
import torch

from sattn.defaults import OBS_LEN, PRED_LEN, SEQ_LEN, STEP_S

__all__ = [
    "FOLDS",
    "OBS_LEN",
    "PRED_LEN",
    "SEQ_LEN",
    "STEP_S",
    "MANIFEST",
    "Batch",
    "DataRoot",
    "Protocol",
    "Scene",
    "Window",
    "collate",
    "data_dir",
    "load_scene",
    "load_split",
    "make_windows",
    "packaged_dir",
    "regrid_scene",
    "resample_scene",
    "scene_text",
    "split_windows",
]

FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
Protocol = Literal["sgan", "paper"]
Split = Literal["train", "val", "test"]


MANIFEST = "manifest.json"  # in a compact copy: {"files": {path in the layout: stored gzip file}}


def packaged_dir() -> Path:
    """The compact copy shipped in the sattn package (sattn/data/eth_ucy)."""
    return Path(str(importlib.resources.files("sattn") / "data" / "eth_ucy"))


@dataclass(frozen=True)
class DataRoot:
    """An ETH/UCY copy: the standard layout (`<fold>/<split>/*.txt`, `raw/*.txt`) or a compact
    copy (MANIFEST maps those paths to gzip files, as research/data/pack_data.py writes it).

    Files are named by their path in the standard layout, e.g. "eth/test/biwi_eth.txt"."""

    path: Path
    source: str  # how it was found: "the given path", "$SATTN_DATA" or "the packaged copy"
    manifest: dict[str, str] | None = None  # path in the layout -> stored file; None: standard

    @classmethod
    def open(cls, path: str | os.PathLike[str] | DataRoot | None = None) -> DataRoot:
        """The given path, else $SATTN_DATA, else the packaged copy."""
        if isinstance(path, DataRoot):
            return path
        if path is not None:
            root, source = Path(path), "the given path"
        elif os.environ.get("SATTN_DATA"):
            root, source = Path(os.environ["SATTN_DATA"]), "$SATTN_DATA"
        else:
            root, source = packaged_dir(), "the packaged copy"
        if not root.is_dir():
            raise FileNotFoundError(
                f"ETH/UCY data not found at {root} ({source}): pass --data or set SATTN_DATA "
                "(`sattn data download` fetches it)"
            )
        m = root / MANIFEST
        return cls(root, source, _read_manifest(m) if m.is_file() else None)

    def __str__(self) -> str:
        kind = "standard layout" if self.manifest is None else "compact copy"
        return f"{kind} at {self.path} ({self.source})"

    def files(self, fold: str, split: str) -> list[str]:
        """The paths of one fold's split, sorted."""
        folder = PurePosixPath(fold, split)
        if self.manifest is None:
            return sorted(str(folder / f.name) for f in (self.path / folder).glob("*.txt"))
        return sorted(n for n in self.manifest if PurePosixPath(n).parent == folder)

    def stored(self, rel: str) -> Path:
        """The file on disk that holds `rel` (gzipped in a compact copy)."""
        if self.manifest is None:
            return self.path / rel
        if rel not in self.manifest:
            raise FileNotFoundError(f"{rel} is not in {self.path / MANIFEST}")
        return self.path / self.manifest[rel]

    def exists(self, rel: str) -> bool:
        return (self.manifest is None or rel in self.manifest) and self.stored(rel).is_file()

    def read_bytes(self, rel: str) -> bytes:
        """The contents of `rel`, decompressed."""
        blob = self.stored(rel).read_bytes()
        if self.manifest is None:
            return blob
        try:
            return gzip.decompress(blob)
        except (OSError, EOFError, zlib.error) as err:
            raise ValueError(f"{self.stored(rel)} (holding {rel}) is damaged: {err}") from err

    def read(self, rel: str) -> str:
        return self.read_bytes(rel).decode()


def _read_manifest(path: Path) -> dict[str, str]:
    """The map of a compact copy's manifest; a ValueError naming the file when it is damaged."""
    try:
        blob = json.loads(path.read_bytes())
    except ValueError as err:  # not JSON, or not text
        why = f"not JSON: {err}"
    else:
        files = blob.get("files") if isinstance(blob, dict) else None
        if isinstance(files, dict):
            return files
        why = 'no "files" map'
    raise ValueError(f"{path} is damaged: not the manifest of a compact ETH/UCY copy ({why})")


Root = str | os.PathLike[str] | DataRoot | None


def data_dir(path: str | os.PathLike[str] | None = None) -> Path:
    """The ETH/UCY root folder, of either layout: the given path, else $SATTN_DATA, else the
    compact copy packaged in sattn."""
    return DataRoot.open(path).path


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


def load_scene(path: str | os.PathLike[str], root: Root = None) -> Scene:
    """Parse a `frame ped x y` file (every column as float), its columns apart by tabs or
    spaces (ETH/UCY) or by commas, a header line of names allowed. Without root, path is a
    file; with root (an ETH/UCY root of either layout), a path in it like
    "eth/test/biwi_eth.txt". Each distinct frame id is one 0.4 s step (as the ETH/UCY files
    and the Social-GAN loader have it; regrid_scene puts other files on that grid)."""
    text = Path(path).read_text() if root is None else DataRoot.open(root).read(os.fspath(path))
    text = text.lstrip("\ufeff \t\r\n")  # (a spreadsheet's byte-order mark too)
    lines = text.splitlines()
    comma = bool(lines) and "," in lines[0]
    header = bool(lines) and not _numbers(lines[0].replace(",", " ").split())
    if not any(line.strip() for line in lines[int(header):]):
        raise ValueError(f"{path}: no rows")
    try:
        rows = np.loadtxt(io.StringIO(text), delimiter="," if comma else None,
                          dtype=np.float64, ndmin=2, skiprows=int(header))
    except ValueError as err:
        raise ValueError(f"{path}: not a file of `frame ped x y` numbers ({err})") from None
    if rows.shape[1] != 4:
        raise ValueError(f"{path}: expected 4 columns (frame ped x y), got {rows.shape[1]}")
    if header:
        rows = rows[:, _column_order(lines[0].replace(",", " ").split(), path)]
    bad = ~np.isfinite(rows).all(axis=1)
    if bad.any():
        raise ValueError(f"{path}: data row {int(np.argmax(bad)) + 1} holds a value that is not "
                         f"a finite number: {rows[np.argmax(bad)].tolist()}")
    if np.abs(rows[:, :2]).max() >= 2.0**53:  # (64-bit tracker ids would merge)
        raise ValueError(f"{path}: a frame or pedestrian id of 2^53 or more, which float64 "
                         "cannot tell from its neighbours; renumber them")
    frames, t_idx = np.unique(rows[:, 0], return_inverse=True)
    peds, p_idx = np.unique(rows[:, 1], return_inverse=True)
    cell = t_idx * len(peds) + p_idx
    uniq, first, count = np.unique(cell, return_index=True, return_counts=True)
    if len(uniq) < len(rows):
        f, p = rows[first[np.argmax(count > 1)], :2]
        raise ValueError(f"{path}: frame {f:g} has pedestrian {p:g} more than once")
    pos = np.full((len(frames), len(peds), 2), np.nan)
    pos[t_idx, p_idx] = rows[:, 2:4]
    return Scene(Path(path).stem, frames, peds, pos)


def crowd_origin(xy: np.ndarray) -> np.ndarray:
    """(2,) float64 metres: the position of the pedestrian nearest (in L1) the coordinate-wise
    lower median of xy (N, 2), so that the origin is in the crowd whatever strays a tracker
    reports (a mean would be dragged kilometres off by one, and every prediction with it).
    (np.partition, not np.median: 16 us a crowd, not 115.)"""
    k = (len(xy) - 1) // 2
    median = np.partition(xy, k, axis=0)[k]
    return np.array(xy[np.abs(xy - median).sum(axis=1).argmin()], np.float64)


def centred(scene: Scene) -> Scene:
    """The scene moved so that its crowd_origin is the origin (in float64), for a model that
    reads displacements alone: windows are float32, which at map coordinates (millions of
    metres) would round positions to half a metre."""
    seen = scene.positions[scene.present]  # (points, 2)
    return Scene(scene.name, scene.frames, scene.ped_ids, scene.positions - crowd_origin(seen))


# The names a header may give each column (any case); a header of other names is taken to be
# in the order frame ped x y.
COLUMN_NAMES = {
    "frame": ("frame", "frame_id", "frameid", "frame_number", "t", "time", "timestamp"),
    "ped": ("ped", "ped_id", "pedid", "pedestrian", "pedestrian_id", "id", "agent", "agent_id",
            "track", "track_id", "trackid"),
    "x": ("x", "pos_x", "x_m"),
    "y": ("y", "pos_y", "y_m"),
}


def _column_order(names: list[str], path: object) -> list[int]:
    """The columns of frame, ped, x, y in a header's order: a file whose header names them in
    another order (ped,frame,x,y) is read by its names."""
    which: dict[str, int] = {}
    for k, name in enumerate(names):
        for col, aliases in COLUMN_NAMES.items():
            if name.strip().lower() in aliases:
                which.setdefault(col, k)
    if not which:
        return [0, 1, 2, 3]
    if len(which) < 4 or len(names) != 4:
        missing = [c for c in COLUMN_NAMES if c not in which]
        raise ValueError(f"{path}: the header {' '.join(names)!r} names some columns but not "
                         f"{', '.join(missing) or 'four'}; name all four (frame ped x y) or "
                         "none")
    return [which[c] for c in COLUMN_NAMES]


def _numbers(fields: list[str]) -> bool:
    try:
        [float(f) for f in fields]
    except ValueError:
        return False
    return bool(fields)


def regrid_scene(scene: Scene, frame_s: float, max_gap_s: float = 2 * STEP_S) -> Scene:
    """A scene whose frame ids count `frame_s` seconds each (a 25 fps video's frame numbers:
    0.04; ETH/UCY's ids are such numbers too), on the model's grid of 0.4 s steps from its
    first frame: each pedestrian's position at a step is interpolated linearly between its two
    annotations around it, when those are at most max_gap_s apart (an annotation on the step:
    that one); absent otherwise. Time gaps with nobody annotated stay gaps, where load_scene
    alone would join the frames on both sides as consecutive steps."""
    if not (frame_s > 0 and np.isfinite(frame_s)):
        raise ValueError(f"frame_s must be a positive number of seconds, got {frame_s}")
    t = (scene.frames - scene.frames[0]) * frame_s
    grid = np.arange(0.0, t[-1] + 1e-6, STEP_S)
    pos = np.full((len(grid), len(scene.ped_ids), 2), np.nan)
    for p in range(len(scene.ped_ids)):
        seen = scene.present[:, p]
        tp, xy = t[seen], scene.positions[seen, p]
        hi = np.clip(np.searchsorted(tp, grid - 1e-6), 0, len(tp) - 1)
        lo = np.clip(hi - 1, 0, len(tp) - 1)
        exact = np.abs(tp[hi] - grid) <= 1e-6
        inside = (tp[lo] <= grid) & (grid <= tp[hi]) & (tp[hi] - tp[lo] <= max_gap_s + 1e-6)
        ok = exact | inside
        for d in range(2):
            pos[ok, p, d] = np.interp(grid[ok], tp, xy[:, d])
    seen = ~np.isnan(pos[..., 0]).all(axis=0)
    return Scene(scene.name, 10.0 * np.arange(len(grid)), scene.ped_ids[seen], pos[:, seen])


def load_split(fold: str, split: Split, root: Root = None) -> list[Scene]:
    """All scenes of one fold's split, sorted by file name. Fold "all": every scene's file of
    that split once (the union over the five folds), for the model that serves."""
    if fold not in (*FOLDS, "all"):
        raise ValueError(f"unknown fold {fold!r}; choose from {', '.join(FOLDS)} or all")
    base = DataRoot.open(root)
    folds = FOLDS if fold == "all" else (fold,)
    by_name = {PurePosixPath(rel).name: rel for f in folds for rel in base.files(f, split)}
    if not by_name:
        folders = ", ".join(f"{f}/{split}" for f in folds)
        raise FileNotFoundError(f"no .txt files in {folders} of the ETH/UCY {base}")
    return [load_scene(by_name[n], base) for n in sorted(by_name)]


def resample_scene(scene: Scene, rate: float) -> Scene:
    """The scene at steps of `rate` of its own steps (rate 10 / 6: the time base of the sgan
    split's biwi_eth, data PROVENANCE): positions linearly interpolated, a pedestrian present at
    a new step when it is present at both steps around it (or at the step itself, when the new
    step falls on one); frames renumbered 10 apart."""
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate}")
    t = np.arange(0.0, len(scene.frames) - 1 + 1e-9, rate)
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, len(scene.frames) - 1)
    w = (t - lo)[:, None, None]
    pos = scene.positions[lo] * (1 - w) + scene.positions[hi] * w  # NaN where either is absent
    pos = np.where(w == 0, scene.positions[lo], pos)  # on an original step: that step alone
    seen = ~np.isnan(pos[..., 0]).all(axis=0)
    return Scene(scene.name, 10.0 * np.arange(len(t)), scene.ped_ids[seen], pos[:, seen])


def scene_text(scene: Scene) -> str:
    """The scene as a tab-separated `frame ped x y` file (0.1 mm), which load_scene reads back."""
    t_idx, p_idx = np.nonzero(scene.present)
    xy = scene.positions[t_idx, p_idx]
    return "".join(f"{scene.frames[t]:.1f}\t{scene.ped_ids[p]:.1f}\t{x:.4f}\t{y:.4f}\n"
                   for t, p, (x, y) in zip(t_idx, p_idx, xy, strict=True))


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
    paper: every pedestrian present in the window; those present at the last observed step
    (the present, from which a prediction starts) and seen at least once in the 12 future
    steps are scored.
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
            scored = np.asarray(sub[OBS_LEN - 1] & sub[OBS_LEN:].any(axis=0))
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
    root: Root = None,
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

"""Most-likely ADE on a fold's val split by the walker's last observed speed, for checkpoints
side by side with constant velocity: how each extrapolates to walkers faster than most of
its training (ETH's test split has 44 % of its walkers above 0.6 m per step, training 2 %).

    python research/fast_walkers/speed_bins_val.py --fold eth runs/a.pt runs/b.pt [--json out.json]
    python research/fast_walkers/speed_bins_val.py --fold eth --data runs/rate/val ...
        (val at 10 / 6 steps)
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from sattn.model.checkpoint import load_model
from sattn.model.data import DataRoot, collate, split_windows

from sattn.defaults import OBS_LEN, PRED_LEN

EDGES = (0.0, 0.1, 0.3, 0.6, 0.8, float("inf"))  # metres per step


def errors(path: str | None, windows: list, chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Per scored agent: ADE (metres) of the checkpoint's most-likely future (constant velocity
    when path is None), and its last observed speed (metres per step)."""
    model = load_model(path) if path else None
    ade, speed = [], []
    for i in range(0, len(windows), chunk):
        b = collate(windows[i:i + chunk])
        pos, present = b.positions, b.present
        truth = pos[:, OBS_LEN:OBS_LEN + PRED_LEN]  # (B, S, N, 2)
        vel = pos[:, OBS_LEN - 1] - pos[:, OBS_LEN - 2]  # (B, N, 2)
        if model is None:
            k = torch.arange(1, PRED_LEN + 1, dtype=pos.dtype)[None, :, None, None]
            pred = pos[:, OBS_LEN - 1][:, None] + k * vel[:, None]
        else:
            with torch.no_grad():
                state, _ = model.observe(pos[:, :OBS_LEN], present[:, :OBS_LEN])
                pred = model.modes(state).most_likely(model.cfg.most_likely)
        ok = b.scored & present[:, OBS_LEN - 2:OBS_LEN + PRED_LEN].all(1)  # (B, N)
        ade.append((pred - truth).norm(dim=-1).mean(1)[ok].numpy())
        speed.append(vel.norm(dim=-1)[ok].numpy())
    return np.concatenate(ade), np.concatenate(speed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fold", required=True)
    ap.add_argument("--split", default="val")
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--json")
    ap.add_argument("--data", help="data root (default: $SATTN_DATA, else the packaged copy; "
                    "runs/rate/val: the val split at biwi_eth's time base, "
                    "research/time_base/rate_data.py --splits val --only)")
    a = ap.parse_args()
    torch.set_num_threads(1)
    windows = split_windows(a.fold, a.split, "sgan", 1, a.data)
    rows: dict[str, list[float]] = {}
    counts: list[int] = []
    for path in [None, *a.checkpoints]:
        ade, speed = errors(path, windows)
        bins = np.digitize(speed, EDGES[1:-1])
        counts = [int((bins == i).sum()) for i in range(len(EDGES) - 1)]
        rows[path or "constant velocity"] = [float(ade[bins == i].mean()) if counts[i] else
                                             float("nan") for i in range(len(EDGES) - 1)]
    heads = [f"{lo:g}-{hi:g}" for lo, hi in zip(EDGES[:-1], EDGES[1:], strict=True)]
    print(f"{a.fold} {a.split}: ADE (m) by last speed (m/step); agents {counts}")
    print("| model | " + " | ".join(heads) + " |")
    print("|---|" + "---:|" * len(heads))
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(f"{x:.3f}" for x in r) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"fold": a.fold, "split": a.split, "data": a.data or DataRoot.open().source,
                       "edges": EDGES[:-1], "agents": counts, "ade": rows}, f, indent=1)


if __name__ == "__main__":
    main()

"""The modes-head recipe search as tables: one row per recipe (runs/search/ARCH-NAME/), the
val split's fold means, per-fold most-likely ADE against constant velocity, and per-fold
best-of-20 against anchors alone (runs/search/anchors-alone/, scripts/anchors_model.py).

    python research/modes_search/search_table.py > research/modes_search/modes_search.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
BASE = "8 epochs, batch 32, lr 2e-3, stride 2, K = 20 anchors per speed bin, linear decoder"
# What each recipe name means (research/modes_search/search_modes.sh NAME:"flags"), beyond BASE
RECIPES = {
    "anchors-alone": "no network: constant velocity plus the fold's 20 anchors, all equally "
                     "likely (scripts/anchors_model.py; the agent frame of the runs below)",
    "world": "inputs and anchors in the world frame",
    "frame": "inputs and anchors in each pedestrian's frame (--agent-frame); the winner is the "
             "refined mode nearest the truth",
    "frame-cos16": "frame, 16 epochs, cosine schedule",
    "frame-reg": "frame, weight decay 1e-4, speed scaling 0.2, dropout 0.1 on the head",
    "frame-last": "frame along the last displacement alone (heading_decay 0)",
    "frame-assign": "frame; the winner is the mode whose unrefined anchor is nearest "
                    "(assign anchor)",
    "frame-assign-ema": "frame-assign, weights averaged (EMA 0.995)",
    "frame-assign-lr5e4": "frame-assign, lr 5e-4",
    "dec-assign": "frame-assign, one MLP of features and anchor per mode (decoder anchor)",
    "dec-assign-ema": "dec-assign, EMA 0.995",
    "k40": "dec-assign with K = 40 modes; the 20 most probable scored",
    "k64": "dec-assign with K = 64 modes; the 20 most probable scored",
    "final": "frame-assign-ema: the previous shipped recipe",
    "relaxed": "final, then 3 more epochs from its weights (--init) with the relaxed base: "
               "base relax, v* and tau fitted to the fold's train futures (modes_train."
               "fit_relax), anchors refitted over it; the best val epoch kept "
               "(research/modes_search/finetune_relaxed.sh)",
    "finetune-cv": "the control for relaxed: the same 3 more epochs from final with the "
                   "constant-velocity base (BASE=cv research/modes_search/finetune_relaxed.sh)",
    "relaxed-scratch25": "frame-assign-ema with the relaxed base, from scratch, 25 epochs "
                         "(research/training/train_modes.sh): the shipped recipe",
    "anchors-relaxed": "no network: the relaxed base fitted to the fold's train split plus its "
                       "20 anchors, all equally likely (scripts/anchors_model.py --base relax)",
}


def _runs(root: Path) -> dict[str, dict[str, tuple[dict[str, float], dict[str, float]]]]:
    out = {}
    for run in sorted(p for p in root.iterdir() if p.is_dir()):
        rows = {}
        for f in FOLDS:
            path = run / f"{f}.val.json"
            if path.is_file():
                r = json.loads(path.read_text())["folds"][f]
                model = next(k for k in r if k != "cv")
                rows[f] = (r[model], r["cv"])
        if rows:
            out[run.name] = rows
    return out


def _recipe(name: str) -> str:
    for arch in ("social-attention-", "social-lstm-", "lstm-"):
        if name.startswith(arch):
            return name[len(arch):]
    return name


def main(root: Path = Path("runs/search")) -> None:
    runs = _runs(root)
    print("# The modes-head recipe search (val, protocol sgan)\n")
    print(f"Every number is on the fold's val split (chosen there, never on test). Common to "
          f"every run unless named: {BASE}. Written by "
          "`python research/modes_search/search_table.py` from runs/search/ "
          "(`research/modes_search/search_modes.sh` trains them; `sattn evaluate --split val "
          "--samples 20` scores them). Best-of-20: the 20 modes (of K = 40 or 64: the 20 most "
          "probable); FDE (field) is the least FDE, FDE (ours) the FDE of the least-ADE mode; "
          "NLL: nats per step of the true future under the mixture. Fold means are over the "
          "folds a run has, so compare runs fold by fold.\n")
    print("| recipe | what |\n|---|---|")
    for name in sorted({_recipe(n) for n in runs}):
        print(f"| {name} | {RECIPES.get(name, '-')} |")
    print("\n## Most-likely ADE per fold, against constant velocity\n")
    print("| run | folds | ADE | FDE | best-of-20 ADE | FDE (field) | FDE (ours) | NLL "
          "| below CV (ADE) | " + " | ".join(f"{f} ADE / CV" for f in FOLDS) + " |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(FOLDS))
    for name, rows in runs.items():
        n = len(rows)
        mean = {k: sum(m[k] for m, _ in rows.values()) / n
                for k in ("ade", "fde", "min_ade", "min_fde_field", "min_fde", "nll")}
        below = sum(m["ade"] < cv["ade"] for m, cv in rows.values())
        cells = [f"{rows[f][0]['ade']:.3f} / {rows[f][1]['ade']:.3f}" if f in rows else "-"
                 for f in FOLDS]
        print(f"| {name} | {n} | {mean['ade']:.3f} | {mean['fde']:.3f} | "
              f"{mean['min_ade']:.3f} | {mean['min_fde_field']:.3f} | {mean['min_fde']:.3f} | "
              f"{mean['nll']:.2f} | {below} of {n} | " + " | ".join(cells) + " |")
    anchors = runs.get("anchors-alone", {})
    print("\n## Best-of-20 per fold (ADE / FDE field), against anchors alone\n")
    print("| run | " + " | ".join(FOLDS) + " | folds below anchors in both |")
    print("|---|" + "---:|" * (len(FOLDS) + 1))
    for name, rows in runs.items():
        cells = [f"{rows[f][0]['min_ade']:.3f} / {rows[f][0]['min_fde_field']:.3f}"
                 if f in rows else "-" for f in FOLDS]
        both = [f for f in rows if f in anchors and name != "anchors-alone"
                and rows[f][0]["min_ade"] < anchors[f][0]["min_ade"]
                and rows[f][0]["min_fde_field"] < anchors[f][0]["min_fde_field"]]
        have = sum(f in anchors for f in rows)
        tail = "-" if name == "anchors-alone" or not have else f"{len(both)} of {have}"
        print(f"| {name} | " + " | ".join(cells) + f" | {tail} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/search"))

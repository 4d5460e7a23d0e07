"""The modes-head recipe search as a table: one row per recipe (runs/search/ARCH-NAME/), the
val split's fold means and per-fold most-likely ADE against constant velocity.

    python scripts/search_table.py > results/modes_search.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")


def _means(rows: dict[str, tuple[dict[str, float], dict[str, float]]]) -> dict[str, float]:
    keys = ("ade", "fde", "min_ade", "min_fde_field", "min_fde", "nll")
    return {k: sum(m[k] for m, _ in rows.values()) / len(rows) for k in keys}


def main(root: Path = Path("runs/search")) -> None:
    print("| recipe | folds | ADE | FDE | best-of-20 ADE | FDE (field) | FDE (ours) | NLL "
          "| below CV (ADE) | " + " | ".join(f"{f} ADE / CV" for f in FOLDS) + " |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|" + "---:|" * len(FOLDS))
    for run in sorted(p for p in root.iterdir() if p.is_dir()):
        rows = {}
        for f in FOLDS:
            path = run / f"{f}.val.json"
            if path.is_file():
                r = json.loads(path.read_text())["folds"][f]
                model = next(k for k in r if k != "cv")
                rows[f] = (r[model], r["cv"])
        if not rows:
            continue
        mean = _means(rows)
        below = sum(m["ade"] < cv["ade"] for m, cv in rows.values())
        cells = [f"{rows[f][0]['ade']:.3f} / {rows[f][1]['ade']:.3f}" if f in rows else "-"
                 for f in FOLDS]
        print(f"| {run.name} | {len(rows)} | {mean['ade']:.3f} | {mean['fde']:.3f} | "
              f"{mean['min_ade']:.3f} | {mean['min_fde_field']:.3f} | {mean['min_fde']:.3f} | "
              f"{mean['nll']:.2f} | {below} of {len(rows)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs/search"))

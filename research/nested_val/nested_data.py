"""A data root for choosing a recipe on scenes a model never trained on, without test.

The val split of each fold is the last ~20 % of the same scenes it trains on, so it cannot
show what a recipe does for a new scene, which is what the leave-one-out test asks. This
writes a standard-layout root in which each fold's train split loses one more scene (one of
its training scenes, each scene held out by exactly one fold) and its val split is that
scene, whole (its train and val files). The fold's own test scene is not copied.

    python research/nested_val/nested_data.py [--out runs/nested/data]
    sattn train ... --data runs/nested/data   # selected and scored on the held-out scene
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path, PurePosixPath

from sattn.model.data import FOLDS, DataRoot

# The training scene each fold also holds out (file-name prefix): every scene once; hotel
# holds out eth, the scene whose 0.67 s steps make its walkers look fast.
HELD_OUT = {"eth": "biwi_hotel", "hotel": "biwi_eth", "univ": "crowds_zara02",
            "zara1": "students", "zara2": "crowds_zara01"}


def build(out: Path, root: str | None = None) -> dict[str, tuple[list[str], list[str]]]:
    """Write the nested root at out; per fold the (train, val) file names."""
    src = DataRoot.open(root)
    shutil.rmtree(out, ignore_errors=True)
    layout: dict[str, tuple[list[str], list[str]]] = {}
    for fold in FOLDS:
        scene = HELD_OUT[fold]
        files = [rel for split in ("train", "val") for rel in src.files(fold, split)]
        held = [r for r in files if PurePosixPath(r).name.startswith(scene)]
        train = [r for r in src.files(fold, "train") if r not in held]
        if not held or not train:
            raise SystemExit(f"fold {fold}: no {scene} files to hold out in {src}")
        for split, rels in (("train", train), ("val", held)):
            folder = out / fold / split
            folder.mkdir(parents=True, exist_ok=True)
            for rel in rels:
                (folder / PurePosixPath(rel).name).write_bytes(src.read_bytes(rel))
        layout[fold] = ([PurePosixPath(r).name for r in train],
                        [PurePosixPath(r).name for r in held])
    return layout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/nested/data")
    ap.add_argument("--data", help="the source root (default: $SATTN_DATA, else packaged)")
    args = ap.parse_args()
    for fold, (train, val) in build(Path(args.out), args.data).items():
        print(f"{fold}: train {', '.join(train)}; val {', '.join(val)}")


if __name__ == "__main__":
    main()

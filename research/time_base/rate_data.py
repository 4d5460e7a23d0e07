"""A data root whose scenes are also seen at another time base (frame-rate augmentation).

The sgan split's ETH file (biwi_eth) is a linear interpolation of the original 0.4 s track at
steps of 10 original frames, about 0.67 s (data PROVENANCE, known issue 1), while every other
scene keeps 0.4 s steps: a model trained on those sees ETH's walkers move 1.67 times farther
per step, and its 12 steps span 8 s. This writes a standard-layout root in which the chosen
splits of each fold also hold each of their files resampled the same way (data.resample_scene,
`<name>_r1p667.txt`; biwi_eth's own train and val files, at that time base already, are copied
only): with --splits train val (the recipe tried, finetune_rate.sh beside this) a model meets the
longer steps in training and the epoch kept is the best at both time bases. Other splits are copied
unchanged. With --only the resampled files replace the originals: a val set at the other time
base alone, to score a recipe on without test.

    python research/time_base/rate_data.py --out runs/rate/datav --splits train val
    python research/time_base/rate_data.py --out runs/rate/val --splits val --only
    sattn train ... --data runs/rate/datav
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path, PurePosixPath

from sattn.model.data import FOLDS, DataRoot, load_scene, resample_scene, scene_text

RATE = 10 / 6  # biwi_eth's step in original 0.4 s steps


ALREADY = "biwi_eth"  # files at that time base already: copied, never resampled again


def build(out: Path, root: str | None = None, rate: float = RATE,
          splits: tuple[str, ...] = ("train",), only: bool = False) -> dict[str, int]:
    """Write the root at out (built beside it, then moved into place); per fold the number of
    files resampled. Test splits are never resampled."""
    if "test" in splits:
        raise ValueError("test splits are copied as they are, never resampled")
    src = DataRoot.open(root)
    out = out.resolve()
    if src.path.resolve() in (out, *out.parents) or out in src.path.resolve().parents:
        raise ValueError(f"--out {out.name} must not hold, or be inside, the source root")
    final, out = out, out.with_name(out.name + ".tmp")
    shutil.rmtree(out, ignore_errors=True)
    tag = f"_r{rate:.3f}".replace(".", "p")
    added: dict[str, int] = {}
    for fold in FOLDS:
        added[fold] = 0
        for split in ("train", "val", "test"):
            folder = out / fold / split
            folder.mkdir(parents=True, exist_ok=True)
            for rel in src.files(fold, split):
                name = PurePosixPath(rel).name
                again = split in splits and not name.startswith(ALREADY)
                if not (only and again):
                    (folder / name).write_bytes(src.read_bytes(rel))
                if again:
                    text = scene_text(resample_scene(load_scene(rel, src), rate))
                    if text:  # (a scene with nobody at two neighbouring steps is left out)
                        (folder / f"{Path(name).stem}{tag}.txt").write_text(text)
                        added[fold] += 1
    shutil.rmtree(final, ignore_errors=True)
    out.rename(final)
    return added


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--data", help="the source root (default: $SATTN_DATA, else packaged)")
    ap.add_argument("--rate", type=float, default=RATE,
                    help="the new step in original steps (default 10 / 6, biwi_eth's)")
    ap.add_argument("--splits", nargs="+", default=["train"], choices=["train", "val"],
                    help="the splits that get resampled copies (default: train)")
    ap.add_argument("--only", action="store_true",
                    help="the resampled copies replace those splits' files")
    args = ap.parse_args()
    built = build(Path(args.out), args.data, args.rate, tuple(args.splits), args.only)
    for fold, n in built.items():
        print(f"{fold}: {n} files resampled at steps of {args.rate:.3f}")


if __name__ == "__main__":
    main()

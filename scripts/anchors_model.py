"""Anchors alone, as a checkpoint: constant velocity plus each fold's 20 anchors per speed bin,
with no network, scored by `sattn evaluate` exactly like the trained models.

For each fold, builds the modes head of the shipped recipe (config from --like, by default the
fold's shipped Social Attention checkpoint: the same agent frame, heading and bins) on an
independent LSTM, fits its anchors to the fold's train split as training does
(modes_train.fit_model_anchors), and zeroes every output layer of the head: each mode is then
its anchor, all modes equally likely, every sigma 0.3 m, and the most-likely future is constant
velocity; nothing the LSTM computes reaches the output. Writes runs/anchors/FOLD.pt.

With --base relax the base is the relaxed path fitted to the fold's train split (modes_train.
fit_relax) instead of constant velocity, and the anchors are fitted over it: the whole prior of
a relaxed checkpoint, with no network. --data fits both to another root's train split (the
shipped head's: runs/rate/datav, research/time_base/finetune_rate.sh).

    python scripts/anchors_model.py [--base relax --out runs/anchors-relaxed] [--data ROOT]
    sattn evaluate --fold eth --model runs/anchors/eth.pt --samples 20
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch
from sattn.model.baselines import build_model
from sattn.model.checkpoint import default_checkpoint, load_checkpoint, save_checkpoint
from sattn.model.data import FOLDS, DataRoot, split_windows
from sattn.model.modes_train import fit_model_anchors
from sattn.model.network import ModelConfig


def anchors_only(fold: str, like: Path, stride: int, base: str = "cv",
                 data: str | None = None) -> torch.nn.Module:
    cfg = ModelConfig.from_dict(load_checkpoint(like)["config"])
    if cfg.head != "modes":
        raise ValueError(f"{like} has no modes head")
    model = build_model(dataclasses.replace(cfg, arch="lstm", most_likely="best", base=base,
                                            ellipse_scale=()))
    head = model.modes_head
    assert head is not None
    with torch.no_grad():
        for lin in (head.score, head.refine, head.deterministic):
            lin.weight.zero_()
            lin.bias.zero_()
        head.refine.bias.view(head.k, head.s, 5)[..., 2:4] = torch.tensor(0.3).log()
    fit_model_anchors(model, split_windows(fold, "train", "sgan", stride, data), seed=0)
    return model.eval()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--fold", choices=(*FOLDS, "all"), default="all")
    p.add_argument("--stride", type=int, default=2, help="steps between training windows")
    p.add_argument("--out", default="runs/anchors", help="folder for FOLD.pt")
    p.add_argument("--like", help="take the head's config from this checkpoint instead")
    p.add_argument("--base", choices=("cv", "relax"), default="cv",
                   help="constant velocity (anchors alone), or the relaxed path fitted to train")
    p.add_argument("--data", help="the root whose train split they are fitted to (default: "
                   "$SATTN_DATA, else the packaged copy)")
    args = p.parse_args()
    for fold in FOLDS if args.fold == "all" else (args.fold,):
        like = Path(args.like) if args.like else default_checkpoint(fold)
        name = args.like or f"model/checkpoints/{fold}.pt"
        model = anchors_only(fold, like, args.stride, args.base, args.data)
        out = Path(args.out) / f"{fold}.pt"
        data = args.data or DataRoot.open().source  # (not a path of this machine)
        save_checkpoint(out, model, fold=fold, config_of=name, base=args.base, data=data)
        print(f"{fold}: {out} (config of {name}, base {args.base}, data {data})")


if __name__ == "__main__":
    main()

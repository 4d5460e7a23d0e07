"""Val ADE / FDE of checkpoints at an earlier epoch and at their best epoch, from the training
log each checkpoint carries (the most-likely future each epoch would have served).

    python research/nested_val/epochs_table.py --at 25 model/checkpoints/*.pt \
        model/checkpoints/*/*.pt
"""

from __future__ import annotations

import argparse

from sattn.model.checkpoint import load_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--at", type=int, default=25, help="the earlier epoch")
    args = ap.parse_args()
    print(f"| checkpoint | val ADE / FDE at epoch {args.at} | best epoch | val ADE / FDE there |")
    print("|---|---:|---:|---:|")
    for path in args.checkpoints:
        blob = load_checkpoint(path)
        log, best = blob["log"], blob["val"]
        row = next((r for r in log if r["epoch"] == args.at), None)
        if row is None:
            print(f"| {path} | - | {best['epoch']} | {best['ade']:.4f} / {best['fde']:.4f} |")
            continue
        # (a log row's val_ade / val_fde are those of the most-likely future that epoch chose)
        print(f"| {path} | {row['val_ade']:.4f} / {row['val_fde']:.4f} | {best['epoch']} "
              f"| {best['ade']:.4f} / {best['fde']:.4f} |")


if __name__ == "__main__":
    main()

"""Plot val ADE per epoch of each shipped checkpoint against constant velocity.

    python research/training/plot_training.py [--out research/training/training.png]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sattn.model.checkpoint import CHECKPOINT_DIR, load_checkpoint  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "training.png"))
    out = Path(ap.parse_args().out)
    ckpts = sorted(CHECKPOINT_DIR.glob("*.pt"))
    fig, axes = plt.subplots(1, len(ckpts), figsize=(3.2 * len(ckpts), 3), squeeze=False)
    for ax, p in zip(axes[0], ckpts, strict=True):
        log = load_checkpoint(p)["log"]
        ep = [r["epoch"] for r in log]
        ax.plot(ep, [r["val_ade"] for r in log], "o-", color="tab:red", label="model")
        ax.axhline(log[0]["val_cv_ade"], color="grey", ls="--", label="constant velocity")
        ax.set_title(p.stem)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("val ADE (m), most-likely")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

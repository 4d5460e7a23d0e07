"""Plot the crowd-scale bench (results/bench.json): window and streaming-step time against the
number of pedestrians, all pairs against neighbourhoods, fp32 and bf16, with the targets.

    python scripts/plot_bench.py [--out docs/figures/bench_scale.png]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sattn.model.bench import CROWD_TARGETS  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bench", default=str(ROOT / "results" / "bench.json"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "figures" / "bench_scale.png"))
    a = ap.parse_args()
    bench = json.loads(Path(a.bench).read_text())
    rows = bench["crowd"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, col, title in ((axes[0], "window_ms", "window (8 steps + modes head)"),
                           (axes[1], "stream_ms", "streaming step (1 step + modes head)")):
        for graph, style in (("dense", "--"), ("neighbourhoods", "-")):
            for dtype, colour in (("fp32", "tab:blue"), ("bf16", "tab:orange")):
                pts = sorted((r["agents"], r[col]) for r in rows if r["dtype"] == dtype
                             and r["dense"] == (graph == "dense"))
                if pts:
                    label = f"{'all pairs' if graph == 'dense' else rows[-1]['graph']}, {dtype}"
                    ax.plot(*zip(*pts, strict=True), style, marker="o", color=colour, ms=3,
                            label=label)
        for _, _, n, c, ms in CROWD_TARGETS:
            if c == col:
                ax.plot([n], [ms], "k_", ms=14, mew=2)
                ax.annotate(f"target {ms:g} ms", (n, ms), textcoords="offset points",
                            xytext=(4, 4), fontsize=7)
        ax.set(xscale="log", yscale="log", xlabel="pedestrians N", ylabel="ms, batch 1",
               title=title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"sattn bench model: torch {bench['torch']}, {bench['threads']} threads, "
                 f"{bench['cpu_capability']}", fontsize=9)
    fig.tight_layout()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=120)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

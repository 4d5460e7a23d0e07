"""What the attention learned, on the test folds (the paper's Figure 4 and its statistics).

    python research/attention/attention.py plot --fold hotel --window 40 --agent 23 --out fig.png
    python research/attention/attention.py plot --fold hotel --case stationary-near-moving-far \
        --out fig.png
    python research/attention/attention.py stats --fold all --bf16 \
        --json research/attention/attention.json --plot research/attention/attention_stats.png

`plot` draws one test window as the paper's Figure 4 with the fold's own leave-one-out
checkpoint and prints the weights; `stats` relates each weight to distance, closing speed and
standing still, and records the best scene of each case (make_gallery.py draws them).
Needs matplotlib (`pip install -e ".[plot]"`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from attention_stats import collect_pairs, format_summaries, summarize
from figures import CASES, pick_scene, plot_scene, plot_stats
from sattn.model.checkpoint import HEADS, default_checkpoint, load_model
from sattn.model.data import FOLDS, OBS_LEN, split_windows
from sattn.model.evaluate import parse_folds
from sattn.model.network import CrowdModel

DATA_HELP = "ETH/UCY root, standard or compact (default $SATTN_DATA, else the packaged copy)"


def _scene_model(fold: str, path: str | None, head: str = "modes") -> CrowdModel:
    model = load_model(path or default_checkpoint(fold, head=head))
    if model.cfg.arch != "social-attention":
        raise ValueError(f"a {model.cfg.arch} model has no attention to look at")
    return model


def _plot(a: argparse.Namespace) -> int:

    if a.agent is not None and a.window is None:
        raise ValueError("--agent needs --window")
    model = _scene_model(a.fold, a.model, a.head)
    windows = split_windows(a.fold, "test", a.protocol, a.stride, a.data)
    if a.window is not None and not 0 <= a.window < len(windows):
        raise ValueError(f"--window must be in 0..{len(windows) - 1} for {a.fold} test "
                         f"({a.protocol} protocol, stride {a.stride})")
    k, agent, score = a.window, a.agent, None
    if agent is None:  # find the scene (or the pedestrian of the given window) that fits
        pool = windows if k is None else [windows[k]]
        found, agent, score = pick_scene(collect_pairs(model, pool, a.bf16, progress=True),
                                         a.case)
        k = found if k is None else k
    w = windows[k]
    now = w.start + OBS_LEN - 1  # the scene step of the window's present
    title = (f"{a.fold} test ({w.scene}, step {now}), window {k}, pedestrian {agent}"
             + ("" if score is None else f"\ncase {a.case}: score {score:.2f}"))
    weights = plot_scene(model, w, agent, a.out, a.samples, title, a.seed)
    print(json.dumps({"fold": a.fold, "window": k, "agent": agent, "scene": w.scene,
                      "present_step": now, "case": None if score is None else a.case,
                      "score": score,
                      "weights": weights, "out": a.out}))
    return 0


def _stats(a: argparse.Namespace) -> int:

    summaries = {}
    for fold in parse_folds(a.fold):
        model = _scene_model(fold, a.model, a.head)
        windows = split_windows(fold, "test", a.protocol, a.stride, a.data)
        print(f"[{fold}] {len(windows)} windows", file=sys.stderr)
        pairs = collect_pairs(model, windows, a.bf16, progress=True)
        summaries[fold] = {**summarize(pairs), "cases": _best_scenes(pairs)}
    print(format_summaries(summaries))
    if a.json:
        Path(a.json).write_text(json.dumps(
            {"protocol": a.protocol, "stride": a.stride, "head": a.head, "model": a.model,
             "folds": summaries}, indent=2) + "\n")
    if a.plot:
        plot_stats(summaries, a.plot)
    return 0


def _best_scenes(pairs: Any) -> dict[str, dict[str, Any] | None]:
    """Per scene case of `plot`, the window and pedestrian that fit it best."""
    out: dict[str, dict[str, Any] | None] = {}
    for case in CASES:
        try:
            k, agent, score = pick_scene(pairs, case)
            out[case] = {"window": k, "agent": agent, "score": score}
        except ValueError:
            out[case] = None
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="attention.py", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    pa = sub.add_parser("plot",
                        help="draw one pedestrian's attention on a test scene (Figure 4)")
    pa.add_argument("--fold", choices=FOLDS, required=True)
    pa.add_argument("--window", type=int, help="index of the window in the fold's test split")
    pa.add_argument("--agent", type=int, help="pedestrian id (needs --window)")
    pa.add_argument("--case", choices=tuple(CASES), default="stationary-near-moving-far",
                    help="without --agent: the kind of scene to look for")
    pa.add_argument("--out", required=True, help="PNG to write")
    pa.add_argument("--model", help="checkpoint (default: the fold's shipped checkpoint)")
    pa.add_argument("--head", choices=HEADS, default="modes", help="which shipped checkpoint")
    pa.add_argument("--protocol", choices=("sgan", "paper"), default="paper",
                    help="which pedestrians are inputs (paper: everyone in the window)")
    pa.add_argument("--stride", type=int, default=1, help="steps between test windows")
    pa.add_argument("--samples", type=int, default=5, help="sampled futures to draw")
    pa.add_argument("--seed", type=int, default=0)
    pa.add_argument("--bf16", action="store_true", help="bf16 autocast while searching")
    pa.add_argument("--data", help=DATA_HELP)
    pa.set_defaults(fn=_plot)

    st = sub.add_parser("stats",
                        help="attention weight against distance, closing speed, standing still")
    st.add_argument("--fold", choices=(*FOLDS, "all"), default="all")
    st.add_argument("--model", help="checkpoint (default: each fold's shipped checkpoint)")
    st.add_argument("--head", choices=HEADS, default="modes", help="which shipped checkpoints")
    st.add_argument("--protocol", choices=("sgan", "paper"), default="paper")
    st.add_argument("--stride", type=int, default=1)
    st.add_argument("--bf16", action="store_true")
    st.add_argument("--json", help="write the statistics here")
    st.add_argument("--plot", help="write the figure here (PNG)")
    st.add_argument("--data", help=DATA_HELP)
    st.set_defaults(fn=_stats)

    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.fn(args))
    except (FileNotFoundError, ValueError) as err:
        print(f"attention.py: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""Draw the paper's six Figure 4 cases from the scenes `attention.py stats` found.

    python research/attention/attention.py stats --fold all --bf16 \
        --json research/attention/attention.json --plot research/attention/attention_stats.png
    python research/attention/make_gallery.py

For each case in turn, the test fold whose best-fitting scene scores highest, among the folds
not yet drawn twice, is drawn with that fold's own leave-one-out checkpoint, as
`python research/attention/attention.py plot --fold F --window K --agent ID` would.
Writes research/attention/attention_CASE.png and research/attention/gallery.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))

from figures import CASES, plot_scene  # noqa: E402
from sattn.model.checkpoint import default_checkpoint, load_model  # noqa: E402
from sattn.model.data import OBS_LEN, split_windows  # noqa: E402


def main() -> None:
    stats = json.loads((HERE / "attention.json").read_text())
    gallery: list[dict[str, object]] = []
    used: dict[str, int] = {}
    for i, case in enumerate(CASES):
        found = [(c["score"], fold, c) for fold, s in stats["folds"].items()
                 if (c := s["cases"].get(case)) is not None and used.get(fold, 0) < 2]
        if not found:
            print(f"{case}: no scene in any fold", file=sys.stderr)
            continue
        score, fold, c = max(found, key=lambda x: x[0])
        used[fold] = used.get(fold, 0) + 1
        windows = split_windows(fold, "test", stats["protocol"], stats["stride"])
        w = windows[c["window"]]
        out = HERE / f"attention_{case}.png"
        title = (f"({'abcdef'[i]}) {case}, score {score:.2f}\n{fold} test ({w.scene}, step "
                 f"{w.start + OBS_LEN - 1}), window {c['window']}, pedestrian {c['agent']}")
        model = load_model(default_checkpoint(fold, head=stats["head"]))
        weights = plot_scene(model, w, c["agent"], out, title=title)
        gallery.append({"case": case, "fold": fold, "window": c["window"], "agent": c["agent"],
                        "scene": w.scene, "score": score, "weights": weights,
                        "figure": str(out.relative_to(ROOT)), "about": CASES[case].__doc__})
        print(f"{case}: {fold} window {c['window']} pedestrian {c['agent']} -> {out.name}")
    (HERE / "gallery.json").write_text(json.dumps(gallery, indent=2) + "\n")


if __name__ == "__main__":
    main()

"""Write RESULTS.md from the evaluate command's JSON files, the checkpoints and the bench output.

    python scripts/write_results.py

Reads results/sgan.json, results/paper.json (sattn evaluate ... --json), results/sgan_fp32.json
(most-likely in fp32, for the bf16 check), results/variant_sgan.json and results/variant_paper.json
(the paper's variant), results/bench.md (sattn bench model), and model/checkpoints/*.pt.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from model.checkpoint import CHECKPOINT_DIR, load_checkpoint  # noqa: E402
from model.data import FOLDS  # noqa: E402
from model.evaluate import fold_mean  # noqa: E402

RES = ROOT / "results"
NAMES = {"eth": "ETH-Univ", "hotel": "ETH-Hotel", "zara1": "UCY-Zara1", "zara2": "UCY-Zara2",
         "univ": "UCY-Univ"}
PAPER_SA = {"ade": {"eth": 0.39, "hotel": 0.29, "zara1": 0.20, "zara2": 0.30, "univ": 0.33,
                    "mean": 0.30},
            "fde": {"eth": 3.74, "hotel": 2.64, "zara1": 0.52, "zara2": 2.13, "univ": 3.92,
                    "mean": 2.59}}


def load(name: str) -> dict[str, Any] | None:
    """results/NAME.json, or the merge of per-fold runs results/NAME-*.json (same protocol)."""
    p = RES / f"{name}.json"
    if p.is_file():
        return dict(json.loads(p.read_text()))
    parts = [json.loads(q.read_text()) for q in sorted(RES.glob(f"{name}-*.json"))]
    if not parts:
        return None
    merged: dict[str, Any] = {**parts[0], "folds": {}}
    for part in parts:
        merged["folds"].update(part["folds"])
    merged["folds"] = {f: merged["folds"][f] for f in FOLDS if f in merged["folds"]}
    merged["mean"] = fold_mean(merged["folds"])
    return merged


def f3(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def fold_table(r: dict[str, Any]) -> str:
    k = r["samples"]
    lines = [f"| fold | ADE | FDE | CV ADE | CV FDE | best-of-{k} ADE | best-of-{k} FDE | scored |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    rows = [(NAMES[f], r["folds"][f]) for f in FOLDS if f in r["folds"]]
    rows.append(("**mean of folds**", r["mean"]))
    for name, x in rows:
        m, cv = x["model"], x["cv"]
        lines.append(f"| {name} | {f3(m['ade'])} | {f3(m['fde'])} | {f3(cv['ade'])} "
                     f"| {f3(cv['fde'])} | {f3(m.get('min_ade'))} | {f3(m.get('min_fde'))} "
                     f"| {m.get('n_peds', '')} |")
    return "\n".join(lines)


def verdict_line(r: dict[str, Any]) -> str:
    m, cv = r["mean"]["model"], r["mean"]["cv"]
    both = m["ade"] < cv["ade"] and m["fde"] < cv["fde"]
    better = [NAMES[f] for f, x in r["folds"].items() if x["model"]["ade"] < x["cv"]["ade"]]
    return (f"Most-likely fold mean {m['ade']:.3f}/{m['fde']:.3f} against constant velocity "
            f"{cv['ade']:.3f}/{cv['fde']:.3f}: {'below' if both else 'not below'} constant "
            f"velocity on both. The model has the lower ADE on {len(better)} of "
            f"{len(r['folds'])} folds ({', '.join(better) or 'none'}).")


def paper_table(sgan: dict[str, Any]) -> str:
    lines = ["| metric | set | paper's Social Attention (normalised px) | ours, sgan protocol (m) "
             "| constant velocity (m) |", "|---|---|---:|---:|---:|"]
    for metric in ("ade", "fde"):
        for f in [*FOLDS, "mean"]:
            x = sgan["mean"] if f == "mean" else sgan["folds"].get(f)
            if x is None:
                continue
            lines.append(f"| {metric.upper()} | {NAMES.get(f, 'average')} | "
                         f"{PAPER_SA[metric][f]:.2f} | {f3(x['model'][metric])} "
                         f"| {f3(x['cv'][metric])} |")
    return "\n".join(lines)


def training_table() -> str:
    lines = ["| checkpoint | fold | variant | epochs run | stride | flags | best epoch "
             "| val ADE (CV) | val FDE (CV) | wall |",
             "|---|---|---|---:|---:|---|---:|---:|---:|---:|"]
    for p in sorted(CHECKPOINT_DIR.glob("*.pt")):
        b = load_checkpoint(p)
        a, v, log = b.get("train_args", {}), b.get("val", {}), b.get("log", [])
        flags = (f"lr {a.get('lr')} {a.get('lr_schedule')}, batch {a.get('batch')}, "
                 f"clip {a.get('clip')}, ema {a.get('ema')}, ade-weight {a.get('ade_weight')}, "
                 f"{'bf16' if a.get('bf16') else 'fp32'}, "
                 f"{'rotation+flip' if a.get('augment') else 'no augmentation'}, "
                 f"{'own-rollout' if a.get('rollout') else 'teacher-forced'} predicted steps")
        wall = log[-1]["wall_s"] / 60 if log else 0
        lines.append(
            f"| {p.name} | {b.get('fold')} | {'paper' if a.get('paper') else 'ours'} "
            f"| {len(log)} of {a.get('epochs')} | {a.get('stride')} | {flags} "
            f"| {v.get('epoch')} | {f3(v.get('ade'))} ({f3(v.get('cv_ade'))}) "
            f"| {f3(v.get('fde'))} ({f3(v.get('cv_fde'))}) | {wall:.0f} min |")
    return "\n".join(lines)


def variant_table(ours: dict[str, Any], paper: dict[str, Any], fold: str) -> str:
    lines = ["| protocol | model | ADE | FDE | best-of-20 ADE | best-of-20 FDE |",
             "|---|---|---:|---:|---:|---:|"]
    for proto in ("sgan", "paper"):
        for name, r in (("ours", ours.get(proto)), ("paper's variant", paper.get(proto))):
            if r is None or fold not in r["folds"]:
                continue
            m = r["folds"][fold]["model"]
            lines.append(f"| {proto} | {name} | {f3(m['ade'])} | {f3(m['fde'])} "
                         f"| {f3(m.get('min_ade'))} | {f3(m.get('min_fde'))} |")
    return "\n".join(lines)


def speed_summary(text: str) -> str:
    """The issue's speed targets against the bench table."""
    rows = {}
    for line in text.splitlines():
        c = [x.strip() for x in line.strip().strip("|").split("|")]
        if len(c) == 11 and c[0] in ("fp32", "bf16"):
            rows[(c[0], int(c[1]), int(c[2]))] = c
    if not rows:
        return ""
    w32, w16 = float(rows[("fp32", 1, 20)][6]), float(rows[("bf16", 1, 20)][6])
    s16 = float(rows[("bf16", 1, 20)][4])
    pct = {k: int(v[10].rstrip(" %")) for k, v in rows.items() if k[2] >= 20}
    lo32 = min(v for k, v in pct.items() if k[0] == "fp32")
    lo16 = min(v for k, v in pct.items() if k[0] == "bf16")
    return (f"Against the targets: a full 8+12 window at N = 20 takes {w32:.0f} ms in fp32 "
            f"(target 60) and {w16:.0f} ms in bf16 (target 25); a streaming step plus its "
            f"12-step rollout at N = 20 takes {s16:.0f} ms in bf16 (target 15); at N >= 20 the "
            f"achieved rate is at least {lo32} % of the same-run matmul in fp32 and {lo16} % in "
            "bf16 (target 60 %). The targets are not met: the arithmetic is the spatial "
            "edgeRNN's matmul, and in eager PyTorch the LSTM gate arithmetic over the (N, N, "
            "1024) gates costs about as much again, most of all in bf16, where the matmul is "
            "4x faster but the elementwise work is not. The authors' code cannot run here; "
            "the issue gives about 210 ms for its N = 20 window and 1.25 s at N = 50 on this "
            "machine, against the fp32 and bf16 rows above.")


def main() -> None:
    sgan, paper = load("sgan"), load("paper")
    fp32 = load("sgan_fp32")
    out = ["# Results", "",
           "Written by `python scripts/write_results.py` from the output of the commands below, "
           "run on the committed checkpoints in `model/checkpoints/` (one per leave-one-out fold: "
           "trained on the other scenes' train splits, selected on their val splits, tested on "
           "the held-out scene). Metres; averages are means over the five folds.", ""]
    if sgan:
        out += ["## Protocol sgan (the community standard)", "",
                "`sattn evaluate --fold all --protocol sgan --samples 20 --bf16 "
                "--json results/sgan.json` (run here one fold at a time, as training finished, "
                "by `scripts/evaluate_fold.sh FOLD`, which writes results/sgan-FOLD.json with the "
                "same command per fold; this script merges them).", "",
                "Only pedestrians present in all 20 steps; windows with at least 2 of them; "
                "stride 1. Most-likely = the mean rollout; best-of-20 = per pedestrian the "
                "sample with the least ADE, and that sample's FDE.", "", fold_table(sgan), "",
                "For reference (DESIGN.md, fold means, ADE/FDE): constant velocity 0.52/1.14; "
                "Social-GAN's LSTM 0.70/1.52 and S-LSTM 0.72/1.54; Trajectron++ most-likely "
                "(leak fixed) 0.52/1.11; SingularTrajectory deterministic 0.47/0.90. "
                "Best-of-20: Social-GAN 0.58/1.18, Social-STGCNN 0.44/0.75, Trajectron++ (fixed) "
                "0.32/0.55, SingularTrajectory 0.21/0.32. Social Attention as re-evaluated by "
                "others: 1.41/2.35.", ""]
    if sgan:
        out += [verdict_line(sgan), ""]
    val_m, val_f = load("val_marginal"), load("val_feedback")
    if val_m and val_f:
        vm, vf = val_m["mean"]["model"], val_f["mean"]["model"]
        folds = ", ".join(val_m["folds"])
        out += ["### How the 20 futures are drawn", "",
                "The model is trained on its own most-likely rollout, so the Gaussian it "
                "predicts at each step is the distribution of the position at that horizon. The "
                "shipped sampler (`--sampling marginal`) draws each future from those per-step "
                "Gaussians along the most-likely rollout, with one standard-normal draw per "
                "future shared by its steps. The paper's sampler (`--sampling feedback`) feeds "
                "each draw back as the next input, which adds the noise again at every step. "
                f"Chosen on the val split of fold {folds} (`sattn evaluate --fold {folds} "
                "--split val --samples 20 --bf16 --sampling marginal|feedback`): best-of-20 "
                f"{vm['min_ade']:.3f}/{vm['min_fde']:.3f} (marginal) against "
                f"{vf['min_ade']:.3f}/{vf['min_fde']:.3f} (feedback).", ""]
    if paper:
        out += ["## Protocol paper", "",
                "`sattn evaluate --fold all --protocol paper --samples 20 --bf16 "
                "--json results/paper.json` (per fold, as above), stride 1.", "",
                "Every pedestrian observed in the window is an input; those seen at least once "
                "in the 8 observed and once in the 12 future steps are scored (over the future "
                "steps they are present), including those observed fewer than 8 steps. Constant "
                "velocity lets a pedestrian seen once stand still. Pedestrians first seen after "
                "the present cannot be observed, so they are not inputs.", "", fold_table(paper),
                "", verdict_line(paper), ""]
    if sgan:
        out += ["## The paper's Table I beside ours", "", paper_table(sgan), "",
                "The paper's numbers are not comparable with ours: its coordinates are "
                "normalised pixels, not metres; its ADE accumulator was never reset, so its ADE "
                "is understated; its ETH runs at the original 6-frame interval; and it scores "
                "every pedestrian of a sequence, not the sgan windows. The ranking, not the "
                "values, is what can be compared.", ""]
    v_sgan, v_paper = load("variant_sgan"), load("variant_paper")
    if v_sgan or v_paper:
        out += ["## Ablation: the paper's variant (fold univ)", "",
                "`sattn evaluate --fold univ --model model/checkpoints/univ-paper.pt "
                "--protocol {sgan,paper} --samples 20 --bf16`", "",
                "The paper's variant feeds absolute node positions and multiplies the attention "
                "score by m/sqrt(d_e) (m = number of neighbours); ours feeds the last "
                "displacement, predicts the change from constant velocity, and scales by "
                "1/sqrt(d_e). Both were trained with the same recipe on the same fold.", "",
                variant_table({"sgan": sgan, "paper": paper},
                              {"sgan": v_sgan, "paper": v_paper}, "univ"), ""]
    if fp32 and sgan:
        d = sgan["mean"]["model"]["ade"] - fp32["mean"]["model"]["ade"]
        out += ["## bf16", "",
                "`sattn evaluate --fold all --protocol sgan --samples 0 "
                "--json results/sgan_fp32.json` (fp32) against the bf16 run above: mean "
                f"most-likely ADE {f3(fp32['mean']['model']['ade'])} m in fp32, "
                f"{f3(sgan['mean']['model']['ade'])} m in bf16 (difference {d:+.4f} m; the bar "
                "is 0.01 m).", ""]
    out += ["## Training", "",
            "`scripts/train_folds.sh FOLD...` (flags in the table; `--resume` continues a run). "
            "An epoch here is one pass over all training windows at the given stride (stride 2: "
            "every other start step), so 12 epochs at stride 2 see about as many windows as 6 "
            "passes over the stride-1 windows, or a little more than the authors' 100 epochs of "
            "randomly spaced sequences (DESIGN.md); hotel and zara2 got 6 epochs (half of that) "
            "to fit this session's CPU time. The loss is the Gaussian NLL of the 12 predicted "
            "positions, which are produced by the model's own rollout (the mean is fed back, as "
            "at test time), plus the displacement error of the mean; the checkpoint is the "
            "epoch with the least val ADE, of an exponential moving average of the weights. "
            "Trained on 2 CPU cores, two folds at a time with one thread each (wall times "
            "include that sharing and the evaluations that ran beside them). all.pt is trained "
            "on every scene's train split and selected on all val splits: it is the model the "
            "service will serve, and it has no test numbers, since every test scene's "
            "train part is in its training data.", "",
            training_table(), ""]
    if (ROOT / "docs" / "figures" / "training.png").is_file():
        out += ["Val ADE per epoch (`python scripts/plot_training.py`):", "",
                "![val ADE per epoch](docs/figures/training.png)", ""]
    bench = RES / "bench.md"
    if bench.is_file():
        out += ["## Speed", "", "`sattn bench model > results/bench.md` (2 CPU cores; one run, "
                "so the matmul column is measured beside each row):", "",
                bench.read_text().strip(), "", speed_summary(bench.read_text()), ""]
    (ROOT / "RESULTS.md").write_text("\n".join(out) + "\n")
    print("wrote RESULTS.md")


if __name__ == "__main__":
    main()

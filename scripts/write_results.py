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

from sattn.model.attention_stats import format_summaries  # noqa: E402
from sattn.model.checkpoint import CHECKPOINT_DIR, load_checkpoint  # noqa: E402
from sattn.model.data import FOLDS  # noqa: E402
from sattn.model.evaluate import fold_mean  # noqa: E402

RES = ROOT / "results"
NAMES = {"eth": "ETH-Univ", "hotel": "ETH-Hotel", "zara1": "UCY-Zara1", "zara2": "UCY-Zara2",
         "univ": "UCY-Univ"}
SA, SLSTM, LSTM = "social-attention", "social-lstm", "lstm"
ARCH_NAMES = {LSTM: "LSTM", SLSTM: "Social LSTM", SA: "Social Attention"}
ROWS = ("eth", "hotel", "zara1", "zara2", "univ")  # the paper's order
# Table I of the paper (normalised pixels, not metres; see the text)
PAPER = {
    LSTM: {"ade": (0.59, 0.35, 0.25, 0.38, 0.40, 0.39),
           "fde": (5.28, 4.42, 1.55, 3.57, 6.39, 3.84)},
    SLSTM: {"ade": (0.46, 0.42, 0.21, 0.41, 0.36, 0.37),
            "fde": (4.55, 3.57, 0.65, 3.39, 4.45, 3.32)},
    SA: {"ade": (0.39, 0.29, 0.20, 0.30, 0.33, 0.30),
         "fde": (3.74, 2.64, 0.52, 2.13, 3.92, 2.59)},
}
PAPER_SA = {m: dict(zip([*ROWS, "mean"], PAPER[SA][m], strict=True)) for m in ("ade", "fde")}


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
        m, cv = x[SA], x["cv"]
        lines.append(f"| {name} | {f3(m['ade'])} | {f3(m['fde'])} | {f3(cv['ade'])} "
                     f"| {f3(cv['fde'])} | {f3(m.get('min_ade'))} | {f3(m.get('min_fde'))} "
                     f"| {m.get('n_peds', '')} |")
    return "\n".join(lines)


def verdict_line(r: dict[str, Any]) -> str:
    m, cv = r["mean"][SA], r["mean"]["cv"]
    both = m["ade"] < cv["ade"] and m["fde"] < cv["fde"]
    better = [NAMES[f] for f, x in r["folds"].items() if x[SA]["ade"] < x["cv"]["ade"]]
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
                         f"{PAPER_SA[metric][f]:.2f} | {f3(x[SA][metric])} "
                         f"| {f3(x['cv'][metric])} |")
    return "\n".join(lines)


def training_table() -> str:
    lines = ["| checkpoint | fold | model | epochs run | stride | flags | best epoch "
             "| val ADE (CV) | val FDE (CV) | wall |",
             "|---|---|---|---:|---:|---|---:|---:|---:|---:|"]
    paths = sorted(CHECKPOINT_DIR.glob("*.pt")) + sorted(CHECKPOINT_DIR.glob("*/*.pt"))
    for p in paths:
        b = load_checkpoint(p)
        arch = ARCH_NAMES[b["config"].get("arch", SA)]
        a, v, log = b.get("train_args", {}), b.get("val", {}), b.get("log", [])
        flags = (f"lr {a.get('lr')} {a.get('lr_schedule')}, batch {a.get('batch')}, "
                 f"clip {a.get('clip')}, ema {a.get('ema')}, ade-weight {a.get('ade_weight')}, "
                 f"{'bf16' if a.get('bf16') else 'fp32'}, "
                 f"{'rotation+flip' if a.get('augment') else 'no augmentation'}, "
                 f"{'own-rollout' if a.get('rollout') else 'teacher-forced'} predicted steps")
        wall = log[-1]["wall_s"] / 60 if log else 0
        lines.append(
            f"| {p.relative_to(CHECKPOINT_DIR)} | {b.get('fold')} "
            f"| {arch}{' (paper variant)' if a.get('paper') else ''} "
            f"| {len(log)} of {a.get('epochs')} | {a.get('stride')} | {flags} "
            f"| {v.get('epoch')} | {f3(v.get('ade'))} ({f3(v.get('cv_ade'))}) "
            f"| {f3(v.get('fde'))} ({f3(v.get('cv_fde'))}) | {wall:.0f} min |")
    return "\n".join(lines)


def variant_table(ours: dict[str, Any], paper: dict[str, Any]) -> str:
    lines = ["| fold | protocol | model | ADE | FDE | best-of-20 ADE | best-of-20 FDE |",
             "|---|---|---|---:|---:|---:|---:|"]
    folds = [f for f in ROWS if any(r and f in r["folds"] for r in paper.values())]
    for fold in folds:
        for proto in ("sgan", "paper"):
            for name, r in (("ours", ours.get(proto)), ("paper's variant", paper.get(proto))):
                if r is None or fold not in r["folds"]:
                    continue
                m = r["folds"][fold][SA]
                lines.append(f"| {NAMES[fold]} | {proto} | {name} | {f3(m['ade'])} "
                             f"| {f3(m['fde'])} | {f3(m.get('min_ade'))} "
                             f"| {f3(m.get('min_fde'))} |")
    return "\n".join(lines)


def variant_summary(ours: dict[str, Any], paper: dict[str, Any]) -> str:
    """Where the paper's variant is better than ours, metric by metric."""
    cells, better = 0, []
    for proto in ("sgan", "paper"):
        o, v = ours.get(proto), paper.get(proto)
        if not o or not v:
            continue
        for fold in v["folds"]:
            for k in ("ade", "fde", "min_ade", "min_fde"):
                cells += 1
                if v["folds"][fold][SA][k] < o["folds"][fold][SA][k]:
                    name = ("best-of-20 " if k.startswith("min_") else "") + k[-3:].upper()
                    better.append(f"{name} on {NAMES[fold]}, protocol {proto}")
    return (f"Of the {cells} comparisons above, the paper's variant is better in "
            f"{len(better)}" + (f" ({'; '.join(better)})" if better else "") + ".")


def with_baselines(sa: dict[str, Any] | None, base: dict[str, Any] | None) -> dict[str, Any] | None:
    """Social Attention's results and the baselines' (same protocol and command) in one: per
    fold one entry per architecture and cv, means over the folds both have."""
    if sa is None or base is None:
        return None
    folds = {f: {**base["folds"][f], **sa["folds"][f]} for f in ROWS
             if f in sa["folds"] and f in base["folds"]}
    if not folds:
        return None
    return {**sa, "folds": folds, "mean": fold_mean(folds)}


def table_one(r: dict[str, Any], best: bool) -> str:
    """The paper's Table I in its form: rows ADE and FDE per set, a column per model."""
    keys = ("min_ade", "min_fde") if best else ("ade", "fde")
    cols = [LSTM, SLSTM, SA] + ([] if best else ["cv"])
    head = [ARCH_NAMES.get(c, "constant velocity") for c in cols]
    paper = [] if best else [f"paper: {ARCH_NAMES[c]}" for c in (LSTM, SLSTM, SA)]
    lines = ["| metric | set | " + " | ".join(head + paper) + " |",
             "|---|---|" + "---:|" * (len(head) + len(paper))]
    for key in keys:
        for i, f in enumerate([*ROWS, "mean"]):
            x = r["mean"] if f == "mean" else r["folds"].get(f)
            if x is None:
                continue
            vals = [x[c].get(key) if c in x else None for c in cols]
            low = min(v for v in vals if v is not None)
            cells = [f"**{v:.3f}**" if v == low else f3(v) for v in vals]
            if not best:
                cells += [f"{PAPER[c][key][i]:.2f}" for c in (LSTM, SLSTM, SA)]
            name = "**average**" if f == "mean" else NAMES[f]
            metric = ("best-of-20 " if best else "") + key.replace("min_", "").upper()
            lines.append(f"| {metric} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def reproduction(tables: dict[str, dict[str, Any]]) -> str:
    """What reproduced of the paper's claims, from the numbers in the tables."""
    out = []
    for proto, r in tables.items():
        folds = [f for f in ROWS if f in r["folds"]]
        fx = r["folds"]
        sa_vs_sl, sa_vs_l = ([NAMES[f] for f in folds
                              if all(fx[f][SA][k] < fx[f][other][k] for k in ("ade", "fde"))]
                             for other in (SLSTM, LSTM))
        spread = max(max(fx[f][c]["ade"] for c in (LSTM, SLSTM, SA))
                     - min(fx[f][c]["ade"] for c in (LSTM, SLSTM, SA)) for f in folds)
        m = r["mean"]
        gaps = {c: m[c]["ade"] - m["cv"]["ade"] for c in (LSTM, SLSTM, SA)}
        h = fx.get("hotel")
        hotel = ""
        if h:
            hotel = (f" On ETH-Hotel, where the paper finds its largest margin (0.29 against "
                     f"Social LSTM's 0.42), the ADEs are {h[SA]['ade']:.3f} (Social Attention), "
                     f"{h[SLSTM]['ade']:.3f} (Social LSTM), {h[LSTM]['ade']:.3f} (LSTM) and "
                     f"{h['cv']['ade']:.3f} (constant velocity).")
        out.append(
            f"Protocol {proto}: Social Attention beats Social LSTM on both ADE and FDE on "
            f"{len(sa_vs_sl)} of {len(folds)} sets ({', '.join(sa_vs_sl) or 'none'}) and the "
            f"independent LSTM on {len(sa_vs_l)} ({', '.join(sa_vs_l) or 'none'}). Fold-mean "
            f"most-likely ADE: LSTM {m[LSTM]['ade']:.3f}, Social LSTM {m[SLSTM]['ade']:.3f}, "
            f"Social Attention {m[SA]['ade']:.3f}, constant velocity {m['cv']['ade']:.3f} "
            f"(differences to constant velocity {gaps[LSTM]:+.4f}, {gaps[SLSTM]:+.4f}, "
            f"{gaps[SA]:+.4f} m). The largest ADE difference between two of the three models on "
            f"any one set is {spread:.3f} m.{hotel}")
    return "\n\n".join(out)


def attention_claims(folds: dict[str, dict[str, Any]]) -> str:
    """The paper's two claims about the attention, checked fold by fold."""
    names = lambda fs: ", ".join(NAMES[f] for f in fs) or "none"  # noqa: E731
    closer = [f for f, s in folds.items() if s["spearman_distance_within"] < -0.3]
    still = [f for f, s in folds.items()
             if s["stationary"]["mean"] < s["moving"]["mean"]
             and s["stationary_below_moving"]["fraction"] > 0.5]
    toward = [f for f, s in folds.items()
              if s["far_approaching"]["mean"] > s["far_receding"]["mean"]
              and s["far_receding_below_approaching"]["fraction"] > 0.5]
    far_share = [s["far_approaching"]["mean"] for s in folds.values()]
    near_still = [f for f, s in folds.items()
                  if s["near_stationary"]["mean"] < s["near_moving"]["mean"]
                  and s["near_stationary_below_moving"]["fraction"] > 0.5]
    flat = [f for f, s in folds.items()
            if all(0.8 <= r["mean"] <= 1.25 for r in s["by_distance"] if r["n"] >= 20)]
    n = len(folds)
    return "\n".join([
        f"- Distance: the nearer neighbour gets the larger weight. The mean within-pedestrian "
        f"rank correlation of weight and distance is below -0.3 on {len(closer)} of {n} folds "
        f"({names(closer)}); per fold it is "
        + ", ".join(f"{NAMES[f]} {s['spearman_distance_within']:+.2f}" for f, s in folds.items())
        + ".",
        f"- \"Stationary pedestrians get little attention\": holds on {len(still)} of {n} folds "
        f"({names(still)}), counting a fold when stationary neighbours get a lower mean "
        "relative weight than moving ones and, among pedestrians with both kinds around, "
        "less weight for most of them. Per fold (mean w x m stationary / moving): "
        + ", ".join(f"{NAMES[f]} {s['stationary']['mean']:.2f} / {s['moving']['mean']:.2f}"
                    for f, s in folds.items()) + ". Among neighbours within 3 m only (the "
        f"local neighbourhood of the claim) it holds on {len(near_still)} of {n} "
        f"({names(near_still)}).",
        f"- \"A pedestrian heading towards you from far away gets attention\": holds on "
        f"{len(toward)} of {n} folds ({names(toward)}), counting a fold when neighbours over 4 m "
        "away that close in faster than 0.5 m/s get more weight than far ones that do not "
        "close in, overall and for most pedestrians that have both. Far approaching neighbours "
        f"get a mean relative weight of {min(far_share):.2f} to {max(far_share):.2f} (1 is a "
        "uniform share).",
        "- Closing speed barely matters: its within-pedestrian rank correlation with the "
        "weight lies between "
        f"{min(s['spearman_closing_within'] for s in folds.values()):+.2f} and "
        f"{max(s['spearman_closing_within'] for s in folds.values()):+.2f} over the folds, "
        "against distance's above.",
        f"- Folds whose weights stay within 0.8 to 1.25 of a uniform share at every distance, "
        f"that is, whose checkpoint learned to spread its attention about evenly: "
        f"{names(flat)}.",
    ])


def gallery_section(gallery: list[dict[str, Any]]) -> list[str]:
    out = ["### Figure 4, our way", "",
           "`python scripts/make_gallery.py`: for each of the paper's six cases, the scene "
           "that fits it best over all five test folds (protocol paper, each fold with its own "
           "leave-one-out checkpoint; targets seen in all 20 steps). The score is the case's "
           "ratio of weights (over 1: the model does what the case says, somewhere) or the "
           "evenness of the weights (normalised entropy, 1 = equal). The red pedestrian "
           "attends; circles are proportional to its weights (printed beside each neighbour); "
           "dashed: predicted mean and 5 samples; dotted: what it really did.", ""]
    for i, g in enumerate(gallery):
        about = " ".join(g["about"].split(")", 1)[1].split())
        out += [f"**({'abcdef'[i]}) {g['case']}**: {about}. "
                f"{NAMES[g['fold']]}, window {g['window']}, pedestrian {g['agent']}, "
                f"score {g['score']:.2f}.", "", f"![{g['case']}]({g['figure']})", ""]
    return out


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
        vm, vf = val_m["mean"][SA], val_f["mean"][SA]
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
    tables = {k: t for k, t in (("sgan", with_baselines(sgan, load("sgan_baselines"))),
                                 ("paper", with_baselines(paper, load("paper_baselines"))))
              if t is not None}
    if tables:
        out += ["## Table I, our way: LSTM, Social LSTM and Social Attention", "",
                "`sattn evaluate --fold all --arch lstm social-lstm social-attention --protocol "
                "{sgan,paper} --samples 20 --bf16` (run here per fold and architecture as "
                "training finished: `scripts/evaluate_fold.sh FOLD` for Social Attention and "
                "`scripts/evaluate_baselines.sh FOLD` for the baselines, the same command with "
                "`--arch lstm social-lstm`; this script merges their JSON). Each model is "
                "evaluated with its own leave-one-out checkpoint. The three models share "
                "everything but the interaction: the node LSTM (128), the 64-d input embedding "
                "of the last displacement, the 5-d Gaussian head that predicts the change from "
                "constant velocity, the loss (NLL of the model's own 12-step rollout plus its "
                "displacement error), the augmentation, and the training schedule of each fold "
                "(the table under Training). The independent LSTM hears nothing of its "
                "neighbours; Social LSTM sums its neighbours' hidden states over a 4 x 4 grid of "
                "2 m cells (an 8 m square, axis-aligned, centred on the pedestrian) and embeds "
                "that 16 x 128 tensor next to its input, as Alahi et al. do. We chose 2 m cells "
                "because in ETH/UCY people who react to each other are mostly within 4 m, 2 m "
                "separates beside from ahead, and finer cells would leave most cells empty for "
                "the few pedestrians per scene. Best of each row in bold; the paper's columns "
                "are its own numbers (normalised pixels, see below).", ""]
        for proto, t in tables.items():
            out += [f"### Protocol {proto}, most-likely", "", table_one(t, best=False), "",
                    f"### Protocol {proto}, best-of-20", "", table_one(t, best=True), ""]
        out += ["### What reproduced", "", reproduction(tables), "",
                "The paper's numbers cannot be compared with ours value for value: its "
                "coordinates are normalised pixels, not metres; its ADE accumulator was never "
                "reset, so its ADE is understated; its ETH runs at the original 6-frame "
                "interval; and it scores every pedestrian of a sequence, not the sgan windows. "
                "What can be compared is the ranking. The paper finds Social Attention ahead of "
                "Social LSTM on every set, by the most on Hotel, and both ahead of the "
                "independent LSTM on most. On this harness, the differences above are what "
                "remains of that ranking once all three models share a head that starts from "
                "constant velocity and is trained on its own rollout: there, what a pedestrian "
                "hears of its neighbours changes its 4.8 s forecast by little, as later work "
                "found for the published social models against constant velocity (DESIGN.md's "
                "anchors).", ""]
    v_sgan, v_paper = load("variant_sgan"), load("variant_paper")
    if v_sgan or v_paper:
        vfolds = [NAMES[f] for f in ROWS if any(r and f in r["folds"] for r in (v_sgan, v_paper))]
        out += ["## Ablation: the paper's variant of Social Attention", "",
                "`sattn evaluate --fold FOLD --model model/checkpoints/FOLD-paper.pt "
                "--protocol {sgan,paper} --samples 20 --bf16` (`scripts/evaluate_variant.sh "
                "FOLD`), on the folds it was trained for: " + ", ".join(vfolds) + ".", "",
                "The paper's variant feeds absolute node positions, predicts the absolute "
                "position, and multiplies the attention score by m/sqrt(d_e) (m = number of "
                "neighbours); ours feeds the last displacement, predicts the change from "
                "constant velocity, and scales by 1/sqrt(d_e). Both were trained with the same "
                "recipe and schedule on the same fold. In metres every scene keeps its own "
                "origin (the hotel test scene spans y from -10 to 4 m, the UCY scenes 0 to 14 "
                "m), so a model fed absolute positions meets coordinates at test time that its "
                "training scenes never had; normalised coordinates, as the paper used, put "
                "every scene in a similar box, which hides that.", "",
                variant_table({"sgan": sgan, "paper": paper},
                              {"sgan": v_sgan, "paper": v_paper}), "",
                variant_summary({"sgan": sgan, "paper": paper},
                                {"sgan": v_sgan, "paper": v_paper}), ""]
    att = RES / "attention.json"
    if att.is_file():
        a = json.loads(att.read_text())
        folds = {f: a["folds"][f] for f in ROWS if f in a["folds"]}
        out += ["## What the attention learned", "",
                "`sattn attention-stats --fold all --bf16 --json results/attention.json --plot "
                "docs/figures/attention_stats.png`: every test window of each fold (protocol "
                f"{a['protocol']}, stride {a['stride']}) is observed for 8 steps by the fold's "
                "own leave-one-out Social Attention, and each pedestrian's weights over the "
                "neighbours present at that step are read as relative weights r = w x m (m "
                "neighbours; r = 1 is a uniform share). Distance and closing speed (how fast the "
                "gap shrinks, > 0 approaching) are at the present step, velocities over up to "
                "the last 3 steps (1.2 s); a neighbour under 0.1 m/s is stationary. Pooled: "
                "Spearman over all pairs; within: the mean over pedestrians with at least 3 "
                "neighbours of Spearman among their own neighbours (which the crowd size does "
                "not confound). Far: over 4 m; approaching: closing faster than 0.5 m/s; "
                "receding: not closing in. The 'below' columns count pedestrians with "
                "neighbours of both kinds.", "", format_summaries(folds), "",
                "![attention against distance, closing speed and standing still]"
                "(docs/figures/attention_stats.png)", "", attention_claims(folds), ""]
        gal = RES / "gallery.json"
        if gal.is_file():
            out += gallery_section(json.loads(gal.read_text()))
    if fp32 and sgan:
        d = sgan["mean"][SA]["ade"] - fp32["mean"][SA]["ade"]
        out += ["## bf16", "",
                "`sattn evaluate --fold all --protocol sgan --samples 0 "
                "--json results/sgan_fp32.json` (fp32) against the bf16 run above: mean "
                f"most-likely ADE {f3(fp32['mean'][SA]['ade'])} m in fp32, "
                f"{f3(sgan['mean'][SA]['ade'])} m in bf16 (difference {d:+.4f} m; the bar "
                "is 0.01 m).", ""]
    out += ["## Training", "",
            "`scripts/train_folds.sh FOLD...` (flags in the table; `--resume` continues a run; "
            "the baselines: `ARCH=lstm|social-lstm scripts/train_folds.sh FOLD...`; the paper's "
            "variant: the same with `RUN_SUFFIX=-paper` and `--paper` added to `TRAIN_FLAGS`). "
            "An epoch here is one pass over all training windows at the given stride (stride 2: "
            "every other start step), so 12 epochs at stride 2 see about as many windows as 6 "
            "passes over the stride-1 windows, or a little more than the authors' 100 epochs of "
            "randomly spaced sequences (DESIGN.md); hotel and zara2 got 6 epochs (half of that) "
            "to fit a session's CPU time, and the baselines and the paper's variant got the "
            "same epochs as Social Attention on each fold (with 12 epochs, the baselines' val "
            "ADE on hotel and zara2 differed from the 6-epoch runs by under 0.002 m). The loss "
            "is the Gaussian NLL of the 12 predicted "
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

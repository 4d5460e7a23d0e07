"""Write RESULTS.md, and the README's marked result blocks, from the measurements' JSON files and
the checkpoints.

    python scripts/write_results.py

Reads results/sgan.json, results/paper.json (sattn evaluate ... --json), results/sgan_fp32.json
(most-likely in fp32, for the bf16 check), results/variant_sgan.json and results/variant_paper.json
(the paper's variant), each of them or its per-fold parts results/NAME-FOLD.json; the baselines'
results/{sgan,paper}_baselines-FOLD.json, results/val_{marginal,feedback}.json,
results/attention.json and results/gallery.json; results/bench.json (sattn bench model --json)
and results/load.json (sattn bench load --json); and model/checkpoints/*.pt. Every verdict is
computed from the numbers beside it. In README.md it rewrites what lies between
`<!-- results:begin NAME -->` and `<!-- results:end NAME -->` (NAME: evaluate, training, bench,
load) and nothing else.
"""

from __future__ import annotations

import json
import math
import re
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sattn.model.attention_stats import format_summaries  # noqa: E402
from sattn.model.bench import (  # noqa: E402
    TARGET_AGENTS,
    TARGETS,
    crowd_targets,
    format_crowd_table,
)
from sattn.model.bench import format_table as bench_table  # noqa: E402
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
# Published fold means on the sgan protocol (ADE/FDE, m), quoted for reference, not rerun here
ANCHORS = {
    "most-likely": (("constant velocity", 0.52, 1.14), ("Social-GAN's LSTM", 0.70, 1.52),
                    ("Social-GAN's S-LSTM", 0.72, 1.54),
                    ("Trajectron++ most-likely (leak fixed)", 0.52, 1.11),
                    ("SingularTrajectory deterministic", 0.47, 0.90)),
    "best-of-20": (("Social-GAN", 0.58, 1.18), ("Social-STGCNN", 0.44, 0.75),
                   ("Trajectron++ (leak fixed)", 0.32, 0.55), ("SingularTrajectory", 0.21, 0.32)),
    "other": (("Social Attention as re-evaluated by others", 1.41, 2.35),),
}
BF16_BAR_M = 0.01  # the most the bf16 fold-mean ADE may differ from fp32's
README_BLOCK = re.compile(r"(<!-- results:begin (\w+) -->\n)(.*?)(<!-- results:end \2 -->)", re.S)


def met(ok: bool) -> str:
    return "met" if ok else "not met"


def and_list(items: Sequence[str], sep: str = ", ") -> str:
    """a, b and c."""
    items = list(items)
    if not items:
        return ""
    last = " and " if sep == ", " else f"{sep}and "
    return items[0] if len(items) == 1 else sep.join(items[:-1]) + last + items[-1]


def load(name: str, res: Path = RES) -> dict[str, Any] | None:
    """results/NAME.json, or the merge of per-fold runs results/NAME-*.json (same protocol)."""
    p = res / f"{name}.json"
    if p.is_file():
        return dict(json.loads(p.read_text()))
    parts = [json.loads(q.read_text()) for q in sorted(res.glob(f"{name}-*.json"))]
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


def anchors_line(sgan: dict[str, Any]) -> str:
    """The published fold means, and where ours stand against each (below / above on both ADE
    and FDE, or mixed)."""
    quote = "; ".join(
        f"{'best-of-20: ' if kind == 'best-of-20' else ''}"
        + ", ".join(f"{name} {a:.2f}/{f:.2f}" for name, a, f in ANCHORS[kind])
        for kind in ("most-likely", "best-of-20", "other"))
    m = sgan["mean"][SA]
    out = [f"For reference, published fold means on this protocol (ADE/FDE, not rerun here): "
           f"{quote}."]
    for what, keys, anchors in (
            ("most-likely", ("ade", "fde"), ANCHORS["most-likely"] + ANCHORS["other"]),
            ("best-of-20", ("min_ade", "min_fde"), ANCHORS["best-of-20"])):
        a, f = m.get(keys[0]), m.get(keys[1])
        if a is None or f is None:
            continue
        below = [n for n, pa, pf in anchors if a < pa and f < pf]
        above = [n for n, pa, pf in anchors if a > pa and f > pf]
        mixed = [n for n, _, _ in anchors if n not in below and n not in above]
        parts = ([f"below {and_list(below)} on both ADE and FDE"] if below else []) + (
            [f"above {and_list(above)} on both"] if above else []) + (
            [f"lower on one of the two and not the other against {and_list(mixed)}"]
            if mixed else [])
        out.append(f"Our {what} fold mean, {a:.3f}/{f:.3f}, is {and_list(parts, '; ')}.")
    return " ".join(out)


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


def checkpoint_rows(root: Path = CHECKPOINT_DIR) -> list[dict[str, Any]]:
    """Each shipped checkpoint's name (relative to root), config, fold, val, log and train_args."""
    paths = sorted(root.rglob("*.pt"), key=lambda p: (len(p.relative_to(root).parts), str(p)))
    out = []
    for p in paths:
        b = load_checkpoint(p)
        out.append({"name": str(p.relative_to(root)),
                    **{k: b.get(k) for k in ("config", "fold", "val", "log", "train_args")}})
    return out


def minutes(s: float) -> str:
    m = s / 60
    return f"{m:.1f} min" if m < 10 else f"{m:.0f} min"


def training_times(rows: Sequence[dict[str, Any]]) -> str:
    """The sentence of _fold_training_times for the first fold whose checkpoints all ran from
    scratch or all from an earlier checkpoint (fold eth's Social Attention was continued)."""
    return next((s for fold in FOLDS if (s := _fold_training_times(rows, fold))), "")


def _fold_training_times(rows: Sequence[dict[str, Any]], fold: str) -> str:
    """One fold's training wall time per architecture (not the paper's variant), and how many
    times as long Social Attention took."""
    took = {}
    heads = {(b.get("config") or {}).get("head", "rollout") for b in rows}
    head = "modes" if "modes" in heads else "rollout"
    for b in rows:
        a = b.get("train_args") or {}
        if ((b.get("config") or {}).get("head", "rollout") == head and b.get("fold") == fold
                and not a.get("paper") and b.get("log")):
            took[b["config"].get("arch", SA)] = (len(b["log"]), b["log"][-1]["wall_s"],
                                                 a.get("threads"), bool(a.get("init")))
    if SA not in took or len(took) < 2 or len({v[3] for v in took.values()}) > 1:
        return ""
    order = [c for c in (LSTM, SLSTM, SA) if c in took]
    epochs = {took[c][0] for c in order}
    threads = {took[c][2] for c in order}
    each = and_list([f"{minutes(took[c][1])} ({ARCH_NAMES[c]}"
                     + ("" if len(epochs) == 1 else f", {took[c][0]} epochs") + ")"
                     for c in order])
    tuned = " of fine-tuning (from the weights of an earlier checkpoint, --init)" if all(
        took[c][3] for c in order) else ""
    lead = (f"{epochs.pop()} epochs{tuned} of fold {fold} took " if len(epochs) == 1
            else f"Fold {fold} took ")
    t = next(iter(threads))
    thr = f", {t} torch thread{'' if t == 1 else 's'} each" if len(threads) == 1 and t else ""
    others = [c for c in order if c != SA]
    ratios = and_list([f"{took[SA][1] / took[c][1]:.0f}" for c in others])
    return (f"With the {head} head, " + lead[0].lower() + lead[1:] + f"{each} here{thr} "
            "(wall times from the checkpoints' logs): Social "
            f"Attention took {ratios} times as long as {and_list([ARCH_NAMES[c] for c in others])}"
            + (" respectively." if len(others) > 1 else "."))


def training_table(rows: Sequence[dict[str, Any]]) -> str:
    lines = ["| checkpoint | fold | model | epochs run | stride | flags | best epoch "
             "| val ADE (CV) | val FDE (CV) | wall |",
             "|---|---|---|---:|---:|---|---:|---:|---:|---:|"]
    for b in rows:
        arch = ARCH_NAMES[b["config"].get("arch", SA)]
        a, v, log = b.get("train_args") or {}, b.get("val") or {}, b.get("log") or []
        cfg = b["config"]
        modes = cfg.get("head") == "modes"
        flags = (f"lr {a.get('lr')} {a.get('lr_schedule')}, batch {a.get('batch')}, "
                 f"clip {a.get('clip')}, ema {a.get('ema')}, "
                 + (f"modes head (K {cfg.get('modes')}, winner by {cfg.get('assign')}, agent "
                    f"frame {cfg.get('agent_frame')})" if modes else
                    f"ade-weight {a.get('ade_weight')}, "
                    f"{'own-rollout' if a.get('rollout') else 'teacher-forced'} predicted steps")
                 + (f", {cfg.get('base')} base" if modes and cfg.get("base") else "")
                 + (f", from {a['init']}" if a.get("init") else "")
                 + f", {'bf16' if a.get('bf16') else 'fp32'}, "
                 f"{'rotation+flip' if a.get('augment') else 'no augmentation'}")
        wall = log[-1]["wall_s"] / 60 if log else 0
        lines.append(
            f"| {b['name']} | {b.get('fold')} "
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


def paper_margin() -> str:
    """The set where the paper's Social Attention is furthest ahead of its Social LSTM (ADE)."""
    return max(ROWS, key=lambda f: PAPER[SLSTM]["ade"][ROWS.index(f)]
               - PAPER[SA]["ade"][ROWS.index(f)])


def paper_ranking() -> str:
    """What the paper's Table I says of the ranking, counted from its numbers."""
    n = len(ROWS)

    def ahead(a: str, b: str) -> list[str]:
        return [f for i, f in enumerate(ROWS)
                if all(PAPER[a][k][i] < PAPER[b][k][i] for k in ("ade", "fde"))]

    sa_sl, sa_l, sl_l = ahead(SA, SLSTM), ahead(SA, LSTM), ahead(SLSTM, LSTM)
    return (f"The paper's Table I has Social Attention ahead of Social LSTM on both ADE and FDE "
            f"on {len(sa_sl)} of {n} sets, by the most ADE on {NAMES[paper_margin()]}, and "
            f"ahead of the independent LSTM on {len(sa_l)} of {n}; Social LSTM is ahead of the "
            f"independent LSTM on {len(sl_l)} of {n}.")


def harness_line(tables: dict[str, dict[str, Any]]) -> str:
    """How far apart the three models' fold means are, and from constant velocity."""
    parts = []
    for proto, r in tables.items():
        m = r["mean"]
        ades = [m[c]["ade"] for c in (LSTM, SLSTM, SA)]
        cv = max(abs(a - m["cv"]["ade"]) for a in ades)
        parts.append(f"{max(ades) - min(ades):.4f} m of each other and {cv:.4f} m of constant "
                     f"velocity's (protocol {proto})")
    return ("On this harness, where all three models share a head that starts from constant "
            "velocity and is trained on its own rollout, their fold-mean most-likely ADEs lie "
            "within " + "; within ".join(parts) + ".")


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
        big = paper_margin()
        h = fx.get(big)
        hotel = ""
        if h:
            i = ROWS.index(big)
            hotel = (f" On {NAMES[big]}, where the paper finds its largest margin "
                     f"({PAPER[SA]['ade'][i]:.2f} against Social LSTM's "
                     f"{PAPER[SLSTM]['ade'][i]:.2f}), the ADEs are {h[SA]['ade']:.3f} (Social "
                     f"Attention), {h[SLSTM]['ade']:.3f} (Social LSTM), {h[LSTM]['ade']:.3f} "
                     f"(LSTM) and {h['cv']['ade']:.3f} (constant velocity).")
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
    weaker = [f for f, s in folds.items()
              if abs(s["spearman_closing_within"]) < abs(s["spearman_distance_within"])]
    flat = [f for f, s in folds.items()
            if all(0.8 <= r["mean"] <= 1.25 for r in s["by_distance"] if r["n"] >= 20)]
    n = len(folds)
    return "\n".join([
        f"- \"The nearer neighbour gets the larger weight\": holds on {len(closer)} of {n} "
        f"folds ({names(closer)}), counting a fold when the mean within-pedestrian rank "
        "correlation of weight and distance is below -0.3; per fold it is "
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
        "- Closing speed: its within-pedestrian rank correlation with the weight lies between "
        f"{min(s['spearman_closing_within'] for s in folds.values()):+.2f} and "
        f"{max(s['spearman_closing_within'] for s in folds.values()):+.2f} over the folds, "
        f"smaller in magnitude than distance's on {len(weaker)} of {n} ({names(weaker)}).",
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
        about = " ".join(g["about"].split(")", 1)[1].split()).rstrip(".")
        out += [f"**({'abcdef'[i]}) {g['case']}**: {about}. "
                f"{NAMES[g['fold']]}, window {g['window']}, pedestrian {g['agent']}, "
                f"score {g['score']:.2f}.", "", f"![{g['case']}]({g['figure']})", ""]
    return out


def bench_rows(bench: dict[str, Any]) -> dict[tuple[str, int, int], dict[str, Any]]:
    """The bench JSON's rows by (dtype, batch, agents)."""
    return {(r["dtype"], int(r["batch"]), int(r["agents"])): r for r in bench["rows"]}


def speed_targets(bench: dict[str, Any]) -> list[tuple[str, float, float, bool]]:
    """Each speed target that the bench measured: (what, measured, target, met)."""
    rows, n, t = bench_rows(bench), TARGET_AGENTS, TARGETS
    out = []
    for key, dtype, col, what in (("window_ms_fp32", "fp32", "window_ms", "window fp32"),
                                  ("window_ms_bf16", "bf16", "window_ms", "window bf16"),
                                  ("stream_ms_bf16", "bf16", "stream_ms", "stream bf16")):
        r = rows.get((dtype, 1, n))
        if r is not None:
            out.append((what, float(r[col]), t[key], float(r[col]) <= t[key]))
    for dtype in ("fp32", "bf16"):
        pct = [float(r["pct_of_matmul"]) for (d, _, a), r in rows.items() if d == dtype and a >= n]
        if pct:
            out.append((f"matmul {dtype}", min(pct), t["pct_of_matmul"],
                        min(pct) >= t["pct_of_matmul"]))
    return out


def speed_summary(bench: dict[str, Any]) -> str:
    """The speed targets (sattn.model.bench.TARGETS) against the bench JSON, met or not each."""
    got = {what: (x, t, ok) for what, x, t, ok in speed_targets(bench)}
    if not got:
        return ""
    n = TARGET_AGENTS

    def ms(what: str, label: str) -> str:
        x, t, ok = got[what]
        return f"{x:.0f} ms in {label} (target {t:g} ms: {met(ok)})"

    def pct(what: str, label: str) -> str:
        x, t, ok = got[what]
        return f"{x:.0f} % of the same-run matmul in {label} (target {t:g} %: {met(ok)})"

    parts = []
    wins = [ms(w, w[-4:]) for w in ("window fp32", "window bf16") if w in got]
    if wins:
        parts.append(f"a full 8+12 window at N = {n} (batch 1) takes {' and '.join(wins)}")
    if "stream bf16" in got:
        parts.append(f"a streaming step plus its 12-step rollout at N = {n} takes "
                     + ms("stream bf16", "bf16"))
    pcts = [pct(w, w[-4:]) for w in ("matmul fp32", "matmul bf16") if w in got]
    if len(pcts) == 2:
        pcts[1] = pcts[1].replace(" of the same-run matmul", "")
    if pcts:
        parts.append(f"at N >= {n} the achieved rate is at least {' and '.join(pcts)}")
    n_met = sum(ok for _, _, ok in got.values())
    out = (f"Against the speed targets (`sattn.model.bench.TARGETS`): {'; '.join(parts)}. "
           f"{n_met} of {len(got)} targets met.")
    rows = bench_rows(bench)
    pairs = [(rows[("fp32", b, a)], rows[("bf16", b, a)]) for (d, b, a) in rows
             if d == "fp32" and a >= n and ("bf16", b, a) in rows]
    if pairs:
        mm = [r16["matmul_gflops"] / r32["matmul_gflops"] for r32, r16 in pairs]
        win = [r32["window_ms"] / r16["window_ms"] for r32, r16 in pairs]
        out += (f" At N >= {n}, bf16 makes the same-run matmul {min(mm):.1f}x to {max(mm):.1f}x "
                f"as fast as fp32, and the whole window {min(win):.1f}x to {max(win):.1f}x")
        out += (": the rest of the window's time, which the GFLOP/s column does not count, "
                "gains less from bf16." if max(win) < min(mm) else ".")
    return out


def neighbourhood_table(val: dict[str, Any]) -> str:
    """The val search of k and R (scripts/neighbourhood_val.py's JSON) as its table."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from neighbourhood_val import table  # (a script of its own; its table, written once)

    return table(val["rows"], sorted({r["fold"] for r in val["rows"]}, key=FOLDS.index))


def crowd_section(bench: dict[str, Any] | None, val: dict[str, Any] | None,
                  res: Path = RES) -> list[str]:
    """Neighbourhoods: the val table that chose k and R, the crowd-scale bench and its
    targets, the plot, and where bf16's time goes."""
    out = ["## Crowd scale", ""]
    if val:
        out += ["Social Attention's spatial edges, and its attention, only to each pedestrian's "
                "k nearest neighbours within R metres (`ModelConfig.neighbours`, `radius_m`, in "
                "the checkpoint). Each fold's checkpoint of the previous recipe (final, trained "
                "on all pairs) on its val split, k and R set at inference (`python "
                "scripts/neighbourhood_val.py`; "
                "ADE/FDE of the most-likely future and best-of-20 field, fold mean, and the "
                "largest change of one fold's ADE against all pairs, whose bar is 0.005 m):", "",
                neighbourhood_table(val), "",
                "Every setting is within the bar, and by far: the trained model takes little "
                "from its neighbours (the multimodal section), so val cannot tell them apart. "
                "The served value, k = 8 within 6 m (`python scripts/set_neighbourhood.py --k 8 "
                "--radius 6`, in eth..zara2.pt and all.pt), is chosen for cost with a margin: "
                "half the edges of k = 16, twice the neighbours of k = 4 for crowds denser than "
                "val's (a median of 6 pedestrians per window, at most 42). The checkpoints now "
                "shipped were trained with it (the multimodal section).", ""]
    if bench and bench.get("crowd"):
        k, r = bench["neighbours"], bench["radius_m"]
        out += [f"`sattn bench model --json results/bench.json > results/bench.md`, the served "
                f"head (modes) at batch 1, all pairs against {k}-nearest within {r:g} m, with "
                f"the same weights, in one run ({bench['threads']} torch threads, "
                f"CPU capability {bench['cpu_capability']}; the matmul column is the spatial "
                "edgeRNN's matmul at that row's edge count, measured beside it; edges/step "
                "counts the dense graph's N x N, which it computes):", "",
                format_crowd_table(bench), ""]
        got = crowd_targets(bench)
        if got:
            each = [f"{what} {x:.1f} ms (at most {t:g}: {met(ok)})" for what, x, t, ok in got]
            out += [f"Against the crowd-scale targets (`sattn.model.bench.CROWD_TARGETS`, "
                    f"{k}-nearest): {and_list(each, '; ')}. {sum(ok for *_, ok in got)} of "
                    f"{len(got)} met.", ""]
        if (ROOT / "docs" / "figures" / "bench_scale.png").is_file():
            out += ["Time against crowd size (`python scripts/plot_bench.py`):", "",
                    "![window and step time against N, dense and neighbourhoods]"
                    "(docs/figures/bench_scale.png)", ""]
        pairs = [(a, b) for a in bench["crowd"] for b in bench["crowd"]
                 if a["agents"] == b["agents"] and a["graph"] == b["graph"]
                 and a["dtype"] == "fp32" and b["dtype"] == "bf16" and not a["dense"]]
        if pairs:
            each = [f"{a['window_ms'] / b['window_ms']:.1f}x at N = {a['agents']}"
                    for a, b in pairs]
            line = f"bf16 against fp32, the neighbourhood window: {and_list(each)}."
            prof = res / "bf16_profile.md"
            if prof.is_file():
                line += (" Where the time goes ([results/bf16_profile.md](results/bf16_profile.md)"
                         ", `python scripts/profile_window.py`): "
                         + prof.read_text().strip().splitlines()[-1])
            out += [line, ""]
    return out


def speed_section(bench: dict[str, Any]) -> list[str]:
    return ["## Speed of the paper's rollout head", "",
            "The second table of `sattn bench model` (the paper's rollout head, all pairs; "
            f"{bench['threads']} torch threads; one run, so the matmul column is measured "
            "beside each row):", "", bench_table(bench), "", speed_summary(bench), "",
            *modes_speed(bench)]


def modes_speed(bench: dict[str, Any]) -> list[str]:
    """The modes head against the rollout head, batch 1, from the same run's rows."""
    rows = [r for r in bench["rows"] if r["batch"] == 1 and "stream_modes_ms" in r]
    if not rows:
        return []
    each = [f"N = {r['agents']} {r['dtype']}: stream step {r['stream_ms']:.1f} -> "
            f"{r['stream_modes_ms']:.1f} ms ({r['stream_ms'] / r['stream_modes_ms']:.1f}x), "
            f"window {r['window_ms']:.1f} -> {r['window_modes_ms']:.1f} ms "
            f"({r['window_ms'] / r['window_modes_ms']:.1f}x)" for r in rows]
    return ["The modes head in the same run (a step, or 8 observed steps, plus one pass of the "
            "head, instead of the 12-step rollout), batch 1, rollout head -> modes head: "
            + "; ".join(each) + ".", ""]


def bench_readme(bench: dict[str, Any]) -> str:
    """The README's sentence: the crowd-scale targets of the served model, when the bench has
    them; else the window at N = TARGET_AGENTS (the rollout head's)."""
    got = crowd_targets(bench)
    if got:
        each = [f"{what} {x:.1f} ms (at most {t:g}: {met(ok)})" for what, x, t, ok in got]
        return (f"With {bench['threads']} torch threads, the served model (the modes head, "
                f"{bench['neighbours']}-nearest within {bench['radius_m']:g} m, batch 1): "
                + and_list(each, "; ") + ".")
    got = {what: (x, t, ok) for what, x, t, ok in speed_targets(bench)}
    wins = [(w[-4:], *got[w]) for w in ("window fp32", "window bf16") if w in got]
    if not wins:
        return ""
    return (f"With {bench['threads']} torch threads, a full window at N = {TARGET_AGENTS} "
            "(batch 1) takes " + and_list([f"{x:.0f} ms in {d} (target {t:g} ms: {met(ok)})"
                                           for d, x, t, ok in wins]) + ".")


def load_runs(load: dict[str, Any]) -> dict[tuple[int, int, str], dict[str, Any]]:
    return {(int(r["sessions"]), int(r["agents"]), r["batching"]): r for r in load["results"]}


def load_gains(load: dict[str, Any]) -> list[tuple[int, int, float]]:
    """(sessions, agents, steps/s with batching on over off) for each pair that ran both."""
    runs = load_runs(load)
    return [(s, n, r["steps_per_s"] / runs[(s, n, "off")]["steps_per_s"])
            for (s, n, mode), r in runs.items()
            if mode == "on" and (s, n, "off") in runs and runs[(s, n, "off")]["steps_per_s"]]


def p99_ok(load: dict[str, Any], r: dict[str, Any]) -> bool:
    return r["p99_ms"] is not None and r["p99_ms"] < load["target_p99_ms"]


def load_section(load: dict[str, Any]) -> list[str]:
    """RESULTS.md's load section: each run against the p99 target, and batching's gain."""
    t = load["target_p99_ms"]
    out = ["## Load", "",
           "`sattn bench load --json results/load.json > results/load.md` (the table and how to "
           "read it: [results/load.md](results/load.md)): device "
           f"{load['device']}, {load['torch_threads']} torch threads, os.cpu_count() = "
           f"{load['cpu_count']}, the load generator in the server's process; each run "
           f"{load['seconds']:g} s, {load['rate_hz']:g} frames/s per session.", ""]
    for (s, n, mode), r in load_runs(load).items():
        need = r["needed_steps_per_s"]
        p99 = "-" if r["p99_ms"] is None else f"{r['p99_ms']:.1f}"
        beside = ""
        if r.get("window_agents"):
            w99 = r.get("window_p99_ms")
            beside = (f" beside a {r['window_agents']}-agent window every second ("
                      f"{r['windows']} answered, p99 "
                      + ("-" if w99 is None else f"{w99:.0f} ms") + ")")
        out.append(f"- {s} sessions x {n} pedestrians{beside}, batching {mode}: "
                   f"{r['answered']} of "
                   f"{r['offered']} frames answered, {r['steps_per_s']:.1f} of the {need:.0f} "
                   f"steps/s needed ({100 * r['steps_per_s'] / need:.0f} %), p99 {p99} ms: "
                   f"the p99 < {t:g} ms target is {met(p99_ok(load, r))}.")
    gains = load_gains(load)
    if gains:
        each = [f"{g:.1f}x" + (" the steps per second of batching off" if i == 0 else "")
                + f" at {s} x {n}" for i, (s, n, g) in enumerate(gains)]
        out += ["", f"Batching on gives {and_list(each)} (steps/s is capped by what the "
                "sessions offer, so where batching off keeps up the ratio is about 1; the "
                "capacity below compares the two at saturation)."]
    cap = load.get("capacity") or []
    if cap:
        out += ["", "Capacity: the most sessions whose p99 stays under "
                f"{t:g} ms (up a ladder of session counts until one misses it twice in a "
                f"row; runs of {cap[0]['seconds']:g} s):", ""]
        by = {(c["agents"], c["batching"]): c for c in cap}
        for c in cap:
            p = "-" if c["p99_ms"] is None else f"{c['p99_ms']:.0f} ms"
            out.append(f"- {c['agents']} pedestrians per session, batching {c['batching']}: "
                       f"{c['sessions']} sessions ({c['per_core']:.1f} per core), p99 {p}; "
                       f"{c['failed_at']} missed it.")
        ratios = [f"{by[(n, 'on')]['sessions'] / by[(n, 'off')]['sessions']:.1f}x at N = {n}"
                  for n in sorted({c["agents"] for c in cap})
                  if (n, "on") in by and (n, "off") in by and by[(n, "off")]["sessions"]]
        if ratios:
            out += ["", f"Batching on holds {and_list(ratios)} the sessions of batching off."]
    calls = load.get("calls") or []
    if calls:
        out += ["", "Per-call cost of a 2-agent window (median ms on loopback; the overhead is "
                "the call minus the engine alone):", "", "| path | ms | overhead ms |",
                "|---|---:|---:|"]
        out += [f"| {c['path']} | {c['ms']:.2f} | "
                + (f"{c['overhead_ms']:.2f}" if "overhead_ms" in c else "-") + " |"
                for c in calls]
    return [*out, ""]


def load_before(load: dict[str, Any], before: dict[str, Any]) -> list[str]:
    """The same load bench serving the rollout head's all.pt (results/load_rollout.json), run
    just before the modes head's: steps/s and p99 side by side."""
    now, then = load_runs(load), load_runs(before)
    out = [f"Before the modes head (`sattn bench load --model {before.get('model')} --json "
           "results/load_rollout.json`, the paper's rollout head, run just before the one "
           "above on the same machine):", ""]
    for key, r in now.items():
        b = then.get(key)
        if b is None:
            continue
        s, n, mode = key
        p99 = lambda x: "-" if x["p99_ms"] is None else f"{x['p99_ms']:.0f} ms"  # noqa: E731
        out.append(f"- {s} x {n}, batching {mode}: {b['steps_per_s']:.1f} steps/s, p99 "
                   f"{p99(b)} (rollout head) against {r['steps_per_s']:.1f} steps/s, p99 "
                   f"{p99(r)} (modes head).")
    return [*out, ""]


def load_readme(load: dict[str, Any]) -> str:
    """The README's sentences on the load bench, from the batching-on runs."""
    t = load["target_p99_ms"]
    on = [(s, n, r) for (s, n, mode), r in load_runs(load).items() if mode == "on"]
    gains = load_gains(load)
    out = (f"On a {load['cpu_count']}-core machine, device {load['device']}, with the load "
           "generator in the same process")
    if gains:
        out += (", batching gives " + and_list(
            [f"{g:.1f}x" + (" the steps per second" if i == 0 else "") + f" at {s} x {n}"
             for i, (s, n, g) in enumerate(gains)]))
    if on:
        share = " and ".join(f"{100 * r['steps_per_s'] / r['needed_steps_per_s']:.0f} % "
                             f"({s} x {n})" for s, n, r in on)
        p99 = " and ".join(("-" if r["p99_ms"] is None else f"{r['p99_ms']:.0f} ms")
                           + f" ({s} x {n})" for s, n, r in on)
        by: dict[str, list[str]] = {}
        for s, n, r in on:
            by.setdefault(met(p99_ok(load, r)), []).append(f"{s} x {n}")
        verdict = " and ".join(f"{v} at {and_list(cases)}" for v, cases in by.items())
        out += (f"; with batching on, the server takes {share} of the steps "
                f"{load['rate_hz']:g} Hz needs, and the p99 latency is {p99}: the p99 < {t:g} ms "
                f"target is {verdict}")
    return out + "."


def evaluate_readme(sgan: dict[str, Any], table: dict[str, Any] | None) -> str:
    """The README's sentences on the protocol sgan fold means."""
    r = table or sgan
    m = r["mean"]
    archs = [c for c in (LSTM, SLSTM, SA) if c in m]
    each = ", ".join(f"{m[c]['ade']:.3f}/{m[c]['fde']:.3f} ({ARCH_NAMES[c]})" for c in archs)
    sa, cv = m[SA], m["cv"]
    below = sa["ade"] < cv["ade"] and sa["fde"] < cv["fde"]
    out = (f"On protocol sgan, fold mean, most-likely ADE/FDE: {each} and "
           f"{cv['ade']:.3f}/{cv['fde']:.3f} m (constant velocity)")
    if len(archs) > 1:
        ades = [m[c]["ade"] for c in archs]
        out += (f"; the {len(archs)} models' ADEs lie within {max(ades) - min(ades):.3f} m of "
                "each other")
    out += (f", and Social Attention's ADE and FDE are {'both' if below else 'not both'} below "
            "constant velocity's.")
    if "min_ade" in sa:
        out += (f" Best-of-20, Social Attention: {sa['min_ade']:.3f}/{sa['min_fde']:.3f} m.")
    return out


def modes_readme(r: dict[str, Any]) -> str:
    """The README's sentences on the shipped modes-head checkpoints, protocol sgan."""
    m = r["mean"]
    each = ", ".join(f"{m[c]['ade']:.3f}/{m[c]['fde']:.3f} ({ARCH_NAMES[c]})"
                     for c in (LSTM, SLSTM, SA) if c in m)
    out = (f"On protocol sgan, fold mean, with the modes head: most-likely ADE/FDE {each}, "
           f"against {m['cv']['ade']:.3f}/{m['cv']['fde']:.3f} m (constant velocity); Social "
           f"Attention has the lower ADE on {len(below_cv_folds(r, SA))} of {len(r['folds'])} "
           f"folds. Best-of-20 (least ADE, least FDE), Social Attention: "
           f"{m[SA]['min_ade_field']:.3f}/{m[SA]['min_fde_field']:.3f} m")
    if ANCHORS_KEY in m:
        a = m[ANCHORS_KEY]
        out += (f", against {a['min_ade_field']:.3f}/{a['min_fde_field']:.3f} m for its 20 "
                "anchors alone")
    if ROLLOUT_KEY in m:
        ro = m[ROLLOUT_KEY]
        out += (f"; the paper's rollout head: {ro['ade']:.3f}/{ro['fde']:.3f} most-likely, "
                f"{ro['min_ade_field']:.3f}/{ro['min_fde_field']:.3f} best-of-20")
    return out + "."


def update_readme(text: str, blocks: dict[str, str]) -> str:
    """text with the lines between each `<!-- results:begin NAME -->` and its end marker
    replaced by blocks[NAME], wrapped at 96 columns; blocks it has no text for are kept."""

    def fill(m: re.Match[str]) -> str:
        body = blocks.get(m[2])
        if not body:
            return m[0]
        wrapped = textwrap.fill(body, width=96, break_long_words=False, break_on_hyphens=False)
        return f"{m[1]}{wrapped}\n{m[4]}"

    return README_BLOCK.sub(fill, text)


def lower_both(a: dict[str, float], b: dict[str, float], keys: Sequence[str]) -> str:
    """Whether a is lower than b on every key, on none, or on some."""
    low = [a[k] < b[k] for k in keys]
    return "lower on both" if all(low) else "lower on neither" if not any(low) else "mixed"


def sampler_line(vm: dict[str, float], vf: dict[str, float]) -> str:
    v = lower_both(vm, vf, ("min_ade", "min_fde"))
    return {"lower on both": "The marginal sampler has the lower best-of-20 ADE and FDE.",
            "lower on neither": "The feedback sampler has the lower (or equal) best-of-20 ADE "
                                "and FDE.",
            "mixed": "Neither sampler has the lower best-of-20 ADE and FDE both."}[v]


def bf16_line(sgan: dict[str, Any], fp32: dict[str, Any]) -> str:
    d = sgan["mean"][SA]["ade"] - fp32["mean"][SA]["ade"]
    return ("`sattn evaluate --fold all --head rollout --protocol sgan --samples 0 "
            "--json results/sgan_fp32.json` (fp32) against the bf16 run above: mean "
            f"most-likely ADE {f3(fp32['mean'][SA]['ade'])} m in fp32, "
            f"{f3(sgan['mean'][SA]['ade'])} m in bf16 (difference {d:+.4f} m; the bar "
            f"is {BF16_BAR_M:g} m: {'within' if abs(d) <= BF16_BAR_M else 'over'} it).")


# The multimodal head: what it must show (protocol sgan, fold mean, metres) and the aim
MODES_BAR = {"ade": 0.50, "fde": 1.08, "min_ade_field": 0.23, "min_fde_field": 0.40}
MODES_AIM = {"ade": 0.47, "fde": 0.90, "min_ade_field": 0.21, "min_fde_field": 0.32}
MODES_BELOW_CV_FOLDS = 3
ANCHORS_KEY, ROLLOUT_KEY = "anchors", "social-attention (rollout)"
PRIOR_KEY = "relaxed prior"  # the relaxed base and its anchors, no network
MODE_ROWS = (("cv", "constant velocity"), (ANCHORS_KEY, "anchors alone (no network)"),
             (PRIOR_KEY, "relaxed base + its anchors (no network)"),
             (LSTM, "LSTM"), (SLSTM, "Social LSTM"), (SA, "Social Attention"),
             (ROLLOUT_KEY, "Social Attention, rollout head"))
CAL_STEPS = ("1.2s", "2.4s", "4.8s")


def modes_results(proto: str, res: Path = RES) -> dict[str, Any] | None:
    """One protocol's results of every model of the modes section, per fold and in the mean:
    results/modes_PROTO (the three architectures with the modes head), anchors_PROTO (the
    anchors-only checkpoints, scored as the key "anchors"), anchors_relaxed_PROTO (the relaxed
    base and its anchors, no network) and rollout_PROTO (Social Attention with the rollout
    head), over the folds all of them have."""
    modes, anchors, rollout, prior = (load(f"{n}_{proto}", res) for n in (
        "modes", "anchors", "rollout", "anchors_relaxed"))
    if modes is None:
        return None
    folds = {}
    for f in ROWS:
        if f not in modes["folds"]:
            continue
        row = dict(modes["folds"][f])
        for other, key in ((anchors, ANCHORS_KEY), (rollout, ROLLOUT_KEY), (prior, PRIOR_KEY)):
            if other and f in other["folds"]:
                x = other["folds"][f]
                row[key] = next(v for k, v in x.items() if k != "cv")
        folds[f] = row
    common = [k for k in folds[next(iter(folds))] if all(k in r for r in folds.values())]
    folds = {f: {k: r[k] for k in common} for f, r in folds.items()}
    return {**modes, "folds": folds, "mean": fold_mean(folds)}


CV_TIE_M = 1e-4  # closer to constant velocity's ADE than this is a tie (float noise)


def below_cv_folds(r: dict[str, Any], who: str) -> list[str]:
    """The folds where who's most-likely ADE is below constant velocity's, by over CV_TIE_M."""
    return [NAMES[f] for f, x in r["folds"].items()
            if x[who]["ade"] < x["cv"]["ade"] - CV_TIE_M]


def modes_table(r: dict[str, Any]) -> str:
    """Fold means, a row per model."""
    lines = ["| model | ADE | FDE | best-of-20 ADE | FDE (field) | FDE (ours) | NLL "
             "| ADE below CV |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    m = r["mean"]
    for key, name in MODE_ROWS:
        if key not in m:
            continue
        x = m[key]
        below = "" if key == "cv" else f"{len(below_cv_folds(r, key))} of {len(r['folds'])}"
        nll = x.get("nll")
        lines.append(f"| {name} | {f3(x['ade'])} | {f3(x['fde'])} | {f3(x.get('min_ade'))} "
                     f"| {f3(x.get('min_fde_field'))} | {f3(x.get('min_fde'))} "
                     f"| {'-' if nll is None else f'{nll:.2f}'} | {below} |")
    return "\n".join(lines)


def modes_fold_table(r: dict[str, Any]) -> str:
    """Per fold: Social Attention with the modes head against constant velocity and anchors."""
    lines = ["| fold | ADE | FDE | CV ADE | CV FDE | best-of-20 ADE | FDE (field) | anchors "
             "ADE | anchors FDE (field) | NLL | scored |", "|---|" + "---:|" * 10]
    for f, x in [*((NAMES[f], x) for f, x in r["folds"].items()), ("**mean of folds**",
                                                                  r["mean"])]:
        s, cv, a = x[SA], x["cv"], x.get(ANCHORS_KEY, {})
        lines.append(f"| {f} | {f3(s['ade'])} | {f3(s['fde'])} | {f3(cv['ade'])} "
                     f"| {f3(cv['fde'])} | {f3(s.get('min_ade'))} | {f3(s.get('min_fde_field'))} "
                     f"| {f3(a.get('min_ade'))} | {f3(a.get('min_fde_field'))} "
                     f"| {s['nll']:.2f} | {s.get('n_peds', '')} |")
    return "\n".join(lines)


def calibration_table(r: dict[str, Any]) -> str:
    """Fold-mean shares of the true positions inside the 1- and 2-sigma ellipses."""
    cols = [f"in{k}_{t}" for k in (1, 2) for t in CAL_STEPS]
    lines = ["| model | " + " | ".join(f"{k}-sigma {t[:-1]} s" for k in (1, 2)
                                      for t in CAL_STEPS) + " |", "|---|" + "---:|" * 6,
             "| calibrated | " + " | ".join(f"{100 * c:.1f} %" for c in (
                 [1 - math.exp(-0.5)] * 3 + [1 - math.exp(-2.0)] * 3)) + " |"]
    for key, name in MODE_ROWS:
        x = r["mean"].get(key)
        if key == "cv" or x is None or not all(c in x for c in cols):
            continue
        lines.append(f"| {name} | " + " | ".join(f"{100 * x[c]:.1f} %" for c in cols) + " |")
    for key, name in MODE_ROWS:  # the modes themselves: the mixture's smallest regions
        x = r["mean"].get(key)
        mix = [c.replace("in", "mix", 1) for c in cols]
        if key in (ANCHORS_KEY, PRIOR_KEY) or x is None or not all(c in x for c in mix):
            continue
        lines.append(f"| {name}, its modes | "
                     + " | ".join(f"{100 * x[c]:.1f} %" for c in mix) + " |")
    return "\n".join(lines)


def modes_verdicts(r: dict[str, Any]) -> list[str]:
    """Social Attention's modes head against the bar, the aim, constant velocity, anchors."""
    s = r["mean"][SA]
    out = []
    ml = s["ade"] <= MODES_BAR["ade"] and s["fde"] <= MODES_BAR["fde"]
    folds = below_cv_folds(r, SA)
    out.append(f"- Most-likely {s['ade']:.3f}/{s['fde']:.3f} against the bar "
               f"{MODES_BAR['ade']:.2f}/{MODES_BAR['fde']:.2f}: {met(ml)}; below constant "
               f"velocity in ADE on {len(folds)} of {len(r['folds'])} folds "
               f"({', '.join(folds) or 'none'}; at least {MODES_BELOW_CV_FOLDS} wanted: "
               f"{met(len(folds) >= MODES_BELOW_CV_FOLDS)}).")
    b20 = (s["min_ade_field"] <= MODES_BAR["min_ade_field"]
           and s["min_fde_field"] <= MODES_BAR["min_fde_field"])
    line = (f"- Best-of-20 (field) {s['min_ade_field']:.3f}/{s['min_fde_field']:.3f} against "
            f"the bar {MODES_BAR['min_ade_field']:.2f}/{MODES_BAR['min_fde_field']:.2f}: "
            f"{met(b20)}")
    a = r["mean"].get(ANCHORS_KEY)
    if a:
        diff = {n: s[k] - a[k] for k, n in (("min_ade_field", "ADE"),
                                             ("min_fde_field", "FDE (field)"),
                                             ("min_fde", "FDE (ours)"))}
        below = [n for n, d in diff.items() if d < 0]
        which = ("all three" if len(below) == len(diff) else and_list(below) if below
                 else "none")
        line += (f"; against anchors alone {a['min_ade_field']:.3f}/{a['min_fde_field']:.3f} "
                 f"(field) and {a['min_ade']:.3f}/{a['min_fde']:.3f} (ours): lower in {which} "
                 "of ADE, FDE (field) and FDE (ours) (differences "
                 + ", ".join(f"{n} {d:+.3f} m" for n, d in diff.items()) + ")")
    out.append(line + ".")
    pr = r["mean"].get(PRIOR_KEY)
    if pr:  # what the network adds to its own prior
        out.append(f"- Against its own prior with no network (the relaxed base and its anchors): "
                   f"most-likely {pr['ade']:.3f}/{pr['fde']:.3f} ({s['ade'] - pr['ade']:+.3f}/"
                   f"{s['fde'] - pr['fde']:+.3f} m), best-of-20 (field) "
                   f"{pr['min_ade_field']:.3f}/{pr['min_fde_field']:.3f} "
                   f"({s['min_ade_field'] - pr['min_ade_field']:+.3f}/"
                   f"{s['min_fde_field'] - pr['min_fde_field']:+.3f} m), NLL {pr['nll']:.2f} "
                   f"({s['nll'] - pr['nll']:+.2f}); below it in ADE on "
                   f"{sum(x[SA]['ade'] < x[PRIOR_KEY]['ade'] for x in r['folds'].values())} of "
                   f"{len(r['folds'])} folds.")
    aim = [n for k, n in (("ade", "most-likely ADE"), ("fde", "most-likely FDE"),
                          ("min_ade_field", "best-of-20 ADE"), ("min_fde_field", "best-of-20 FDE"))
           if s[k] <= MODES_AIM[k]]
    out.append(f"- The aim ({MODES_AIM['ade']:.2f}/{MODES_AIM['fde']:.2f} most-likely, "
               f"{MODES_AIM['min_ade_field']:.2f}/{MODES_AIM['min_fde_field']:.2f} best-of-20): "
               f"reached for {and_list(aim) if aim else 'none of the four'}.")
    ro = r["mean"].get(ROLLOUT_KEY)
    if ro:
        out.append(f"- Against the rollout head (same architecture): most-likely ADE "
                   f"{s['ade']:.3f} vs {ro['ade']:.3f}, best-of-20 ADE {s['min_ade']:.3f} vs "
                   f"{ro['min_ade']:.3f}, NLL {s['nll']:.2f} vs {ro['nll']:.2f} nats per step.")
    return out


def most_likely_table(rows: Sequence[dict[str, Any]]) -> str:
    """Per shipped modes checkpoint: the val ADE of each most-likely candidate at the chosen
    epoch, and the one chosen (the least)."""
    lines = ["| checkpoint | best epoch | val ADE: deterministic | top mode | mixture mean "
             "| chosen |", "|---|---:|---:|---:|---:|---|"]
    for b in rows:
        v, cfg = b.get("val") or {}, b.get("config") or {}
        if cfg.get("head") != "modes" or not b.get("log") or b["name"].startswith("rollout"):
            continue
        e = next((x for x in b["log"] if x.get("epoch") == v.get("epoch")), None)
        if e is None:
            continue
        a = b.get("train_args") or {}
        epoch = f"{a['init_epochs']} + {v['epoch']}" if a.get("init_epochs") else v["epoch"]
        lines.append(f"| {b['name']} | {epoch} | {f3(e.get('val_ade_best'))} "
                     f"| {f3(e.get('val_ade_top'))} | {f3(e.get('val_ade_mean'))} "
                     f"| {cfg.get('most_likely')} |")
    return "\n".join(lines)


def calibration_note(r: dict[str, Any]) -> str:
    """Why the served Gaussian's 1-sigma share at 4.8 s is off calibration, when it is by more
    than 10 points, read from how the 1- and 2-sigma shares miss; and how the modes themselves
    do."""
    s = r["mean"][SA]
    c1, c2 = 1 - math.exp(-0.5), 1 - math.exp(-2.0)
    one, two = s["in1_4.8s"], s["in2_4.8s"]
    shares = (f"The served 1-sigma share 4.8 s ahead is {100 * one:.1f} % (calibrated: "
              f"{100 * c1:.1f} %), the 2-sigma share {100 * two:.1f} % ({100 * c2:.1f} %)")
    modes = ""
    if "mix1_4.8s" in s:
        modes = (f" The modes with their probabilities hold {100 * s['mix1_4.8s']:.1f} % and "
                 f"{100 * s['mix2_4.8s']:.1f} % of the true positions 4.8 s ahead inside their "
                 f"smallest {100 * c1:.1f} % and {100 * c2:.1f} % regions.")
    if abs(one - c1) <= 0.10:
        return shares + ": within 10 points at 1 sigma." + modes
    if one > c1 and two < c2:
        return (shares + ": more true positions than a Gaussian would put near the path, and "
                "more far from it. The error is peaked and heavy-tailed, not simply too wide "
                "or too narrow: most people keep to the most-likely path, a few turn or stop, "
                "and the one Gaussian a caller gets (the mixture's second moment about the "
                "path) is stretched by those few. No single Gaussian is right at both radii for "
                "such a distribution; the modes, with their probabilities, carry the tails."
                + modes)
    if one > c1 and two > c2:
        return (shares + ": too wide at both radii. The served Gaussian is the mixture's "
                "second moment about the most-likely path, which adds the spread between the "
                "20 modes, weighted by their probabilities, to each mode's own; most true "
                "positions lie nearer the path than that spread, so the ellipse over-covers: "
                "one Gaussian summarises a multimodal future loosely, and the modes with their "
                "probabilities carry the shape." + modes)
    return shares + ": too narrow at both radii, the spread under-estimated." + modes


def head_choice(res: Path) -> list[str]:
    """Which head is served, from the val splits: results/head_val_{modes,rollout}."""
    modes, rollout = load("head_val_modes", res), load("head_val_rollout", res)
    if not modes or not rollout:
        return []
    m, r = modes["mean"][SA], rollout["mean"][SA]
    rows = ["| head | val ADE | val FDE | best-of-20 ADE | FDE (field) | FDE (ours) | NLL |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    for name, x in (("modes (served)", m), ("rollout", r)):
        rows.append(f"| {name} | {f3(x['ade'])} | {f3(x['fde'])} | {f3(x['min_ade'])} "
                    f"| {f3(x['min_fde_field'])} | {f3(x['min_fde'])} | {x['nll']:.2f} |")
    metrics = (("ade", "most-likely ADE"), ("fde", "most-likely FDE"),
               ("min_ade", "best-of-20 ADE"), ("min_fde_field", "best-of-20 FDE"), ("nll", "NLL"))
    wins = [n for k, n in metrics if m[k] < r[k]]
    loses = [n for k, n in metrics if m[k] > r[k]]
    return ["### Which head is served", "",
            "Social Attention's two heads on the val splits, fold mean (`sattn evaluate --fold "
            "all --split val --samples 20 [--head rollout]`, the shipped checkpoints):", "",
            *rows, "",
            f"The modes head is lower in {and_list(wins) if wins else 'nothing'}"
            + (f" and higher in {and_list(loses)}" if loses else "")
            + f" (most-likely ADE {m['ade'] - r['ade']:+.3f} m, best-of-20 ADE "
            f"{m['min_ade'] - r['min_ade']:+.3f} m, NLL {m['nll'] - r['nll']:+.2f} nats per "
            "step).", ""]


SPEED_BIN_NAMES = {"runs/final/eth.pt": "previous recipe (final, constant-velocity base)",
                   "runs/relaxed/social-attention/eth.pt": "relaxed, 3 epochs from final",
                   "runs/scratch/social-attention/eth.pt": "relaxed, 25 epochs (shipped before)",
                   "runs/long40/social-attention/eth.pt": "relaxed, 50 epochs (shipped before)",
                   "runs/anchors-relaxed/eth.pt": "relaxed base + anchors, no network",
                   "model/checkpoints/eth.pt (50 + 13 epochs)": "shipped (50 epochs, then 13 of "
                   "20 more)"}


def base_cost_section(res: Path) -> list[str]:
    """What the relaxed base and the calibration cost: scripts/bench_base.py, and the load bench
    serving the previous and the shipped all.pt back to back."""
    bench = load("base_bench", res)
    before, after = load("load_base_before", res), load("load_base_after", res)
    out: list[str] = []
    if bench:
        out += ["### What the relaxed base costs", "",
                "Social Attention's window (8 steps, then the modes head and the served Gaussian) "
                "with the constant-velocity base against the relaxed base and a calibrated "
                "Gaussian, the same weights, interleaved in one process "
                f"(`python scripts/bench_base.py`, {bench['threads']} torch threads, median of "
                f"{bench['repeats']}):", "",
                "| pedestrians | batch | constant velocity, ms | relaxed, ms | ratio |",
                "|---:|---:|---:|---:|---:|",
                *(f"| {r['agents']} | {r['batch']} | {r['cv_ms']:.1f} | {r['relax_ms']:.1f} "
                  f"| {r['ratio']:.3f} |" for r in bench["rows"]), ""]
    if before and after:
        rows = ["| sessions x pedestrians | p99 ms, previous all.pt | p99 ms, shipped all.pt |",
                "|---|---:|---:|"]
        for b, a in zip(before["results"], after["results"], strict=True):
            rows.append(f"| {b['sessions']} x {b['agents']} | {b['p99_ms']:.1f} "
                        f"| {a['p99_ms']:.1f} |")
        out += ["`sattn bench load --sessions 32 64 --agents 10 10 --window-agents 0 0 "
                "--capacity --calls 0 --seconds 10 --batching on --model M`, M the previous "
                "all.pt (runs/final/all.pt, from commit f332f42) then the shipped one, back to "
                "back (results/load_base_{before,after}.json):", "", *rows, ""]
    return out


def speed_bins_section(res: Path) -> list[str]:
    """Fold eth's val ADE by the walker's last speed (scripts/speed_bins_val.py)."""
    r = load("speed_bins_val-eth", res)
    if not r:
        return []
    edges = [*r["edges"], None]
    heads = [f"{lo:g}-{hi:g}" if hi is not None else f"> {lo:g}"
             for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    keep = [i for i, n in enumerate(r["agents"]) if n]
    rows = ["| Social Attention, fold eth | " + " | ".join(heads[i] for i in keep) + " |",
            "|---|" + "---:|" * len(keep),
            "| agents | " + " | ".join(str(r["agents"][i]) for i in keep) + " |"]
    for name, ade in r["ade"].items():
        rows.append(f"| {SPEED_BIN_NAMES.get(name, name)} | "
                    + " | ".join(f"{ade[i]:.3f}" for i in keep) + " |")
    return ["### Fast walkers", "",
            "ETH's test split has 44 % of its walkers above 0.6 m per step (its file is "
            "resampled), the training splits about 2 %; this is where the relaxed base is meant "
            "to help. Fold eth's val ADE by the last observed speed, metres per step "
            "(`python scripts/speed_bins_val.py --fold eth CHECKPOINT...`; val has no walker "
            "above 0.8):", "", *rows, ""]


def modes_section(res: Path, checkpoints: Sequence[dict[str, Any]]) -> list[str]:
    """RESULTS.md's section on the multimodal head, from results/{modes,anchors,rollout}_*."""
    tables = {p: t for p in ("sgan", "paper") if (t := modes_results(p, res))}
    if not tables:
        return []
    out = ["## The multimodal head (served by default)", "",
           "Social Attention, Social LSTM and LSTM with the modes head, all trained with the one "
           "recipe chosen on val (the search: [results/modes_search.md](results/modes_search.md)): "
           "inputs in each pedestrian's own frame, 20 anchors per speed bin fitted to the fold's "
           "train split, winner-takes-all with the winner taken as the mode whose anchor is "
           "nearest the true future, the relaxed base (below), an exponential moving average of "
           "the weights (0.995), E = 40 epochs (Social Attention 50) at stride 2, batch 32, lr "
           "2e-3, the best val epoch kept (`scripts/train_modes.sh \"social-attention:eth ...\"`, "
           "which runs `sattn train --arch A --fold F --head modes --agent-frame --epochs E "
           "--stride 2 --batch 32 --lr "
           "2e-3 --ema 0.995 --model-config {\\\"assign\\\":\\\"anchor\\\",\\\"base\\\":"
           "\\\"relax\\\"}`, Social Attention with its served neighbourhood, 8 nearest "
           "within 6 m). The relaxed base is the future the anchors and the deterministic output "
           "refine: a walker faster than a speed v* slows toward it, speed v* + (v - v*) "
           "exp(-k / tau) at future step k, along its last displacement (slower walkers keep "
           "constant velocity); v* and tau are fitted to the fold's train futures (least mean "
           "displacement; v* from 0.25 m per step up) and stored in the checkpoint. The "
           "shipped checkpoints are copied from runs/long40/ (`OUT=runs/long40 "
           "scripts/train_modes.sh ...`; Social Attention's runs continued there from the 25 "
           "epochs of runs/scratch/, to 40 and then to 50, because its best val epoch was the "
           "last one on every checkpoint each time: "
           "[results/nested_val.md](results/nested_val.md); all six continued 20 epochs more "
           "once their resume files were gone, and those whose val was better on both "
           "protocols, fold eth's, replaced the 50-epoch ones: the same page, \"Twenty more "
           "epochs\"), their served Gaussian calibrated "
           "on val (`python scripts/fit_ellipse_scale.py`, below), and scored by `sattn "
           "evaluate --fold FOLD --arch social-attention social-lstm lstm --protocol {sgan,paper} "
           "--samples 20` (`scripts/ship_modes.sh FOLD...` does all three). Anchors alone is "
           "the same head with no network: constant velocity plus each fold's 20 anchors, all "
           "equally likely (`python scripts/anchors_model.py`, then "
           "`scripts/evaluate_anchors.sh`); the relaxed base with its anchors and no network is "
           "the whole prior of the shipped head (`BASE=relax "
           "scripts/evaluate_anchors.sh`); Social Attention with the paper's rollout head is "
           "the checkpoint of the sections below, rerun with the same command (`--head rollout`, "
           "`scripts/evaluate_rollout.sh`). All in fp32.", "",
           "Most-likely: the future each checkpoint chose on val (below). Best-of-20: the 20 "
           "modes (the rollout head: 20 draws along its rollout); FDE (field) takes the least ADE "
           "and the least FDE over the 20 separately, as the published numbers do; FDE (ours) "
           "is the FDE of the least-ADE future. NLL: nats per step of the whole true future "
           "under the mixture (the rollout head: its per-step Gaussians).", ""]
    for proto, t in tables.items():
        out += [f"### Protocol {proto}", "", modes_table(t), ""]
        if proto == "sgan":
            out += ["Social Attention per fold:", "", modes_fold_table(t), "",
                    *modes_verdicts(t), ""]
    t = tables.get("sgan") or next(iter(tables.values()))
    out += ["### Calibration", "",
            "The share of true positions inside each step's 1-sigma and 2-sigma ellipses "
            "(fold mean, protocol " + ("sgan" if "sgan" in tables else "paper") + "). The "
            "modes head's ellipse is the Gaussian a caller gets with the most-likely future: "
            "the whole mixture's second moment about that future (its modes' own Gaussians "
            "and their spread), each step's sigmas times the checkpoint's ellipse_scale, "
            "fitted on the fold's val split so that the larger of the 1- and 2-sigma misses "
            "is least (`python scripts/fit_ellipse_scale.py`; anchors alone are not "
            "calibrated); the rollout head's is its per-step Gaussian. The rows \"its modes\" "
            "ask the same of the modes with their probabilities: the share of true positions "
            "inside the mixture's smallest region holding 39.3 % (86.5 %) of its mass, placed "
            "by 200 draws per pedestrian and step (`mix1_*`, `mix2_*` of `sattn evaluate`; "
            "metrics.mixture_levels); the modes are not rescaled.", "",
            calibration_table(t), "", calibration_note(t), ""]
    out += head_choice(res)
    out += speed_bins_section(res)
    out += base_cost_section(res)
    ml = most_likely_table(checkpoints)
    if ml.count("\n") > 1:
        out += ["### Which most-likely future", "",
                "Each checkpoint's val ADE at its chosen epoch for the three candidates: the "
                "head's deterministic output (trained on ADE + FDE), the most probable mode, "
                "and the mixture's mean; the least is stored in the checkpoint and served.", "",
                ml, ""]
    return out


def served_section(served: dict[str, Any]) -> list[str]:
    """all.pt, the served model, on the five test splits against constant velocity."""
    rows = ["| test split | served ADE | served FDE | CV ADE | CV FDE | best-of-20 ADE / FDE "
            "(field) | below CV in ADE |", "|---|---:|---:|---:|---:|---:|---|"]
    below = 0
    folds = [f for f in ROWS if f in served["folds"]]
    for f in [*folds, "mean"]:
        r = served["mean"] if f == "mean" else served["folds"][f]
        m, cv = r[SA], r["cv"]
        ok = m["ade"] < cv["ade"]
        below += ok and f != "mean"
        rows.append(f"| {NAMES.get(f, f)} | {m['ade']:.3f} | {m['fde']:.3f} | {cv['ade']:.3f} "
                    f"| {cv['fde']:.3f} | {m['min_ade_field']:.3f} / {m['min_fde_field']:.3f} "
                    f"| {'yes' if ok else 'no'} |")
    return ["### The served model on frames it never saw", "",
            "`sattn evaluate --fold all --model model/checkpoints/all.pt --protocol sgan --samples "
            "20 --json results/served_sgan.json`: all.pt is trained on every scene's train split "
            "and selected on every val split, so each test split is time it neither trained nor "
            "was selected on, though of scenes whose other parts it trained on (a new scene is "
            "what the leave-one-out checkpoints above are tested on).", "", *rows, "",
            f"It is below constant velocity in ADE on {below} of {len(folds)} test splits.", ""]


def results_md(res: Path = RES, checkpoints: Sequence[dict[str, Any]] = ()) -> str:
    """RESULTS.md's text from the JSON files in res and the checkpoints (checkpoint_rows)."""
    sgan, paper = load("sgan", res), load("paper", res)
    fp32 = load("sgan_fp32", res)
    out = ["# Results", "",
           "Written by `python scripts/write_results.py` from the output of the commands below, "
           "run on the committed checkpoints in `model/checkpoints/` (one per leave-one-out fold: "
           "trained on the other scenes' train splits, selected on their val splits, tested on "
           "the held-out scene, which each checkpoint has never seen). Metres; averages are "
           "means over the five folds. The served models have the multimodal head "
           "(`model/checkpoints/`); the paper's rollout head is kept for Table I and the "
           "ablations (`model/checkpoints/rollout/`, `--head rollout`).", ""]
    out += modes_section(res, checkpoints)
    served = load("served_sgan", res)
    if served:
        out += served_section(served)
    if sgan:
        out += ["## The rollout head, protocol sgan (the community standard)", "",
                "`sattn evaluate --fold all --head rollout --protocol sgan --samples 20 --bf16 "
                "--json results/sgan.json` (run here one fold at a time, as training finished, "
                "by `scripts/evaluate_fold.sh FOLD`, which writes results/sgan-FOLD.json with the "
                "same command per fold; this script merges them).", "",
                "Only pedestrians present in all 20 steps; windows with at least 2 of them; "
                "stride 1. Most-likely = the mean rollout; best-of-20 = per pedestrian the "
                "sample with the least ADE, and that sample's FDE.", "", fold_table(sgan), "",
                anchors_line(sgan), ""]
    if sgan:
        out += [verdict_line(sgan), ""]
    val_m, val_f = load("val_marginal", res), load("val_feedback", res)
    if val_m and val_f:
        vm, vf = val_m["mean"][SA], val_f["mean"][SA]
        val_folds = ", ".join(val_m["folds"])
        out += ["### How the 20 futures are drawn", "",
                "The model is trained on its own most-likely rollout, so the Gaussian it "
                "predicts at each step is the distribution of the position at that horizon. The "
                "shipped sampler (`--sampling marginal`) draws each future from those per-step "
                "Gaussians along the most-likely rollout, with one standard-normal draw per "
                "future shared by its steps. The paper's sampler (`--sampling feedback`) feeds "
                "each draw back as the next input, which adds the noise again at every step. "
                f"Chosen on the val split of fold {val_folds} (`sattn evaluate --fold {val_folds} "
                "--split val --samples 20 --bf16 --sampling marginal|feedback`): best-of-20 "
                f"{vm['min_ade']:.3f}/{vm['min_fde']:.3f} (marginal) against "
                f"{vf['min_ade']:.3f}/{vf['min_fde']:.3f} (feedback). " + sampler_line(vm, vf),
                ""]
    if paper:
        out += ["## The rollout head, protocol paper", "",
                "`sattn evaluate --fold all --head rollout --protocol paper --samples 20 --bf16 "
                "--json results/paper.json` (per fold, as above), stride 1.", "",
                "Every pedestrian observed in the window is an input; those seen at the "
                "present (the last observed step) and at least once in the 12 future steps are "
                "scored (over the future steps they are present), including those observed "
                "fewer than 8 steps. Constant "
                "velocity lets a pedestrian seen once stand still. Pedestrians first seen after "
                "the present cannot be observed, so they are not inputs.", "", fold_table(paper),
                "", verdict_line(paper), ""]
    tables = baseline_tables(sgan, paper, res)
    if tables:
        out += ["## Table I, our way: LSTM, Social LSTM and Social Attention (rollout head)", "",
                "`sattn evaluate --fold all --arch lstm social-lstm social-attention --head "
                "rollout --protocol {sgan,paper} --samples 20 --bf16` (run here per fold and "
                "architecture as "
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
                "What can be compared is the ranking. " + paper_ranking() + " "
                + harness_line(tables), ""]
    v_sgan, v_paper = load("variant_sgan", res), load("variant_paper", res)
    if v_sgan or v_paper:
        vfolds = [NAMES[f] for f in ROWS if any(r and f in r["folds"] for r in (v_sgan, v_paper))]
        out += ["## Ablation: the paper's variant of Social Attention", "",
                "`sattn evaluate --fold FOLD --model model/checkpoints/rollout/FOLD-paper.pt "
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
    att = res / "attention.json"
    if att.is_file():
        a = json.loads(att.read_text())
        folds = {f: a["folds"][f] for f in ROWS if f in a["folds"]}
        out += ["## What the attention learned", "",
                f"`sattn attention-stats --fold all --head {a['head']} --bf16 --json "
                "results/attention.json --plot docs/figures/attention_stats.png`: every test "
                f"window of each fold (protocol {a['protocol']}, stride {a['stride']}) is "
                "observed for 8 steps by the fold's own leave-one-out Social Attention "
                f"({a['head']} head), and each pedestrian's weights over the neighbours present "
                "at that step are read as relative weights r = w x m (m "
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
        gal = res / "gallery.json"
        if gal.is_file():
            out += gallery_section(json.loads(gal.read_text()))
    if fp32 and sgan:
        out += ["## bf16", "", bf16_line(sgan, fp32), ""]
    if checkpoints:
        out += ["## Training", "",
                "`scripts/train_folds.sh FOLD...` (flags in the table; `--resume` continues a "
                "run; the baselines: `ARCH=lstm|social-lstm scripts/train_folds.sh FOLD...`; the "
                "paper's variant: the same with `RUN_SUFFIX=-paper` and `--paper` added to "
                "`TRAIN_FLAGS`). An epoch here is one pass over all training windows at the given "
                "stride (stride 2: every other start step), so 12 epochs at stride 2 see about as "
                "many windows as 6 passes over the stride-1 windows, or a little more than the "
                "authors' 100 epochs of randomly spaced sequences; hotel and zara2 got 6 epochs "
                "(half of that) to fit a session's CPU time, and the baselines and the paper's "
                "variant got the same epochs as Social Attention on each fold. The loss is the "
                "Gaussian NLL of the 12 predicted positions, which are produced by the model's "
                "own rollout (the mean is fed back, as at test time), plus the displacement "
                "error of the mean; the checkpoint is the epoch with the least val ADE, of an "
                "exponential moving average of the weights. Trained on 2 CPU cores, two folds at "
                "a time with one thread each (wall times include that sharing and the "
                "evaluations that ran beside them). all.pt is trained on every scene's train "
                "split and selected on all val splits: it is the model the service will serve, "
                "and it has no test numbers, since every test scene's train part is in its "
                "training data. That describes the rollout head's checkpoints (`rollout/`). The "
                "modes head's (the others) follow the recipe of the multimodal section: 8 "
                "epochs on every fold, the checkpoint the epoch with the least val ADE of the "
                "most-likely future served, trained three or four runs at a time on the 2 cores "
                "with one thread each.", "", training_table(checkpoints), ""]
        times = training_times(checkpoints)
        if times:
            out += [times, ""]
    if (ROOT / "docs" / "figures" / "training.png").is_file():
        out += ["Val ADE per epoch (`python scripts/plot_training.py`):", "",
                "![val ADE per epoch](docs/figures/training.png)", ""]
    bench = load("bench", res)
    val = load("neighbourhood_val", res)
    if val or (bench and bench.get("crowd")):
        out += crowd_section(bench, val, res)
    if bench and bench.get("rows"):
        out += speed_section(bench)
    load_run = load("load", res)
    if load_run:
        out += load_section(load_run)
        before = load("load_rollout", res)
        if before:
            out += load_before(load_run, before)
    return "\n".join(out).rstrip("\n") + "\n"


def baseline_tables(sgan: dict[str, Any] | None, paper: dict[str, Any] | None,
                    res: Path = RES) -> dict[str, dict[str, Any]]:
    """Per protocol, Social Attention's results merged with the baselines' (where both ran)."""
    return {k: t for k, t in (("sgan", with_baselines(sgan, load("sgan_baselines", res))),
                              ("paper", with_baselines(paper, load("paper_baselines", res))))
            if t is not None}


def readme_blocks(res: Path = RES, checkpoints: Sequence[dict[str, Any]] = ()) -> dict[str, str]:
    """The README's generated sentences, by block name (those with inputs only)."""
    out = {}
    sgan, modes = load("sgan", res), modes_results("sgan", res)
    if modes:
        out["evaluate"] = modes_readme(modes)
    elif sgan:
        out["evaluate"] = evaluate_readme(sgan, baseline_tables(sgan, None, res).get("sgan"))
    times = training_times(checkpoints)
    if times:
        out["training"] = times
    bench, load_run = load("bench", res), load("load", res)
    if bench:
        out["bench"] = bench_readme(bench)
    if load_run:
        out["load"] = load_readme(load_run)
    return {k: v for k, v in out.items() if v}


def main() -> None:
    checkpoints = checkpoint_rows()
    (ROOT / "RESULTS.md").write_text(results_md(RES, checkpoints))
    print("wrote RESULTS.md")
    readme = ROOT / "README.md"
    text = readme.read_text()
    new = update_readme(text, readme_blocks(RES, checkpoints))
    if new != text:
        readme.write_text(new)
        print("rewrote README.md's result blocks")


if __name__ == "__main__":
    main()

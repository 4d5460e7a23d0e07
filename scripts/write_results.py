"""Write RESULTS.md and its pages, results/*.md, from the measurements' JSON and the checkpoints.

    python scripts/write_results.py

Each page is a template, results/templates/NAME.md, whose $fields this script computes from
results/*.json (what `make evaluate` and `make bench` write), research/*/*.json (the searches
and probes: research/README.md) and model/checkpoints/*.pt. Result NAME is NAME.json in results/
or a research/ folder, or the merge of its per-fold parts NAME-FOLD.json. Every verdict is
computed from the numbers beside it.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from string import Template
from typing import Any

from sattn.model.bench import TARGET_AGENTS, TARGETS, crowd_targets, format_crowd_table
from sattn.model.bench import format_table as bench_table
from sattn.model.checkpoint import CHECKPOINT_DIR, load_checkpoint
from sattn.model.data import FOLDS
from sattn.model.evaluate import fold_mean

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "research" / "attention"))
from attention_stats import format_summaries  # noqa: E402  (the attention table's layout)

RES = ROOT / "results"
TEMPLATES = RES / "templates"  # a page's text, whose $fields this script fills
PAGES = ("RESULTS.md", "results/accuracy.md", "results/reproduction.md", "results/training.md",
         "results/speed.md", "results/serving.md")  # each from TEMPLATES/<its file name>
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
# Published fold means on the sgan protocol, quoted, not rerun: (name, most-likely ADE/FDE,
# best-of-20 ADE/FDE in the field's convention), None where the paper gives none
PUBLISHED = (("constant velocity", (0.52, 1.14), None),
             ("Social-GAN's LSTM", (0.70, 1.52), None),
             ("Social-GAN's S-LSTM", (0.72, 1.54), None),
             ("Social-GAN", None, (0.58, 1.18)),
             ("Social-STGCNN", None, (0.44, 0.75)),
             ("Trajectron++ (leak fixed)", (0.52, 1.11), (0.32, 0.55)),
             ("SingularTrajectory", (0.47, 0.90), (0.21, 0.32)),
             ("EigenTrajectory", None, (0.21, 0.34)),
             ("Social Attention as re-evaluated by others", (1.41, 2.35), None))
BF16_BAR_M = 0.01  # the most the bf16 fold-mean ADE may differ from fp32's
# The multimodal head: what it must show (protocol sgan, fold mean, metres) and the aim
MODES_BAR = {"ade": 0.50, "fde": 1.08, "min_ade_field": 0.23, "min_fde_field": 0.40}
MODES_AIM = {"ade": 0.47, "fde": 0.90, "min_ade_field": 0.21, "min_fde_field": 0.32}
MODES_BELOW_CV_FOLDS = 3
CV_TIE_M = 1e-4  # closer to constant velocity's ADE than this is a tie (float noise)
ANCHORS_KEY, ROLLOUT_KEY = "anchors", "social-attention (rollout)"
PRIOR_KEY = "relaxed prior"  # the relaxed base and its anchors, no network
MODE_ROWS = (("cv", "constant velocity"), (ANCHORS_KEY, "anchors alone (no network)"),
             (PRIOR_KEY, "relaxed base + its anchors (no network)"),
             (LSTM, "LSTM"), (SLSTM, "Social LSTM"), (SA, "Social Attention"),
             (ROLLOUT_KEY, "Social Attention, rollout head"))
CAL_STEPS = ("1.2s", "2.4s", "4.8s")
SPEED_BIN_NAMES = {"runs/final/eth.pt": "previous recipe (final, constant-velocity base)",
                   "runs/relaxed/social-attention/eth.pt": "relaxed, 3 epochs from final",
                   "runs/scratch/social-attention/eth.pt": "relaxed, 25 epochs (shipped before)",
                   "runs/long40/social-attention/eth.pt": "relaxed, 50 epochs (shipped before)",
                   "runs/anchors-relaxed/eth.pt": "relaxed base + anchors, no network",
                   "model/checkpoints/eth.pt (50 + 13 epochs)": "shipped (50 epochs, then 13 of "
                   "20 more)"}


# --- reading ---------------------------------------------------------------------------------

def load(name: str, root: Path = ROOT) -> dict[str, Any]:
    """Result NAME: NAME.json in results/ or a research/ folder, or the merge of its per-fold
    parts NAME-FOLD.json (the same command, fold by fold)."""
    for folder in (root / "results", *sorted((root / "research").glob("*/"))):
        if (path := folder / f"{name}.json").is_file():
            return dict(json.loads(path.read_text()))
        parts = [json.loads(q.read_text()) for q in sorted(folder.glob(f"{name}-*.json"))]
        if parts:
            folds = {k: v for part in parts for k, v in part["folds"].items()}
            folds = {f: folds[f] for f in FOLDS if f in folds}
            return {**parts[0], "folds": folds, "mean": fold_mean(folds)}
    raise FileNotFoundError(f"no result {name} under {root}/results or {root}/research/*")


def checkpoint_rows(root: Path = CHECKPOINT_DIR) -> list[dict[str, Any]]:
    """Each shipped checkpoint's name (relative to root), config, fold, val, log and train_args."""
    paths = sorted(root.rglob("*.pt"), key=lambda p: (len(p.relative_to(root).parts), str(p)))
    out = []
    for p in paths:
        b = load_checkpoint(p)
        out.append({"name": str(p.relative_to(root)),
                    **{k: b.get(k) for k in ("config", "fold", "val", "log", "train_args")}})
    return out


# --- small words -----------------------------------------------------------------------------

def met(ok: bool) -> str:
    return "met" if ok else "not met"


def and_list(items: Iterable[str], sep: str = ", ") -> str:
    """a, b and c."""
    items = list(items)
    if not items:
        return ""
    last = " and " if sep == ", " else f"{sep}and "
    return items[0] if len(items) == 1 else sep.join(items[:-1]) + last + items[-1]


def f3(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def md(head: Sequence[str], rows: Iterable[Sequence[Any]], align: str) -> str:
    """A markdown table; align has one letter per column, l(eft) or r(ight)."""
    rule = "|" + "".join("---|" if a == "l" else "---:|" for a in align)
    return "\n".join(["| " + " | ".join(head) + " |", rule,
                      *("| " + " | ".join(str(c) for c in r) + " |" for r in rows)])


def folds_of(r: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(name, entry) per fold in the paper's order, then the mean."""
    return [*((NAMES[f], r["folds"][f]) for f in ROWS if f in r["folds"]),
            ("**mean of folds**", r["mean"])]


# --- the rollout head and Table I --------------------------------------------------------------

def fold_table(r: dict[str, Any]) -> str:
    k = r["samples"]
    return md(["fold", "ADE", "FDE", "CV ADE", "CV FDE", f"best-of-{k} ADE", f"best-of-{k} FDE",
               "scored"],
              [[name, f3(x[SA]["ade"]), f3(x[SA]["fde"]), f3(x["cv"]["ade"]), f3(x["cv"]["fde"]),
                f3(x[SA].get("min_ade")), f3(x[SA].get("min_fde")), x[SA].get("n_peds", "")]
               for name, x in folds_of(r)], "l" + "r" * 7)


def verdict_line(r: dict[str, Any]) -> str:
    m, cv = r["mean"][SA], r["mean"]["cv"]
    both = m["ade"] < cv["ade"] and m["fde"] < cv["fde"]
    better = [NAMES[f] for f, x in r["folds"].items() if x[SA]["ade"] < x["cv"]["ade"]]
    return (f"Most-likely fold mean {m['ade']:.3f}/{m['fde']:.3f} against constant velocity "
            f"{cv['ade']:.3f}/{cv['fde']:.3f}: {'below' if both else 'not below'} constant "
            f"velocity on both. The model has the lower ADE on {len(better)} of "
            f"{len(r['folds'])} folds ({', '.join(better) or 'none'}).")


def published(kind: int) -> list[tuple[str, float, float]]:
    """The published (name, ADE, FDE): kind 1 most-likely, 2 best-of-20."""
    return [(name, *pair) for name, *pairs in PUBLISHED if (pair := pairs[kind - 1]) is not None]


def standing(a: float, f: float, kind: int) -> str:
    """Where ADE/FDE a/f stands against the published numbers of a kind: below / above each on
    both ADE and FDE, or mixed."""
    anchors = published(kind)
    below = [n for n, pa, pf in anchors if a < pa and f < pf]
    above = [n for n, pa, pf in anchors if a > pa and f > pf]
    mixed = [n for n, _, _ in anchors if n not in below and n not in above]
    return and_list(([f"below {and_list(below)} on both ADE and FDE"] if below else [])
                    + ([f"above {and_list(above)} on both"] if above else [])
                    + ([f"lower on one of the two and not the other against {and_list(mixed)}"]
                       if mixed else []), "; ")


def anchors_line(sgan: dict[str, Any]) -> str:
    """The published fold means, and where ours stand against each."""
    quote = "; ".join(prefix + ", ".join(f"{n} {a:.2f}/{f:.2f}" for n, a, f in published(kind))
                      for kind, prefix in ((1, ""), (2, "best-of-20: ")))
    m = sgan["mean"][SA]
    return (f"For reference, published fold means on this protocol (ADE/FDE, not rerun here): "
            f"{quote}. Our most-likely fold mean, {m['ade']:.3f}/{m['fde']:.3f}, is "
            f"{standing(m['ade'], m['fde'], 1)}. Our best-of-20 fold mean, "
            f"{m['min_ade']:.3f}/{m['min_fde']:.3f}, is {standing(m['min_ade'], m['min_fde'], 2)}.")


def with_baselines(sa: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """Social Attention's results and the baselines' (same protocol and command) in one."""
    folds = {f: {**base["folds"][f], **sa["folds"][f]} for f in ROWS
             if f in sa["folds"] and f in base["folds"]}
    return {**sa, "folds": folds, "mean": fold_mean(folds)}


def table_one(r: dict[str, Any], best: bool) -> str:
    """The paper's Table I in its form: rows ADE and FDE per set, a column per model."""
    keys = ("min_ade", "min_fde") if best else ("ade", "fde")
    cols = [LSTM, SLSTM, SA] + ([] if best else ["cv"])
    head = [ARCH_NAMES.get(c, "constant velocity") for c in cols]
    paper = [] if best else [f"paper: {ARCH_NAMES[c]}" for c in (LSTM, SLSTM, SA)]
    rows = []
    for key in keys:
        for i, f in enumerate([*ROWS, "mean"]):
            x = r["mean"] if f == "mean" else r["folds"][f]
            vals = [x[c][key] for c in cols]
            cells = [f"**{v:.3f}**" if v == min(vals) else f3(v) for v in vals]
            cells += [] if best else [f"{PAPER[c][key][i]:.2f}" for c in (LSTM, SLSTM, SA)]
            metric = ("best-of-20 " if best else "") + key.replace("min_", "").upper()
            rows.append([metric, "**average**" if f == "mean" else NAMES[f], *cells])
    return md(["metric", "set", *head, *paper], rows, "ll" + "r" * (len(head) + len(paper)))


def paper_margin() -> str:
    """The set where the paper's Social Attention is furthest ahead of its Social LSTM (ADE)."""
    return max(ROWS, key=lambda f: PAPER[SLSTM]["ade"][ROWS.index(f)]
               - PAPER[SA]["ade"][ROWS.index(f)])


def paper_ranking() -> str:
    """What the paper's Table I says of the ranking, counted from its numbers."""
    def ahead(a: str, b: str) -> int:
        return sum(all(PAPER[a][k][i] < PAPER[b][k][i] for k in ("ade", "fde"))
                   for i in range(len(ROWS)))

    n = len(ROWS)
    return (f"The paper's Table I has Social Attention ahead of Social LSTM on both ADE and FDE "
            f"on {ahead(SA, SLSTM)} of {n} sets, by the most ADE on {NAMES[paper_margin()]}, "
            f"and ahead of the independent LSTM on {ahead(SA, LSTM)} of {n}; Social LSTM is "
            f"ahead of the independent LSTM on {ahead(SLSTM, LSTM)} of {n}.")


def harness_line(tables: dict[str, dict[str, Any]]) -> str:
    """How far apart the three models' fold means are, and from constant velocity."""
    parts = []
    for proto, r in tables.items():
        ades = [r["mean"][c]["ade"] for c in (LSTM, SLSTM, SA)]
        cv = max(abs(a - r["mean"]["cv"]["ade"]) for a in ades)
        parts.append(f"{max(ades) - min(ades):.4f} m of each other and {cv:.4f} m of constant "
                     f"velocity's (protocol {proto})")
    return ("On this harness, where all three models share a head that starts from constant "
            "velocity and is trained on its own rollout, their fold-mean most-likely ADEs lie "
            "within " + "; within ".join(parts) + ".")


def reproduction(tables: dict[str, dict[str, Any]]) -> str:
    """What reproduced of the paper's claims, from the numbers in the tables."""
    out = []
    big, i = paper_margin(), ROWS.index(paper_margin())
    for proto, r in tables.items():
        fx, m = r["folds"], r["mean"]
        sa_vs_sl, sa_vs_l = ([NAMES[f] for f in fx
                              if all(fx[f][SA][k] < fx[f][other][k] for k in ("ade", "fde"))]
                             for other in (SLSTM, LSTM))
        spread = max(max(x[c]["ade"] for c in (LSTM, SLSTM, SA))
                     - min(x[c]["ade"] for c in (LSTM, SLSTM, SA)) for x in fx.values())
        gaps = [f"{m[c]['ade'] - m['cv']['ade']:+.4f}" for c in (LSTM, SLSTM, SA)]
        h = fx[big]
        out.append(
            f"Protocol {proto}: Social Attention beats Social LSTM on both ADE and FDE on "
            f"{len(sa_vs_sl)} of {len(fx)} sets ({', '.join(sa_vs_sl) or 'none'}) and the "
            f"independent LSTM on {len(sa_vs_l)} ({', '.join(sa_vs_l) or 'none'}). Fold-mean "
            f"most-likely ADE: LSTM {m[LSTM]['ade']:.3f}, Social LSTM {m[SLSTM]['ade']:.3f}, "
            f"Social Attention {m[SA]['ade']:.3f}, constant velocity {m['cv']['ade']:.3f} "
            f"(differences to constant velocity {', '.join(gaps)} m). The largest ADE "
            f"difference between two of the three models on any one set is {spread:.3f} m. On "
            f"{NAMES[big]}, where the paper finds its largest margin ({PAPER[SA]['ade'][i]:.2f} "
            f"against Social LSTM's {PAPER[SLSTM]['ade'][i]:.2f}), the ADEs are "
            f"{h[SA]['ade']:.3f} (Social Attention), {h[SLSTM]['ade']:.3f} (Social LSTM), "
            f"{h[LSTM]['ade']:.3f} (LSTM) and {h['cv']['ade']:.3f} (constant velocity).")
    return "\n\n".join(out)


def variant_table(ours: dict[str, Any], paper: dict[str, Any]) -> str:
    rows = []
    for fold in (f for f in ROWS if any(f in r["folds"] for r in paper.values())):
        for proto in ("sgan", "paper"):
            for name, r in (("ours", ours[proto]), ("paper's variant", paper[proto])):
                if fold in r["folds"]:
                    m = r["folds"][fold][SA]
                    rows.append([NAMES[fold], proto, name, f3(m["ade"]), f3(m["fde"]),
                                 f3(m.get("min_ade")), f3(m.get("min_fde"))])
    return md(["fold", "protocol", "model", "ADE", "FDE", "best-of-20 ADE", "best-of-20 FDE"],
              rows, "lllrrrr")


def variant_summary(ours: dict[str, Any], paper: dict[str, Any]) -> str:
    """Where the paper's variant is better than ours, metric by metric."""
    cells, better = 0, []
    for proto in ("sgan", "paper"):
        for fold, v in paper[proto]["folds"].items():
            for k in ("ade", "fde", "min_ade", "min_fde"):
                cells += 1
                if v[SA][k] < ours[proto]["folds"][fold][SA][k]:
                    name = ("best-of-20 " if k.startswith("min_") else "") + k[-3:].upper()
                    better.append(f"{name} on {NAMES[fold]}, protocol {proto}")
    return (f"Of the {cells} comparisons above, the paper's variant is better in "
            f"{len(better)}" + (f" ({'; '.join(better)})" if better else "") + ".")


def attention_fields(folds: dict[str, dict[str, Any]]) -> dict[str, str]:
    """The paper's claims about the attention, fold by fold (the claims' words are the page's)."""
    n = len(folds)

    def holds(test: Any, word: str = " folds") -> str:
        fs = [NAMES[f] for f, s in folds.items() if test(s)]
        return f"{len(fs)} of {n}{word} ({', '.join(fs) or 'none'})"

    def lower(a: str, b: str, share: str) -> Any:
        return lambda s: s[a]["mean"] < s[b]["mean"] and s[share]["fraction"] > 0.5

    def each(cell: Any) -> str:
        return ", ".join(f"{NAMES[f]} {cell(s)}" for f, s in folds.items())

    far = [s["far_approaching"]["mean"] for s in folds.values()]
    closing = [s["spearman_closing_within"] for s in folds.values()]
    flat = [NAMES[f] for f, s in folds.items()
            if all(0.8 <= r["mean"] <= 1.25 for r in s["by_distance"] if r["n"] >= 20)]
    return {
        "claim_closer": holds(lambda s: s["spearman_distance_within"] < -0.3),
        "claim_closer_each": each(lambda s: f"{s['spearman_distance_within']:+.2f}"),
        "claim_still": holds(lower("stationary", "moving", "stationary_below_moving")),
        "claim_still_each": each(lambda s: f"{s['stationary']['mean']:.2f} / "
                                           f"{s['moving']['mean']:.2f}"),
        "claim_near_still": holds(lower("near_stationary", "near_moving",
                                        "near_stationary_below_moving"), ""),
        "claim_toward": holds(lower("far_receding", "far_approaching",
                                    "far_receding_below_approaching")),
        "claim_far": f"{min(far):.2f} to {max(far):.2f}",
        "claim_closing": f"{min(closing):+.2f} and {max(closing):+.2f}",
        "claim_weaker": holds(lambda s: abs(s["spearman_closing_within"])
                              < abs(s["spearman_distance_within"]), ""),
        "claim_flat": ", ".join(flat) or "none"}


def gallery(cases: list[dict[str, Any]]) -> str:
    out = []
    for i, g in enumerate(cases):
        about = " ".join(g["about"].split(")", 1)[1].split()).rstrip(".")
        figure = f"../research/attention/{Path(g['figure']).name}"
        out += [f"**({'abcdef'[i]}) {g['case']}**: {about}. {NAMES[g['fold']]}, window "
                f"{g['window']}, pedestrian {g['agent']}, score {g['score']:.2f}.", "",
                f"![{g['case']}]({figure})", ""]
    return "\n".join(out).rstrip()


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


def reproduction_fields(root: Path) -> dict[str, str]:
    sgan, paper = load("sgan", root), load("paper", root)
    vm, vf = load("val_marginal", root)["mean"][SA], load("val_feedback", root)["mean"][SA]
    tables = {"sgan": with_baselines(sgan, load("sgan_baselines", root)),
              "paper": with_baselines(paper, load("paper_baselines", root))}
    ours = {"sgan": sgan, "paper": paper}
    variant = {p: load(f"variant_{p}", root) for p in ("sgan", "paper")}
    att = load("attention", root)
    folds = {f: att["folds"][f] for f in ROWS if f in att["folds"]}
    return {
        "rollout_sgan": fold_table(sgan), "rollout_sgan_anchors": anchors_line(sgan),
        "rollout_sgan_verdict": verdict_line(sgan),
        "sampler_folds": ", ".join(load("val_marginal", root)["folds"]),
        "sampler_marginal": f"{vm['min_ade']:.3f}/{vm['min_fde']:.3f}",
        "sampler_feedback": f"{vf['min_ade']:.3f}/{vf['min_fde']:.3f}",
        "sampler_verdict": sampler_line(vm, vf),
        "rollout_paper": fold_table(paper), "rollout_paper_verdict": verdict_line(paper),
        **{f"table1_{p}{'_best' if best else ''}": table_one(t, best)
           for p, t in tables.items() for best in (False, True)},
        "reproduced": reproduction(tables), "paper_ranking": paper_ranking(),
        "harness": harness_line(tables),
        "variant_folds": ", ".join(NAMES[f] for f in ROWS
                                   if any(f in r["folds"] for r in variant.values())),
        "variant_table": variant_table(ours, variant),
        "variant_summary": variant_summary(ours, variant),
        "attention_head": att["head"], "attention_protocol": att["protocol"],
        "attention_stride": str(att["stride"]), "attention_table": format_summaries(folds),
        **attention_fields(folds),
        "gallery": gallery(json.loads((root / "research/attention/gallery.json").read_text())),
        "bf16": bf16_line(sgan, load("sgan_fp32", root))}


# --- the multimodal head (accuracy) ------------------------------------------------------------

def modes_results(proto: str, root: Path = ROOT) -> dict[str, Any]:
    """One protocol's results of every model of the modes head's tables, per fold and in the
    mean: modes_PROTO (the three architectures), anchors_PROTO (scored as "anchors"),
    anchors_relaxed_PROTO (the relaxed prior) and rollout_PROTO (Social Attention's rollout
    head), over the folds all of them have."""
    modes = load(f"modes_{proto}", root)
    others = {key: load(f"{name}_{proto}", root) for name, key in (
        ("anchors", ANCHORS_KEY), ("rollout", ROLLOUT_KEY), ("anchors_relaxed", PRIOR_KEY))}
    folds = {}
    for f in (f for f in ROWS if f in modes["folds"]):
        folds[f] = dict(modes["folds"][f])
        for key, other in others.items():
            if f in other["folds"]:
                folds[f][key] = next(v for k, v in other["folds"][f].items() if k != "cv")
    common = [k for k in folds[next(iter(folds))] if all(k in r for r in folds.values())]
    folds = {f: {k: r[k] for k in common} for f, r in folds.items()}
    return {**modes, "folds": folds, "mean": fold_mean(folds)}


def below_cv_folds(r: dict[str, Any], who: str) -> list[str]:
    """The folds where who's most-likely ADE is below constant velocity's, by over CV_TIE_M."""
    return [NAMES[f] for f, x in r["folds"].items()
            if x[who]["ade"] < x["cv"]["ade"] - CV_TIE_M]


def modes_table(r: dict[str, Any]) -> str:
    """Fold means, a row per model."""
    m, n = r["mean"], len(r["folds"])
    return md(["model", "ADE", "FDE", "best-of-20 ADE", "FDE (field)", "FDE (ours)", "NLL",
               "ADE below CV"],
              [[name, f3(x["ade"]), f3(x["fde"]), f3(x.get("min_ade")),
                f3(x.get("min_fde_field")), f3(x.get("min_fde")),
                "-" if x.get("nll") is None else f"{x['nll']:.2f}",
                "" if key == "cv" else f"{len(below_cv_folds(r, key))} of {n}"]
               for key, name in MODE_ROWS if (x := m.get(key)) is not None], "l" + "r" * 7)


def modes_fold_table(r: dict[str, Any]) -> str:
    """Per fold: Social Attention with the modes head against constant velocity and anchors."""
    return md(["fold", "ADE", "FDE", "CV ADE", "CV FDE", "best-of-20 ADE", "FDE (field)",
               "anchors ADE", "anchors FDE (field)", "NLL", "scored"],
              [[name, f3((s := x[SA])["ade"]), f3(s["fde"]), f3(x["cv"]["ade"]),
                f3(x["cv"]["fde"]), f3(s.get("min_ade")), f3(s.get("min_fde_field")),
                f3(x[ANCHORS_KEY].get("min_ade")), f3(x[ANCHORS_KEY].get("min_fde_field")),
                f"{s['nll']:.2f}", s.get("n_peds", "")] for name, x in folds_of(r)],
              "l" + "r" * 10)


def calibration_table(r: dict[str, Any], keys: Sequence[str] | None = None) -> str:
    """Fold-mean shares of the true positions inside the 1- and 2-sigma ellipses, and inside the
    modes' own smallest regions of the same mass ("its modes"); keys: the models (default all)."""
    cols = [f"in{k}_{t}" for k in (1, 2) for t in CAL_STEPS]
    mix = [c.replace("in", "mix", 1) for c in cols]
    rows = [["calibrated", *(pct(c) for c in [1 - math.exp(-0.5)] * 3
                             + [1 - math.exp(-2.0)] * 3)]]
    pick = [(k, n) for k, n in MODE_ROWS if k != "cv" and (keys is None or k in keys)
            and k in r["mean"]]
    rows += [[name, *(pct(r["mean"][key][c]) for c in cols)] for key, name in pick
             if all(c in r["mean"][key] for c in cols)]
    rows += [[f"{name}, its modes", *(pct(r["mean"][key][c]) for c in mix)] for key, name in pick
             if key not in (ANCHORS_KEY, PRIOR_KEY) and all(c in r["mean"][key] for c in mix)]
    return md(["model", *(f"{k}-sigma {t[:-1]} s" for k in (1, 2) for t in CAL_STEPS)], rows,
              "l" + "r" * 6)


LEVELS, LEVEL_BAR = (0.5, 0.9, 0.95), 0.03  # the conformal regions reported, and the most a
# pooled share may miss its level by (issue 28)


def level_fields(r: dict[str, Any]) -> dict[str, str]:
    """The shares inside the conformal regions of each fold checkpoint on its own test scene
    (factors from the other four folds), per fold, fold mean and pooled (weighted by the scored
    pedestrians, each with all 12 future steps), against the 1- and 2-sigma ellipses."""
    keys = [f"level{p:g}_{t}" for p in LEVELS for t in CAL_STEPS]
    folds = {f: r["folds"][f][SA] for f in ROWS if f in r["folds"]}
    n = sum(x["n_peds"] for x in folds.values())
    pooled = {k: sum(x[k] * x["n_peds"] for x in folds.values()) / n
              for k in (*keys, *(f"in{j}_{t}" for j in (1, 2) for t in CAL_STEPS))}
    rows = [[NAMES[f], *(pct(x[k]) for k in keys), x["n_peds"]] for f, x in folds.items()]
    rows += [["**mean of folds**", *(pct(r["mean"][SA][k]) for k in keys), ""],
             ["**pooled**", *(pct(pooled[k]) for k in keys), n]]
    table = md(["test scene", *(f"p = {p:g} at {t[:-1]} s" for p in LEVELS for t in CAL_STEPS),
                "scored"], rows, "l" + "r" * (len(keys) + 1))
    cell = {k: f"{pct(pooled[k])} for p = {k[5:].split('_')[0]} at {k.split('_')[1][:-1]} s"
            for k in keys}
    held = [cell[k] for k in keys if abs(pooled[k] - float(k[5:].split("_")[0])) <= LEVEL_BAR]
    off = [cell[k] for k in keys if abs(pooled[k] - float(k[5:].split("_")[0])) > LEVEL_BAR]
    c1, c2 = 1 - math.exp(-0.5), 1 - math.exp(-2.0)
    sigma = "; ".join(f"the {j}-sigma ellipse "
                      f"{', '.join(pct(pooled[f'in{j}_{t}']) for t in CAL_STEPS)} "
                      f"({pct(c)} wanted)" for j, c in ((1, c1), (2, c2)))
    verdict = (f"Pooled over the five test scenes, a region is within {100 * LEVEL_BAR:.0f} "
               f"points of its level in {len(held)} of {len(keys)} cells"
               + (f" ({and_list(held)})" if held else "")
               + (f"; not {and_list(off)}" if off else "") + ". The same checkpoints' served "
               f"Gaussians hold, pooled, at 1.2, 2.4 and 4.8 s: {sigma}.")
    return {"levels": table, "levels_verdict": verdict}


def modes_verdicts(r: dict[str, Any]) -> list[str]:
    """Social Attention's modes head against the bar, the aim, constant velocity, anchors, its own
    prior and the rollout head."""
    s, a, pr, ro = (r["mean"].get(k) for k in (SA, ANCHORS_KEY, PRIOR_KEY, ROLLOUT_KEY))
    assert s is not None
    ml = s["ade"] <= MODES_BAR["ade"] and s["fde"] <= MODES_BAR["fde"]
    folds = below_cv_folds(r, SA)
    out = [f"- Most-likely {s['ade']:.3f}/{s['fde']:.3f} against the bar "
           f"{MODES_BAR['ade']:.2f}/{MODES_BAR['fde']:.2f}: {met(ml)}; below constant "
           f"velocity in ADE on {len(folds)} of {len(r['folds'])} folds "
           f"({', '.join(folds) or 'none'}; at least {MODES_BELOW_CV_FOLDS} wanted: "
           f"{met(len(folds) >= MODES_BELOW_CV_FOLDS)})."]
    b20 = (s["min_ade_field"] <= MODES_BAR["min_ade_field"]
           and s["min_fde_field"] <= MODES_BAR["min_fde_field"])
    line = (f"- Best-of-20 (field) {s['min_ade_field']:.3f}/{s['min_fde_field']:.3f} against "
            f"the bar {MODES_BAR['min_ade_field']:.2f}/{MODES_BAR['min_fde_field']:.2f}: "
            f"{met(b20)}")
    if a:
        diff = {n: s[k] - a[k] for k, n in (("min_ade_field", "ADE"),
                                             ("min_fde_field", "FDE (field)"),
                                             ("min_fde", "FDE (ours)"))}
        below = [n for n, d in diff.items() if d < 0]
        which = "all three" if len(below) == len(diff) else and_list(below) or "none"
        line += (f"; against anchors alone {a['min_ade_field']:.3f}/{a['min_fde_field']:.3f} "
                 f"(field) and {a['min_ade']:.3f}/{a['min_fde']:.3f} (ours): lower in {which} "
                 "of ADE, FDE (field) and FDE (ours) (differences "
                 + ", ".join(f"{n} {d:+.3f} m" for n, d in diff.items()) + ")")
    out.append(line + ".")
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
    if ro:
        out.append(f"- Against the rollout head (same architecture): most-likely ADE "
                   f"{s['ade']:.3f} vs {ro['ade']:.3f}, best-of-20 ADE {s['min_ade']:.3f} vs "
                   f"{ro['min_ade']:.3f}, NLL {s['nll']:.2f} vs {ro['nll']:.2f} nats per step.")
    return out


def calibration_note(r: dict[str, Any]) -> str:
    """Why the served Gaussian's 1-sigma share at 4.8 s is off calibration, when it is by more
    than 10 points, read from how the 1- and 2-sigma shares miss; and how the modes do."""
    s = r["mean"][SA]
    c1, c2 = 1 - math.exp(-0.5), 1 - math.exp(-2.0)
    one, two = s["in1_4.8s"], s["in2_4.8s"]
    shares = (f"The served 1-sigma share 4.8 s ahead is {pct(one)} (calibrated: {pct(c1)}), the "
              f"2-sigma share {pct(two)} ({pct(c2)})")
    modes = ""
    if "mix1_4.8s" in s:
        modes = (f" The modes with their probabilities hold {pct(s['mix1_4.8s'])} and "
                 f"{pct(s['mix2_4.8s'])} of the true positions 4.8 s ahead inside their "
                 f"smallest {pct(c1)} and {pct(c2)} regions.")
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


def head_choice(m: dict[str, Any], r: dict[str, Any]) -> dict[str, str]:
    """Which head is served, from the val splits: the table and its verdict."""
    table = md(["head", "val ADE", "val FDE", "best-of-20 ADE", "FDE (field)", "FDE (ours)",
                "NLL"],
               [[name, f3(x["ade"]), f3(x["fde"]), f3(x["min_ade"]), f3(x["min_fde_field"]),
                 f3(x["min_fde"]), f"{x['nll']:.2f}"]
                for name, x in (("modes (served)", m), ("rollout", r))], "l" + "r" * 6)
    metrics = (("ade", "most-likely ADE"), ("fde", "most-likely FDE"),
               ("min_ade", "best-of-20 ADE"), ("min_fde_field", "best-of-20 FDE"), ("nll", "NLL"))
    wins = [n for k, n in metrics if m[k] < r[k]]
    loses = [n for k, n in metrics if m[k] > r[k]]
    return {"head_table": table, "head_verdict": (
        f"The modes head is lower in {and_list(wins) if wins else 'nothing'}"
        + (f" and higher in {and_list(loses)}" if loses else "")
        + f" (most-likely ADE {m['ade'] - r['ade']:+.3f} m, best-of-20 ADE "
        f"{m['min_ade'] - r['min_ade']:+.3f} m, NLL {m['nll'] - r['nll']:+.2f} nats per step).")}


def speed_bins(r: dict[str, Any]) -> str:
    """Fold eth's val ADE by the walker's last speed (research/fast_walkers/)."""
    edges = [*r["edges"], None]
    heads = [f"{lo:g}-{hi:g}" if hi is not None else f"> {lo:g}"
             for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    keep = [i for i, n in enumerate(r["agents"]) if n]
    return md(["Social Attention, fold eth", *(heads[i] for i in keep)],
              [["agents", *(r["agents"][i] for i in keep)],
               *([SPEED_BIN_NAMES.get(name, name), *(f"{ade[i]:.3f}" for i in keep)]
                 for name, ade in r["ade"].items())], "l" + "r" * len(keep))


def most_likely_table(rows: Sequence[dict[str, Any]]) -> str:
    """Per shipped modes checkpoint: the val ADE of each most-likely candidate at the chosen
    epoch, and the one chosen (the least)."""
    out = []
    for b in rows:
        v, cfg = b.get("val") or {}, b.get("config") or {}
        if cfg.get("head") != "modes" or not b.get("log") or b["name"].startswith("rollout"):
            continue
        e = next((x for x in b["log"] if x.get("epoch") == v.get("epoch")), None)
        if e is not None:
            a = b.get("train_args") or {}
            out.append([b["name"], f"{a['init_epochs']} + {v['epoch']}" if a.get("init_epochs")
                        else v["epoch"], f3(e.get("val_ade_best")), f3(e.get("val_ade_top")),
                        f3(e.get("val_ade_mean")), cfg.get("most_likely")])
    return md(["checkpoint", "best epoch", "val ADE: deterministic", "top mode", "mixture mean",
               "chosen"], out, "lrrrrl")


def served(r: dict[str, Any]) -> dict[str, str]:
    """all.pt, the served model, on the five test splits against constant velocity."""
    folds = [f for f in ROWS if f in r["folds"]]
    rows = [[NAMES.get(f, f), f3((m := x[SA])["ade"]), f3(m["fde"]), f3(x["cv"]["ade"]),
             f3(x["cv"]["fde"]), f"{f3(m['min_ade_field'])} / {f3(m['min_fde_field'])}",
             "yes" if m["ade"] < x["cv"]["ade"] else "no"]
            for f in [*folds, "mean"] for x in [r["mean"] if f == "mean" else r["folds"][f]]]
    below = sum(r["folds"][f][SA]["ade"] < r["folds"][f]["cv"]["ade"] for f in folds)
    return {"served": md(["test split", "served ADE", "served FDE", "CV ADE", "CV FDE",
                          "best-of-20 ADE / FDE (field)", "below CV in ADE"], rows, "lrrrrrl"),
            "served_verdict": f"It is below constant velocity in ADE on {below} of {len(folds)} "
                              "test splits."}


def accuracy_fields(root: Path, checkpoints: Sequence[dict[str, Any]]) -> dict[str, str]:
    sgan, paper = modes_results("sgan", root), modes_results("paper", root)
    return {"modes_sgan": modes_table(sgan), "modes_folds": modes_fold_table(sgan),
            "modes_verdicts": "\n".join(modes_verdicts(sgan)), "modes_paper": modes_table(paper),
            "calibration": calibration_table(sgan), "calibration_note": calibration_note(sgan),
            **head_choice(load("head_val_modes", root)["mean"][SA],
                          load("head_val_rollout", root)["mean"][SA]),
            "speed_bins": speed_bins(load("speed_bins_val-eth", root)),
            "most_likely": most_likely_table(checkpoints),
            **served(load("served_sgan", root))}


# --- training ----------------------------------------------------------------------------------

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
    head = "modes" if any((b.get("config") or {}).get("head") == "modes" for b in rows) \
        else "rollout"
    for b in rows:
        a = b.get("train_args") or {}
        if ((b.get("config") or {}).get("head", "rollout") == head and b.get("fold") == fold
                and not a.get("paper") and b.get("log")):
            took[b["config"].get("arch", SA)] = (len(b["log"]), b["log"][-1]["wall_s"],
                                                 a.get("threads"), bool(a.get("init")))
    if SA not in took or len(took) < 2 or len({v[3] for v in took.values()}) > 1:
        return ""
    order = [c for c in (LSTM, SLSTM, SA) if c in took]
    epochs, threads = {took[c][0] for c in order}, {took[c][2] for c in order}
    each = and_list([f"{minutes(took[c][1])} ({ARCH_NAMES[c]}"
                     + ("" if len(epochs) == 1 else f", {took[c][0]} epochs") + ")"
                     for c in order])
    tuned = " of fine-tuning (from the weights of an earlier checkpoint, --init)" if all(
        took[c][3] for c in order) else ""
    lead = (f"{epochs.pop()} epochs{tuned} of fold {fold} took " if len(epochs) == 1
            else f"fold {fold} took ")
    t = next(iter(threads))
    thr = f", {t} torch thread{'' if t == 1 else 's'} each" if len(threads) == 1 and t else ""
    others = [c for c in order if c != SA]
    ratios = and_list([f"{took[SA][1] / took[c][1]:.0f}" for c in others])
    return (f"With the {head} head, {lead}{each} here{thr} (wall times from the checkpoints' "
            f"logs): Social Attention took {ratios} times as long as "
            f"{and_list([ARCH_NAMES[c] for c in others])}"
            + (" respectively." if len(others) > 1 else "."))


def training_table(rows: Sequence[dict[str, Any]]) -> str:
    out = []
    for b in rows:
        a, v, log, cfg = b.get("train_args") or {}, b.get("val") or {}, b.get("log") or [], \
            b["config"]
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
        out.append([b["name"], b.get("fold"), ARCH_NAMES[cfg.get("arch", SA)]
                    + (" (paper variant)" if a.get("paper") else ""),
                    f"{len(log)} of {a.get('epochs')}", a.get("stride"), flags, v.get("epoch"),
                    f"{f3(v.get('ade'))} ({f3(v.get('cv_ade'))})",
                    f"{f3(v.get('fde'))} ({f3(v.get('cv_fde'))})",
                    f"{(log[-1]['wall_s'] / 60 if log else 0):.0f} min"])
    return md(["checkpoint", "fold", "model", "epochs run", "stride", "flags", "best epoch",
               "val ADE (CV)", "val FDE (CV)", "wall"], out, "lllrrlrrrr")


# --- speed -------------------------------------------------------------------------------------

def bench_rows(bench: dict[str, Any]) -> dict[tuple[str, int, int], dict[str, Any]]:
    """The bench JSON's rows by (dtype, batch, agents)."""
    return {(r["dtype"], int(r["batch"]), int(r["agents"])): r for r in bench["rows"]}


def speed_targets(bench: dict[str, Any]) -> list[tuple[str, float, float, bool]]:
    """Each speed target of the rollout head that the bench measured: (what, measured, target,
    met)."""
    rows, n, t = bench_rows(bench), TARGET_AGENTS, TARGETS
    out = []
    for key, dtype, col, what in (("window_ms_fp32", "fp32", "window_ms", "window fp32"),
                                  ("window_ms_bf16", "bf16", "window_ms", "window bf16"),
                                  ("stream_ms_bf16", "bf16", "stream_ms", "stream bf16")):
        if (r := rows.get((dtype, 1, n))) is not None:
            out.append((what, float(r[col]), t[key], float(r[col]) <= t[key]))
    for dtype in ("fp32", "bf16"):
        got = [float(r["pct_of_matmul"]) for (d, _, a), r in rows.items() if d == dtype and a >= n]
        if got:
            out.append((f"matmul {dtype}", min(got), t["pct_of_matmul"],
                        min(got) >= t["pct_of_matmul"]))
    return out


def speed_summary(bench: dict[str, Any]) -> str:
    """The speed targets (sattn.model.bench.TARGETS) against the bench JSON, met or not each."""
    got = {what: (x, t, ok) for what, x, t, ok in speed_targets(bench)}
    n, rows = TARGET_AGENTS, bench_rows(bench)

    def ms(what: str) -> str:
        x, t, ok = got[what]
        return f"{x:.0f} ms in {what[-4:]} (target {t:g} ms: {met(ok)})"

    def share(what: str, first: bool) -> str:
        x, t, ok = got[what]
        return (f"{x:.0f} %{' of the same-run matmul' if first else ''} in {what[-4:]} "
                f"(target {t:g} %: {met(ok)})")

    pairs = [(rows[("fp32", b, a)], rows[("bf16", b, a)]) for (d, b, a) in rows
             if d == "fp32" and a >= n and ("bf16", b, a) in rows]
    mm = [r16["matmul_gflops"] / r32["matmul_gflops"] for r32, r16 in pairs]
    win = [r32["window_ms"] / r16["window_ms"] for r32, r16 in pairs]
    return (f"Against the speed targets (`sattn.model.bench.TARGETS`): a full 8+12 window at N = "
            f"{n} (batch 1) takes {ms('window fp32')} and {ms('window bf16')}; a streaming step "
            f"plus its 12-step rollout at N = {n} takes {ms('stream bf16')}; at N >= {n} the "
            f"achieved rate is at least {share('matmul fp32', True)} and "
            f"{share('matmul bf16', False)}. {sum(ok for _, _, ok in got.values())} of "
            f"{len(got)} targets met. At N >= {n}, bf16 makes the same-run matmul "
            f"{min(mm):.1f}x to {max(mm):.1f}x as fast as fp32, and the whole window "
            f"{min(win):.1f}x to {max(win):.1f}x"
            + (": the rest of the window's time, which the GFLOP/s column does not count, gains "
               "less from bf16." if max(win) < min(mm) else "."))


def modes_speed(bench: dict[str, Any]) -> str:
    """The modes head against the rollout head, batch 1, from the same run's rows."""
    each = [f"N = {r['agents']} {r['dtype']}: stream step {r['stream_ms']:.1f} -> "
            f"{r['stream_modes_ms']:.1f} ms ({r['stream_ms'] / r['stream_modes_ms']:.1f}x), "
            f"window {r['window_ms']:.1f} -> {r['window_modes_ms']:.1f} ms "
            f"({r['window_ms'] / r['window_modes_ms']:.1f}x)"
            for r in bench["rows"] if r["batch"] == 1 and "stream_modes_ms" in r]
    return ("The modes head in the same run (a step, or 8 observed steps, plus one pass of the "
            "head, instead of the 12-step rollout), batch 1, rollout head -> modes head: "
            + "; ".join(each) + ".") if each else ""


def crowd_line(got: Sequence[tuple[str, float, float, bool]]) -> str:
    return and_list([f"{what} {x:.1f} ms (at most {t:g}: {met(ok)})" for what, x, t, ok in got],
                    "; ")


def bf16_pairs(bench: dict[str, Any]) -> list[tuple[int, float]]:
    """(N, fp32 over bf16 window time) of the neighbourhood rows."""
    return [(a["agents"], a["window_ms"] / b["window_ms"]) for a in bench["crowd"]
            for b in bench["crowd"] if a["agents"] == b["agents"] and a["graph"] == b["graph"]
            and a["dtype"] == "fp32" and b["dtype"] == "bf16" and not a["dense"]]


def neighbourhood_table(val: dict[str, Any]) -> str:
    """The val search of k and R as its table, by the search's own code."""
    import importlib.util

    path = ROOT / "research" / "neighbourhood" / "neighbourhood_val.py"
    spec = importlib.util.spec_from_file_location("neighbourhood_val", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return str(mod.table(val["rows"], sorted({r["fold"] for r in val["rows"]}, key=FOLDS.index)))


def speed_fields(root: Path) -> dict[str, str]:
    bench, base = load("bench", root), load("base_bench", root)
    before, after = load("load_base_before", root), load("load_base_after", root)
    got = crowd_targets(bench)
    profile = (root / "results" / "bf16_profile.md").read_text().strip().splitlines()[-1]
    return {
        "neighbourhood_table": neighbourhood_table(load("neighbourhood_val", root)),
        "neighbours": str(bench["neighbours"]), "radius": f"{bench['radius_m']:g}",
        "threads": str(bench["threads"]), "cpu": bench["cpu_capability"],
        "crowd_table": format_crowd_table(bench),
        "crowd_targets": f"Against the crowd-scale targets (`sattn.model.bench.CROWD_TARGETS`, "
                         f"{bench['neighbours']}-nearest): {crowd_line(got)}. "
                         f"{sum(ok for *_, ok in got)} of {len(got)} met.",
        "bf16_ratios": "bf16 against fp32, the neighbourhood window: "
                       + and_list(f"{x:.1f}x at N = {n}" for n, x in bf16_pairs(bench)) + ".",
        "bf16_profile": profile, "rollout_table": bench_table(bench),
        "speed_summary": speed_summary(bench), "modes_speed": modes_speed(bench),
        "base_threads": str(base["threads"]), "base_repeats": str(base["repeats"]),
        "base_table": md(["pedestrians", "batch", "constant velocity, ms", "relaxed, ms",
                          "ratio"],
                         [[r["agents"], r["batch"], f"{r['cv_ms']:.1f}", f"{r['relax_ms']:.1f}",
                           f"{r['ratio']:.3f}"] for r in base["rows"]], "rrrrr"),
        "base_load_table": md(["sessions x pedestrians", "p99 ms, previous all.pt",
                               "p99 ms, shipped all.pt"],
                              [[f"{b['sessions']} x {b['agents']}", f"{b['p99_ms']:.1f}",
                                f"{a['p99_ms']:.1f}"]
                               for b, a in zip(before["results"], after["results"], strict=True)],
                              "lrr")}


# --- load --------------------------------------------------------------------------------------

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


def ms0(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f} ms"


def capacity_ratios(load: dict[str, Any]) -> list[tuple[int, float]]:
    """(pedestrians per session, sessions held with batching on over off)."""
    by = {(c["agents"], c["batching"]): c for c in load.get("capacity") or []}
    return [(n, by[(n, "on")]["sessions"] / by[(n, "off")]["sessions"])
            for n in sorted({n for n, _ in by}) if (n, "on") in by and (n, "off") in by
            and by[(n, "off")]["sessions"]]


def serving_fields(root: Path) -> dict[str, str]:
    """The load bench's runs against the p99 target, batching's gain, capacity, per-call cost,
    and the rollout head's run of the same bench (research/head_choice/load_rollout.json)."""
    run, before = load("load", root), load("load_rollout", root)
    t = run["target_p99_ms"]
    runs = []
    for (s, n, mode), r in load_runs(run).items():
        need, p99 = r["needed_steps_per_s"], "-" if r["p99_ms"] is None else f"{r['p99_ms']:.1f}"
        beside = (f" beside a {r['window_agents']}-agent window every second ({r['windows']} "
                  f"answered, p99 {ms0(r.get('window_p99_ms'))})" if r.get("window_agents")
                  else "")
        runs.append(f"- {s} sessions x {n} pedestrians{beside}, batching {mode}: "
                    f"{r['answered']} of {r['offered']} frames answered, {r['steps_per_s']:.1f} "
                    f"of the {need:.0f} steps/s needed ({100 * r['steps_per_s'] / need:.0f} %), "
                    f"p99 {p99} ms: the p99 < {t:g} ms target is {met(p99_ok(run, r))}.")
    gains = [f"{g:.1f}x" + (" the steps per second of batching off" if i == 0 else "")
             + f" at {s} x {n}" for i, (s, n, g) in enumerate(load_gains(run))]
    cap = run["capacity"]
    then = load_runs(before)
    return {
        "device": run["device"], "torch_threads": str(run["torch_threads"]),
        "cpu_count": str(run["cpu_count"]), "seconds": f"{run['seconds']:g}",
        "rate_hz": f"{run['rate_hz']:g}", "target": f"{t:g}", "runs": "\n".join(runs),
        "batching_gain": f"Batching on gives {and_list(gains)} (steps/s is capped by what the "
                         "sessions offer, so where batching off keeps up the ratio is about 1; "
                         "the capacity below compares the two at saturation).",
        "capacity_seconds": f"{cap[0]['seconds']:g}",
        "capacity": "\n".join(
            f"- {c['agents']} pedestrians per session, batching {c['batching']}: "
            f"{c['sessions']} sessions ({c['per_core']:.1f} per core), p99 {ms0(c['p99_ms'])}; "
            f"{c['failed_at']} missed it." for c in cap),
        "capacity_ratio": "Batching on holds " + and_list(
            f"{x:.1f}x at N = {n}" for n, x in capacity_ratios(run))
            + " the sessions of batching off.",
        "calls": md(["path", "ms", "overhead ms"],
                    [[c["path"], f"{c['ms']:.2f}",
                      f"{c['overhead_ms']:.2f}" if "overhead_ms" in c else "-"]
                     for c in run["calls"]], "lrr"),
        "rollout_model": str(before.get("model")),
        "before": "\n".join(
            f"- {s} x {n}, batching {mode}: {b['steps_per_s']:.1f} steps/s, p99 "
            f"{ms0(b['p99_ms'])} (rollout head) against {r['steps_per_s']:.1f} steps/s, p99 "
            f"{ms0(r['p99_ms'])} (modes head)." for (s, n, mode), r in load_runs(run).items()
            if (b := then.get((s, n, mode))) is not None)}


# --- the headline (RESULTS.md) -----------------------------------------------------------------

def cells(*pairs: tuple[float, float] | None, digits: int = 3) -> list[str]:
    return [f"{v:.{digits}f}" if v is not None else "-"
            for pair in pairs for v in (pair or (None, None))]


def headline_accuracy(root: Path) -> dict[str, str]:
    """Our fold means beside the published ones, and where the served model stands."""
    r = modes_results("sgan", root)
    m, n = r["mean"], len(r["folds"])
    ours = [[name, *cells((x["ade"], x["fde"]), (x["min_ade_field"], x["min_fde_field"])
                          if "min_ade_field" in x else None), source]
            for key, name, source in (
                (SA, "Social Attention, modes head (served)", "here"),
                (SLSTM, "Social LSTM, modes head", "here"), (LSTM, "LSTM, modes head", "here"),
                (ROLLOUT_KEY, "Social Attention, the paper's rollout head", "here"),
                (ANCHORS_KEY, "constant velocity + 20 anchors, no network", "here"),
                ("cv", "constant velocity", "here; published: "
                 + "/".join(f"{v:.2f}" for v in PUBLISHED[0][1] or ())))
            for x in [m[key]]]
    quoted = [[name, *cells(ml, b20, digits=2), "published"] for name, ml, b20 in PUBLISHED[1:]]
    s, a, sv = m[SA], m[ANCHORS_KEY], load("served_sgan", root)["mean"]
    b20 = (s["min_ade_field"], s["min_fde_field"])
    below_a = lower_both(s, a, ("min_ade_field", "min_fde_field")) == "lower on both"
    return {"accuracy": md(["model", "ADE", "FDE", "best-of-20 ADE", "best-of-20 FDE", "source"],
                           ours + quoted, "lrrrrl"),
            "accuracy_verdict": "\n".join([
                f"- Most-likely {s['ade']:.3f}/{s['fde']:.3f}: below constant velocity in ADE on "
                f"{len(below_cv_folds(r, SA))} of {n} folds; {standing(s['ade'], s['fde'], 1)}.",
                f"- Best-of-20 {b20[0]:.3f}/{b20[1]:.3f}: {'below' if below_a else 'not below'} "
                f"anchors alone ({a['min_ade_field']:.3f}/{a['min_fde_field']:.3f}); "
                f"{standing(*b20, 2)}.",
                f"- The served all.pt on the later frames of the scenes it trained on: "
                f"{sv[SA]['ade']:.3f}/{sv[SA]['fde']:.3f} against constant velocity's "
                f"{sv['cv']['ade']:.3f}/{sv['cv']['fde']:.3f}."]),
            "calibration": calibration_table(r, (SA,)), "calibration_note": calibration_note(r)}


def headline_speed(root: Path) -> dict[str, str]:
    """The crowd-scale targets, and the speed-ups each choice bought."""
    bench = load("bench", root)
    r20 = bench_rows(bench)[("fp32", 1, TARGET_AGENTS)]
    crowd = {(c["dtype"], c["agents"], c["dense"]): c for c in bench["crowd"]}
    big, k = max(c["agents"] for c in bench["crowd"]), bench["neighbours"]
    ratios = [(f"modes head over the paper's rollout head, streaming step at N = {TARGET_AGENTS} "
               "(fp32)", r20["stream_ms"] / r20["stream_modes_ms"]),
              *((f"{k}-nearest over all pairs, window at N = {n} (fp32)",
                 crowd[("fp32", n, True)]["window_ms"] / crowd[("fp32", n, False)]["window_ms"])
                for n in (128, big)),
              (f"bf16 over fp32, window at N = {big} ({k}-nearest)", dict(bf16_pairs(bench))[big])]
    return {"neighbours": str(k), "radius": f"{bench['radius_m']:g}",
            "threads": str(bench["threads"]),
            "speed": md(["what", "ms", "target ms", "met"],
                        [[what, f"{x:.1f}", f"at most {t:g}", "yes" if ok else "no"]
                         for what, x, t, ok in crowd_targets(bench)], "lrrl") + "\n\n"
            + md(["speed-up", "ratio"], [[what, f"{x:.1f}x"] for what, x in ratios], "lr")}


def headline_load(root: Path) -> dict[str, str]:
    """The load bench's runs against the p99 target, and the capacity."""
    run = load("load", root)
    t = run["target_p99_ms"]
    rows = [[f"{s} x {n}" + (f" + a {x['window_agents']}-agent window"
                             if x.get("window_agents") else ""), mode,
             f"{x['answered']} of {x['offered']}",
             f"{100 * x['steps_per_s'] / x['needed_steps_per_s']:.0f} %",
             "-" if x["p99_ms"] is None else f"{x['p99_ms']:.1f}",
             "yes" if p99_ok(run, x) else "no"] for (s, n, mode), x in load_runs(run).items()]
    cap = and_list(f"{c['sessions']} sessions of {c['agents']} with batching {c['batching']} "
                   f"({c['per_core']:.1f} per core)" for c in run["capacity"])
    return {"load_setting": f"`sattn bench load` on {run['cpu_count']} CPU cores (device "
                            f"{run['device']}, the load generator in the server's process), "
                            f"{run['rate_hz']:g} frames/s per session:",
            "load": md(["sessions x pedestrians", "batching", "frames answered",
                        "steps/s of needed", "p99 ms", f"p99 < {t:g} ms"], rows, "llrrrl"),
            "capacity": f"Capacity, the most sessions whose p99 stays under {t:g} ms: {cap}."}


# --- the pages ---------------------------------------------------------------------------------

def pages(root: Path = ROOT, checkpoints: Sequence[dict[str, Any]] = ()) -> dict[str, str]:
    """Each page's text (by its path relative to root): its template filled from root's
    results/ and research/ and the checkpoints (checkpoint_rows)."""
    fields = {"RESULTS.md": {**headline_accuracy(root), **headline_speed(root),
                             **headline_load(root), **level_fields(load("levels_sgan", root))},
              "results/accuracy.md": accuracy_fields(root, checkpoints),
              "results/reproduction.md": reproduction_fields(root),
              "results/training.md": {"training_table": training_table(checkpoints),
                                      "training_times": training_times(checkpoints)},
              "results/speed.md": speed_fields(root), "results/serving.md": serving_fields(root)}
    return {page: Template((TEMPLATES / Path(page).name).read_text()).substitute(fields[page])
            for page in PAGES}


def main() -> None:
    checkpoints = checkpoint_rows()
    for page, text in pages(ROOT, checkpoints).items():
        (ROOT / page).write_text(text)
        print(f"wrote {page}")


if __name__ == "__main__":
    main()

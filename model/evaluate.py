"""Evaluation on ETH/UCY windows: most-likely and best-of-K ADE/FDE, and constant velocity."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from sattn.model.checkpoint import LevelScales, default_checkpoint, load_levels, load_model
from sattn.model.data import (
    FOLDS,
    OBS_LEN,
    PRED_LEN,
    STEP_S,
    Protocol,
    Scene,
    Window,
    centred,
    collate,
    load_scene,
    make_windows,
    regrid_scene,
    split_windows,
)
from sattn.model.metrics import (
    ELLIPSE_CALIBRATED,
    ade_fde,
    best_of_k,
    best_of_k_field,
    constant_velocity,
    ellipse_shares,
    level_shares,
    mixture_levels,
    mixture_nll,
)
from sattn.model.network import ARCHS, CrowdModel
from tqdm import tqdm

__all__ = ["evaluate_folds", "evaluate_scenes", "evaluate_windows", "format_table",
           "size_batches"]


def size_batches(windows: Sequence[Window], max_edges: int) -> Iterator[list[Window]]:
    """Windows sorted by agent count, grouped so that batch * N^2 stays under max_edges."""
    order = sorted(windows, key=lambda w: w.positions.shape[1])
    batch: list[Window] = []
    for w in order:
        n = w.positions.shape[1]
        if batch and (len(batch) + 1) * n * n > max_edges:
            yield batch
            batch = []
        batch.append(w)
    if batch:
        yield batch


def autocast(bf16: bool, device: torch.device) -> contextlib.AbstractContextManager[Any]:
    """bf16 autocast on the device's type, or nothing."""
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)


def observable(w: Window) -> Window:
    """The window without agents that appear only after the present (nobody can observe them)."""
    keep = w.present[:OBS_LEN].any(0)
    if keep.all():
        return w
    return Window(w.scene, w.start, w.ped_ids[keep], w.positions[:, keep], w.present[:, keep],
                  w.scored[keep])


def present_first(present: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (B, M) of the present agents of each row first, M the most present; and validity."""
    order = torch.argsort((~present).to(torch.int8), dim=1, stable=True)  # (B, N)
    m = max(int(present.sum(1).max()), 1)
    index = order[:, :m]
    return index, present.gather(1, index)


def _scored_agents(x: torch.Tensor, scored: np.ndarray) -> np.ndarray:
    """(B, T, M, ...) -> (A, T, ...) for the scored agents (B, M)."""
    return x.float().cpu().numpy().swapaxes(1, 2)[scored]


CALIBRATION_STEPS = (2, 5, 11)  # 1.2, 2.4 and 4.8 s ahead
REPORTED_LEVELS = (0.5, 0.9, 0.95)  # the conformal regions' shares reported (level* keys)
MIXTURE_DRAWS = 200  # draws per agent and step that place the truth in its mixture


@torch.no_grad()
def evaluate_windows(
    model: CrowdModel,
    windows: Sequence[Window],
    samples: int = 20,
    seed: int = 0,
    bf16: bool = False,
    max_edges: int = 40_000,
    progress: bool = False,
    sampling: Literal["marginal", "feedback"] = "marginal",
    collect: dict[str, np.ndarray] | None = None,
    mixture_draws: int = MIXTURE_DRAWS,
    levels: LevelScales | None = None,
) -> dict[str, dict[str, float]]:
    """Mean metrics in metres over the scored agents of the windows; with collect, also puts
    the truth (A, S, 2), validity (A, S) and the served Gaussian (mean, sigma, rho) in it.
    The modes head's mixture calibration (mix* keys) takes mixture_draws draws per agent and
    step; 0 skips it (training's per-epoch val, which reads ADE only). With the checkpoint's
    conformal factors (levels), the share of true positions inside each REPORTED_LEVELS
    region (level0.9_1.2s: p = 0.9, 1.2 s ahead)."""
    if not windows:
        raise ValueError("no windows to evaluate")
    device = next(model.parameters()).device
    gen = torch.Generator(device=device).manual_seed(seed)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("ade", "fde", "min_ade", "min_fde")}
    cv_cols: dict[str, list[np.ndarray]] = {"ade": [], "fde": []}
    gauss: dict[str, list[np.ndarray]] = {k: [] for k in ("truth", "mean", "sigma", "rho",
                                                          "valid")}
    mix_levels: list[np.ndarray] = []  # the modes head: each truth's level in its mixture
    level_valid: list[np.ndarray] = []
    rng = np.random.default_rng(seed)
    per_window = max(samples, 1) if sampling == "feedback" else 1
    batches = list(size_batches([observable(w) for w in windows],
                                max(max_edges // per_window, 1)))
    for group in tqdm(batches, desc="evaluate", disable=not progress, file=sys.stderr,
                      mininterval=2.0):
        b = collate(group)
        pos, present = b.positions.to(device), b.present.to(device)
        with autocast(bf16, device):
            state, out = model.observe(pos[:, :OBS_LEN], present[:, :OBS_LEN])
            # predict only the agents present now (scored agents always are)
            index, keep = present_first(out.present)
            state, out = state.take(index, keep), out.take(index, keep)
            f = _forecast(model, state, out, samples, gen, sampling)
        # the same agents, in the same order, from the ground truth
        index = index.cpu()
        t_len = b.positions.shape[1]
        gt = b.positions.gather(2, index[:, None, :, None].expand(-1, t_len, -1, 2))  # (B, T, M, 2)
        seen = b.present.gather(2, index[:, None].expand(-1, t_len, -1))  # (B, T, M)
        scored = (b.scored.gather(1, index) & keep.cpu()).numpy()  # (B, M)
        if scored.sum() != b.scored.sum():
            raise AssertionError("a scored agent is not present at the last observed step")
        agents = partial(_scored_agents, scored=scored)
        truth, valid = agents(gt[:, OBS_LEN:]), agents(seen[:, OBS_LEN:]) > 0  # (A, S, 2), (A, S)
        ade, fde = ade_fde(agents(f.positions), truth, valid)
        cols["ade"].append(ade)
        cols["fde"].append(fde)
        for name, alt in f.alternatives.items():  # the modes head's other most-likely outputs
            a_ade, a_fde = ade_fde(agents(alt), truth, valid)
            cols.setdefault(f"ade_{name}", []).append(a_ade)
            cols.setdefault(f"fde_{name}", []).append(a_fde)
        mean, sigma, rho = (agents(t) for t in (f.mean, f.sigma, f.rho))  # (A, S, ...)
        for k, v in (("truth", truth), ("mean", mean), ("sigma", sigma), ("rho", rho),
                     ("valid", valid)):
            gauss[k].append(v)
        if f.mixture is not None:  # the modes: (B, K, M), (B, K, S, M, ...)
            p, mm, ms, mr = (t.float().cpu().numpy() for t in f.mixture)
            mix = (p.transpose(0, 2, 1)[scored], mm.transpose(0, 3, 1, 2, 4)[scored],
                   ms.transpose(0, 3, 1, 2, 4)[scored], mr.transpose(0, 3, 1, 2)[scored])
            cols.setdefault("nll", []).append(mixture_nll(truth, *mix, valid))
            if mixture_draws:
                mix_levels.append(mixture_levels(truth, *mix, CALIBRATION_STEPS, mixture_draws,
                                                 rng))
                level_valid.append(valid[:, list(CALIBRATION_STEPS)])
        else:  # the rollout's per-step Gaussians, a mixture of one
            cols.setdefault("nll", []).append(mixture_nll(
                truth, np.ones((len(ade), 1)), mean[:, None], sigma[:, None], rho[:, None],
                valid))
        if f.samples is not None:
            smp = f.samples.float().cpu().numpy().transpose(0, 3, 1, 2, 4)[scored]  # (A, K, S, 2)
            made, mfde = best_of_k(smp, truth, valid)
            cols["min_ade"].append(made)
            cols["min_fde"].append(mfde)
            fade, ffde = best_of_k_field(smp, truth, valid)
            cols.setdefault("min_ade_field", []).append(fade)
            cols.setdefault("min_fde_field", []).append(ffde)
        obs, obs_valid = agents(gt[:, :OBS_LEN]), agents(seen[:, :OBS_LEN]) > 0
        cv_ade, cv_fde = ade_fde(constant_velocity(obs, obs_valid, PRED_LEN), truth, valid)
        cv_cols["ade"].append(cv_ade)
        cv_cols["fde"].append(cv_fde)
    n = int(sum(len(a) for a in cols["ade"]))
    res = {k: float(np.concatenate(v).mean()) for k, v in cols.items() if v}
    g = {k: np.concatenate(v) for k, v in gauss.items()}
    shares = ellipse_shares(g["truth"], g["mean"], g["sigma"], g["rho"], g["valid"],
                            CALIBRATION_STEPS)
    res.update(_calibration_keys(shares))
    if levels is not None:
        inside = level_shares(g["truth"], g["mean"], g["sigma"], g["rho"], g["valid"],
                              np.asarray(levels.at(REPORTED_LEVELS)), CALIBRATION_STEPS)
        for i, level in enumerate(REPORTED_LEVELS):
            for j, step in enumerate(CALIBRATION_STEPS):
                res[f"level{level:g}_{(step + 1) * STEP_S:.1f}s"] = float(inside[i, j])
    if mix_levels:  # the share of truths inside the mixture's smallest 39.3 % and 86.5 % regions
        lv, ok = np.concatenate(mix_levels), np.concatenate(level_valid)
        for j, step in enumerate(CALIBRATION_STEPS):
            for r, q in ELLIPSE_CALIBRATED.items():
                res[f"mix{r}_{(step + 1) * STEP_S:.1f}s"] = float((lv[ok[:, j], j] <= q).mean())
    if collect is not None:  # the served Gaussians and the truth, per scored agent and step
        collect.update(g)
    cv = {k: float(np.concatenate(v).mean()) for k, v in cv_cols.items()}
    return {"model": {**res, "n_peds": n}, "cv": {**cv, "n_peds": n}}



@dataclass
class _Forecast:
    """What one batch's model predicts for its present agents (B, ..., M, ...)."""

    positions: torch.Tensor  # (B, S, M, 2) the most-likely future
    mean: torch.Tensor  # (B, S, M, 2) its Gaussian per step (for modes: the mixture's about it)
    sigma: torch.Tensor
    rho: torch.Tensor  # (B, S, M)
    samples: torch.Tensor | None  # (B, K, S, M, 2) the K futures for best-of-K
    mixture: tuple[torch.Tensor, ...] | None  # the modes: prob, mean, sigma, rho
    alternatives: dict[str, torch.Tensor]  # other most-likely candidates (modes head), by name


def _forecast(model: CrowdModel, state: Any, out: Any, samples: int, gen: torch.Generator,
              sampling: Literal["marginal", "feedback"]) -> _Forecast:
    if model.modes_head is None:
        ml = model.rollout(state, out, PRED_LEN)
        smp = None
        if samples:
            smp = (ml.sample(samples, gen) if sampling == "marginal"
                   else model.rollout(state, out, PRED_LEN, samples, gen, "feedback")).positions
        return _Forecast(ml.positions, ml.mean, ml.sigma, ml.rho, smp, None, {})
    modes = model.modes(state).spread(model.cfg.spread_m)
    if samples > modes.mean.shape[1]:
        raise ValueError(f"samples {samples} > the model's {modes.mean.shape[1]} modes")
    smp = modes.mean[:, :samples] if samples else None  # the first modes (spread order)
    alts = {w: modes.most_likely(w) for w in ("best", "top", "mean")}
    path = modes.most_likely(model.cfg.most_likely)
    sigma, rho = modes.gaussian_about(path, model.cfg.ellipse_scale)  # as the service answers
    return _Forecast(path, path, sigma, rho, smp,
                     (modes.prob, modes.mean, modes.sigma, modes.rho), alts)


def _calibration_keys(shares: dict[int, dict[int, float]]) -> dict[str, float]:
    """ellipse_shares' result as flat keys: in1_1.2s, in2_1.2s, ... (fractions of the true
    positions inside the 1- and 2-sigma ellipses, that many seconds ahead)."""
    return {f"in{r}_{(step + 1) * STEP_S:.1f}s": share
            for step, by_r in shares.items() for r, share in by_r.items()}


def fold_mean(folds: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Unweighted mean over folds of every metric except counts."""
    out: dict[str, dict[str, float]] = {}
    for who in next(iter(folds.values())):
        keys = [k for k in next(iter(folds.values()))[who] if k != "n_peds"]
        out[who] = {k: float(np.mean([f[who][k] for f in folds.values()])) for k in keys}
    return out


def format_table(result: dict[str, Any], mean_label: str = "mean", row: str = "fold") -> str:
    """A Markdown table: one row per fold and model (each architecture, cv), and the fold mean.
    best-of-K: least ADE, and the FDE of that future (ours); FDE (field): the least FDE; NLL:
    nats per step of the true future; 1-sigma 4.8 s: the share of true positions inside the
    1-sigma ellipse 4.8 s ahead (0.393 when calibrated)."""
    k = result["samples"] or "K"
    head = (f"| {row} | model | ADE | FDE | best-of-{k} ADE | best-of-{k} FDE | FDE (field) | "
            "NLL | 1-sigma 4.8 s | scored |")
    lines = [head, "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    rows = [*result["folds"].items(), (mean_label, result["mean"])]
    keys = ("ade", "fde", "min_ade", "min_fde", "min_fde_field", "nll", "in1_4.8s")
    for fold, r in rows:
        for who, m in r.items():
            cells = [f"{m[k]:.3f}" if k in m else "-" for k in keys]
            n = str(m.get("n_peds", "-"))
            lines.append(f"| {fold} | {who} | " + " | ".join(cells) + f" | {n} |")
    return "\n".join(lines)


def evaluate_folds(
    folds: Sequence[str],
    archs: Sequence[str] = ("social-attention",),
    protocol: Protocol = "sgan",
    samples: int = 20,
    model_path: str | os.PathLike[str] | None = None,
    data: str | os.PathLike[str] | None = None,
    seed: int = 0,
    bf16: bool = False,
    device: str = "cpu",
    json_path: str | os.PathLike[str] | None = None,
    stride: int = 1,
    sampling: Literal["marginal", "feedback"] = "marginal",
    split: Literal["test", "val"] = "test",
    head: str = "modes",
) -> dict[str, Any]:
    """Evaluate each fold's test (or val) split with each architecture's own leave-one-out
    checkpoint with that head (or the one given); results per fold: one entry per
    architecture, and cv."""
    if model_path and len(archs) != 1:
        raise ValueError("--model evaluates one checkpoint: give at most one --arch")
    for arch in archs:
        if arch not in ARCHS:
            raise ValueError(f"unknown architecture {arch!r}; choose from {', '.join(ARCHS)}")
    result: dict[str, Any] = {"protocol": protocol, "samples": samples, "stride": stride,
                              "sampling": sampling, "split": split, "folds": {}}
    if not model_path:
        result["head"] = head
    for fold in folds:
        windows = split_windows(fold, split, protocol, stride, data)
        entry: dict[str, dict[str, float]] = {}
        cv: dict[str, float] = {}
        for arch in archs:
            path = Path(model_path) if model_path else default_checkpoint(fold, arch, head)
            model = load_model(path, device)
            if model.cfg.arch != arch:
                raise ValueError(f"{path} holds a {model.cfg.arch} model, not {arch}")
            print(f"[{fold}] {len(windows)} windows, {arch} checkpoint {path}", file=sys.stderr)
            r = evaluate_windows(model, windows, samples, seed, bf16, progress=True,
                                 sampling=sampling, levels=load_levels(path))
            entry[arch], cv = r["model"], r["cv"]
        result["folds"][fold] = {**entry, "cv": cv}
    result["mean"] = fold_mean(result["folds"])
    print(format_table(result))
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=2) + "\n")
    return result


def evaluate_scenes(
    paths: Sequence[str | os.PathLike[str]],
    model_path: str | os.PathLike[str] | None = None,
    protocol: Protocol = "sgan",
    samples: int = 20,
    frame_s: float | None = None,
    seed: int = 0,
    device: str = "cpu",
    json_path: str | os.PathLike[str] | None = None,
    stride: int = 1,
    bf16: bool = False,
    sampling: Literal["marginal", "feedback"] = "marginal",
    head: str = "modes",
) -> dict[str, Any]:
    """Any crowd's `frame ped x y` files (load_scene), each as a test scene: one checkpoint
    (default the served all.pt of that head) against constant velocity, per file (by name, or
    by the path given where two names are the same) and over all files' windows together.
    frame_s: seconds per frame id, for files not at one frame per 0.4 s step (regrid_scene);
    None takes each distinct frame as a step, as ETH/UCY's files are. A model that reads
    displacements (not absolute positions) sees each file about its own mean position, so that
    map coordinates (UTM: millions of metres) lose nothing to float32."""
    path = Path(model_path) if model_path else default_checkpoint("all", head=head)
    model, levels = load_model(path, device), load_levels(path)
    result: dict[str, Any] = {"protocol": protocol, "samples": samples, "stride": stride,
                              "model": str(path), "frame_s": frame_s, "scenes": {}}
    names = [Path(f).name for f in paths]
    everything: list[Window] = []
    for f, name in zip(paths, names, strict=True):
        scene = load_scene(f)
        if frame_s is not None:
            scene = regrid_scene(scene, frame_s)
        if model.cfg.node_input != "position":
            scene = centred(scene)
        if (warning := speed_warning(scene)) is not None:
            print(f"[{f}] {warning}", file=sys.stderr)
        windows = make_windows(scene, protocol, stride)
        if not windows:
            print(f"[{f}] no window of 20 steps with the protocol's pedestrians: skipped",
                  file=sys.stderr)
            continue
        print(f"[{f}] {len(windows)} windows, checkpoint {path}", file=sys.stderr)
        r = evaluate_windows(model, windows, samples, seed, bf16, progress=True,
                             sampling=sampling, levels=levels)
        key = name if names.count(name) == 1 else os.fspath(f)
        result["scenes"][key] = {model.cfg.arch: r["model"], "cv": r["cv"]}
        everything += windows
    if not everything:
        raise ValueError("no file has a window to score (20 steps of 0.4 s; see --frame-s)")
    if len(result["scenes"]) > 1:
        r = evaluate_windows(model, everything, samples, seed, bf16, sampling=sampling,
                             levels=levels)
        result["all"] = {model.cfg.arch: r["model"], "cv": r["cv"]}
    else:
        result["all"] = next(iter(result["scenes"].values()))
    print(format_table({"samples": samples, "folds": result["scenes"], "mean": result["all"]},
                       "all files", "file"))
    if json_path:
        Path(json_path).write_text(json.dumps(result, indent=2) + "\n")
    return result


# Walking speeds, m/s: a file whose people move a median of less than the first or more than the
# second per 0.4 s step (those that move at all) is likely at another frame rate.
PLAUSIBLE_SPEED = (0.2, 3.0)


def speed_warning(scene: Scene) -> str | None:
    """A hint when the scene's walkers move implausibly slowly or fast for 0.4 s steps (a 25 fps
    file read without --frame-s moves them a tenth as far per step); None when plausible."""
    step = np.linalg.norm(np.diff(scene.positions, axis=0), axis=-1) / STEP_S  # (T-1, P), NaN
    moving = step[np.isfinite(step) & (step > 0.05)]  # (those standing say nothing)
    if moving.size < 20:
        return None
    v = float(np.median(moving))
    lo, hi = PLAUSIBLE_SPEED
    if lo <= v <= hi:
        return None
    return (f"its people walk a median {v:.2f} m/s if its frames are 0.4 s apart (people walk "
            f"{lo:g} to {hi:g}): if they are not, give --frame-s (or the file is not in metres)")


def parse_folds(fold: str) -> list[str]:
    """'all' or one fold name."""
    if fold == "all":
        return list(FOLDS)
    if fold not in FOLDS:
        raise ValueError(f"unknown fold {fold!r}")
    return [fold]

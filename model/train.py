"""Training: NLL on teacher-forced observed steps and on the model's own 12-step rollout, or
(the modes head) winner-takes-all on the 12 future steps from the observed 8."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from sattn.model.baselines import build_model
from sattn.model.checkpoint import load_checkpoint, save_checkpoint
from sattn.model.data import OBS_LEN, Batch, Window, collate, split_windows
from sattn.model.evaluate import autocast, evaluate_windows
from sattn.model.modes_train import batch_modes_loss, fit_model_anchors
from sattn.model.network import CrowdModel, ModelConfig, gaussian_nll
from tqdm import tqdm

from sattn.defaults import TrainArgs

__all__ = ["TrainArgs", "augment", "scale_speed", "train", "window_loss"]


def augment(b: Batch, gen: torch.Generator) -> Batch:
    """Rotate each window by a random angle about its mean position, and flip half of them."""
    pos, present = b.positions, b.present  # (B, T, N, 2), (B, T, N)
    n = pos.shape[0]
    theta = torch.rand(n, generator=gen) * 2 * math.pi
    flip = torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0)
    c, s = torch.cos(theta), torch.sin(theta)
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s * flip, c * flip], -1)], -2)
    w = present[..., None].float()
    centre = (pos * w).sum((1, 2)) / w.sum((1, 2)).clamp(min=1)  # (B, 2)
    rel = pos - centre[:, None, None]
    out = torch.einsum("bij,btnj->btni", rot, rel) + centre[:, None, None]
    return Batch(out * w, present, b.scored)


def scale_speed(b: Batch, gen: torch.Generator, s: float) -> Batch:
    """Scale each window's positions about its present (last observed) centre by a factor drawn
    from U(1 - s, 1 + s): the same paths, walked faster or slower."""
    pos, present = b.positions, b.present  # (B, T, N, 2), (B, T, N)
    f = 1 + (torch.rand(pos.shape[0], generator=gen) * 2 - 1) * s  # (B,)
    now = present[:, OBS_LEN - 1, :, None].float()  # (B, N, 1)
    centre = (pos[:, OBS_LEN - 1] * now).sum(1) / now.sum(1).clamp(min=1)  # (B, 2)
    out = centre[:, None, None] + f[:, None, None, None] * (pos - centre[:, None, None])
    return Batch(out * present[..., None], present, b.scored)


def window_loss(
    model: CrowdModel,
    b: Batch,
    rollout: bool = True,
    ade_weight: float = 0.0,
    all_steps: bool = False,
) -> torch.Tensor:
    """Mean Gaussian NLL (+ ade_weight x displacement error, metres) of the 12 predicted positions
    (or of every next position with all_steps). After OBS_LEN steps the input is the model's own
    mean when `rollout`, so the predicted steps are trained as they are used."""
    pos, present = b.positions, b.present  # (B, T, N, 2), (B, T, N)
    t_len = pos.shape[1]
    state = model.initial_state(pos.shape[0], pos.shape[2], pos.device)
    total = pos.new_zeros(())
    count = pos.new_zeros(())
    fed = pos[:, 0]
    for t in range(t_len - 1):
        inp = pos[:, t]
        if rollout and t >= OBS_LEN:
            inp = torch.where((present[:, t] & present[:, t - 1])[..., None], fed, pos[:, t])
        state, out = model.step(state, inp, present[:, t])
        fed = out.mean
        if t + 1 < OBS_LEN and not all_steps:
            continue
        valid = present[:, t] & present[:, t + 1]  # (B, N)
        nll = gaussian_nll(pos[:, t + 1], out.mean, out.sigma, out.rho)  # (B, N)
        if ade_weight:
            nll = nll + ade_weight * (pos[:, t + 1] - out.mean.float()).norm(dim=-1)
        total = total + (nll * valid).sum()
        count = count + valid.sum()
    return total / count.clamp(min=1)


def bucket_batches(
    windows: list[Window], batch: int, gen: torch.Generator, chunk: int = 32
) -> list[list[int]]:
    """Shuffled batches of window indices; within chunks of `chunk` batches, windows of similar
    agent count go together, so that little compute is spent on padding."""
    order = torch.randperm(len(windows), generator=gen).tolist()
    out: list[list[int]] = []
    for i in range(0, len(order), batch * chunk):
        part = sorted(order[i : i + batch * chunk], key=lambda j: windows[j].positions.shape[1])
        out += [part[k : k + batch] for k in range(0, len(part), batch)]
    return [out[p] for p in torch.randperm(len(out), generator=gen).tolist()]


def init_from(model: CrowdModel, path: str) -> None:
    """Load a checkpoint's weights into model, which must have the same architecture; only a
    relaxed base (fitted afresh) may be missing from it."""
    blob = load_checkpoint(path)
    try:
        missing, unexpected = model.load_state_dict(blob["state_dict"], strict=False)
    except RuntimeError as e:  # a weight of another shape
        raise ValueError(f"{path} does not fit this model: {e}") from None
    missing = [k for k in missing if k != "modes_head.relax"]
    if missing or unexpected:
        raise ValueError(f"{path} does not fit this model: missing {missing}, "
                         f"unexpected {unexpected}")


def _lr(args: TrainArgs, epoch: int) -> float:
    """The epoch's learning rate: constant (its last decay_epochs epochs on a cosine from lr down
    to lr / 20 at the last epoch, so that a finished run resumed with more epochs anneals), or
    cosine over all epochs from lr to lr / 20."""
    def cosine(frac: float) -> float:  # lr at 0, lr / 20 at 1
        low = args.lr / 20
        return low + (args.lr - low) * 0.5 * (1 + math.cos(math.pi * frac))

    if args.lr_schedule == "constant":
        start = args.epochs - args.decay_epochs  # the last epoch at the full rate
        if args.decay_epochs <= 0 or epoch <= start:
            return args.lr
        return cosine((epoch - start) / args.decay_epochs)
    if args.lr_schedule == "cosine":
        return cosine((epoch - 1) / max(args.epochs - 1, 1))
    raise ValueError(f"unknown lr schedule {args.lr_schedule!r}")


def _resume_path(out: str) -> Path:
    return Path(f"{out}.resume.pt")


# What a resumed run may change: how long it goes on (and how its last epochs anneal), where it
# reads the data and writes, its threads; every other flag defines the run it continues.
RESUME_MAY_CHANGE = ("epochs", "decay_epochs", "out", "data", "threads")


def _run_flags(args: TrainArgs) -> dict[str, Any]:
    return {k: v for k, v in asdict(args).items() if k not in RESUME_MAY_CHANGE}


def _check_resume(saved: dict[str, Any] | None, args: TrainArgs, path: Path) -> None:
    """Refuse to continue a run with other flags (another fold, architecture, rate...)."""
    if saved is None:  # (a resume file written before the flags were kept)
        return
    now = _run_flags(args)
    diff = [f"--{k.replace('_', '-')} {saved.get(k)!r} there, {v!r} now"
            for k, v in now.items() if saved.get(k) != v]
    if diff:
        raise ValueError(f"{path} continues another run: {'; '.join(diff)} (drop --resume to "
                         "start afresh)")


def train(args: TrainArgs, resume: bool = False) -> dict[str, Any]:
    """Train on the fold's train split, keep the epoch with the best val ADE; return its metrics."""
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = ModelConfig.paper() if args.paper else ModelConfig()
    cfg = ModelConfig.from_dict({**cfg.to_dict(), "arch": args.arch, **args.model})
    if args.paper and args.arch != "social-attention":
        raise ValueError("--paper is the paper's variant of Social Attention only")
    torch.manual_seed(args.seed)
    model = build_model(cfg)
    opt: torch.optim.Optimizer = (
        torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
        if args.weight_decay else torch.optim.Adam(model.parameters(), lr=args.lr))
    windows: list[Window] = split_windows(args.fold, "train", "sgan", args.stride, args.data)
    if args.max_windows:
        windows = windows[: args.max_windows]
    val = split_windows(args.fold, "val", "sgan", args.val_stride, args.data)
    if args.init:
        init_from(model, args.init)
    if cfg.head == "modes":  # anchors from this fold's training futures only
        fit_model_anchors(model, windows, args.seed)
    ema = {k: t.detach().clone() for k, t in model.state_dict().items()}  # with --ema
    probe = build_model(cfg).eval()
    log: list[dict[str, Any]] = []
    best: dict[str, Any] = {"ade": float("inf")}
    best_state: dict[str, torch.Tensor] | None = None
    start, wall0 = 1, 0.0
    rpath = _resume_path(args.out)
    if resume and rpath.is_file():
        r = torch.load(rpath, map_location="cpu", weights_only=False)
        _check_resume(r.get("flags"), args, rpath)
        model.load_state_dict(r["model"])
        opt.load_state_dict(r["optimizer"])
        log, best, best_state, start, wall0, ema = (
            r["log"], r["best"], r["best_state"], r["epoch"] + 1, r["wall_s"], r["ema"])
        print(f"resumed {args.fold} after epoch {r['epoch']}", file=sys.stderr)
    t0 = time.perf_counter() - wall0
    for epoch in range(start, args.epochs + 1):
        gen = torch.Generator().manual_seed(args.seed * 100_003 + epoch)
        for g in opt.param_groups:
            g["lr"] = _lr(args, epoch)
        batches = bucket_batches(windows, args.batch, gen)
        model.train()
        losses: list[float] = []
        bar = tqdm(batches, desc=f"{args.fold} epoch {epoch}", file=sys.stderr,
                   mininterval=5.0, unit="batch")
        for idx in bar:
            b = collate([windows[j] for j in idx])
            if args.augment:
                b = augment(b, gen)
            if args.speed_scale:
                b = scale_speed(b, gen, args.speed_scale)
            with autocast(args.bf16, torch.device("cpu")):
                loss = (batch_modes_loss(model, b) if cfg.head == "modes" else
                        window_loss(model, b, args.rollout, args.ade_weight, args.all_steps))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), args.clip)
            opt.step()
            if args.ema:
                with torch.no_grad():
                    for k, t in model.state_dict().items():
                        ema[k].lerp_(t, 1.0 - args.ema)
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{sum(losses[-50:]) / len(losses[-50:]):.3f}", refresh=False)
        probe.load_state_dict(ema if args.ema else model.state_dict())
        v = evaluate_windows(probe, val, samples=0, bf16=args.bf16, mixture_draws=0)
        row = {"epoch": epoch, "loss": sum(losses) / max(len(losses), 1), "lr": _lr(args, epoch),
               "val_ade": v["model"]["ade"], "val_fde": v["model"]["fde"],
               "val_cv_ade": v["cv"]["ade"], "wall_s": round(time.perf_counter() - t0, 1)}
        row.update({f"val_{k}": v["model"][k] for k in v["model"] if k.startswith(
            ("ade_", "fde_"))})  # the modes head's three most-likely candidates
        log.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
        which = cfg.most_likely
        if cfg.head == "modes":  # the most-likely output with the least val ADE
            which = min(("best", "top", "mean"), key=lambda w: row[f"val_ade_{w}"])
            row["val_ade"], row["val_fde"] = row[f"val_ade_{which}"], row[f"val_fde_{which}"]
        if row["val_ade"] < best["ade"]:
            best = {"ade": row["val_ade"], "fde": row["val_fde"], "epoch": epoch,
                    "cv_ade": v["cv"]["ade"], "cv_fde": v["cv"]["fde"], "most_likely": which}
            best_state = {k: t.detach().clone() for k, t in probe.state_dict().items()}
        _save(args, model, best_state, best, log, cfg)
        tmp = Path(f"{rpath}.tmp")
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "log": log,
                    "best": best, "best_state": best_state, "epoch": epoch, "ema": ema,
                    "wall_s": row["wall_s"], "flags": _run_flags(args)}, tmp)
        os.replace(tmp, rpath)
    return best


def _save(args: TrainArgs, model: CrowdModel, best_state: dict[str, torch.Tensor] | None,
          best: dict[str, Any], log: list[dict[str, Any]], cfg: ModelConfig) -> None:
    """Write the best epoch so far as the checkpoint at args.out."""
    if cfg.head == "modes" and "most_likely" in best:
        cfg = ModelConfig.from_dict({**cfg.to_dict(), "most_likely": best["most_likely"]})
    snap = build_model(cfg)
    snap.load_state_dict(best_state if best_state is not None else model.state_dict())
    meta = {k: v for k, v in asdict(args).items() if k not in ("out", "data")}
    save_checkpoint(args.out, snap, fold=args.fold, val=best, log=log, train_args=meta)


"""Training the modes head: anchors from a fold's training futures, and the winner-takes-all
loss. Shapes: B windows, T steps, N agents, K modes, S = 12 predicted steps; metres."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from sattn.model.data import Batch, Window, collate
from sattn.model.network import (
    HEADING_DECAY,
    CrowdModel,
    Frame,
    Modes,
    gaussian_nll,
    relaxed_path,
    update_heading,
)
from torch import Tensor

from sattn.defaults import OBS_LEN, PRED_LEN

__all__ = [
    "agent_frame_futures", "batch_modes_loss", "fit_model_anchors", "fit_relax", "modes_loss",
]


def _present_frames(pos: Tensor, present: Tensor, decay: float
                    ) -> tuple[Tensor, Tensor, Frame]:
    """The last observed position and displacement (B, N, 2) and the agent frame at the
    present, by the network's own rules (motion, update_heading) over the observed steps."""
    b, t, n, _ = pos.shape
    last = torch.zeros(b, n, 2, dtype=pos.dtype)
    was = torch.zeros(b, n, dtype=torch.bool)
    heading = torch.zeros(b, n, 2, dtype=pos.dtype)
    vel = torch.zeros_like(heading)
    for i in range(t):
        p, keep = pos[:, i], present[:, i] & was
        vel = torch.where(keep[..., None], p - last, torch.zeros_like(p))
        heading = update_heading(heading, vel, keep, decay)
        last = torch.where(present[:, i, :, None], p, last)
        was = present[:, i]
    return last, vel, Frame.of(heading)


def agent_frame_futures(windows: Sequence[Window], decay: float = HEADING_DECAY, chunk: int = 256
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The futures (A, S, 2) metres in the agent frame (origin at the present position) and the
    last displacements (A, 2) metres per step in the same frame, of every scored agent present
    at the present and at all 12 future steps."""
    fut_a, owns = [], []
    for i in range(0, len(windows), chunk):
        b = collate(windows[i:i + chunk])
        pos, present = b.positions.double(), b.present
        last, vel, frame = _present_frames(pos[:, :OBS_LEN], present[:, :OBS_LEN], decay)
        fut = pos[:, OBS_LEN:OBS_LEN + PRED_LEN].permute(0, 2, 1, 3)  # (B, N, S, 2)
        ok = (b.scored & present[:, OBS_LEN - 1]
              & present[:, OBS_LEN:OBS_LEN + PRED_LEN].all(1) & frame.has)  # (B, N)
        fut_a.append(frame.into(fut - last[:, :, None])[ok].numpy())
        owns.append(frame.into(vel)[ok].numpy())
    return np.concatenate(fut_a), np.concatenate(owns)


# The grid fit_relax searches: v* in metres per step (0.25 to 0.7 m/step = 0.6 to 1.75 m/s) and
# the time constant in steps (2 to 20 s, and 40 s, nearly none). v* is a walking speed: below
# 0.25 the relaxation turns into damping nearly everyone, shufflers included, and on the five
# folds' train splits it would gain at most 2.4 mm of ADE (fold mean 0.4637 m at v* = 0.05,
# tau = 100 against 0.4661 m at 0.25, 50).
RELAX_SPEEDS = tuple(np.round(np.arange(0.25, 0.701, 0.05), 2))
RELAX_STEPS = (5.0, 10.0, 15.0, 20.0, 30.0, 50.0, 100.0)


def fit_relax(fut_a: np.ndarray, own: np.ndarray) -> tuple[float, float]:
    """The (v*, tau) of relaxed_path with the least mean displacement error over training
    futures fut_a (A, S, 2) from their last displacements own (A, 2), both in the agent frame."""
    f, o = torch.as_tensor(fut_a), torch.as_tensor(own)
    best = (float("inf"), math.inf, 1.0)
    for v in RELAX_SPEEDS:
        for tau in RELAX_STEPS:
            path = relaxed_path(o, f.shape[1], torch.tensor([v, tau], dtype=f.dtype))
            err = float((path - f).norm(dim=-1).mean())
            if err < best[0]:
                best = (err, float(v), tau)
    return best[1], best[2]


def fit_model_anchors(model: CrowdModel, windows: Sequence[Window], seed: int = 0) -> None:
    """Fit the modes head's base (with base "relax", fit_relax) and its anchors (k-means of the
    residual futures over the base per speed bin, with y-flipped copies) on the training
    windows, and store them in the model."""
    from sattn.model.anchors import BINS, fit_anchors

    head = model.modes_head
    if head is None:
        raise ValueError("the model has no modes head")
    if model.cfg.anchor_bins != len(BINS) - 1:
        raise ValueError(f"anchor_bins must be {len(BINS) - 1} (anchors.BINS: {BINS})")
    fut_a, own = agent_frame_futures(windows, model.cfg.heading_decay)
    if model.cfg.base == "relax":
        head.relax.copy_(torch.tensor(fit_relax(fut_a, own)))
    with torch.no_grad():
        path = head.base(torch.as_tensor(own, dtype=torch.float64)).numpy()  # (A, S, 2)
    anchors = fit_anchors(fut_a - path, np.linalg.norm(own, axis=-1), k=model.cfg.modes,
                          bins=BINS, seed=seed)
    head.set_anchors(torch.as_tensor(anchors.edges, dtype=head.anchor_edges.dtype),
                     torch.as_tensor(anchors.centres, dtype=head.anchor_centres.dtype))


def modes_loss(modes: Modes, truth: Tensor, valid: Tensor, assign: str = "mode") -> Tensor:
    """Winner-takes-all: the mode closest to the true future (mean displacement; with assign
    "anchor", the mode whose unrefined anchor is closest) gets the Gaussian NLL and its
    displacement error, the scores a cross-entropy toward it, and the
    deterministic output its ADE + FDE; averaged over the agents with a whole future.
    truth (B, S, N, 2), valid (B, N)."""
    err = (modes.mean - truth[:, None]).norm(dim=-1)  # (B, K, S, N)
    ade = err.mean(2)  # (B, K, N)
    if assign == "anchor":  # the cell of the closest anchor, fixed for the whole training
        win = (modes.anchor - truth[:, None]).norm(dim=-1).mean(2).argmin(1)  # (B, N)
    else:
        win = ade.argmin(1)  # (B, N)
    b, k, s, n, _ = modes.mean.shape
    idx = win[:, None, None, :, None].expand(b, 1, s, n, 2)
    mean, sigma = modes.mean.gather(1, idx)[:, 0], modes.sigma.gather(1, idx)[:, 0]  # (B, S, N, 2)
    rho = modes.rho.gather(1, win[:, None, None, :].expand(b, 1, s, n))[:, 0]  # (B, S, N)
    nll = gaussian_nll(truth, mean, sigma, rho).mean(1)  # (B, N)
    reg = ade.gather(1, win[:, None])[:, 0]  # (B, N)
    ce = torch.nn.functional.cross_entropy(modes.logits.float(), win, reduction="none")
    best_err = (modes.best - truth).norm(dim=-1)  # (B, S, N)
    det = best_err.mean(1) + best_err[:, -1]
    per_agent = nll + reg + ce + det  # (B, N)
    return (per_agent * valid).sum() / valid.sum().clamp(min=1)


def batch_modes_loss(model: CrowdModel, b: Batch) -> Tensor:
    """Observe the first 8 steps (teacher-forced), predict the modes, score them on the 12."""
    pos, present = b.positions, b.present
    state, _ = model.observe(pos[:, :OBS_LEN], present[:, :OBS_LEN])
    modes = model.modes(state)
    valid = present[:, OBS_LEN - 1] & present[:, OBS_LEN:OBS_LEN + PRED_LEN].all(1)
    return modes_loss(modes, pos[:, OBS_LEN:OBS_LEN + PRED_LEN], valid, model.cfg.assign)


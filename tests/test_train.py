"""Short training runs: the loss falls, checkpoints round-trip, resume continues exactly."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sattn.model.checkpoint import load_checkpoint, load_model
from sattn.model.data import collate, split_windows
from sattn.model.network import SocialAttention
from sattn.model.train import TrainArgs, augment, train, window_loss

TINY = {"embed": 8, "edge_hidden": 16, "node_hidden": 16, "attn_dim": 8}


def args(tmp_path: Path, **kw: object) -> TrainArgs:
    base = dict(fold="eth", out=str(tmp_path / "m.pt"), epochs=2, stride=10, batch=4,
                max_windows=24, val_stride=40, model=TINY, threads=1)
    base.update(kw)
    return TrainArgs(**base)  # type: ignore[arg-type]


def test_short_training_lowers_the_loss() -> None:
    torch.manual_seed(0)
    model = SocialAttention(SocialAttention().cfg.from_dict(TINY))
    batch = collate(split_windows("zara1", "train", "sgan", 25)[:16])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(window_loss(model, batch).detach())
    for _ in range(30):
        opt.zero_grad()
        loss = window_loss(model, batch)
        loss.backward()
        opt.step()
    assert float(window_loss(model, batch).detach()) < first - 0.3


def test_checkpoint_round_trips_config_weights_and_log(tmp_path: Path) -> None:
    a = args(tmp_path)
    train(a)
    blob = load_checkpoint(a.out)
    assert blob["fold"] == "eth"
    assert [r["epoch"] for r in blob["log"]] == [1, 2]
    assert {"loss", "val_ade", "val_fde", "wall_s"} <= set(blob["log"][0])
    assert blob["val"]["epoch"] in (1, 2)
    model = load_model(a.out)
    assert model.cfg.edge_hidden == 16
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, blob["state_dict"][k])


def test_resume_continues_where_it_stopped(tmp_path: Path) -> None:
    full = args(tmp_path / "full", epochs=2, ema=0.9)
    train(full)
    part = args(tmp_path / "part", epochs=1, ema=0.9)
    train(part)
    resumed = args(tmp_path / "part", epochs=2, ema=0.9)
    train(resumed, resume=True)
    a, b = load_checkpoint(full.out), load_checkpoint(resumed.out)
    assert [r["epoch"] for r in b["log"]] == [1, 2]
    assert a["log"][1]["loss"] == pytest.approx(b["log"][1]["loss"], rel=1e-6)
    for k in a["state_dict"]:
        torch.testing.assert_close(a["state_dict"][k], b["state_dict"][k])


def test_fixed_seed_gives_the_same_result_twice(tmp_path: Path) -> None:
    train(args(tmp_path / "a", epochs=1))
    train(args(tmp_path / "b", epochs=1))
    a = load_checkpoint(tmp_path / "a" / "m.pt")
    b = load_checkpoint(tmp_path / "b" / "m.pt")
    for k in a["state_dict"]:
        torch.testing.assert_close(a["state_dict"][k], b["state_dict"][k], rtol=0, atol=0)


def test_augmentation_rotates_rigidly() -> None:
    b = collate(split_windows("eth", "test", "sgan")[:3])
    out = augment(b, torch.Generator().manual_seed(0))
    for i in range(3):
        p0, p1 = b.positions[i][b.present[i]], out.positions[i][b.present[i]]  # (M, 2)
        dist = lambda p: (p[:, None] - p[None]).norm(dim=-1)  # noqa: E731
        torch.testing.assert_close(dist(p0), dist(p1), atol=1e-4, rtol=1e-4)  # distances kept
        assert (p0 - p1).abs().max() > 0.1  # but moved
    assert (out.positions[~b.present] == 0).all()

"""Short training runs: the loss falls, checkpoints round-trip, resume continues exactly."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from sattn.model import train as train_module
from sattn.model.checkpoint import load_checkpoint, load_model
from sattn.model.data import collate, split_windows
from sattn.model.network import SocialAttention
from sattn.model.train import TrainArgs, augment, train, window_loss

from sattn.cli import main

TINY = {"embed": 8, "edge_hidden": 16, "node_hidden": 16, "attn_dim": 8}


@pytest.fixture(autouse=True)
def _torch_threads() -> Iterator[None]:
    """Training with --threads 1 sets torch's thread count for the process: put it back."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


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
    # the best epoch's weights may be epoch 1's: the last weights and their average, too
    ra, rb = (torch.load(f"{x.out}.resume.pt", weights_only=False) for x in (full, resumed))
    assert ra["epoch"] == rb["epoch"] == 2
    for key in ("model", "ema"):
        for k in ra[key]:
            torch.testing.assert_close(ra[key][k], rb[key][k])


def test_resume_refuses_to_continue_another_run(tmp_path: Path) -> None:
    """A resume with another fold (or rate, seed...) would continue the saved run's weights
    under the new flags, silently; it is refused, naming the flags, and changes nothing."""
    train(args(tmp_path / "r", epochs=1))
    saved = Path(f"{args(tmp_path / 'r').out}.resume.pt").read_bytes()
    with pytest.raises(ValueError, match=r"--fold 'eth' there, 'hotel' now.*--lr"):
        train(args(tmp_path / "r", epochs=2, fold="hotel", lr=5e-4), resume=True)
    assert Path(f"{args(tmp_path / 'r').out}.resume.pt").read_bytes() == saved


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


TRAIN_FLAGS = ["--fold", "eth", "--max-windows", "16", "--stride", "10", "--val-stride", "40",
               "--batch", "4", "--lr-schedule", "cosine", "--ema", "0.9", "--threads", "1",
               "--model-config", json.dumps(TINY)]


def sattn_train(out: Path, epochs: int, *more: str) -> dict[str, Any]:
    assert main(["train", "--out", str(out), "--epochs", str(epochs), *TRAIN_FLAGS, *more]) == 0
    return load_checkpoint(out)


def _without_wall(log: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in log]


def test_the_train_command_writes_a_checkpoint_and_resumes_an_interrupted_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    full = sattn_train(tmp_path / "full.pt", 3)
    out = json.loads(capsys.readouterr().out)
    assert out == {"checkpoint": str(tmp_path / "full.pt"), "best_val": full["val"]}
    # the checkpoint: its fold, the tiny config, the flags it was trained with, the log and
    # the best epoch's weights (by val ADE)
    assert full["fold"] == "eth" and full["config"]["edge_hidden"] == 16
    model = load_model(tmp_path / "full.pt")
    assert isinstance(model, SocialAttention) and model.cfg.attn_dim == 8
    ta = full["train_args"]
    assert (ta["epochs"], ta["max_windows"], ta["stride"], ta["batch"], ta["lr_schedule"],
            ta["ema"], ta["model"]) == (3, 16, 10, 4, "cosine", 0.9, {"head": "rollout", **TINY})
    assert "out" not in ta and "data" not in ta
    assert [r["epoch"] for r in full["log"]] == [1, 2, 3]
    best = min(full["log"], key=lambda r: r["val_ade"])
    assert full["val"]["epoch"] == best["epoch"] and full["val"]["ade"] == best["val_ade"]

    # a run of 3 epochs that stops while saving epoch 2: its files hold epoch 1
    save, saves = train_module._save, []

    def interrupted(*a: Any, **kw: Any) -> None:
        saves.append(1)
        if len(saves) == 2:
            raise KeyboardInterrupt
        save(*a, **kw)

    monkeypatch.setattr(train_module, "_save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        sattn_train(tmp_path / "part.pt", 3)
    monkeypatch.setattr(train_module, "_save", save)
    part = load_checkpoint(tmp_path / "part.pt")
    assert [r["epoch"] for r in part["log"]] == [1]
    capsys.readouterr()
    resumed = sattn_train(tmp_path / "part.pt", 3, "--resume")
    assert "resumed eth after epoch 1" in capsys.readouterr().err
    # the log grows to 3 epochs, and the run is the uninterrupted one, bit for bit
    assert _without_wall(resumed["log"]) == _without_wall(full["log"])
    assert [r["lr"] for r in resumed["log"]] == pytest.approx([1e-3, 0.525e-3, 0.05e-3])
    assert resumed["val"] == full["val"]
    for k in full["state_dict"]:
        assert torch.equal(resumed["state_dict"][k], full["state_dict"][k]), k
    ra, rb = (torch.load(tmp_path / f"{n}.pt.resume.pt", weights_only=False)
              for n in ("full", "part"))
    assert ra["epoch"] == rb["epoch"] == 3
    for key in ("model", "ema"):
        for k in ra[key]:
            assert torch.equal(ra[key][k], rb[key][k]), (key, k)


def test_the_cosine_schedule_reaches_lr_over_20_at_the_last_epoch(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The learning rate the optimizer steps with, per epoch: lr / 20 + (lr - lr / 20) *
    (1 + cos(pi * (e - 1) / (E - 1))) / 2 for epochs e = 1 .. E; constant without a schedule."""
    used: list[float] = []

    class Adam(torch.optim.Adam):
        def step(self, closure: Any = None) -> Any:
            used.append(self.param_groups[0]["lr"])
            return super().step(closure)

    monkeypatch.setattr(torch.optim, "Adam", Adam)
    lr, epochs = 2e-3, 5
    a = args(tmp_path, epochs=epochs, lr=lr, lr_schedule="cosine", max_windows=8, batch=4,
             val_stride=200)
    train(a)
    assert len(used) == epochs * 2  # two batches per epoch, at the epoch's rate
    per_epoch = used[::2]
    assert used[1::2] == per_epoch
    want = [lr / 20 + (lr - lr / 20) * (1 + math.cos(math.pi * (e - 1) / (epochs - 1))) / 2
            for e in range(1, epochs + 1)]
    assert per_epoch == pytest.approx(want, rel=1e-12)
    assert per_epoch[0] == pytest.approx(lr) and per_epoch[-1] == pytest.approx(lr / 20)
    assert per_epoch[2] == pytest.approx((lr + lr / 20) / 2)  # half way
    assert [r["lr"] for r in load_checkpoint(a.out)["log"]] == pytest.approx(per_epoch)
    used.clear()
    train(args(tmp_path / "c", epochs=2, lr=lr, max_windows=8, batch=4, val_stride=200))
    assert used == [lr] * 4


def test_a_finished_run_resumed_with_decay_epochs_anneals_only_its_new_epochs(
    tmp_path: Path
) -> None:
    """Constant lr for 3 epochs; resumed to 5 with decay_epochs 2, epochs 4 and 5 follow the
    cosine from lr down to lr / 20 (its half-way value, then lr / 20), and 1 to 3 keep lr."""
    lr = 2e-3
    base = {"lr": lr, "max_windows": 8, "batch": 4, "val_stride": 200}
    train(args(tmp_path, epochs=3, **base))
    train(args(tmp_path, epochs=5, decay_epochs=2, **base), resume=True)
    log = load_checkpoint(tmp_path / "m.pt")["log"]
    assert [r["epoch"] for r in log] == [1, 2, 3, 4, 5]
    assert [r["lr"] for r in log] == pytest.approx([lr, lr, lr, (lr + lr / 20) / 2, lr / 20])


def test_speed_scaling_keeps_the_present_and_scales_every_displacement():
    from sattn.model.train import scale_speed

    wins = split_windows("hotel", "val", "sgan", 10)[:4]
    b = collate(wins)
    out = scale_speed(b, torch.Generator().manual_seed(0), 0.2)
    now = b.present[:, 7, :, None].float()
    centre = (b.positions[:, 7] * now).sum(1) / now.sum(1)  # (B, 2)
    seen = b.present[..., None].float()  # (absent positions stay 0)
    rel = (b.positions - centre[:, None, None]) * seen
    rel_out = (out.positions - centre[:, None, None]) * seen
    f = (rel_out * rel).sum((1, 2, 3)) / (rel * rel).sum((1, 2, 3))  # (B,) least squares
    assert ((f > 0.8) & (f < 1.2)).all() and f.std() > 0  # one factor per window, in range
    torch.testing.assert_close(rel_out, f[:, None, None, None] * rel, atol=1e-5, rtol=0)
    assert (out.positions[~b.present] == 0).all()
    assert torch.equal(out.present, b.present)


def test_init_starts_from_a_checkpoint_and_refits_the_relaxed_base(tmp_path: Path) -> None:
    modes = {**TINY, "head": "modes", "agent_frame": True, "modes": 3}
    first = args(tmp_path / "a", epochs=1, model=modes, arch="lstm")
    train(first)
    # epochs=0: nothing trained, so the weights are the checkpoint's, the anchors and base refit
    tuned = args(tmp_path / "b", epochs=0, model={**modes, "base": "relax"}, arch="lstm",
                 init=first.out)
    model = train_module.build_model(train_module.ModelConfig.from_dict(
        {**train_module.ModelConfig().to_dict(), "arch": "lstm", **tuned.model}))
    train_module.init_from(model, first.out)
    before = load_model(first.out).state_dict()
    for k, v in model.state_dict().items():
        if k != "modes_head.relax":
            torch.testing.assert_close(v, before[k])
    windows = split_windows("eth", "train", "sgan", 10)[:24]
    train_module.fit_model_anchors(model, windows)
    v_star, tau = model.modes_head.relax.tolist()
    assert 0.25 <= v_star <= 0.7 and tau >= 5  # fitted: on the grid of modes_train.fit_relax
    with pytest.raises(ValueError, match="does not fit"):  # another architecture's weights
        train_module.init_from(train_module.build_model(train_module.ModelConfig(
            **{**TINY, "head": "modes", "arch": "social-lstm"})), first.out)

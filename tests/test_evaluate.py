"""Evaluation: the JSON shape, the constant-velocity row, and a model that is CV at init."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sattn.cli import main
from sattn.model.checkpoint import save_checkpoint
from sattn.model.data import split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.metrics import ade_fde, constant_velocity
from sattn.model.network import ModelConfig, SocialAttention

TINY = ModelConfig(embed=8, edge_hidden=16, node_hidden=16, attn_dim=8)


def test_untrained_residual_model_equals_constant_velocity() -> None:
    torch.manual_seed(0)
    windows = split_windows("eth", "test", "sgan")
    r = evaluate_windows(SocialAttention(TINY).eval(), windows, samples=0)
    assert r["model"]["ade"] == pytest.approx(r["cv"]["ade"], abs=1e-5)
    assert r["model"]["n_peds"] == 181


def test_cv_row_matches_direct_computation() -> None:
    windows = split_windows("hotel", "test", "sgan")
    r = evaluate_windows(SocialAttention(TINY).eval(), windows, samples=0)
    ades = []
    for w in windows:
        obs = w.positions[:8].transpose(1, 0, 2)
        fut = w.positions[8:].transpose(1, 0, 2)
        pred = constant_velocity(obs, w.present[:8].T)
        ades.append(ade_fde(pred, fut, w.present[8:].T)[0])
    assert r["cv"]["ade"] == pytest.approx(float(np.concatenate(ades).mean()), rel=1e-6)


def test_evaluate_command_writes_the_documented_json(tmp_path: Path) -> None:
    torch.manual_seed(0)
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, SocialAttention(TINY), fold="eth")
    out = tmp_path / "r.json"
    rc = main(["evaluate", "--fold", "eth", "--model", str(ckpt), "--samples", "3",
               "--json", str(out)])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["protocol"] == "sgan" and r["samples"] == 3
    assert list(r["folds"]["eth"]) == ["social-attention", "cv"]  # the checkpoint's arch
    m = r["folds"]["eth"]["social-attention"]
    calibration = {f"in{r}_{t}s" for r in (1, 2) for t in ("1.2", "2.4", "4.8")}
    model_keys = {"ade", "fde", "min_ade", "min_fde", "min_ade_field", "min_fde_field", "nll",
                  *calibration}
    assert set(m) == {*model_keys, "n_peds"} and m["n_peds"] == 181
    assert m["min_ade_field"] == m["min_ade"] and m["min_fde_field"] <= m["min_fde"]
    assert 0 <= m["in1_4.8s"] <= m["in2_4.8s"] <= 1
    assert m["min_ade"] > 0 and m["min_fde"] > 0
    assert r["mean"]["social-attention"]["ade"] == m["ade"]  # one fold: its mean is itself
    assert set(r["folds"]["eth"]["cv"]) == {"ade", "fde", "n_peds"}
    assert set(r["mean"]["social-attention"]) == model_keys
    assert set(r["mean"]["cv"]) == {"ade", "fde"}


def test_evaluate_gives_one_entry_per_architecture(tmp_path: Path) -> None:
    """Each architecture with its shipped leave-one-out checkpoint, next to cv."""
    out = tmp_path / "r.json"
    rc = main(["evaluate", "--fold", "eth", "--arch", "lstm", "social-lstm", "social-attention",
               "--samples", "0", "--stride", "4", "--json", str(out)])
    assert rc == 0
    r = json.loads(out.read_text())
    entry = r["folds"]["eth"]
    assert list(entry) == ["lstm", "social-lstm", "social-attention", "cv"]
    assert len({entry[a]["ade"] for a in ("lstm", "social-lstm", "social-attention")}) == 3
    assert all(entry[a]["n_peds"] == entry["cv"]["n_peds"] for a in entry)
    assert list(r["mean"]) == ["lstm", "social-lstm", "social-attention", "cv"]


def test_evaluate_refuses_a_checkpoint_of_another_arch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, SocialAttention(TINY), fold="eth")
    rc = main(["evaluate", "--fold", "eth", "--model", str(ckpt), "--arch", "lstm"])
    assert rc == 2
    assert "holds a social-attention model, not lstm" in capsys.readouterr().err


def test_paper_protocol_scores_more_pedestrians() -> None:
    r = evaluate_windows(SocialAttention(TINY).eval(), split_windows("eth", "test", "paper"),
                         samples=2)
    assert r["model"]["n_peds"] > 181
    assert r["model"]["min_ade"] > 0


def test_missing_checkpoint_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    rc = main(["evaluate", "--fold", "eth", "--model", str(tmp_path / "none.pt")])
    assert rc == 2
    assert "no checkpoint" in capsys.readouterr().err

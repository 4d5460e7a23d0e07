"""Evaluation: the JSON shape, the scored count and constant-velocity row against a direct
computation from the files, and a model that is CV at init."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from sattn.model.checkpoint import default_checkpoint, load_levels, load_model, save_checkpoint
from sattn.model.data import DataRoot, split_windows
from sattn.model.evaluate import evaluate_windows
from sattn.model.network import ModelConfig, SocialAttention

from sattn.cli import main

TINY = ModelConfig(embed=8, edge_hidden=16, node_hidden=16, attn_dim=8)


def test_untrained_residual_model_equals_constant_velocity() -> None:
    torch.manual_seed(0)
    windows = split_windows("eth", "test", "sgan")
    r = evaluate_windows(SocialAttention(TINY).eval(), windows, samples=0)
    assert r["model"]["ade"] == pytest.approx(r["cv"]["ade"], abs=1e-5)
    assert r["model"]["n_peds"] == 181


def direct_cv(fold: str, protocol: str, stride: int) -> tuple[int, float, float]:
    """Scored pedestrians and constant-velocity ADE/FDE of a fold's test split, straight from
    the `frame ped x y` rows: windows of 20 consecutive frame ids, one every `stride`; sgan
    scores those seen in all 20 (windows with at least 2), paper those seen in the first 8 and
    in the last 12."""
    root = DataRoot.open()
    ades, fdes = [], []
    for rel in root.files(fold, "test"):
        tracks: dict[float, dict[float, tuple[float, float]]] = {}
        for line in root.read(rel).splitlines():
            if line.strip():
                f, p, x, y = (float(v) for v in line.split())
                tracks.setdefault(p, {})[f] = (x, y)
        frames = sorted({f for tr in tracks.values() for f in tr})
        for s in range(0, len(frames) - 19, stride):
            win = frames[s:s + 20]
            seen = {p: [f in tr for f in win] for p, tr in tracks.items()}
            if protocol == "sgan":
                scored = [p for p, m in seen.items() if all(m)]
                if len(scored) < 2:
                    continue
            else:
                scored = [p for p, m in seen.items() if any(m[:8]) and any(m[8:])]
            for p in scored:
                tr = tracks[p]
                last = np.array(tr[win[7]])
                vel = last - np.array(tr[win[6]]) if win[6] in tr else np.zeros(2)
                errs = [float(np.hypot(*(last + (k + 1) * vel - np.array(tr[f]))))
                        for k, f in enumerate(win[8:]) if f in tr]
                ades.append(np.mean(errs))
                fdes.append(errs[-1])
    return len(ades), float(np.mean(ades)), float(np.mean(fdes))


@pytest.mark.parametrize("fold, protocol, stride, count", [
    ("hotel", "sgan", 1, 1053),  # (the Social-GAN count)
    ("eth", "paper", 3, 1665),  # (as first computed)
])
def test_scored_count_and_cv_row_match_a_direct_computation(
    fold: str, protocol: str, stride: int, count: int
) -> None:
    n, ade, fde = direct_cv(fold, protocol, stride)
    assert n == count
    windows = split_windows(fold, "test", protocol, stride)  # type: ignore[arg-type]
    r = evaluate_windows(SocialAttention(TINY).eval(), windows, samples=0)
    assert r["cv"]["n_peds"] == r["model"]["n_peds"] == n
    assert r["cv"]["ade"] == pytest.approx(ade, rel=1e-5)
    assert r["cv"]["fde"] == pytest.approx(fde, rel=1e-5)
    # an untrained residual model is constant velocity under either protocol
    assert r["model"]["ade"] == pytest.approx(ade, rel=1e-5)
    assert r["model"]["fde"] == pytest.approx(fde, rel=1e-5)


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
    windows = split_windows("eth", "test", "sgan", stride=4)
    for arch in ("lstm", "social-lstm", "social-attention"):  # each its own checkpoint
        path = default_checkpoint("eth", arch)  # (with its conformal factors, if it has any)
        want = evaluate_windows(load_model(path), windows, samples=0, levels=load_levels(path))
        assert entry[arch] == pytest.approx(want["model"], rel=1e-9)
        assert entry["cv"] == pytest.approx(want["cv"], rel=1e-9)
    assert list(r["mean"]) == ["lstm", "social-lstm", "social-attention", "cv"]


def test_evaluate_refuses_a_checkpoint_of_another_arch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, SocialAttention(TINY), fold="eth")
    rc = main(["evaluate", "--fold", "eth", "--model", str(ckpt), "--arch", "lstm"])
    assert rc == 2
    assert "holds a social-attention model, not lstm" in capsys.readouterr().err


def test_missing_checkpoint_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    rc = main(["evaluate", "--fold", "eth", "--model", str(tmp_path / "none.pt")])
    assert rc == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_evaluate_scores_any_crowd_file_as_it_scores_a_fold(tmp_path: Path) -> None:
    """`sattn evaluate --scenes`: a file from elsewhere (here ETH's test file written with
    spaces, and twice under two names) scores as the fold does, per file and pooled."""
    torch.manual_seed(0)
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, SocialAttention(TINY), fold="eth")
    text = DataRoot.open(None).read("eth/test/biwi_eth.txt").replace("\t", " ")
    files = [tmp_path / "a.txt", tmp_path / "b.txt"]
    for f in files:
        f.write_text(text)
    fold, scenes = tmp_path / "fold.json", tmp_path / "scenes.json"
    assert main(["evaluate", "--fold", "eth", "--model", str(ckpt), "--samples", "0",
                 "--json", str(fold)]) == 0
    assert main(["evaluate", "--scenes", *map(str, files), "--model", str(ckpt), "--samples",
                 "0", "--json", str(scenes)]) == 0
    want = json.loads(fold.read_text())["folds"]["eth"]
    got = json.loads(scenes.read_text())
    assert list(got["scenes"]) == ["a.txt", "b.txt"]
    for who in ("social-attention", "cv"):
        for part in (got["scenes"]["a.txt"], got["all"]):
            assert part[who]["ade"] == pytest.approx(want[who]["ade"], abs=1e-6)
    assert got["all"]["cv"]["n_peds"] == 2 * want["cv"]["n_peds"]
    with pytest.raises(SystemExit):
        main(["evaluate", "--fold", "eth", "--frame-s", "0.04"])


def test_scenes_in_map_coordinates_or_of_one_name_score_as_they_should(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A file in UTM-like coordinates (5e6 m, where float32 steps are half a metre) scores as
    the same file at the origin; two files of one name in two folders are both scored, each
    under its path; flags that go with the folds are refused with --scenes."""
    torch.manual_seed(0)
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, SocialAttention(TINY), fold="eth")
    rows = [line.split("\t") for line in
            DataRoot.open(None).read("hotel/test/biwi_hotel.txt").splitlines()[:1500]]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for where, dx, dy in (("a", 0.0, 0.0), ("b", 500_000.0, 5_000_000.0)):
        (tmp_path / where / "crowd.txt").write_text("".join(
            f"{f} {p} {float(x) + dx:.4f} {float(y) + dy:.4f}\n" for f, p, x, y in rows))
    out = tmp_path / "r.json"
    files = [str(tmp_path / w / "crowd.txt") for w in ("a", "b")]
    assert main(["evaluate", "--scenes", *files, "--model", str(ckpt), "--samples", "0",
                 "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert list(got["scenes"]) == files
    near, far = (got["scenes"][f] for f in files)
    for who in ("social-attention", "cv"):
        assert far[who]["ade"] == pytest.approx(near[who]["ade"], abs=1e-4)
    assert got["all"]["cv"]["n_peds"] == 2 * near["cv"]["n_peds"]
    for flags in (["--arch", "lstm"], ["--split", "val"], ["--fold", "eth"]):
        with pytest.raises(SystemExit, match=flags[0]):
            main(["evaluate", "--scenes", files[0], "--model", str(ckpt), *flags])


def test_a_file_at_another_frame_rate_is_pointed_to_frame_s() -> None:
    """Read frame by frame, a 25 fps file's walkers move a tenth as far per 0.4 s step."""
    from sattn.model.data import Scene, load_scene
    from sattn.model.evaluate import speed_warning

    hotel = load_scene("hotel/test/biwi_hotel.txt", DataRoot.open(None))
    assert speed_warning(hotel) is None
    for scale in (0.1, 3.0):  # (as slow as a 25 fps file's steps; three times ETH's pace)
        slow = Scene(hotel.name, hotel.frames, hotel.ped_ids, hotel.positions * scale)
        assert "--frame-s" in (speed_warning(slow) or "")

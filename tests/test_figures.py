"""plot-attention and attention-stats from the shipped checkpoints on the real test files."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from sattn.cli import main
from sattn.model.attention_stats import Pairs
from sattn.model.checkpoint import default_checkpoint
from sattn.model.data import OBS_LEN, split_windows
from sattn.model.figures import pick_scene

pytest.importorskip("matplotlib")


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def test_plot_attention_draws_the_given_pedestrian(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    w = split_windows("hotel", "test", "paper")[40]
    present = [int(i) for i, p in zip(w.ped_ids, w.present[OBS_LEN - 1], strict=True) if p]
    out = tmp_path / "fig.png"
    rc = main(["plot-attention", "--fold", "hotel", "--window", "40", "--agent",
               str(present[0]), "--out", str(out)])
    assert rc == 0
    assert out.stat().st_size > 10_000 and png_size(out) == (640, 640)
    info = json.loads(capsys.readouterr().out)
    assert info["window"] == 40 and info["agent"] == present[0]
    assert sorted(int(k) for k in info["weights"]) == present[1:]
    assert sum(info["weights"].values()) == pytest.approx(1.0, abs=1e-4)


def test_plot_attention_picks_the_pedestrian_of_a_window(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "fig.png"
    rc = main(["plot-attention", "--fold", "zara1", "--window", "100", "--case",
               "close-dynamic", "--out", str(out)])
    assert rc == 0 and png_size(out) == (640, 640)
    info = json.loads(capsys.readouterr().out)
    assert info["case"] == "close-dynamic" and info["score"] > 0


@pytest.mark.parametrize("args, message", [
    (["--agent", "3"], "--agent needs --window"),
    (["--window", "100000"], "--window must be in 0.."),
    (["--window", "40", "--agent", "99999"], "is not present at this window's present step"),
    (["--model", str(default_checkpoint("hotel", "lstm"))], "has no attention"),
])
def test_plot_attention_bad_arguments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    out = tmp_path / "fig.png"
    assert main(["plot-attention", "--fold", "hotel", "--out", str(out), *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_pick_scene_finds_the_case() -> None:
    # window 0, target 1: a stationary neighbour at 1 m and a mover at 6 m with more weight;
    # window 3, target 2: the same with less weight for the mover
    rows = [(0, 1, 0.3, 1.0, 0.0, 0.0), (0, 1, 0.7, 6.0, 0.5, 1.0),
            (3, 2, 0.6, 1.0, 0.0, 0.0), (3, 2, 0.4, 6.0, 0.5, 1.0)]
    a = np.array(rows)
    p = Pairs(a[:, 0].astype(int), a[:, 1].astype(int), np.arange(4), a[:, 2],
              np.full(4, 2), a[:, 3], a[:, 4], a[:, 5], np.full(4, 20), np.full(4, 1.0))
    window, target, score = pick_scene(p, "stationary-near-moving-far")
    assert (window, target) == (0, 1) and score == pytest.approx(0.7 / 0.3)
    with pytest.raises(ValueError, match="no scene here fits"):
        pick_scene(p, "uniform-far")


def test_attention_stats_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    js, fig = tmp_path / "a.json", tmp_path / "a.png"
    rc = main(["attention-stats", "--fold", "hotel", "--stride", "20", "--json", str(js),
               "--plot", str(fig)])
    assert rc == 0
    s = json.loads(js.read_text())["folds"]["hotel"]
    assert s["pairs"] > 100 and -1 <= s["spearman_distance"] <= 1
    assert fig.stat().st_size > 10_000
    assert "| hotel |" in capsys.readouterr().out


def test_the_cli_names_every_case() -> None:
    from sattn.cli import CASE_NAMES
    from sattn.model.figures import CASES

    assert tuple(CASES) == CASE_NAMES

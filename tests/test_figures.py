"""research/attention/attention.py plot and stats from the shipped checkpoints on the real test
files: the scene picked, the weights and tracks drawn and the statistics, each against an
independent computation."""

from __future__ import annotations

import copy
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from sattn.model.checkpoint import default_checkpoint, load_model
from sattn.model.data import OBS_LEN, Window, collate, split_windows
from sattn.model.evaluate import observable

from tests.script_loader import load_script
from tests.test_network import reference

Pairs = load_script("research/attention/attention_stats.py").Pairs
pick_scene = load_script("research/attention/figures.py").pick_scene
main = load_script("research/attention/attention.py").main

pytest.importorskip("matplotlib")


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """Every matplotlib figure closed during the test, kept to read what it shows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kept: list[Any] = []
    close = plt.close

    def keep(fig: Any = None) -> None:
        kept.append(fig)
        close(fig)

    monkeypatch.setattr(plt, "close", keep)
    return kept


def drawn(fig: Any) -> dict[str, Any]:
    """What plot_scene draws: circles (centre, radius), the red observed track, the labelled
    lines, the annotations and the title."""
    (ax,) = fig.axes
    return {
        "circles": sorted((tuple(c.center), c.radius) for c in ax.patches),
        "red": [ln.get_xydata() for ln in ax.lines
                if ln.get_color() == "tab:red" and ln.get_marker() == "o"],
        "lines": {ln.get_label(): ln.get_xydata() for ln in ax.lines
                  if not ln.get_label().startswith("_")},
        "texts": sorted(t.get_text() for t in ax.texts),
        "title": ax.get_title(),
    }


def reference_present(fold: str, window: Window) -> tuple[Window, Any, dict[int, Any]]:
    """The window's observable pedestrians, the fold's shipped model, and that model's outputs
    at the present step by the per-edge reference of tests/test_network (double precision):
    {agent: (mean, sigma, rho, weights over all agents)}. The rollout head's checkpoint: the
    reference is the paper's network, without the agent frame."""
    model = load_model(default_checkpoint(fold, head="rollout"))
    w = observable(window)
    b = collate([w])
    with torch.no_grad():
        ref = reference(copy.deepcopy(model).double(), b.positions[:, :OBS_LEN].double(),
                        b.present[:, :OBS_LEN])
    return w, model, ref[0][OBS_LEN - 1]


def test_plot_attention_draws_the_given_pedestrian(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], figures: list[Any]
) -> None:
    window = split_windows("hotel", "test", "paper")[40]
    w, model, ref = reference_present("hotel", window)
    ids = [int(i) for i in w.ped_ids]
    now = w.present[OBS_LEN - 1]
    present = [i for i, p in zip(ids, now, strict=True) if p]
    agent = present[0]
    v = ids.index(agent)
    out = tmp_path / "fig.png"
    rc = main(["plot", "--fold", "hotel", "--window", "40", "--agent", str(agent),
               "--head", "rollout", "--out", str(out)])
    assert rc == 0
    assert png_size(out) == (640, 640)
    info = json.loads(capsys.readouterr().out)
    assert info["window"] == 40 and info["agent"] == agent
    assert info["scene"] == "biwi_hotel" and info["present_step"] == window.start + OBS_LEN - 1
    # the weights are the model's attention of the agent at the present, as the reference has it
    weights = ref[v][3]
    assert sorted(int(k) for k in info["weights"]) == present[1:]
    for k, x in info["weights"].items():
        assert x == pytest.approx(float(weights[ids.index(int(k))]), abs=1e-5)
    # the figure: a circle of 3 m x weight around each neighbour's present position, labelled
    # when the weight is 0.01 or more; the agent's 8 observed positions in red; its predicted
    # most-likely rollout from the present on; its true future
    d = drawn(figures[-1])
    pos = w.positions[OBS_LEN - 1]
    circles = sorted((tuple(pos[ids.index(int(k))]), 3.0 * x) for k, x in info["weights"].items())
    assert len(d["circles"]) == len(circles) == 6
    for (c, r), (c_want, r_want) in zip(d["circles"], circles, strict=True):
        assert c == pytest.approx(c_want) and r == pytest.approx(r_want, abs=3e-5)
    assert d["texts"] == sorted(f"{x:.2f}" for x in info["weights"].values() if x >= 0.01)
    (red,) = d["red"]
    np.testing.assert_allclose(red, w.positions[:OBS_LEN, v])
    b = collate([w])
    with torch.no_grad():
        ml = model.rollout(*model.observe(b.positions[:, :OBS_LEN], b.present[:, :OBS_LEN]), 12)
    np.testing.assert_allclose(d["lines"]["predicted mean"][1:], ml.positions[0, :, v].numpy())
    np.testing.assert_allclose(ml.positions[0, 0, v].numpy(), ref[v][0].numpy(), atol=1e-5)
    np.testing.assert_allclose(d["lines"]["predicted mean"][0], pos[v])
    truth = w.positions[OBS_LEN - 1:][w.present[OBS_LEN - 1:, v], v]
    np.testing.assert_allclose(d["lines"]["true future"], truth)
    assert d["title"] == f"hotel test (biwi_hotel, step {info['present_step']}), window 40, " \
        f"pedestrian {agent}"


def test_plot_attention_with_the_modes_head_draws_its_most_likely_future_and_modes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], figures: list[Any]
) -> None:
    window = split_windows("hotel", "test", "paper")[40]
    w = observable(window)
    v = int(np.nonzero(w.present[OBS_LEN - 1])[0][0])
    agent = int(w.ped_ids[v])
    out = tmp_path / "fig.png"
    assert main(["plot", "--fold", "hotel", "--window", "40", "--agent", str(agent),
                 "--samples", "3", "--out", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    model = load_model(default_checkpoint("hotel"))  # the modes head
    b = collate([w])
    with torch.no_grad():
        state, last = model.observe(b.positions[:, :OBS_LEN], b.present[:, :OBS_LEN])
        modes = model.modes(state).by_probability()
    d = drawn(figures[-1])
    np.testing.assert_allclose(d["lines"]["predicted mean"][1:],
                               modes.most_likely(model.cfg.most_likely)[0, :, v].numpy(),
                               atol=1e-6)
    np.testing.assert_allclose(d["lines"]["most probable modes"][1:], modes.mean[0, 0, :, v],
                               atol=1e-6)
    for k, x in info["weights"].items():
        assert x == pytest.approx(float(last.attention[0, v, list(w.ped_ids).index(int(k))]),
                                  abs=1e-6)


def test_plot_attention_picks_the_pedestrian_of_a_window(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], figures: list[Any]
) -> None:
    """close-dynamic: among walking pedestrians (>= 0.3 m/s) seen in all 20 steps with at least
    3 neighbours, a moving one (>= 0.3 m/s) within 2 m and one over 4 m away: the best ratio of
    the near mover's weight to the largest far one's."""
    window = split_windows("zara1", "test", "paper")[100]
    w, _, ref = reference_present("zara1", window)
    seen, pos = w.present, w.positions.astype(np.float64)
    now = seen[OBS_LEN - 1]

    def speed(a: int) -> float:  # over the last (up to) 3 steps the pedestrian is seen in
        k = 0
        while k < 3 and seen[OBS_LEN - 2 - k, a]:
            k += 1
        return float(np.linalg.norm(pos[OBS_LEN - 1, a] - pos[OBS_LEN - 1 - k, a]) / (0.4 * k)
                     ) if k else float("nan")

    scores = {}
    for v in np.nonzero(now)[0]:
        nbrs = [u for u in np.nonzero(now)[0] if u != v]
        if not (seen[:, v].all() and speed(v) >= 0.3 and len(nbrs) >= 3):
            continue
        wts = ref[v][3]
        dist = {u: np.linalg.norm(pos[OBS_LEN - 1, u] - pos[OBS_LEN - 1, v]) for u in nbrs}
        near = [float(wts[u]) for u in nbrs if dist[u] < 2 and speed(u) >= 0.3]
        far = [float(wts[u]) for u in nbrs if dist[u] > 4]
        if near and far:
            scores[int(w.ped_ids[v])] = max(near) / max(far)
    assert len(scores) == 1  # one candidate in this window
    ((agent, score),) = scores.items()
    out = tmp_path / "fig.png"
    rc = main(["plot", "--fold", "zara1", "--window", "100", "--case",
               "close-dynamic", "--head", "rollout", "--out", str(out)])
    assert rc == 0 and png_size(out) == (640, 640)
    info = json.loads(capsys.readouterr().out)
    assert info["case"] == "close-dynamic" and info["agent"] == agent
    assert info["score"] == pytest.approx(score, rel=1e-4)
    d = drawn(figures[-1])
    (red,) = d["red"]
    np.testing.assert_allclose(red, w.positions[:OBS_LEN, list(w.ped_ids).index(agent)])
    assert d["title"].endswith(f"pedestrian {agent}\ncase close-dynamic: score {score:.2f}")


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
    assert main(["plot", "--fold", "hotel", "--out", str(out), *args]) == 2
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


def _ranks(x: np.ndarray) -> np.ndarray:
    """From 0; tied values get the mean of their ranks."""
    order = np.sort(x)
    lo, hi = np.searchsorted(order, x, "left"), np.searchsorted(order, x, "right")
    return (lo + hi - 1) / 2


def test_attention_stats_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], figures: list[Any]
) -> None:
    js, fig = tmp_path / "a.json", tmp_path / "a.png"
    rc = main(["stats", "--fold", "hotel", "--stride", "40", "--json", str(js),
               "--plot", str(fig)])
    assert rc == 0
    s = json.loads(js.read_text())["folds"]["hotel"]
    # the same from the windows observed in batches of one agent count (no padding; the
    # command pads groups of similar size): every ordered pair (v, u) present at the present
    # step, its distance, and the relative weight w * m
    model = load_model(default_checkpoint("hotel"))
    windows = [observable(w) for w in split_windows("hotel", "test", "paper", stride=40)]
    dist, rel, targets = [], [], 0
    for n in sorted({w.positions.shape[1] for w in windows}):
        group = [w for w in windows if w.positions.shape[1] == n]
        b = collate(group)
        with torch.no_grad():
            _, out = model.observe(b.positions[:, :OBS_LEN], b.present[:, :OBS_LEN])
        for i, w in enumerate(group):
            here = np.nonzero(w.present[OBS_LEN - 1])[0]
            p = w.positions[OBS_LEN - 1].astype(np.float64)
            for v in here:
                nbrs = [u for u in here if u != v]
                targets += bool(nbrs)
                for u in nbrs:
                    dist.append(np.linalg.norm(p[u] - p[v]))
                    rel.append(float(out.attention[i, v, u]) * len(nbrs))
    d, r = np.array(dist), np.array(rel)
    assert s["pairs"] == len(d) and s["targets"] == targets
    assert s["spearman_distance"] == pytest.approx(np.corrcoef(_ranks(d), _ranks(r))[0, 1],
                                                   abs=1e-4)
    edges = [0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, np.inf]
    counts = np.histogram(d, edges)[0]
    assert [b["n"] for b in s["by_distance"]] == counts.tolist()
    for b, lo, hi in zip(s["by_distance"], edges[:-1], edges[1:], strict=True):
        if b["n"]:
            assert b["mean"] == pytest.approx(r[(d >= lo) & (d < hi)].mean(), rel=1e-4)
    assert "| hotel |" in capsys.readouterr().out
    # the figure's distance panel draws the bins with at least 20 pairs
    assert png_size(fig) == (1300, 400)
    (line,) = figures[-1].axes[0].lines[:1]
    np.testing.assert_allclose(line.get_ydata(), [b["mean"] for b in s["by_distance"]
                                                  if b["n"] >= 20])

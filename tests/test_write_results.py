"""scripts/write_results.py: every verdict follows the numbers beside it, the pages' numbers come
from the JSON (results/, research/), and the committed RESULTS.md and its pages under results/
are what the script writes."""

from __future__ import annotations

import copy
import json
import re
import shutil
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from tests.script_loader import load_script

ROOT = Path(__file__).resolve().parent.parent


def _load_script() -> ModuleType:
    return load_script("scripts/write_results.py")


wr = _load_script()
T = wr.TARGETS


@pytest.fixture
def data(tmp_path: Path) -> Path:
    """A root holding a copy of the committed results/ and research/ (what the pages read)."""
    for folder in ("results", "research"):
        shutil.copytree(ROOT / folder, tmp_path / folder,
                        ignore=shutil.ignore_patterns("*.png", "*.py", "*.sh", "templates"))
    return tmp_path


def edit(root: Path, name: str, change: Any) -> None:
    """Rewrite root/NAME (a JSON file) with change applied to its data in place."""
    path = root / name
    obj = json.loads(path.read_text())
    change(obj)
    path.write_text(json.dumps(obj))


def bench_row(dtype: str, batch: int, agents: int, window: float, stream: float,
              pct: float) -> dict[str, Any]:
    return {"dtype": dtype, "batch": batch, "agents": agents, "step_ms": 1.0,
            "stream_ms": stream, "rollout_ms": 2.0, "window_ms": window, "window_gflop": 5.0,
            "gflops": pct, "matmul_gflops": 100.0, "pct_of_matmul": pct}


def fake_bench(window_fp32: float, window_bf16: float, stream_bf16: float, pct_fp32: float,
               pct_bf16: float) -> dict[str, Any]:
    return {"torch": "9.9", "threads": 3, "cpu_capability": "TEST", "rows": [
        bench_row("fp32", 1, 20, window_fp32, 40.0, pct_fp32),
        bench_row("fp32", 1, 50, 400.0, 300.0, pct_fp32 + 5),
        bench_row("bf16", 1, 20, window_bf16, stream_bf16, pct_bf16),
        bench_row("bf16", 1, 50, 300.0, 200.0, pct_bf16 + 5),
    ]}


def test_speed_verdicts_follow_the_numbers() -> None:
    bench = fake_bench(window_fp32=T["window_ms_fp32"] / 2, window_bf16=T["window_ms_bf16"] * 2,
                       stream_bf16=T["stream_ms_bf16"] / 2, pct_fp32=T["pct_of_matmul"] + 10,
                       pct_bf16=T["pct_of_matmul"] - 10)
    text = wr.speed_summary(bench)
    w32, w16 = T["window_ms_fp32"] / 2, T["window_ms_bf16"] * 2
    assert f"{w32:.0f} ms in fp32 (target {T['window_ms_fp32']:g} ms: met)" in text
    assert f"{w16:.0f} ms in bf16 (target {T['window_ms_bf16']:g} ms: not met)" in text
    assert f"(target {T['stream_ms_bf16']:g} ms: met)" in text
    assert f"{T['pct_of_matmul'] + 10:.0f} % of the same-run matmul in fp32 (target " \
           f"{T['pct_of_matmul']:g} %: met)" in text
    assert f"{T['pct_of_matmul'] - 10:.0f} % in bf16 (target {T['pct_of_matmul']:g} %: not " \
           "met)" in text
    assert "3 of 5 targets met." in text
    assert "not met" not in text.split("fp32 (target")[1].split(")")[0]

    every = fake_bench(1.0, 1.0, 1.0, 99.0, 99.0)
    assert "5 of 5 targets met." in wr.speed_summary(every)
    assert "not met" not in wr.speed_summary(every)
    none = fake_bench(999.0, 999.0, 999.0, 1.0, 1.0)
    assert "0 of 5 targets met." in wr.speed_summary(none)
    assert ": met" not in wr.speed_summary(none)


def test_bench_numbers_come_from_the_json(data: Path) -> None:
    def row(bench: dict[str, Any]) -> dict[str, Any]:
        return next(r for r in bench["rows"]
                    if (r["dtype"], r["batch"], r["agents"]) == ("fp32", 1, 20))

    def fake(bench: dict[str, Any]) -> None:
        bench.update(torch="9.9", threads=3, cpu_capability="TEST")
        row(bench).update(step_ms=1.0, stream_ms=40.0, rollout_ms=2.0, window_ms=123.4)

    edit(data, "results/bench.json", fake)
    modes = row(json.loads((data / "results/bench.json").read_text()))["stream_modes_ms"]
    pages = wr.pages(data)
    text = pages["results/speed.md"]
    assert "## Speed" in text and "| fp32 | 1 | 20 | 1.00 | 40.0 | 2.0 | 123.4 |" in text
    assert "torch 9.9, 3 threads, CPU capability TEST" in text
    assert "123 ms in fp32 (target 60 ms: not met)" in text
    assert f"streaming step at N = 20 (fp32) | {40.0 / modes:.1f}x |" in pages["RESULTS.md"]
    assert "batch 1, 3 torch\nthreads, CPU." in pages["RESULTS.md"]

    edit(data, "results/bench.json", lambda b: row(b).update(window_ms=45.6))
    text = wr.pages(data)["results/speed.md"]
    assert "| 45.6 |" in text and "123.4" not in text
    assert f"46 ms in fp32 (target {T['window_ms_fp32']:g} ms: met)" in text


def load_run(sessions: int, agents: int, batching: str, steps: float,
             p99: float | None) -> dict[str, Any]:
    return {"sessions": sessions, "agents": agents, "batching": batching, "offered": 100,
            "answered": 90, "errors": 0, "p50_ms": 1.0, "p99_ms": p99, "achieved_hz": 9.0,
            "steps_per_s": steps, "jobs_per_batch": 2.0, "model_ms": 3.0, "cpu_pct": 50.0,
            "needed_steps_per_s": sessions / 0.4}


def fake_load() -> dict[str, Any]:
    return {"torch": "9.9", "device": "cpu", "torch_threads": 2, "cpu_count": 7, "seconds": 10.0,
            "warm_up_s": 1.0, "drain_s": 2.0, "rate_hz": 10.0, "batch_wait_ms": 2.0,
            "max_batch_agents_on": 2048, "target_p99_ms": 100.0, "wall_s": 50.0, "results": [
                load_run(8, 4, "on", 20.0, 42.0), load_run(8, 4, "off", 5.0, 400.0),
                load_run(16, 2, "on", 30.0, 250.0), load_run(16, 2, "off", 10.0, None)],
            "capacity": [{"agents": 4, "batching": "on", "sessions": 8, "per_core": 1.1,
                          "p99_ms": 42.0, "failed_at": 10, "failed_p99_ms": 300.0,
                          "seconds": 6.0}],
            "calls": [{"path": "engine alone", "ms": 5.0}]}


def test_load_verdicts_follow_the_numbers(data: Path) -> None:
    load = fake_load()
    (data / "results/load.json").write_text(json.dumps(load))
    pages = wr.pages(data)
    text = pages["results/serving.md"]
    assert ("- 8 sessions x 4 pedestrians, batching on: 90 of 100 frames answered, 20.0 of the "
            "20 steps/s needed (100 %), p99 42.0 ms: the p99 < 100 ms target is met.") in text
    assert "batching off: 90 of 100 frames answered, 5.0 of the 20 steps/s needed (25 %), " \
           "p99 400.0 ms: the p99 < 100 ms target is not met." in text
    assert "p99 - ms: the p99 < 100 ms target is not met." in text  # no latency: not met
    assert "Batching on gives 4.0x the steps per second of batching off at 8 x 4 and 3.0x at " \
           "16 x 2 (steps/s is capped" in text
    assert "| 8 x 4 | off | 90 of 100 | 25 % | 400.0 | no |" in pages["RESULTS.md"]
    assert "| 16 x 2 | off | 90 of 100 | 25 % | - | no |" in pages["RESULTS.md"]
    assert "on 7 CPU cores (device cpu" in pages["RESULTS.md"]
    assert "| 16 x 2 | on | 90 of 100 | 75 % | 250.0 | no |" in pages["RESULTS.md"]

    load["target_p99_ms"] = 300.0
    (data / "results/load.json").write_text(json.dumps(load))
    pages = wr.pages(data)
    assert "| 16 x 2 | on | 90 of 100 | 75 % | 250.0 | yes |" in pages["RESULTS.md"]
    assert "p99 250.0 ms: the p99 < 300 ms target is met." in pages["results/serving.md"]


def test_capacity_and_window_lines_follow_the_numbers(data: Path) -> None:
    load = fake_load()
    load["results"].append({**load_run(1, 10, "on", 2.5, 60.0), "window_agents": 128,
                            "windows": 9, "window_p99_ms": 70.0})
    load["capacity"] = [
        {"agents": 10, "batching": "on", "sessions": 96, "per_core": 48.0, "p99_ms": 80.0,
         "failed_at": 112, "failed_p99_ms": 300.0, "seconds": 6.0},
        {"agents": 10, "batching": "off", "sessions": 24, "per_core": 12.0, "p99_ms": 90.0,
         "failed_at": 28, "failed_p99_ms": 900.0, "seconds": 6.0}]
    load["calls"] = [{"path": "engine alone", "ms": 5.0},
                     {"path": "SDK, gRPC", "ms": 7.5, "overhead_ms": 2.5}]
    (data / "results/load.json").write_text(json.dumps(load))
    pages = wr.pages(data)
    text = pages["results/serving.md"]
    assert "- 1 sessions x 10 pedestrians beside a 128-agent window every second (9 answered, " \
           "p99 70 ms), batching on:" in text
    assert "- 10 pedestrians per session, batching on: 96 sessions (48.0 per core), p99 80 ms; " \
           "112 missed it." in text
    assert "Batching on holds 4.0x at N = 10 the sessions of batching off." in text
    assert "| SDK, gRPC | 7.50 | 2.50 |" in text
    assert "96 sessions of 10 with batching on (48.0 per core) and 24 sessions of 10 with " \
           "batching off (12.0 per core)." in pages["RESULTS.md"]
    assert "| 1 x 10 + a 128-agent window | on |" in pages["RESULTS.md"]


def crowd_row(dtype: str, agents: int, dense: bool, stream: float, window: float
              ) -> dict[str, Any]:
    return {"dtype": dtype, "agents": agents, "graph": "dense" if dense else "8-nearest",
            "dense": dense, "edges": agents * 8, "stream_ms": stream, "window_ms": window,
            "window_gflop": 1.0, "gflops": 10.0, "matmul_gflops": 100.0, "pct_of_matmul": 10.0}


def test_crowd_targets_follow_the_neighbourhood_rows(data: Path) -> None:
    rows = [crowd_row("fp32", 20, True, 1.0, 1.0),  # dense rows never count
            crowd_row("fp32", 20, False, 4.0, 30.0), crowd_row("bf16", 20, False, 6.0, 10.0),
            crowd_row("fp32", 128, False, 9.0, 260.0), crowd_row("bf16", 128, False, 8.0, 240.0),
            crowd_row("fp32", 512, False, 20.0, 2000.0)]
    got = {what: (x, ok) for what, x, _, ok in wr.crowd_targets({"crowd": rows})}
    assert got["streaming step at N = 20 (fp32)"] == (4.0, True)  # the faster dtype
    assert got["window at N = 20 (fp32)"] == (30.0, False)  # fp32 only, over 25 ms
    assert got["window at N = 128 (bf16)"] == (240.0, True)
    assert got["window at N = 512 (fp32)"] == (2000.0, False)

    def fake(bench: dict[str, Any]) -> None:  # the same numbers in the committed run's rows
        bench["threads"] = 3
        for r in bench["crowd"]:
            r.update({(True, "fp32", 20): {"stream_ms": 1.0, "window_ms": 1.0},
                      (False, "fp32", 20): {"stream_ms": 4.0, "window_ms": 30.0},
                      (False, "bf16", 20): {"stream_ms": 6.0, "window_ms": 10.0},
                      (False, "fp32", 128): {"window_ms": 260.0},
                      (False, "bf16", 128): {"window_ms": 240.0},
                      (False, "fp32", 512): {"window_ms": 2000.0},
                      (False, "bf16", 512): {"window_ms": 2500.0},
                      }.get((r["dense"], r["dtype"], r["agents"]), {}))

    edit(data, "results/bench.json", fake)
    pages = wr.pages(data)
    text = pages["results/speed.md"]
    assert "## Crowd scale" in text and "2 of 4 met." in text
    assert "window at N = 512 (fp32) 2000.0 ms (at most 1500: not met)" in text
    assert "| window at N = 512 (fp32) | 2000.0 | at most 1500 | no |" in pages["RESULTS.md"]
    assert "| window at N = 20 (fp32) | 30.0 | at most 25 | no |" in pages["RESULTS.md"]
    assert "| bf16 over fp32, window at N = 512 (8-nearest) | 0.8x |" in pages["RESULTS.md"]
    assert "| streaming step at N = 20 (fp32) | 4.0 | at most 5 | yes |" in pages["RESULTS.md"]
    assert "batch 1, 3 torch\nthreads, CPU." in pages["RESULTS.md"]


def fold(sa_ade: float, cv_ade: float) -> dict[str, Any]:
    return {wr.SA: {"ade": sa_ade, "fde": 2 * sa_ade, "min_ade": sa_ade / 2,
                    "min_fde": sa_ade, "n_peds": 10},
            "cv": {"ade": cv_ade, "fde": 2 * cv_ade}}


def fake_eval(sa_ade: float, cv_ade: float) -> dict[str, Any]:
    folds = {"eth": fold(sa_ade, cv_ade), "hotel": fold(sa_ade, cv_ade)}
    return {"samples": 20, "folds": folds, "mean": wr.fold_mean(folds)}


def test_evaluation_verdicts_follow_the_numbers() -> None:
    below = fake_eval(0.4, 0.5)
    assert ": below constant velocity on both." in wr.verdict_line(below)
    assert "lower ADE on 2 of 2 folds" in wr.verdict_line(below)
    above = fake_eval(0.6, 0.5)
    assert ": not below constant velocity on both." in wr.verdict_line(above)
    assert "lower ADE on 0 of 2 folds (none)" in wr.verdict_line(above)

    tiny = wr.anchors_line(fake_eval(0.1, 0.5))
    assert "Our most-likely fold mean, 0.100/0.200, is below constant velocity" in tiny
    assert "above" not in tiny.split("Our most-likely")[1]
    huge = wr.anchors_line(fake_eval(3.0, 0.5))
    assert "Our most-likely fold mean, 3.000/6.000, is above constant velocity" in huge
    assert "below" not in huge.split("Our most-likely")[1]


def test_bf16_and_sampler_verdicts() -> None:
    bf16, fp32 = fake_eval(0.5, 0.6), fake_eval(0.5, 0.6)
    assert wr.bf16_line(bf16, fp32).endswith(": within it).")
    far = copy.deepcopy(fp32)
    far["mean"][wr.SA]["ade"] += 2 * wr.BF16_BAR_M
    assert wr.bf16_line(bf16, far).endswith(": over it).")
    good, bad = {"min_ade": 0.2, "min_fde": 0.4}, {"min_ade": 1.0, "min_fde": 3.0}
    assert wr.sampler_line(good, bad).startswith("The marginal sampler has the lower")
    assert wr.sampler_line(bad, good).startswith("The feedback sampler has the lower")
    assert wr.sampler_line({"min_ade": 0.2, "min_fde": 9.0}, bad).startswith("Neither")


def ckpt(arch: str, wall_s: float) -> dict[str, Any]:
    return {"name": f"{arch}/eth.pt", "config": {"arch": arch}, "fold": "eth", "val": {},
            "log": [{"wall_s": wall_s / 2}, {"wall_s": wall_s}],
            "train_args": {"epochs": 2, "threads": 1}}


def test_training_times_come_from_the_checkpoints() -> None:
    rows = [ckpt(wr.LSTM, 60.0), ckpt(wr.SLSTM, 120.0), ckpt(wr.SA, 1200.0)]
    line = wr.training_times(rows)
    assert line.startswith("With the rollout head, 2 epochs of fold eth took 1.0 min (LSTM), "
                           "2.0 min (Social LSTM) and 20 min (Social Attention) here, 1 torch "
                           "thread each")
    modes = [{**r, "config": {**r["config"], "head": "modes"}, "log": r["log"][:1]}
             for r in rows]  # the modes head's checkpoints win over the rollout's
    assert wr.training_times(rows + modes).startswith(
        "With the modes head, 1 epochs of fold eth took 0.5 min (LSTM)")
    assert line.endswith("Social Attention took 20 and 10 times as long as LSTM and Social "
                         "LSTM respectively.")
    assert wr.training_times(rows[:1]) == ""


def test_no_references_to_documents_not_in_the_repository() -> None:
    texts = [(ROOT / "scripts/write_results.py").read_text(),
             *((ROOT / page).read_text() for page in wr.PAGES),
             *(p.read_text() for p in wr.TEMPLATES.glob("*.md"))]
    for missing in ("DESIGN.md", "the issue"):
        assert not any(missing in text for text in texts)


def test_every_link_of_the_pages_is_in_the_checkout() -> None:
    for page in [*wr.PAGES, "research/README.md"]:
        for target in re.findall(r"\]\(([^)#]+)\)", (ROOT / page).read_text()):
            assert (ROOT / page).parent.joinpath(target).resolve().exists(), (page, target)


@pytest.mark.skipif(not (ROOT / "model/checkpoints/all.pt").is_file(), reason="no checkpoints")
def test_committed_results_are_what_the_script_writes() -> None:
    rows = wr.checkpoint_rows()
    pages = wr.pages(ROOT, rows)
    assert set(pages) == set(wr.PAGES)
    for page, text in pages.items():
        assert (ROOT / page).read_text() == text, f"{page} is not what the script writes"


def test_the_headline_accuracy_follows_the_numbers(data: Path) -> None:
    def worse(r: dict[str, Any]) -> None:  # Social Attention far above CV on fold eth
        r["folds"]["eth"]["social-attention"].update(ade=9.0, fde=9.5)

    text = wr.pages(data)["RESULTS.md"]
    assert "below constant velocity in ADE on 4 of 5 folds" in text
    edit(data, "results/modes_sgan-eth.json", worse)
    text = wr.pages(data)["RESULTS.md"]
    assert "below constant velocity in ADE on 3 of 5 folds" in text
    mean = wr.modes_results("sgan", data)["mean"][wr.SA]
    assert mean["ade"] > 2 and f"| Social Attention, modes head (served) | {mean['ade']:.3f} |" \
        in text
    assert f"- Most-likely {mean['ade']:.3f}/{mean['fde']:.3f}: " in text
    assert "above constant velocity" in text.split("- Most-likely")[1].split("\n")[0]


def modes_entry(ade: float, b20: float, in1: float = 0.39, in2: float = 0.86) -> dict[str, Any]:
    cal = {f"in{k}_{t}": (in1 if k == 1 else in2) for k in (1, 2) for t in wr.CAL_STEPS}
    return {"ade": ade, "fde": 2 * ade, "min_ade": b20, "min_fde": 2.2 * b20,
            "min_ade_field": b20, "min_fde_field": 1.8 * b20, "nll": -1.5, **cal, "n_peds": 10}


def write_modes(root: Path, sa: float, sa_b20: float, anchors_b20: float, **cal: float) -> None:
    res = root / "results"
    res.mkdir(exist_ok=True)
    for name, who, ade, b20 in (("modes", wr.SA, sa, sa_b20),
                                ("anchors", wr.LSTM, 0.52, anchors_b20),
                                ("anchors_relaxed", wr.LSTM, 0.515, anchors_b20),
                                ("rollout", wr.SA, 0.51, 0.3)):
        folds = {f: {who: modes_entry(ade, b20, **(cal if name == "modes" else {})),
                     "cv": {"ade": 0.52, "fde": 1.1, "n_peds": 10}} for f in ("eth", "hotel")}
        (res / f"{name}_sgan.json").write_text(json.dumps(
            {"samples": 20, "folds": folds, "mean": wr.fold_mean(folds)}))


def test_modes_verdicts_follow_the_numbers(tmp_path: Path) -> None:
    write_modes(tmp_path, 0.45, 0.2, 0.21)
    r = wr.modes_results("sgan", tmp_path)
    assert set(r["mean"]) == {wr.SA, "cv", wr.ANCHORS_KEY, wr.ROLLOUT_KEY, wr.PRIOR_KEY}
    text = "\n".join(wr.modes_verdicts(r))
    assert "Most-likely 0.450/0.900 against the bar 0.50/1.08: met" in text
    assert "below constant velocity in ADE on 2 of 2 folds" in text
    assert "lower in all three of ADE, FDE (field) and FDE (ours)" in text
    assert "ADE -0.010 m" in text
    assert "0.200/0.360 against the bar 0.23/0.40: met" in text
    assert "The aim (0.47/0.90 most-likely, 0.21/0.32 best-of-20): reached for most-likely ADE, most-likely FDE and best-of-20 ADE" in text  # noqa: E501
    assert "calibrated" in wr.calibration_table(r)
    assert "within 10 points" in wr.calibration_note(r)
    assert "too wide at both radii" in wr.calibration_note(
        {"mean": {wr.SA: {"in1_4.8s": 0.6, "in2_4.8s": 0.95}}})

    write_modes(tmp_path, 0.53, 0.25, 0.21, in1=0.6, in2=0.8)
    r = wr.modes_results("sgan", tmp_path)
    text = "\n".join(wr.modes_verdicts(r))
    assert "against the bar 0.50/1.08: not met" in text
    assert "on 0 of 2 folds (none; at least 3 wanted: not met)" in text
    assert "lower in none of" in text and "0.23/0.40: not met" in text
    assert "heavy-tailed" in wr.calibration_note(r)
    assert "| Social Attention, rollout head | 0.510 |" in wr.modes_table(r)
    assert "| Social Attention | 0.530 | 1.060 |" in wr.modes_table(r)


def test_levels_verdict_follows_the_pooled_numbers() -> None:
    keys = [f"level{p:g}_{t}" for p in wr.LEVELS for t in wr.CAL_STEPS]
    sigma = {f"in{j}_{t}": 0.5 for j in (1, 2) for t in wr.CAL_STEPS}

    def result(small: float, big: float) -> dict[str, Any]:
        """Two folds: one of 100 pedestrians, one of 300, each at its level plus an offset."""
        folds = {f: {wr.SA: {**sigma, "n_peds": n, **{k: float(k[5:].split("_")[0]) + d
                                                      for k in keys}}}
                 for f, n, d in (("eth", 100, small), ("univ", 300, big))}
        return {"folds": folds, "mean": wr.fold_mean(folds)}

    held = wr.level_fields(result(-0.08, 0.02))  # pooled: level - 0.005
    assert "in 9 of 9 cells" in held["levels_verdict"] and "; not" not in held["levels_verdict"]
    assert "| **pooled** | 49.5 % |" in held["levels"]
    off = wr.level_fields(result(-0.2, 0.02))  # pooled: level - 0.035
    assert "in 0 of 9 cells; not 46.5 % for p = 0.5 at 1.2 s" in off["levels_verdict"]
    assert "| **mean of folds** | 41.0 % |" in off["levels"]

"""Model speed. Two tables from one run:

- crowd scale, the served head (modes): ms per streaming step (one step plus the head) and per
  window (8 steps plus the head) from N = 5 to 512 agents, batch 1, all pairs ("dense") against
  neighbourhoods (each pedestrian's k nearest within R, as the served checkpoint sets them),
  with GFLOP/s against a same-run matmul of the spatial edgeRNN's shape, in fp32 and bf16;
- the paper's rollout head: ms per step, per 12-step rollout and per 8+12 window, batch 1 and
  32, N up to 50, with the modes head's step and window beside it.

`run_bench` prints a Markdown table and, given `json_path`, writes the same numbers as JSON
({"torch", "threads", "cpu_capability", "rows": [...]}, one row per dtype, batch and agent
count); `format_table` renders that JSON as the table, so the printed table and the one in
results/speed.md (scripts/write_results.py) are the same text.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import torch
from sattn.model.network import ModelConfig, SocialAttention
from tqdm import tqdm

__all__ = ["CROWD_TARGETS", "TARGETS", "TARGET_AGENTS", "crowd_flops", "crowd_rows",
           "crowd_targets", "format_crowd_row", "format_crowd_table", "format_head",
           "format_row", "format_table", "run_bench", "step_flops"]

# Crowd-scale targets (ms at most, batch 1; the served head, its neighbourhoods): (what, dtype
# or "any" for the faster of fp32 and bf16, agents, column, ms).
CROWD_TARGETS = (("streaming step", "any", 20, "stream_ms", 5.0),
                 ("window", "fp32", 20, "window_ms", 25.0),
                 ("window", "any", 128, "window_ms", 250.0),
                 ("window", "any", 512, "window_ms", 1500.0))
CROWD_HEADER = ("| dtype | N | graph | edges/step | stream step+modes ms | window(8)+modes ms "
                "| window GFLOP | GFLOP/s | matmul GFLOP/s | % of matmul "
                "| dense / neighbourhoods |")
CROWD_RULE = "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"

# The speed targets results/speed.md checks the bench against, at batch 1 and N = 20 agents: a whole
# 8+12 window in fp32 and in bf16, and a streaming step plus its 12-step rollout in bf16 (ms,
# at most); and, at N >= 20, the achieved rate as a share of the same-run matmul (%, at least).
TARGETS = {"window_ms_fp32": 60.0, "window_ms_bf16": 25.0, "stream_ms_bf16": 15.0,
           "pct_of_matmul": 60.0}
TARGET_AGENTS = 20  # the N of the ms targets (batch 1) and the least N of the % target

HEADER = ("| dtype | B | N | step ms | stream step+rollout ms | rollout(12) ms | window(8+12) ms "
          "| window GFLOP | GFLOP/s | matmul GFLOP/s | % of matmul | stream step+modes ms "
          "| window(8)+modes ms |")
RULE = "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"


def step_flops(cfg: ModelConfig, batch: int, agents: int) -> float:
    """Multiply-adds x 2 of one step (all agents present), counting the matmuls only."""
    n, e, h, hn, d = agents, cfg.embed, cfg.edge_hidden, cfg.node_hidden, cfg.attn_dim
    edges = n * n
    spatial = edges * (2 * e + (e + h) * 4 * h)
    temporal = n * (2 * e + (e + h) * 4 * h)
    attention = n * h * d + edges * (h * d + d + h)
    node = n * (2 * e + 2 * h * e + (2 * e + hn) * 4 * hn + hn * 5)
    return 2.0 * batch * (spatial + temporal + attention + node)


def crowd_flops(cfg: ModelConfig, agents: int, edges: int) -> float:
    """Multiply-adds x 2 of a window (8 steps of `edges` spatial edges, all agents present, plus
    one pass of the modes head), counting the matmuls only."""
    n, e, h, hn, d = agents, cfg.embed, cfg.edge_hidden, cfg.node_hidden, cfg.attn_dim
    spatial = edges * (2 * e + (e + h) * 4 * h)
    temporal = n * (2 * e + (e + h) * 4 * h)
    attention = n * h * d + edges * (h * d + d + h)
    node = n * (2 * e + 2 * h * e + (2 * e + hn) * 4 * hn + hn * 5)
    hid, k, s = cfg.mode_hidden, cfg.modes, 12
    head = n * ((hn + 3) * hid + hid * hid + hid * (k + k * s * 5 + s * 2))
    return 2.0 * (8 * (spatial + temporal + attention + node) + head)


_DEVICE = torch.device("cpu")  # where run_bench measures (--device)


def _sync() -> None:
    if _DEVICE.type == "cuda":
        torch.cuda.synchronize(_DEVICE)


def _time(call: Callable[[], Any], repeats: int, budget_s: float = 3.0) -> float:
    """Median seconds of call() over up to `repeats` runs (fewer once budget_s is spent); on a
    GPU each run waits for the device."""
    def fn() -> None:
        call()
        _sync()

    fn()  # warm-up
    times: list[float] = []
    start = time.perf_counter()
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
        if time.perf_counter() - start > budget_s:
            break
    return sorted(times)[len(times) // 2]


def _scene(b: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """20 steps of b crowds of n walkers, all present: positions (b, 20, n, 2), present. They
    walk at about 1.5 m/s, spread over a square of about 1.5 m^2 per walker."""
    g = torch.Generator().manual_seed(n)
    side = (1.5 * n) ** 0.5
    heading = torch.randn(b, 1, n, 2, generator=g) * 0.5
    pos = torch.cumsum(heading + torch.randn(b, 20, n, 2, generator=g) * 0.05, 1)
    pos = pos + side * torch.rand(b, 1, n, 2, generator=g)
    return pos.to(_DEVICE), torch.ones(b, 20, n, dtype=torch.bool, device=_DEVICE)


def _autocast(bf16: bool) -> Any:
    if not bf16:
        return contextlib.nullcontext()
    return torch.autocast(_DEVICE.type, dtype=torch.bfloat16)


def _measure(
    model: SocialAttention, b: int, n: int, bf16: bool, repeats: int
) -> tuple[float, float, float, float]:
    """Seconds for one step, a 12-step rollout, a step plus its rollout, and a whole window."""
    pos, present = _scene(b, n)
    with torch.inference_mode(), _autocast(bf16):
        state, out = model.observe(pos[:, :8], present[:, :8])

        def step() -> None:
            model.step(state, pos[:, 8], present[:, 8])

        def rollout() -> None:
            model.rollout(state, out, 12)

        def stream() -> None:
            s, o = model.step(state, pos[:, 8], present[:, 8])
            model.rollout(s, o, 12)

        def window() -> None:
            s, o = model.observe(pos[:, :8], present[:, :8])
            model.rollout(s, o, 12)

        return (_time(step, repeats), _time(rollout, repeats), _time(stream, repeats),
                _time(window, repeats))


def _measure_modes(
    model: SocialAttention, b: int, n: int, bf16: bool, repeats: int
) -> tuple[float, float]:
    """The modes head's seconds for a step plus the head, and 8 observed steps plus it."""
    pos, present = _scene(b, n)
    with torch.inference_mode(), _autocast(bf16):
        state, _ = model.observe(pos[:, :8], present[:, :8])

        def stream() -> None:
            model.modes(model.step(state, pos[:, 8], present[:, 8])[0])

        def window() -> None:
            model.modes(model.observe(pos[:, :8], present[:, :8])[0])

        return _time(stream, repeats), _time(window, repeats)


def _measure_crowd(model: SocialAttention, n: int, bf16: bool, repeats: int
                   ) -> tuple[float, float, int]:
    """The modes head, batch 1: seconds for a streaming step plus the head and for a window (8
    observed steps plus the head); and the spatial edges of the last step."""
    pos, present = _scene(1, n)
    budget = 3.0 if n <= 128 else 1.0  # the dense N = 512 window takes seconds: one run
    with torch.inference_mode(), _autocast(bf16):
        state, _ = model.observe(pos[:, :8], present[:, :8])
        after, out = model.step(state, pos[:, 8], present[:, 8])
        edges = int(after.edge_to.lt(n).sum()) if after.edge_to is not None else n * n

        def stream() -> None:
            model.modes(model.step(state, pos[:, 8], present[:, 8])[0])

        def window() -> None:
            model.modes(model.observe(pos[:, :8], present[:, :8])[0])

        return (_time(stream, repeats, budget), _time(window, repeats if n <= 128 else 1, budget),
                edges)


def _out(line: str = "") -> None:
    """A line of the printed tables (stdout), written around the progress bar (stderr)."""
    tqdm.write(line, file=sys.stdout)
    sys.stdout.flush()


def crowd_rows(agents: Sequence[int], repeats: int, neighbours: int, radius_m: float,
               dense_max: int, bar: tqdm | None = None) -> list[dict[str, Any]]:
    """One row per dtype, N and graph (dense up to dense_max agents), printed as it comes (and
    counted on bar)."""
    torch.manual_seed(0)
    base = ModelConfig(head="modes", agent_frame=True)
    dense = SocialAttention(base).eval().to(_DEVICE)
    sparse = SocialAttention(ModelConfig(**{**base.to_dict(), "neighbours": neighbours,
                                            "radius_m": radius_m})).eval().to(_DEVICE)
    sparse.load_state_dict(dense.state_dict())
    cfg = base
    rows: list[dict[str, Any]] = []
    for bf16 in (False, True):
        dtype = torch.bfloat16 if bf16 else torch.float32
        for n in agents:
            mine: list[dict[str, Any]] = []
            for graph, model in (("dense", dense), (f"{neighbours}-nearest"
                                 + (f" within {radius_m:g} m" if radius_m > 0 else ""), sparse)):
                if graph == "dense" and n > dense_max:
                    continue
                t_stream, t_win, edges = _measure_crowd(model, n, bf16, repeats)
                a = torch.randn(max(edges, 1), cfg.embed + cfg.edge_hidden).to(_DEVICE, dtype)
                w = torch.randn(cfg.embed + cfg.edge_hidden, 4 * cfg.edge_hidden).to(_DEVICE,
                                                                                     dtype)
                with torch.inference_mode():
                    t_mm = _time(partial(torch.matmul, a, w), max(repeats, 10), 1.0)
                mm_rate = 2 * a.shape[0] * a.shape[1] * w.shape[1] / t_mm / 1e9
                flops = crowd_flops(cfg, n, edges)
                row = {"dtype": "bf16" if bf16 else "fp32", "agents": n, "graph": graph,
                       "dense": graph == "dense", "edges": edges,
                       "stream_ms": 1e3 * t_stream, "window_ms": 1e3 * t_win,
                       "window_gflop": flops / 1e9, "gflops": flops / t_win / 1e9,
                       "matmul_gflops": mm_rate, "pct_of_matmul": 100 * flops / t_win / 1e9
                       / mm_rate}
                mine.append(row)
            if len(mine) == 2:
                mine[1]["speedup"] = mine[0]["window_ms"] / mine[1]["window_ms"]
            for row in mine:
                rows.append(row)
                _out(format_crowd_row(row))
                if bar is not None:
                    bar.update()
    return rows


def format_crowd_row(row: Mapping[str, Any]) -> str:
    ratio = f"{row['speedup']:.1f}x" if "speedup" in row else "-"
    return (f"| {row['dtype']} | {row['agents']} | {row['graph']} | {row['edges']} "
            f"| {row['stream_ms']:.1f} | {row['window_ms']:.1f} | {row['window_gflop']:.2f} "
            f"| {row['gflops']:.0f} | {row['matmul_gflops']:.0f} | {row['pct_of_matmul']:.0f} % "
            f"| {ratio} |")


def format_crowd_table(bench: Mapping[str, Any]) -> str:
    return "\n".join([CROWD_HEADER, CROWD_RULE,
                      *(format_crowd_row(r) for r in bench.get("crowd", []))])


def crowd_targets(bench: Mapping[str, Any]) -> list[tuple[str, float, float, bool]]:
    """Each CROWD_TARGETS entry the bench measured, on the neighbourhood rows: (what, ms,
    target ms, met)."""
    out = []
    for what, dtype, n, col, target in CROWD_TARGETS:
        got = [r for r in bench.get("crowd", []) if not r["dense"] and r["agents"] == n
               and (dtype == "any" or r["dtype"] == dtype)]
        if got:
            best = min(got, key=lambda r: r[col])
            out.append((f"{what} at N = {n} ({best['dtype']})", float(best[col]), target,
                        float(best[col]) <= target))
    return out


def format_head(bench: Mapping[str, Any]) -> str:
    """The line above the table: torch, threads, CPU capability (and the GPU's name)."""
    gpu = f", device {bench['device_name']}" if bench.get("device", "cpu") != "cpu" else ""
    return (f"torch {bench['torch']}, {bench['threads']} threads, "
            f"CPU capability {bench['cpu_capability']}{gpu}")


def format_row(row: Mapping[str, Any]) -> str:
    """One table row from one row of the JSON."""
    return (f"| {row['dtype']} | {row['batch']} | {row['agents']} | {row['step_ms']:.2f} "
            f"| {row['stream_ms']:.1f} | {row['rollout_ms']:.1f} "
            f"| {row['window_ms']:.1f} | {row['window_gflop']:.2f} | {row['gflops']:.0f} "
            f"| {row['matmul_gflops']:.0f} | {row['pct_of_matmul']:.0f} % "
            f"| {_ms(row.get('stream_modes_ms'))} | {_ms(row.get('window_modes_ms'))} |")


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def format_table(bench: Mapping[str, Any]) -> str:
    """The whole printed output (head line and table) from the JSON."""
    return "\n".join([format_head(bench), HEADER, RULE,
                      *(format_row(r) for r in bench["rows"])])


def run_bench(
    agents: Sequence[int] = (5, 10, 20, 50),
    batches: Sequence[int] = (1, 32),
    repeats: int = 5,
    threads: int = 0,
    json_path: str | Path | None = None,
    crowd: Sequence[int] = (5, 10, 20, 50, 128, 256, 512),
    neighbours: int | None = None,
    radius_m: float | None = None,
    dense_max: int = 512,
    device: str = "cpu",
) -> dict[str, Any]:
    """Print the crowd-scale table, then the rollout table (one row per dtype, batch and agent
    count); return (and, given json_path, write) the numbers as {"torch", "threads",
    "cpu_capability", "neighbours", "radius_m", "crowd", "rows"}. neighbours and radius_m
    default to the served checkpoint's."""
    global _DEVICE
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda asked for, but torch sees no CUDA device")
    _DEVICE = torch.device(device)
    if threads:
        torch.set_num_threads(threads)
    if neighbours is None or radius_m is None:
        from sattn.model.checkpoint import default_checkpoint, load_checkpoint
        served = ModelConfig.from_dict(load_checkpoint(default_checkpoint("all"))["config"])
        neighbours = served.neighbours if neighbours is None else neighbours
        radius_m = served.radius_m if radius_m is None else radius_m
    if neighbours <= 0:
        raise ValueError("the crowd bench needs neighbourhoods: give --neighbours K")
    head = {"torch": torch.__version__, "threads": torch.get_num_threads(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "device": str(_DEVICE),
            "device_name": (torch.cuda.get_device_name(_DEVICE) if _DEVICE.type == "cuda"
                            else "cpu"),
            "neighbours": neighbours, "radius_m": radius_m}
    # the progress, on stderr as training's: both tables, a row at a time
    bar = tqdm(total=2 * sum(1 + (n <= dense_max) for n in crowd) + 2 * len(batches) * len(agents),
               desc="bench model", unit="row", file=sys.stderr)
    for line in (format_head(head), "", CROWD_HEADER, CROWD_RULE):
        _out(line)
    crowd_table = crowd_rows(crowd, repeats, neighbours, radius_m, dense_max, bar) if crowd else []
    _out()
    torch.manual_seed(0)
    model = SocialAttention(ModelConfig()).eval().to(_DEVICE)
    modes = SocialAttention(ModelConfig(head="modes", agent_frame=True)).eval().to(_DEVICE)
    cfg = model.cfg
    rows: list[dict[str, Any]] = []
    bench: dict[str, Any] = {**head, "crowd": crowd_table, "rows": rows}
    _out(HEADER)
    _out(RULE)
    for bf16 in (False, True) if agents else ():
        dtype = torch.bfloat16 if bf16 else torch.float32
        for b in batches:
            for n in agents:
                t_step, t_roll, t_stream, t_win = _measure(model, b, n, bf16, repeats)
                t_stream_modes, t_win_modes = _measure_modes(modes, b, n, bf16, repeats)
                # the spatial edgeRNN's matmul, same shape, same dtype, same run
                a = torch.randn(b * n * n, cfg.embed + cfg.edge_hidden).to(_DEVICE, dtype)
                w = torch.randn(cfg.embed + cfg.edge_hidden, 4 * cfg.edge_hidden).to(_DEVICE,
                                                                                     dtype)
                with torch.inference_mode():
                    t_mm = _time(partial(torch.matmul, a, w), max(repeats, 10))
                mm_rate = 2 * a.shape[0] * a.shape[1] * w.shape[1] / t_mm / 1e9
                flops = 19 * step_flops(cfg, b, n)  # 8 observed + 11 fed-back steps
                rate = flops / t_win / 1e9
                row = {"dtype": "bf16" if bf16 else "fp32", "batch": b, "agents": n,
                       "step_ms": 1e3 * t_step, "stream_ms": 1e3 * t_stream,
                       "rollout_ms": 1e3 * t_roll, "window_ms": 1e3 * t_win,
                       "window_gflop": flops / 1e9, "gflops": rate, "matmul_gflops": mm_rate,
                       "pct_of_matmul": 100 * rate / mm_rate,
                       "stream_modes_ms": 1e3 * t_stream_modes,
                       "window_modes_ms": 1e3 * t_win_modes}
                rows.append(row)
                _out(format_row(row))
                bar.update()
    bar.close()
    if json_path is not None:
        Path(json_path).write_text(json.dumps(bench, indent=1) + "\n")
    return bench

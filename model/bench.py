"""Model speed: ms per step, per 12-step rollout and per 8+12 window, GFLOP/s against a same-run
matmul of the spatial edgeRNN's shape, in fp32 and bf16; and, beside them in the same run, the
modes head's streaming step (one step plus the head) and window (8 steps plus the head).

`run_bench` prints a Markdown table and, given `json_path`, writes the same numbers as JSON
({"torch", "threads", "cpu_capability", "rows": [...]}, one row per dtype, batch and agent
count); `format_table` renders that JSON as the table, so the printed table and the one in
RESULTS.md (scripts/write_results.py) are the same text.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import torch

from .network import ModelConfig, SocialAttention

__all__ = ["TARGETS", "TARGET_AGENTS", "format_head", "format_row", "format_table", "run_bench",
           "step_flops"]

# The speed targets RESULTS.md checks the bench against, at batch 1 and N = 20 agents: a whole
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


def _time(fn: Callable[[], Any], repeats: int, budget_s: float = 3.0) -> float:
    """Median seconds of fn() over up to `repeats` runs (fewer once budget_s is spent)."""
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
    """20 steps of b crowds of n walkers, all present: positions (b, 20, n, 2), present."""
    g = torch.Generator().manual_seed(n)
    pos = torch.cumsum(torch.randn(b, 20, n, 2, generator=g) * 0.4, 1)
    pos = pos + 5 * torch.randn(b, 1, n, 2, generator=g)
    return pos, torch.ones(b, 20, n, dtype=torch.bool)


def _autocast(bf16: bool) -> Any:
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()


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


def format_head(bench: Mapping[str, Any]) -> str:
    """The line above the table: torch, threads, CPU capability."""
    return (f"torch {bench['torch']}, {bench['threads']} threads, "
            f"CPU capability {bench['cpu_capability']}")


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
) -> dict[str, Any]:
    """Print one table row per dtype, batch and agent count; return (and, given json_path,
    write) the numbers as {"torch", "threads", "cpu_capability", "rows"}."""
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = SocialAttention(ModelConfig()).eval()
    modes = SocialAttention(ModelConfig(head="modes", agent_frame=True)).eval()
    cfg = model.cfg
    rows: list[dict[str, Any]] = []
    bench: dict[str, Any] = {"torch": torch.__version__, "threads": torch.get_num_threads(),
                             "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                             "rows": rows}
    print(format_head(bench))
    print(HEADER)
    print(RULE)
    for bf16 in (False, True):
        dtype = torch.bfloat16 if bf16 else torch.float32
        for b in batches:
            for n in agents:
                t_step, t_roll, t_stream, t_win = _measure(model, b, n, bf16, repeats)
                t_stream_modes, t_win_modes = _measure_modes(modes, b, n, bf16, repeats)
                # the spatial edgeRNN's matmul, same shape, same dtype, same run
                a = torch.randn(b * n * n, cfg.embed + cfg.edge_hidden).to(dtype)
                w = torch.randn(cfg.embed + cfg.edge_hidden, 4 * cfg.edge_hidden).to(dtype)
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
                print(format_row(row), flush=True)
    if json_path is not None:
        Path(json_path).write_text(json.dumps(bench, indent=1) + "\n")
    return bench

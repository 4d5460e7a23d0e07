"""Where a window's time goes, fp32 against bf16: the torch profiler's top operators for one
window (8 observed steps plus the modes head) of the served neighbourhood model, batch 1.

    python scripts/profile_window.py [--agents 512] > results/bf16_profile.md

It shows why bf16 speeds the whole window up less than it speeds the matmuls (aten::addmm):
the LSTM gates' elementwise work, the neighbour gathers and the dtype casts do not get faster.
"""

from __future__ import annotations

import argparse

import torch
from sattn.model.bench import _autocast, _scene
from sattn.model.network import ModelConfig, SocialAttention
from torch.profiler import ProfilerActivity, profile


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=512)
    p.add_argument("--neighbours", type=int, default=8)
    p.add_argument("--radius", type=float, default=6.0)
    p.add_argument("--rows", type=int, default=10)
    a = p.parse_args()
    torch.manual_seed(0)
    model = SocialAttention(ModelConfig(head="modes", agent_frame=True, neighbours=a.neighbours,
                                        radius_m=a.radius)).eval()
    pos, present = _scene(1, a.agents)
    print(f"# One window at N = {a.agents}, {a.neighbours}-nearest within {a.radius:g} m, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU capability "
          f"{torch.backends.cpu.get_cpu_capability()}\n")
    print("`python scripts/profile_window.py` (self CPU time per operator, one window after a "
          "warm-up).\n")
    totals = {}
    for bf16 in (False, True):
        with torch.inference_mode(), _autocast(bf16):
            model.modes(model.observe(pos[:, :8], present[:, :8])[0])
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                model.modes(model.observe(pos[:, :8], present[:, :8])[0])
        events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
        total = sum(e.self_cpu_time_total for e in events) / 1e3
        name = "bf16" if bf16 else "fp32"
        totals[name] = ({e.key: e.self_cpu_time_total / 1e3 for e in events}, total)
        print(f"## {name}: {total:.1f} ms\n")
        print("| operator | calls | self ms | share |\n|---|---:|---:|---:|")
        for e in events[:a.rows]:
            ms = e.self_cpu_time_total / 1e3
            print(f"| {e.key} | {e.count} | {ms:.1f} | {100 * ms / total:.0f} % |")
        print()
    (f32, t32), (b16, t16) = totals["fp32"], totals["bf16"]
    mm32, mm16 = f32.get("aten::addmm", 0.0), b16.get("aten::addmm", 0.0)
    print(f"bf16 makes the matmuls (aten::addmm) {mm32 / max(mm16, 1e-9):.1f}x as fast "
          f"({mm32:.1f} -> {mm16:.1f} ms) and the whole window {t32 / t16:.1f}x "
          f"({t32:.1f} -> {t16:.1f} ms): everything else, {t32 - mm32:.1f} ms in fp32 and "
          f"{t16 - mm16:.1f} ms in bf16 (elementwise gates, gathers, casts), does not gain.")


if __name__ == "__main__":
    main()

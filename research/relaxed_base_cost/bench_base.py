"""The relaxed base's cost: Social Attention's modes head on a window (8 observed steps, then
the head) with the constant-velocity base against the relaxed base and a calibrated Gaussian,
the same weights, interleaved in one process; median ms and the ratio.

    python research/relaxed_base_cost/bench_base.py [--agents 20 128] [--batches 1 32]
        [--json research/relaxed_base_cost/base_bench.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from sattn.model.network import ModelConfig, SocialAttention


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, nargs="+", default=[20, 128])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 32])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    cfg = ModelConfig(head="modes", agent_frame=True, neighbours=8, radius_m=6.0)
    cv = SocialAttention(cfg).eval()
    relaxed = SocialAttention(ModelConfig(**{**cfg.to_dict(), "base": "relax",
                                             "ellipse_scale": (0.5,) * 12})).eval()
    relaxed.load_state_dict({**cv.state_dict(), "modes_head.relax": torch.tensor([0.25, 50.0])})
    rows = []
    for n in a.agents:
        for b in a.batches:
            g = torch.Generator().manual_seed(0)
            pos = torch.cumsum(torch.rand(b, 8, n, 2, generator=g) * 0.8 - 0.4, 1) + \
                torch.rand(b, 1, n, 2, generator=g) * 2 * n ** 0.5
            present = torch.ones(b, 8, n, dtype=torch.bool)
            times: dict[str, list[float]] = {"cv": [], "relax": []}
            with torch.inference_mode():
                for i in range(a.repeats + 3):
                    for name, m in (("cv", cv), ("relax", relaxed))[:: 1 if i % 2 else -1]:
                        t0 = time.perf_counter()
                        modes = m.modes(m.observe(pos, present)[0])
                        modes.gaussian_about(modes.best, m.cfg.ellipse_scale)
                        if i >= 3:
                            times[name].append((time.perf_counter() - t0) * 1e3)
            r = {"agents": n, "batch": b, **{f"{k}_ms": statistics.median(v)
                                            for k, v in times.items()}}
            r["ratio"] = r["relax_ms"] / r["cv_ms"]
            rows.append(r)
            print(f"N {n:4d} batch {b:3d}: cv {r['cv_ms']:7.2f} ms, relaxed "
                  f"{r['relax_ms']:7.2f} ms ({r['ratio']:.3f}x)", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"threads": a.threads, "repeats": a.repeats, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()

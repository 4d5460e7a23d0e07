"""Resident memory per open session, at N pedestrians: S sessions fed 8 grid steps each through
a real server's core, then the process's resident memory against before (glibc trimmed both
times).

    python research/service/session_memory.py [--agents 10 50] [--sessions 200]

Prints one line per N: MiB per session and sessions per GiB.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from sattn.model.checkpoint import default_checkpoint  # noqa: E402
from sattn.service import memory  # noqa: E402
from sattn.service.core import Predictor  # noqa: E402
from sattn.service.engine import Engine  # noqa: E402
from sattn.service.settings import Settings  # noqa: E402
from sattn.service.soak import rss_mb  # noqa: E402
from sattn_client.types import Detection, Frame  # noqa: E402


async def measure(engine: Engine, agents: int, sessions: int) -> float:
    core = Predictor(engine, Settings(max_sessions=sessions + 10, max_agents=max(agents, 128)))
    await core.start()
    ids = [core.create_session().session_id for _ in range(sessions)]
    memory.trim()
    before = rss_mb()
    for k in range(8):
        for i, sid in enumerate(ids):
            dets = tuple(Detection(f"p{j}", 0.4 * k + (j % 10), float(j // 10 + 3 * i))
                         for j in range(agents))
            await core.push(sid, Frame(0.4 * k, dets))
    memory.trim()
    grown = rss_mb() - before
    for sid in ids:
        core.delete_session(sid)
    await core.stop()
    return grown / sessions


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, nargs="+", default=[10, 50])
    p.add_argument("--sessions", type=int, default=200)
    a = p.parse_args()
    engine = Engine.load(default_checkpoint("all"), "cpu")
    engine.warm_up()
    for n in a.agents:
        per = asyncio.run(measure(engine, n, a.sessions))
        print(f"N = {n}: {per:.3f} MiB per session ({a.sessions} sessions), "
              f"{1024 / per:.0f} sessions per GiB")


if __name__ == "__main__":
    main()

"""How soon SDK clients are back after their server restarts: REST, gRPC unary, gRPC stream.

Three clients push 10 Hz frames into their sessions; the server goes away for --down seconds
and a new one comes up on the same ports; prints, per client, whether it raised, how often it
healed, and the seconds from the new server being ready to its first answered frame.

    python scripts/bench_restart.py --down 10
"""

from __future__ import annotations

import argparse
import asyncio
import threading
import time
from collections.abc import Iterator
from typing import Any

from sattn.model.checkpoint import default_checkpoint
from sattn.service.engine import Engine
from sattn.service.server import Service
from sattn.service.settings import Settings
from sattn_client import Client, Detection, Frame


class _Server:
    """A Service on the given ports (0: free ones) in its own thread and event loop."""

    def __init__(self, engine: Engine, http_port: int = 0, grpc_port: int = 0) -> None:
        self.loop = asyncio.new_event_loop()
        threading.Thread(target=self.loop.run_forever, daemon=True).start()
        self.service = Service(Settings(host="127.0.0.1", http_port=http_port,
                                        grpc_port=grpc_port, log_level="warning", grace_s=0.5,
                                        drain_delay_s=0), engine)
        self._run(self.service.start())

    def _run(self, coro: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(60)

    def close(self) -> None:
        self._run(self.service.stop())
        self.loop.call_soon_threadsafe(self.loop.stop)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--down", type=float, default=10.0, help="seconds without a server")
    a = p.parse_args()
    engine = Engine.load(default_checkpoint("all"), "cpu")
    engine.warm_up()
    server = _Server(engine)
    ports = (server.service.http_port, server.service.grpc_port)
    end = [float("inf")]
    results: dict[str, tuple[str, int, list[float]]] = {}

    def frames() -> Iterator[Frame]:
        k = 0
        while time.monotonic() < end[0]:
            yield Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0),))
            k += 1
            time.sleep(0.1)

    def client(name: str, url: str, stream: bool) -> None:
        answered: list[float] = []
        try:
            with Client(url) as c:
                s = c.session()
                updates = s.stream(frames()) if stream else (s._push(f) for f in frames())
                for _ in updates:
                    answered.append(time.monotonic())
            results[name] = ("ok", s.healed, answered)
        except Exception as err:  # reported, not raised: the point is to see it
            results[name] = (f"raised {type(err).__name__}", 0, answered)

    urls = {"rest": (f"http://127.0.0.1:{ports[0]}", False),
            "grpc unary": (f"grpc://127.0.0.1:{ports[1]}", False),
            "grpc stream": (f"grpc://127.0.0.1:{ports[1]}", True)}
    threads = [threading.Thread(target=client, args=(n, u, st)) for n, (u, st) in urls.items()]
    for t in threads:
        t.start()
    time.sleep(2)
    server.close()
    time.sleep(a.down)
    server = _Server(engine, *ports)
    ready = time.monotonic()
    end[0] = ready + 8
    for t in threads:
        t.join()
    server.close()
    print(f"server down {a.down:g} s\n| client | outcome | healed | first answer after ready (s) |")
    print("|---|---|---:|---:|")
    for name, (outcome, healed, answered) in results.items():
        after = [t - ready for t in answered if t > ready]
        print(f"| {name} | {outcome} | {healed} | {after[0]:.2f} |" if after else
              f"| {name} | {outcome} | {healed} | - |")


if __name__ == "__main__":
    main()

"""Real servers on free ports, each in its own thread and event loop, serving all.pt."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Iterator
from typing import Any

import grpc
import httpx
import pytest
from sattn.model.checkpoint import default_checkpoint
from sattn.service.engine import Engine
from sattn.service.server import Service
from sattn.service.settings import Settings
from sattn_client.proto import predictor_pb2_grpc as pb_grpc


class Running:
    """A Service started on port 0 in a background event loop."""

    def __init__(self, settings: Settings, engine: Engine) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.service = Service(settings, engine)
        self.run(self.service.start())
        self.url = f"http://127.0.0.1:{self.service.http_port}"
        self.target = f"127.0.0.1:{self.service.grpc_port}"
        self.http = httpx.Client(base_url=self.url, timeout=30)
        self.channel = grpc.insecure_channel(self.target)
        self.grpc = pb_grpc.PredictorStub(self.channel)

    def run(self, coro: Any, timeout: float = 60) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    @property
    def core(self) -> Any:
        return self.service.core

    def metric(self, name: str) -> float:
        """The value of one sample of /metrics (0 when absent)."""
        for line in self.http.get("/metrics").text.splitlines():
            if line.startswith(name + " ") or line.startswith(name + "{"):
                return float(line.rsplit(" ", 1)[1])
        return 0.0

    def close(self) -> None:
        self.http.close()
        self.channel.close()
        self.run(self.service.stop())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(10)


def settings(**kw: Any) -> Settings:
    base: dict[str, Any] = {"http_port": 0, "grpc_port": 0, "host": "127.0.0.1",
                            "log_level": "warning", "drain_delay_s": 0}
    return Settings(**{**base, **kw})


@pytest.fixture(scope="session")
def engine() -> Engine:
    e = Engine.load(default_checkpoint("all"), "cpu")
    e.warm_up()
    return e


@pytest.fixture(scope="module")
def server(engine: Engine) -> Iterator[Running]:
    r = Running(settings(), engine)
    yield r
    r.close()


@pytest.fixture
def make_server(engine: Engine) -> Iterator[Callable[..., Running]]:
    started: list[Running] = []

    def make(**kw: Any) -> Running:
        r = Running(settings(**kw), engine)
        started.append(r)
        return r

    yield make
    for r in started:
        r.close()

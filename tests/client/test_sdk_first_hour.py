"""The SDK as a new user meets it in the first hour, against real servers: the async stream takes
what the sync one takes; a URL where nothing answers, or where the other wire does, fails at once
in one line that says what to do; a server that was reached and went away is still waited for."""

from __future__ import annotations

import asyncio
import socket
import threading
from typing import Any

import pytest
from sattn_client import AsyncClient, Client, Detection, Frame, Unavailable


def frames() -> list[Any]:
    """Frames as the sync stream takes them: (t, detections) tuples, and Frame objects."""
    out: list[Any] = [(0.1 * k, [("a", 0.1 * k, 0.0), {"id": "b", "x": 2.0, "y": 0.1 * k}])
                      for k in range(6)]
    return out + [Frame(0.1 * k, (Detection("a", 0.1 * k, 0.0),)) for k in range(6, 9)]


def urls(server: Any) -> list[str]:
    return [server.url, f"grpc://{server.target}"]


def test_the_async_stream_takes_what_the_sync_stream_takes(server):
    # AsyncSession.stream read each item as a Frame: AttributeError over REST, a bare
    # CancelledError over gRPC; and AsyncClient had no stream at all
    async def run(url: str) -> list[list[int]]:
        async def agen():
            for f in frames():
                yield f

        async with AsyncClient(url) as c:
            via_client = [u.steps async for u in c.stream(frames())]
            s = await c.session()
            via_session = [u.steps async for u in s.stream(agen())]
            await s.close()
        return [via_client, via_session]

    for url in urls(server):
        with Client(url) as c:
            want = [u.steps for u in c.stream(frames())]
        assert want == [1, 1, 1, 1, 2, 2, 2, 2, 3]
        assert asyncio.run(run(url)) == [want, want]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def call_both(url: str) -> list[BaseException]:
    """What a first call of the sync and of the async client to `url` raises (default settings:
    30 s of retries for a server that went away)."""
    errors: list[BaseException] = []
    with Client(url) as c, pytest.raises(Unavailable) as e:
        c.predict({"p1": [[0.0, 0.0]]})
    errors.append(e.value)

    async def run() -> None:
        async with AsyncClient(url) as c:
            await c.create_session()

    with pytest.raises(Unavailable) as e:
        asyncio.run(run())
    return [*errors, e.value]


@pytest.mark.parametrize("scheme", ["http", "grpc"])
def test_a_url_where_nothing_listens_fails_at_once_in_one_line(scheme):
    # it was retried silently for 30 s, then "ConnectError: [Errno 111] Connection refused" or
    # "UNAVAILABLE: failed to connect to all addresses; last error: UNKNOWN: ipv4:..."
    url = f"{scheme}://127.0.0.1:{free_port()}"
    for err in call_both(url):
        assert str(err) == (f"nothing answers at {url} (connection refused): is `sattn serve` "
                            "running? REST is on :8000, gRPC on :50051 by default")


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost"])
def test_a_client_at_the_other_wires_port_is_told_which_url_to_use(server, host):
    # gRPC at the REST port said "illegal request line", or (localhost) that [::1] refused;
    # REST at the gRPC port "RemoteProtocolError: illegal request line", both after 30 s
    rest, grpc_port = server.service.http_port, server.service.grpc_port
    for err in call_both(f"grpc://{host}:{rest}"):
        assert str(err) == (f"grpc://{host}:{rest}: this port speaks REST (HTTP/1.1), not "
                            f"gRPC: use http://{host}:{rest} (gRPC is on :50051 by default)")
    for err in call_both(f"http://{host}:{grpc_port}"):
        assert str(err) == (f"http://{host}:{grpc_port}: this port speaks gRPC (HTTP/2), not "
                            f"REST: use grpc://{host}:{grpc_port} (REST is on :8000 by default)")


def restart_later(engine: Any, box: dict[str, Any], ports: dict[str, int]) -> threading.Thread:
    """Stops the server in box now, and starts another on its ports half a second later."""
    from tests.service.conftest import Running, settings

    box["server"].close()

    def start() -> None:
        threading.Event().wait(0.5)
        box["server"] = Running(settings(**ports), engine)

    thread = threading.Thread(target=start, daemon=True)
    thread.start()
    return thread


@pytest.mark.parametrize("aio", [False, True], ids=["sync", "async"])
@pytest.mark.parametrize("scheme", ["http", "grpc"])
def test_a_server_reached_once_is_waited_for_when_it_goes_away(engine, scheme, aio):
    """Its port refuses connections while it restarts: the session's next frame is retried
    until the new server answers, and the session heals there."""
    from tests.service.conftest import Running, settings

    box = {"server": Running(settings(), engine)}
    ports = {"http_port": box["server"].service.http_port,
             "grpc_port": box["server"].service.grpc_port}
    url = box["server"].url if scheme == "http" else f"grpc://{box['server'].target}"

    def sync() -> tuple[Any, Any]:
        with Client(url) as c:
            s = c.session()
            for k in range(5):
                s.push(0.1 * k, [("a", 0.1 * k, 0.0)])
            thread = restart_later(engine, box, ports)
            u = s.push(0.5, [("a", 0.5, 0.0)])
        thread.join(30)
        return s, u

    async def run() -> tuple[Any, Any]:
        async with AsyncClient(url) as c:
            s = await c.session()
            for k in range(5):
                await s.push(0.1 * k, [("a", 0.1 * k, 0.0)])
            thread = await asyncio.to_thread(restart_later, engine, box, ports)
            u = await s.push(0.5, [("a", 0.5, 0.0)])
        thread.join(30)
        return s, u

    try:
        s, u = asyncio.run(run()) if aio else sync()
        assert s.healed == 1 and u.steps >= 2 and u.session_id == s.session_id
        assert box["server"].core.store.get(s.session_id)  # it lives on the new server
    finally:
        box["server"].close()

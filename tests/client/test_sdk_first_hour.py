"""The SDK as a new user meets it in the first hour, against real servers: the async stream takes
what the sync one takes."""

from __future__ import annotations

import asyncio
from typing import Any

from sattn_client import AsyncClient, Client, Detection, Frame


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

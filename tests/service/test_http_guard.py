"""service/http_guard.py extends uvicorn's h11 protocol, which is no public API: these tests
fail the day uvicorn changes what the guard relies on (a member renamed or reshaped), or
starts doing what the guard adds (then the guard, or that part of it, may go). Raise
pyproject.toml's bound on uvicorn only once they pass on the new version."""

from __future__ import annotations

import asyncio
import inspect
from typing import Any

import h11
from sattn.service.http_guard import GuardedH11
from uvicorn.config import Config
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.server import ServerState

# The methods of H11Protocol that GuardedH11 overrides or calls, with their parameters
USED_METHODS = {
    "__init__": ["self", "config", "server_state", "app_state", "_loop"],
    "connection_made": ["self", "transport"],
    "data_received": ["self", "data"],
    "send_400_response": ["self", "msg"],
    "pause_writing": ["self"],
    "on_response_complete": ["self"],
    "connection_lost": ["self", "exc"],
    "timeout_keep_alive_handler": ["self"],
    "_unset_keepalive_if_required": ["self"],
}


def test_the_uvicorn_methods_the_guard_uses_are_there_as_it_expects():
    for name, params in USED_METHODS.items():
        method = getattr(H11Protocol, name, None)
        assert callable(method), f"uvicorn's H11Protocol has no {name} any more"
        assert list(inspect.signature(method).parameters) == params, name


class _Transport(asyncio.Transport):
    """Just enough of a socket's transport: what is written, and whether it was closed."""

    def __init__(self) -> None:
        super().__init__()
        self.written = b""
        self.closed = False

    def get_extra_info(self, name: str, default: Any = None) -> Any:
        return {"peername": ("127.0.0.1", 40000), "sockname": ("127.0.0.1", 8000)}.get(
            name, default)

    def write(self, data: bytes | bytearray | memoryview) -> None:
        self.written += bytes(data)

    def is_closing(self) -> bool:
        return self.closed

    def close(self) -> None:
        self.closed = True

    def abort(self) -> None:
        self.closed = True

    def pause_reading(self) -> None:
        pass

    def resume_reading(self) -> None:
        pass

    def get_write_buffer_size(self) -> int:
        return 0


async def _ok(scope: Any, receive: Any, send: Any) -> None:
    await send({"type": "http.response.start", "status": 200, "headers": []})
    await send({"type": "http.response.body", "body": b"ok"})


async def _one_request(protocol: type[H11Protocol]) -> list[tuple[str, Any]]:
    """A connection of `protocol` taking a request's headers in two parts, then its answer:
    its keep-alive timer after each step (and the attributes the guard reads, checked)."""
    config = Config(app=_ok, timeout_keep_alive=5, log_config=None, lifespan="off")
    p = protocol(config, ServerState(), {}, _loop=asyncio.get_running_loop())
    transport = _Transport()
    seen: list[tuple[str, Any]] = []
    p.connection_made(transport)
    assert isinstance(p.conn, h11.Connection) and p.cycle is None and p.loop is not None
    assert p in p.connections and p.transport is transport and p.timeout_keep_alive == 5
    seen.append(("connected", p.timeout_keep_alive_task))
    p.data_received(b"GET / HTTP/1.1\r\nHost: x\r\n")
    seen.append(("half the headers", p.timeout_keep_alive_task))
    p.data_received(b"\r\n")
    assert p.cycle is not None and p.cycle.response_complete is False
    for _ in range(100):
        if p.cycle.response_complete:
            break
        await asyncio.sleep(0.01)
    assert transport.written.startswith(b"HTTP/1.1 200 ")
    seen.append(("answered", p.timeout_keep_alive_task))
    p.data_received(b"GET / HTTP/1.1\r")  # (a next request begun: the timer stops)
    seen.append(("next begun", p.timeout_keep_alive_task))
    p.connection_lost(None)
    return seen


def test_uvicorn_still_leaves_a_new_or_half_sent_connection_without_a_timer():
    """What the guard is for: uvicorn arms its keep-alive timer only once an answer is done,
    and data stops it; a connection that sends nothing, or its headers a byte at a time, is
    never closed. The day it has a timer of its own there, this fails."""
    seen = dict(asyncio.run(_one_request(H11Protocol)))
    assert seen["connected"] is None and seen["half the headers"] is None
    assert isinstance(seen["answered"], asyncio.TimerHandle)
    assert seen["next begun"] is None


def test_the_guard_times_a_new_connection_and_unfinished_headers():
    seen = dict(asyncio.run(_one_request(GuardedH11)))
    assert isinstance(seen["connected"], asyncio.TimerHandle)  # (closed at the keep-alive time)
    assert seen["half the headers"] is None  # (the header timer instead: HEADER_TIMEOUT_S)
    assert isinstance(seen["answered"], asyncio.TimerHandle)


def test_bytes_that_are_not_http_still_reach_send_400_response(monkeypatch):
    """GuardedH11 answers them as problem+json through send_400_response, which uvicorn calls
    on h11's RemoteProtocolError."""
    called: list[str] = []
    monkeypatch.setattr(H11Protocol, "send_400_response", lambda self, msg: called.append(msg))

    async def run() -> None:
        p = H11Protocol(Config(app=_ok, log_config=None, lifespan="off"), ServerState(), {},
                        _loop=asyncio.get_running_loop())
        p.connection_made(_Transport())
        p.data_received(b"\x16\x03\x01 not http\r\n\r\n")
        p.connection_lost(None)

    asyncio.run(run())
    assert called, "uvicorn no longer calls send_400_response on a request that does not parse"

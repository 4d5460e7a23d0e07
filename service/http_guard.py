"""The REST port's connections, bounded: uvicorn's h11 protocol closes an idle connection only
after a response (its keep-alive timer), so a client that connects and sends nothing, or sends
its headers a byte at a time, kept its connection (and a file descriptor) for ever, and a few
hundred of them ran the process out of descriptors (every client then timed out, and asyncio
logged thousands of accept errors a second). Here:

- a new connection that sends nothing is closed after the keep-alive time, as an idle
  keep-alive one is;
- a request's headers must be complete within HEADER_TIMEOUT_S of its first byte (and the rest
  of a body answered before it was read, within as long);
- beyond max_connections open at once, a new connection gets 503 and is closed at once;
- a client that takes none of a pending answer for SEND_TIMEOUT_S is cut off;
- the process's soft descriptor limit is raised to its hard one at start.

The body has its own deadline (rest.BodyLimit, BODY_TIMEOUT_S); behind the proxy its
client_header_timeout and client_body_timeout do the same for the clients.

Why a subclass of uvicorn's H11Protocol, no public API: no uvicorn (0.58) setting does any of
this (timeout_keep_alive runs only after an answer, h11_max_incomplete_event_size bounds the
headers' size and not their time, limit_concurrency answers 503 only once a request is in).
It uses the methods overridden or called below and the attributes conn, cycle, transport,
loop, connections, timeout_keep_alive and timeout_keep_alive_task: tests/service/
test_http_guard.py fails when uvicorn changes them, and pyproject.toml keeps uvicorn below the
next minor version until that test passes on it."""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import json
import logging
import resource
import struct
import termios
import time
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = ["HEADER_TIMEOUT_S", "SEND_TIMEOUT_S", "GuardedH11", "quiet_accept_errors",
           "accept_backlog", "connections_allowed", "raise_descriptor_limit"]

log = logging.getLogger("sattn")

HEADER_TIMEOUT_S = 20.0  # from a request's first byte to the end of its headers
SEND_TIMEOUT_S = 60.0  # a client that reads none of a pending answer for this long is cut off

_FULL = json.dumps({
    "type": "about:blank", "title": "Service Unavailable", "status": 503,
    "detail": "too many open connections; retry later", "code": "UNAVAILABLE",
    "field": None}).encode()
FULL_RESPONSE = (b"HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/problem+json\r\n"
                 b"retry-after: 1\r\nconnection: close\r\ncontent-length: %d\r\n\r\n%s"
                 % (len(_FULL), _FULL))


class GuardedH11(H11Protocol):
    """uvicorn's h11 protocol with the bounds above (max_connections: set by the server)."""

    max_connections = 4096

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: asyncio.TimerHandle | None = None
        self._send_timer: asyncio.TimerHandle | None = None
        self._unsent = 0  # bytes waiting to be sent when the send timer was armed

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if len(self.connections) > self.max_connections:
            _refused(len(self.connections) - 1, self.max_connections)
            # (a plain socket's transport sends so small an answer within write(); abort() then
            # frees the descriptor now, where close() would wait for a flush: a burst of
            # connections ran out of descriptors anyway)
            transport.write(FULL_RESPONSE)
            transport.abort()
            return
        # (uvicorn arms its keep-alive timer only once a response is complete)
        self.timeout_keep_alive_task = self.loop.call_later(
            self.timeout_keep_alive, self.timeout_keep_alive_handler)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)  # (which stops the keep-alive timer)
        if self.transport.is_closing():
            return
        if self.cycle is not None and not self.cycle.response_complete:
            self._stop_header_timer()  # a request's headers are in: the app has it
        elif self.conn.their_state is h11.IDLE and not self.conn.trailing_data[0]:
            # nothing of a next request (the rest of a body answered early, now read): idle
            self._stop_header_timer()
            if self.timeout_keep_alive_task is None:
                self.timeout_keep_alive_task = self.loop.call_later(
                    self.timeout_keep_alive, self.timeout_keep_alive_handler)
        elif self._header_timer is None:  # a next request has begun, or an answered body goes on
            self._header_timer = self.loop.call_later(HEADER_TIMEOUT_S, self._headers_late)

    def send_400_response(self, msg: str) -> None:
        """uvicorn's answer to bytes that are not HTTP/1.1 (h11 cannot parse them), as
        problem+json like every other refusal (uvicorn's own is text/plain). Once an answer has
        begun (or was sent, as a 401 before its body came), none can follow: the connection
        is closed (uvicorn's own raised out of data_received, a traceback a client could
        make once per connection)."""
        if self.conn.our_state not in (h11.IDLE, h11.SEND_RESPONSE):
            self.transport.close()
            return
        body = json.dumps({
            "type": "about:blank", "title": "Bad Request", "status": 400,
            "detail": f"request: not valid HTTP/1.1 ({msg.rstrip('.').lower()})",
            "code": "INVALID_ARGUMENT", "field": None}).encode()
        headers = [(b"content-type", b"application/problem+json"), (b"connection", b"close"),
                   (b"content-length", str(len(body)).encode())]
        for event in (h11.Response(status_code=400, headers=headers, reason=b"Bad Request"),
                      h11.Data(data=body), h11.EndOfMessage()):
            self.transport.write(self.conn.send(event) or b"")
        self.transport.close()

    def pause_writing(self) -> None:
        super().pause_writing()
        self._watch_sending()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._watch_sending()

    def _watch_sending(self) -> None:
        """An answer not all sent yet (in the transport or the socket's own buffer) is watched:
        the client is cut off once none of it has gone for SEND_TIMEOUT_S. A client that never
        read held its connection, and its answer, for ever: close() waits for a flush."""
        if self._send_timer is None:  # (closing too: close() waits for the flush)
            self._unsent = self._pending()
            if self._unsent:
                self._send_timer = self.loop.call_later(SEND_TIMEOUT_S, self._reader_late)

    def _pending(self) -> int:
        """Bytes written but not yet taken by the client: the transport's buffer, and the
        socket's send queue (Linux: sent but not acknowledged, or not sent)."""
        queued = 0
        sock = self.transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                queued = struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.TIOCOUTQ,
                                                        b"\0\0\0\0"))[0]
        return self.transport.get_write_buffer_size() + queued

    def _reader_late(self) -> None:
        self._send_timer = None
        if self.transport.is_closing() and self.transport.get_write_buffer_size() == 0:
            return
        pending = self._pending()
        if pending and pending >= self._unsent:
            log.info("REST connection closed: none of its answer taken in %g s", SEND_TIMEOUT_S)
            self.transport.abort()
        elif pending:  # it reads, if slowly
            self._unsent = pending
            self._send_timer = self.loop.call_later(SEND_TIMEOUT_S, self._reader_late)

    def connection_lost(self, exc: Exception | None) -> None:
        if self._send_timer is not None:
            self._send_timer.cancel()
            self._send_timer = None
        self._stop_header_timer()
        self._unset_keepalive_if_required()  # (uvicorn's own does only when closed cleanly)
        super().connection_lost(exc)

    def _stop_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _headers_late(self) -> None:
        self._header_timer = None
        if self.cycle is None or self.cycle.response_complete:
            log.info("REST connection closed: no complete request headers within %g s",
                     HEADER_TIMEOUT_S)
            self.transport.close()


class _OncePerSecond:
    """Counts events; says how many since it last said, at most once a second (a burst of
    connections would write a log line for each)."""

    def __init__(self) -> None:
        self.last, self.since = 0.0, 0

    def __call__(self) -> int:
        """0, or the events since the last non-zero answer (this one included)."""
        self.since += 1
        if time.monotonic() - self.last < 1.0:
            return 0
        self.last, n, self.since = time.monotonic(), self.since, 0
        return n


_refusals = _OncePerSecond()


def _refused(open_now: int, most: int) -> None:
    if n := _refusals():
        log.warning("REST connections refused: %d open, at most %d (%d refused since the last "
                    "such line)", open_now, most, n)


def quiet_accept_errors(loop: asyncio.AbstractEventLoop) -> None:
    """Out of descriptors, asyncio logs a traceback for every socket it then fails to accept
    (a burst of connections wrote thousands a second): at most one line a second here, with
    the count. Every other error goes to the loop's handler as before."""
    before, failures = loop.get_exception_handler(), _OncePerSecond()

    def handle(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
        if not str(context.get("message", "")).startswith("socket.accept() out of system"):
            if before is not None:
                before(loop, context)
            else:
                loop.default_exception_handler(context)
        elif n := failures():
            log.error("out of open files: connections not accepted (%d since the last such "
                      "line; ulimit -n, MAX_CONNECTIONS)", n)

    loop.set_exception_handler(handle)


def raise_descriptor_limit() -> int:
    """Raise the soft limit on open files to the hard one (an unlimited hard one: to 2^20,
    Linux's default most); the limit now in force."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = 2**20 if hard == resource.RLIM_INFINITY else hard
    if soft != want:
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
            soft = want
    return soft


MIN_CONNECTIONS = 16


def connections_allowed(wanted: int, descriptors: int, reserved: int) -> int:
    """Connections to take on each of the two ports: MAX_CONNECTIONS, or fewer when the
    open-files limit has no room for that many on both with `reserved` to spare. Past the cap
    a connection is refused with a 503 (gRPC: closed); past the descriptors, accepts fail and
    the client is left hanging."""
    return min(wanted, max(MIN_CONNECTIONS, (descriptors - reserved) // 2))


def accept_backlog(descriptors: int, connections: int) -> int:
    """The REST port's listen backlog, uvicorn's 2048 at most. asyncio accepts up to that many
    connections in one turn of the loop, each holding a descriptor before any is refused, and
    those it aborts are closed a turn later: a quarter of the descriptors the two ports' caps
    leave, a turn. (A 1,500-connection burst under a lowered cap with 2048 ran out of
    descriptors, and its 503s took up to 3 s.)"""
    return max(MIN_CONNECTIONS, min(2048, (descriptors - 2 * connections) // 4))

"""How the clients connect (the SDK's sockets; what goes over them is _wire's): gRPC channels,
the sync REST transport that honours a call's whole deadline, TLS, the probe of a silent port."""

from __future__ import annotations

import contextlib
import contextvars
import socket
import ssl
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import grpc
import httpcore
import httpx

from ._wire import H2_PREFACE, MAX_ANSWER_BYTES, MAX_BACKOFF_S, Target

__all__ = ["call_deadline", "close_watched", "grpc_channel", "http_transport",
           "http_verify", "probe"]


def channel_options(keepalive_s: float) -> tuple[tuple[str, int], ...]:
    """gRPC's own reconnect backoff starts at 1 s and grows to 120 s: a restarted server would
    be found late, so it reconnects within a second; and keepalive pings during calls every
    keepalive_s seconds (0: none)."""
    options = [("grpc.initial_reconnect_backoff_ms", 100),
               ("grpc.min_reconnect_backoff_ms", 100),
               ("grpc.max_reconnect_backoff_ms", int(MAX_BACKOFF_S * 1000)),
               # grpc's own 4 MiB would refuse, after the server's work, the answer of a server
               # whose MAX_AGENTS is raised (an answer grows with pedestrians, samples, modes)
               ("grpc.max_receive_message_length", MAX_ANSWER_BYTES)]
    if keepalive_s > 0:
        ms = max(int(keepalive_s * 1000), 1)
        options += [("grpc.keepalive_time_ms", ms), ("grpc.keepalive_timeout_ms", ms),
                    ("grpc.http2.max_pings_without_data", 0),
                    ("grpc.http2.ping_timeout_ms", ms)]  # (any ping: grpc's own wait 60 s)
    return tuple(options)


def grpc_channel(target: Target, ca: str | None, aio: bool = False,
                 keepalive_s: float = 0.0) -> Any:
    """The channel to a grpc:// (plain) or grpcs:// (TLS, trusting the CA certificate file
    `ca`; None: the system's roots) target, sync or asyncio; pinging every keepalive_s seconds
    during calls (channel_options)."""
    mod = grpc.aio if aio else grpc
    options = channel_options(keepalive_s)
    if target.tls:
        creds = grpc.ssl_channel_credentials(None if ca is None else Path(ca).read_bytes())
        return mod.secure_channel(target.netloc, creds, options)
    return mod.insecure_channel(target.netloc, options)


def close_watched(channel: grpc.Channel, callback: Any) -> None:
    """Unsubscribe `callback` from the channel's connectivity, then close it once grpc's poller
    thread has seen that (within its 0.2 s watch): a channel closed under a poller about to
    watch again makes that thread raise "Cannot monitor channel state: Channel closed!"."""
    channel.unsubscribe(callback)
    poller = getattr(channel, "_connectivity_state", None)  # (grpc's own; absent: no wait)
    end = time.monotonic() + 1.0
    while getattr(poller, "polling", False) and time.monotonic() < end:
        time.sleep(0.005)
    channel.close()


def http_verify(ca: str | None) -> ssl.SSLContext | bool:
    """httpx's verify: a context trusting the CA certificate file `ca`, or the system's roots."""
    return True if ca is None else ssl.create_default_context(cafile=ca)


# The deadline of the sync REST call under way on this thread (monotonic seconds; None: none).
# httpx's timeout bounds each read, so a server that trickles its answer a byte at a time held
# a call for ever: every read and write of the call's connection is bounded by what is left.
_DEADLINE: contextvars.ContextVar[float | None] = contextvars.ContextVar("_DEADLINE",
                                                                          default=None)


def _left(timeout: float | None) -> float | None:
    end = _DEADLINE.get()
    if end is None:
        return timeout
    left = end - time.monotonic()
    if left <= 0:
        raise httpcore.ReadTimeout("the call's deadline passed")
    return left if timeout is None else min(timeout, left)


class _DeadlineStream(httpcore.NetworkStream):
    def __init__(self, stream: httpcore.NetworkStream) -> None:
        self._stream = stream

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._stream.read(max_bytes, _left(timeout))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._stream.write(buffer, _left(timeout))

    def close(self) -> None:
        self._stream.close()

    def start_tls(self, ssl_context: ssl.SSLContext, server_hostname: str | None = None,
                  timeout: float | None = None) -> httpcore.NetworkStream:
        return _DeadlineStream(self._stream.start_tls(ssl_context, server_hostname,
                                                      _left(timeout)))

    def get_extra_info(self, info: str) -> Any:
        return self._stream.get_extra_info(info)


class _DeadlineBackend(httpcore.SyncBackend):
    def connect_tcp(self, host: str, port: int, timeout: float | None = None,
                    local_address: str | None = None,
                    socket_options: Iterable[Any] | None = None) -> httpcore.NetworkStream:
        return _DeadlineStream(super().connect_tcp(host, port, _left(timeout), local_address,
                                                   socket_options))


def http_transport(ca: str | None) -> httpx.HTTPTransport:
    """The sync client's transport, whose connections honour the call's whole deadline
    (call_deadline), not only httpx's per-read timeout."""
    verify = http_verify(ca)
    transport = httpx.HTTPTransport(verify=verify)
    transport._pool = httpcore.ConnectionPool(  # (httpx's own pool and limits, our backend)
        ssl_context=httpx.create_ssl_context(verify=verify), max_connections=100,
        max_keepalive_connections=20, keepalive_expiry=5.0, network_backend=_DeadlineBackend())
    return transport


@contextlib.contextmanager
def call_deadline(timeout: float | None) -> Iterator[None]:
    """Within: the sync REST call under way ends by `timeout` seconds from now, whatever the
    server trickles (a read past it is a ReadTimeout: DeadlineExceeded)."""
    token = _DEADLINE.set(None if timeout is None else time.monotonic() + timeout)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


PROBE_S = 2.0


def probe(target: Target) -> bytes | str:
    """The first bytes that the target's port answers HTTP/2's preface with (within PROBE_S;
    b"": none), or why it takes no plain TCP connection ("connection refused", ...)."""
    try:
        sock = socket.create_connection((target.host, target.port), PROBE_S)
    except OSError as err:  # (refused, timed out, an unknown host: "name or service not known")
        return (err.strerror or str(err) or type(err).__name__).lower()
    with sock:
        try:
            sock.sendall(H2_PREFACE)
            return sock.recv(16)
        except OSError:
            return b""

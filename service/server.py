"""`sattn serve`: REST (uvicorn) and gRPC (grpc.aio) in one process, over one core."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Iterator

import grpc
import uvicorn
from sattn.service import logs
from sattn.service.auth import GrpcKeys, Keys, load_keys
from sattn.service.core import Predictor
from sattn.service.engine import Engine
from sattn.service.grpc_api import TRANSPORT_LIMIT, add_services, set_serving
from sattn.service.http_guard import (
    GuardedH11,
    accept_backlog,
    connections_allowed,
    quiet_accept_errors,
    raise_descriptor_limit,
)
from sattn.service.rest import create_app
from sattn.service.settings import Settings, unknown_variables

__all__ = ["Service", "serve"]

log = logging.getLogger("sattn")


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handling: the Service decides when to stop."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


# The model thread takes the GIL back hundreds of times per batch (between torch ops); at
# Python's default switch interval (5 ms) each of those can wait up to 5 ms behind the event loop,
# which made a 64-session batch 2 to 4 times slower than the engine alone (sattn bench load).
GIL_SWITCH_S = 0.001

# Open files kept for all but the two ports' connections: the model's, the logs', and a burst of
# connections accepted before they are refused
RESERVED_DESCRIPTORS = 256


# HTTP/2 keepalive. Clients may ping every 10 s (the least grpc-go and grpc-java allow; the SDK
# pings every 20 s during a call), with or without a call open (grpc's defaults: every 5 min
# with no data flowing, and never without a call; a client past them is sent GOAWAY
# too_many_pings, which ends its streams: measured, a client pinging every second on an idle
# stream). And the server pings every 30 s, so that a client connected to it directly that went
# silent (a NAT that forgot the connection) frees its connection and streams within 40 s (the
# ping timeout too: grpc's own waits 60 s). Behind a proxy it is the proxy that answers these
# pings: there the clients' own pings find a dead connection.
KEEPALIVE = [("grpc.http2.min_recv_ping_interval_without_data_ms", 10_000),
             ("grpc.keepalive_permit_without_calls", 1),
             ("grpc.keepalive_time_ms", 30_000), ("grpc.keepalive_timeout_ms", 10_000),
             ("grpc.http2.ping_timeout_ms", 10_000)]


# A gRPC connection with no call open this long is sent GOAWAY (a client reconnects when it next
# calls): a client that connected and went quiet does not hold its connection for good.
GRPC_IDLE_MS = 300_000

# HTTP keep-alive: an idle client connection is kept this long. It must outlast the proxy's own
# (deploy/nginx.conf keeps idle upstream connections 60 s): a proxy that reuses a connection the
# replica has just closed fails that call, and counts it against the replica.
HTTP_KEEP_ALIVE_S = 75


class Service:
    """Both servers; `start` binds the ports (0: any free one), `stop` drains them."""

    def __init__(self, settings: Settings, engine: Engine | None = None) -> None:
        self.settings = settings
        self.engine = engine
        self.http_port = 0
        self.grpc_port = 0
        self._stopping = False

    async def start(self) -> None:
        s = self.settings
        if (s.tls_cert is None) != (s.tls_key is None):
            raise ValueError("tls_cert and tls_key go together: give both, or neither")
        for port, what, setting in ((s.grpc_port, "gRPC", "grpc_port"),
                                    (s.http_port, "REST", "http_port")):
            if port:  # (tried before the model loads; grpc's own bind says only that it failed)
                _bound(s.host, port, what, setting).close()
        sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_S))  # (process-wide)
        if self.engine is None:
            log.info("loading %s", s.model)
            self.engine = await asyncio.get_running_loop().run_in_executor(
                None, Engine.load, s.model, s.device, s.threads, s.precision == "bf16")
        self.core = Predictor(self.engine, s, warm_up=self.engine.warm_up,
                              modes_max=self.engine.modes_max,
                              levels=self.engine.levels is not None)
        await self.core.start()
        # What start-up made (torch, the model, the modules: over a million objects) is kept for
        # good, out of the collector's sight: each full collection walked all of it, and the
        # conversion of a large answer, which makes tuples by the hundred thousand, ran several
        # (frozen, it takes about half as long: research/service/probe_answer_cost.py)
        gc.collect()
        gc.freeze()

        descriptors = raise_descriptor_limit()
        connections = connections_allowed(s.max_connections, descriptors, RESERVED_DESCRIPTORS)
        if connections < s.max_connections:
            log.warning("MAX_CONNECTIONS %d lowered to %d on each of the 2 ports: %d open files "
                        "allowed (ulimit -n), %d kept for the rest; a connection past it is "
                        "refused rather than left hanging for want of a descriptor",
                        s.max_connections, connections, descriptors, RESERVED_DESCRIPTORS)
        receive = min(TRANSPORT_LIMIT * s.max_body_bytes, 2**31 - 1)  # (gRPC takes an int32)
        opts = [("grpc.max_receive_message_length", receive),
                ("grpc.max_concurrent_streams", max(256, 2 * s.max_sessions)),  # per connection
                ("grpc.max_allowed_incoming_connections", connections),
                ("grpc.max_connection_idle_ms", GRPC_IDLE_MS),
                ("grpc.so_reuseport", 0), *KEEPALIVE]
        keys = Keys(load_keys(s), s.auth_health)  # read once, for gRPC and REST
        self.grpc = grpc.aio.server(options=opts, interceptors=[GrpcKeys(keys)])
        self.health = add_services(self.grpc, self.core)
        address = f"{s.host}:{s.grpc_port}"
        if s.tls_cert is not None and s.tls_key is not None:
            creds = grpc.ssl_server_credentials([(s.tls_key.read_bytes(), s.tls_cert.read_bytes())])
            self.grpc_port = self.grpc.add_secure_port(address, creds)
        else:
            self.grpc_port = self.grpc.add_insecure_port(address)
        await self.grpc.start()
        await set_serving(self.health, True)

        sock = _bound(s.host, s.http_port, "REST", "http_port")
        self.http_port = sock.getsockname()[1]
        quiet_accept_errors(asyncio.get_running_loop())
        protocol = type("GuardedH11", (GuardedH11,), {"max_connections": connections})
        config = uvicorn.Config(
            create_app(self.core, keys), http=protocol, log_level=s.log_level, lifespan="off",
            access_log=False,
            log_config=None,  # (its loggers go to ours: JSON lines, logs.configure)
            timeout_graceful_shutdown=int(s.grace_s), timeout_keep_alive=HTTP_KEEP_ALIVE_S,
            backlog=accept_backlog(descriptors, connections),
            ssl_certfile=None if s.tls_cert is None else str(s.tls_cert),
            ssl_keyfile=None if s.tls_key is None else str(s.tls_key))
        self.http = _Uvicorn(config)
        self._http_task = asyncio.get_running_loop().create_task(self.http.serve([sock]))
        while not self.http.started:
            if self._http_task.done():
                self._http_task.result()  # raises what stopped it
            await asyncio.sleep(0.01)
        log.info("sattn serving %s on %s: REST :%d, gRPC :%d, device %s", s.model.name, s.host,
                 self.http_port, self.grpc_port, self.engine.device)

    async def stop(self) -> None:
        """Fail readiness (health NOT_SERVING) for drain_delay_s while still serving, then stop
        taking new work, finish what is in flight (up to grace_s), release all."""
        if self._stopping:
            return
        self._stopping = True
        self.core.ready = False
        await set_serving(self.health, False)
        await asyncio.sleep(self.settings.drain_delay_s)
        self.core.drain()
        # uvicorn's own shutdown (within its 0.1 s tick) beside gRPC's: new connections are
        # refused from now on, and those open are closed once idle (a busy one after its
        # answer): a proxy that does not read readiness then sends the calls on to the next
        # replica
        self.http.should_exit = True
        await asyncio.gather(self.grpc.stop(self.settings.grace_s), self._http_task)
        await self.core.stop()


def _bound(host: str, port: int, what: str, setting: str) -> socket.socket:
    """A TCP socket bound to host:port; a port taken says which, and how to choose another."""
    # IPPROTO_TCP named, so that asyncio turns Nagle off on every accepted connection (it
    # does so only for sockets whose proto says TCP): with proto 0 a keep-alive client
    # waited a delayed ACK, about 40 ms, for the body written after the headers
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                         socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        raise ValueError(f"cannot listen on the {what} port {port} of {host} ({err.strerror}): "
                         f"free it, or choose another with SATTN_{setting.upper()} or "
                         f"--{setting.replace('_', '-')}") from None
    return sock


def _addresses(service: Service) -> str:
    """One line for whoever started the server: where its API, API page and viewer are."""
    s = service.settings
    host = ("localhost" if s.host in ("0.0.0.0", "::") else f"[{s.host}]" if ":" in s.host
            else s.host)
    http = f"{'https' if s.tls_cert else 'http'}://{host}:{service.http_port}"
    viewer = f"viewer {http}/view" if s.viewer else "viewer off (--viewer or SATTN_VIEWER=1)"
    return f"sattn: REST {http}, API page {http}/docs, {viewer}, gRPC {host}:{service.grpc_port}"


def _exit_now(code: int, why: str) -> None:
    try:  # (from a signal handler: the log may fail, the exit must not)
        log.error("%s: exiting now", why)
        logging.shutdown()
    except BaseException:  # noqa: BLE001
        # A signal taken while stderr's buffer was being flushed (Python runs the handler
        # there) makes every write to it a reentrant call that raises: the line goes straight
        # to the descriptor instead (the test of SIGTERM during the model's load lost it so)
        with contextlib.suppress(BaseException):
            os.write(2, (json.dumps({"level": "error", "logger": log.name,
                                     "msg": f"{why}: exiting now"}) + "\n").encode())
    finally:
        os._exit(code)


async def _run(settings: Settings) -> None:
    service = Service(settings)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    # Plain signal handlers (not the loop's), so that a signal is taken whatever the loop or
    # the model thread is doing, and installed before the model loads (as a container's PID 1
    # the process would ignore SIGTERM until then): during start-up a signal ends the process
    # at once (nothing is served yet); after it, the first drains, with a watchdog that ends
    # the process if the drain overruns its time; a second one ends it at once.
    deadline_s = settings.drain_delay_s + 2 * settings.grace_s + 5
    started = False
    signalled: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        if not started:
            _exit_now(128 + signum, f"signal {signum} while starting")
        if signalled:
            _exit_now(128 + signum, f"signal {signum} during shutdown")
        signalled.append(signum)
        watchdog = threading.Timer(deadline_s, _exit_now,
                                   (1, f"shutdown took over {deadline_s:g} s"))
        watchdog.daemon = True
        watchdog.start()
        loop.call_soon_threadsafe(stop.set)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    await service.start()
    started = True
    print(_addresses(service), flush=True)
    await stop.wait()
    log.info("draining")
    await service.stop()


def serve(settings: Settings) -> None:
    logs.configure(settings.log_level, settings.log_format, settings.replica)
    for name in unknown_variables(os.environ):
        log.warning("%s is not a setting of sattn serve: ignored (sattn serve --help)", name)
    asyncio.run(_run(settings))
